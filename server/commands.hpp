#pragma once
// CLI subcommands. Each returns the process exit code: 0 success, 1 run failure, 2 bad input.
#include <string>

#include "solver/scenario.hpp"

namespace conedem::cli {
int cmd_defaults(int argc, char** argv);
int cmd_settle(int argc, char** argv);
int cmd_penetrate(int argc, char** argv);
int cmd_shear(int argc, char** argv);
int cmd_sweep(int argc, char** argv);
int cmd_bench(int argc, char** argv);
int cmd_calibrate(int argc, char** argv);  // server/cmd_calibrate.cpp
int cmd_runs(int argc, char** argv);       // server/cmd_calibrate.cpp
int cmd_synth(int argc, char** argv);      // server/cmd_synth.cpp
int cmd_diagnose(int argc, char** argv);   // server/cmd_diagnose.cpp
int cmd_blindcheck(int argc, char** argv); // server/cmd_diagnose.cpp
Scenario load_scenario(const std::string& path);  // a scenario file, validated; "" gives the defaults
int main_dispatch(int argc, char** argv);
}  // namespace conedem::cli
