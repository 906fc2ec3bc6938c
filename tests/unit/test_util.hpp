#pragma once
// Helpers shared by the unit tests: the field a rejected input names, and the built CLI.
#include <sys/wait.h>

#include <cstdlib>
#include <string>

#include "solver/types.hpp"

namespace conedem::test {

// Runs f; returns the dotted key of the ConfigError it throws, or "(accepted)".
template <class F>
std::string rejected_field_of(F&& f) {
  try {
    f();
  } catch (const ConfigError& e) {
    return e.field();
  }
  return "(accepted)";
}

// Runs `conedem ARGS` with stdout and stderr into `log`; returns the exit status.
inline int run_cli(const std::string& args, const std::string& log) {
  const std::string cmd = std::string(CONEDEM_BINARY) + " " + args + " >" + log + " 2>&1";
  return WEXITSTATUS(std::system(cmd.c_str()));
}

}  // namespace conedem::test
