#pragma once
// Helpers shared by the unit tests: the field a rejected input names, the built CLI, and the
// world of the analytic cases.
#include <sys/wait.h>

#include <cstdlib>
#include <string>

#include "solver/types.hpp"
#include "solver/world.hpp"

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

// An empty world for the analytic cases: no gravity, local damping `local_damping`, the fixed
// step `dt_s` (no auto step) and the Verlet skin `skin_m`.
inline World gravity_free_world(double local_damping, double dt_s, double skin_m = 1e-4) {
  World w;
  w.params.gravity = Vec3::Zero();
  w.params.local_damping = local_damping;
  w.params.dt_auto = false;
  w.params.dt_fixed_s = dt_s;
  w.params.skin_m = skin_m;
  return w;
}

}  // namespace conedem::test
