#include "server/job_runners.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "db/store.hpp"
#include "optimizer/calibration.hpp"
#include "optimizer/calibration_objective.hpp"
#include "optimizer/calibration_spec.hpp"
#include "optimizer/diagnosis.hpp"
#include "optimizer/penetration_job.hpp"
#include "optimizer/sweep_job.hpp"
#include "server/csv_columns.hpp"
#include "solver/penetration.hpp"
#include "solver/runs.hpp"
#include "solver/scenario.hpp"
#include "solver/shear.hpp"

namespace conedem {

namespace {

// The stored config of the types whose config is a plain scenario: every default filled in.
nlohmann::json resolved_scenario(const nlohmann::json& config) { return scenario_to_json(scenario_from_json(config)); }

// Particles generated before trimming: the settle stage creates fill_factor times the
// count expected below the model height, unless the count is given outright.
double generated_particles(const Scenario& s) {
  if (s.particles.count > 0) return static_cast<double>(s.particles.count);
  return std::ceil(s.expected_particle_count() * s.settle.fill_factor);
}

JobRunnerSpec settle_runner() {
  JobRunnerSpec spec;
  spec.validate = [](const nlohmann::json& config, bool) { scenario_from_json(config); };
  spec.resolve = resolved_scenario;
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


// The raw penetration samples of profile.csv (depth_m and ci_mpa), thinned to at most
// max_points so a run page stays light however long the push was.
nlohmann::json profile_samples(const std::string& path, size_t max_points = 3000) {
  nlohmann::json d = nlohmann::json::array(), c = nlohmann::json::array();
  if (!std::filesystem::is_regular_file(path)) return {{"depth_m", d}, {"ci_mpa", c}};
  const nlohmann::json cols = csv_columns(path);
  if (!cols.contains("depth_m") || !cols.contains("ci_mpa")) return nullptr;
  const size_t n = cols["depth_m"].size();
  const size_t stride = std::max<size_t>(1, (n + max_points - 1) / max_points);
  for (size_t k = 0; k < n; k += stride) {
    d.push_back(cols["depth_m"][k]);
    c.push_back(cols["ci_mpa"][k]);
  }
  return {{"depth_m", d}, {"ci_mpa", c}};
}

// GET /api/jobs/{id}/profile of a penetration run: binned CI and trend on the comparison
// depths (with the measured mean and sd when the job had a dataset) and the raw samples.
nlohmann::json penetration_profile(const nlohmann::json& summary, const std::string& work_dir) {
  nlohmann::json profile{{"depth_m", nlohmann::json::array()}, {"ci_mpa", nlohmann::json::array()},
                         {"trend_mpa", nlohmann::json::array()}};
  bool with_field = false;
  for (const auto& row : summary.value("binned", nlohmann::json::array())) {
    profile["depth_m"].push_back(row["depth_m"]);
    profile["ci_mpa"].push_back(row["ci_mpa"]);
    profile["trend_mpa"].push_back(row["trend_mpa"]);
    with_field = with_field || row.contains("field_mpa");
  }
  if (with_field) {
    profile["field_mpa"] = nlohmann::json::array();
    profile["field_sd_mpa"] = nlohmann::json::array();
    for (const auto& row : summary["binned"]) {
      profile["field_mpa"].push_back(row.value("field_mpa", nlohmann::json()));
      profile["field_sd_mpa"].push_back(row.value("field_sd_mpa", nlohmann::json()));
    }
  }
  profile["samples"] = profile_samples(work_dir + "/profile.csv");
  return profile;
}

std::optional<MeasuredProfile> dataset_of(const JobInput& in) { return in.dataset; }

JobRunnerSpec penetration_runner() {
  JobRunnerSpec spec;
  spec.validate = [](const nlohmann::json& config, bool) { validate_penetration(scenario_from_json(config)); };
  spec.resolve = resolved_scenario;
  spec.estimate_particles = [](const nlohmann::json& config) {
    return generated_particles(scenario_from_json(config));
  };
  spec.run = [](const JobInput& in) {
    const Scenario s = scenario_from_json(in.config);
    // Checkpoints every 5 % of the depth: a push stopped by a shutdown continues from the last
    // one when the run is re-queued, bit for bit the uninterrupted push.
    PushCheckpointing checkpoints;
    checkpoints.path = in.work_dir + "/push.ckpt";
    checkpoints.every_m = 0.05 * s.penetration.depth_m;
    checkpoints.resume = push_checkpoint_matches(checkpoints.path, s);
    nlohmann::json summary = penetration_job(s, dataset_of(in), RunContext{in.work_dir, in.progress, in.cancel},
                                             in.sample_cache_dir, checkpoints);
    summary.erase("config");
    summary["profile"] = penetration_profile(summary, in.work_dir);
    return summary;
  };
  spec.uses_dataset = true;
  spec.curve_files = {"profile.csv"};
  spec.resume_file = "push.ckpt";
  return spec;
}

JobRunnerSpec shear_runner() {
  JobRunnerSpec spec;
  spec.validate = [](const nlohmann::json& config, bool) { validate_shear(scenario_from_json(config)); };
  spec.resolve = resolved_scenario;
  spec.estimate_particles = [](const nlohmann::json& config) {
    const Scenario s = scenario_from_json(config);
    // The specimen fills the shear box, not the container.
    Scenario box = s;
    box.container.shape = "box";
    box.container.side_m = s.shear.box_side_m;
    box.container.height_m = s.shear.box_height_m;
    return generated_particles(box);
  };
  spec.run = [](const JobInput& in) {
    const Scenario s = scenario_from_json(in.config);
    nlohmann::json summary = run_shear(s, RunContext{in.work_dir, in.progress, in.cancel});
    summary.erase("config");
    return summary;
  };
  spec.curve_files = {"curves.csv"};
  return spec;
}

JobRunnerSpec sweep_runner() {
  JobRunnerSpec spec;
  spec.validate = [](const nlohmann::json& config, bool) { sweep_models(scenario_from_json(config)); };
  spec.resolve = resolved_scenario;
  // The cap applies to the largest model: the models run one per thread, each on its own.
  spec.estimate_particles = [](const nlohmann::json& config) {
    double largest = 0.0;
    for (const auto& m : sweep_models(scenario_from_json(config)))
      largest = std::max(largest, generated_particles(m.scenario));
    return largest;
  };
  spec.run = [](const JobInput& in) {
    const Scenario s = scenario_from_json(in.config);
    nlohmann::json summary = sweep_job(s, dataset_of(in), RunContext{in.work_dir, in.progress, in.cancel},
                                       in.sample_cache_dir);
    summary.erase("config");
    return summary;
  };
  spec.uses_dataset = true;
  spec.curve_files = {"sweep.csv"};
  return spec;
}

JobRunnerSpec calibration_runner() {
  JobRunnerSpec spec;
  spec.needs_dataset = true;
  spec.uses_dataset = true;
  spec.records_iterations = true;
  spec.validate = [](const nlohmann::json& config, bool) {
    validate_penetration(calibration_scenario_from_json(config));
  };
  spec.resolve = [](const nlohmann::json& config) { return scenario_to_json(calibration_scenario_from_json(config)); };
  // The paper's two-layer model with both layers' bond strengths free (docs/calibration.md).
  spec.defaults = [] {
    const nlohmann::json config{
        {"calibration",
         {{"parameters",
           {{{"name", "bond_strength"}, {"layer", 0}, {"lower", 1e5}, {"upper", 2e6}, {"log", true}},
            {{"name", "bond_strength"}, {"layer", 1}, {"lower", 1e5}, {"upper", 3e6}, {"log", true}}}},
          {"max_evals", 40}}}};
    return scenario_to_json(calibration_scenario_from_json(config));
  };
  spec.estimate_particles = [](const nlohmann::json& config) {
    return generated_particles(calibration_scenario_from_json(config));
  };
  spec.run = [](const JobInput& in) {
    if (!in.store || in.run_id <= 0) throw std::logic_error("a calibration job needs the run store and its run id");
    if (!in.dataset) throw ConfigError("dataset_id", "a calibration needs a measured profile");
    const Scenario s = calibration_scenario_from_json(in.config);
    // A measured profile without a depth in the calibrated range fails here, before any DEM.
    comparison_set(calibration_spec_from_scenario(s), s, *in.dataset);
    CalibrationCallbacks callbacks;
    callbacks.on_evaluation = [&in](const EvaluationRecord& r) {
      if (!in.progress) return;
      const double fraction = static_cast<double>(r.evaluations) / std::max<std::int64_t>(1, r.max_evaluations);
      char message[160];
      std::snprintf(message, sizeof message, "evaluation %lld of %lld, best objective %.5g",
                    static_cast<long long>(r.evaluations), static_cast<long long>(r.max_evaluations),
                    r.best_objective);
      in.progress({std::min(1.0, fraction), "calibration", message});
    };
    nlohmann::json summary = run_calibration(s, *in.dataset, *in.store, in.run_id,
                                             RunContext{in.work_dir, in.progress, in.cancel}, callbacks,
                                             in.sample_cache_dir);
    // Cancelled or stopped by a shutdown: the service records which, and a re-queued run
    // resumes from the evaluations already stored.
    if (summary.value("status", std::string()) == "cancelled") throw Cancelled();
    if (summary["best"].is_object()) {
      nlohmann::json profile{{"depth_m", nlohmann::json::array()},   {"ci_mpa", nlohmann::json::array()},
                             {"trend_mpa", nlohmann::json::array()}, {"field_mpa", nlohmann::json::array()},
                             {"field_sd_mpa", nlohmann::json::array()}};
      for (const auto& row : summary["best"]["profile"]) {
        profile["depth_m"].push_back(row["depth_m"]);
        profile["ci_mpa"].push_back(row["sim_binned_mpa"]);
        profile["trend_mpa"].push_back(row["sim_trend_mpa"]);
        profile["field_mpa"].push_back(row["field_mpa"]);
        profile["field_sd_mpa"].push_back(row["field_sd_mpa"]);
      }
      summary["profile"] = profile;
    }
    summary.erase("spec");  // the resolved config holds it already
    return summary;
  };
  spec.curve_files = {"iterations.csv"};
  return spec;
}

JobRunnerSpec diagnosis_runner() {
  JobRunnerSpec spec;
  spec.needs_dataset = true;
  spec.uses_dataset = true;
  spec.validate = [](const nlohmann::json& config, bool) {
    const Scenario s = diagnosis_scenario_from_json(config);
    validate_penetration(s);
    if (calibration_spec_from_scenario(s).replicates < 2)
      throw ConfigError("calibration.replicates", "the diagnosis needs at least 2 replicate seeds");
  };
  spec.resolve = [](const nlohmann::json& config) { return scenario_to_json(diagnosis_scenario_from_json(config)); };
  spec.defaults = [] {
    const nlohmann::json config{
        {"calibration",
         {{"parameters", {{{"name", "bond_strength"}, {"lower", 1e5}, {"upper", 3e6}, {"log", true}}}},
          {"max_evals", 20},
          {"replicates", 3}}},
        {"diagnosis", nlohmann::json::object()}};
    return scenario_to_json(diagnosis_scenario_from_json(config));
  };
  spec.estimate_particles = [](const nlohmann::json& config) {
    return generated_particles(diagnosis_scenario_from_json(config));
  };
  spec.run = [](const JobInput& in) {
    if (!in.dataset) throw ConfigError("dataset_id", "a diagnosis needs a measured profile");
    const Scenario s = diagnosis_scenario_from_json(in.config);
    comparison_set(calibration_spec_from_scenario(s), s, *in.dataset);
    nlohmann::json report =
        run_diagnosis(s, *in.dataset, RunContext{in.work_dir, in.progress, in.cancel}, {}, in.sample_cache_dir);
    // GET /profile: the field against the calibrated base model, with the confirmed candidates.
    nlohmann::json profile{{"depth_m", nlohmann::json::array()}, {"ci_mpa", nlohmann::json::array()},
                           {"field_mpa", nlohmann::json::array()}, {"field_sd_mpa", nlohmann::json::array()}};
    for (const auto& row : report["profile"]) {
      profile["depth_m"].push_back(row["depth_m"]);
      profile["ci_mpa"].push_back(row["sim_mpa"]);
      profile["field_mpa"].push_back(row["field_mpa"]);
      profile["field_sd_mpa"].push_back(row["field_sd_mpa"]);
    }
    report["profile_view"] = profile;
    return report;
  };
  return spec;
}

}  // namespace

const std::map<std::string, JobRunnerSpec>& job_runners() {
  static const std::map<std::string, JobRunnerSpec> runners = {
      {"settle", settle_runner()},           {"penetration", penetration_runner()}, {"shear", shear_runner()},
      {"sweep", sweep_runner()},             {"calibration", calibration_runner()}, {"diagnosis", diagnosis_runner()},
  };
  return runners;
}

const JobRunnerSpec* find_job_runner(const std::string& type) {
  const auto& runners = job_runners();
  const auto it = runners.find(type);
  return it == runners.end() ? nullptr : &it->second;
}

}  // namespace conedem
