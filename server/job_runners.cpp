#include "server/job_runners.hpp"

#include <cmath>

#include "solver/runs.hpp"
#include "solver/scenario.hpp"

namespace conedem {

namespace {

// Particles generated before trimming: the settle stage creates fill_factor times the
// count expected below the model height, unless the count is given outright.
double generated_particles(const Scenario& s) {
  if (s.particles.count > 0) return static_cast<double>(s.particles.count);
  return std::ceil(s.expected_particle_count() * s.settle.fill_factor);
}

JobRunnerSpec settle_runner() {
  JobRunnerSpec spec;
  spec.validate = [](const nlohmann::json& config, bool) { scenario_from_json(config); };
  spec.resolve = [](const nlohmann::json& config) { return scenario_to_json(scenario_from_json(config)); };
  spec.estimate_particles = [](const nlohmann::json& config) {
    return generated_particles(scenario_from_json(config));
  };
  spec.run = [](const JobInput& in) {
    const Scenario s = scenario_from_json(in.config);
    nlohmann::json summary = run_settle(s, RunContext{in.work_dir, in.progress, in.cancel});
    summary.erase("config");  // stored with the run already
    return summary;
  };
  spec.curve_files = {"settle.csv"};
  return spec;
}

}  // namespace

const std::map<std::string, JobRunnerSpec>& job_runners() {
  // penetration, shear, sweep, calibration and diagnosis join here as their modules land;
  // until then the service rejects them at submission.
  static const std::map<std::string, JobRunnerSpec> runners = {
      {"settle", settle_runner()},
  };
  return runners;
}

const JobRunnerSpec* find_job_runner(const std::string& type) {
  const auto& runners = job_runners();
  const auto it = runners.find(type);
  return it == runners.end() ? nullptr : &it->second;
}

}  // namespace conedem
