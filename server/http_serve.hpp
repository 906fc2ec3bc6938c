#pragma once
// `conedem serve`: the REST service and dashboard (see docs/service.md).
namespace conedem::cli {
int cmd_serve(int argc, char** argv);
}  // namespace conedem::cli
