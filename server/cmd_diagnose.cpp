// `conedem diagnose` (the sim-to-real gap of a calibrated model against a measured profile) and
// `conedem blindcheck` (the diagnosis scored on synthetic data with withheld effects).
#include <cstdio>
#include <filesystem>

#include "db/store.hpp"
#include "optimizer/blindcheck.hpp"
#include "optimizer/diagnosis.hpp"
#include "server/cli_data.hpp"
#include "server/cli_util.hpp"
#include "server/commands.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

namespace conedem::cli {

namespace {

// One line per candidate and the verdict, for the terminal.
void print_report(const json& r) {
  std::fprintf(stderr, "gap test: Q = %.1f on %d degrees of freedom, p = %.3g (%s)\n",
               r["gap_test"]["q_whitened"].get<double>(), r["gap_test"]["dof"].get<int>(),
               r["gap_test"]["p_value"].get<double>(), r["gap_test"]["significant"] == true ? "significant" : "within the noise");
  for (const auto& f : r["flagged_intervals"])
    std::fprintf(stderr, "flagged %.3f-%.3f m: field %s the model by %.3f MPa (%.0f %%)\n", f["top_m"].get<double>(),
                 f["bottom_m"].get<double>(), f["sign"] == 1 ? "above" : "below", std::abs(f["size_mpa"].get<double>()),
                 std::abs(f["size_pct"].get<double>()));
  for (const auto& c : r["candidates"])
    if (c["confirmed"] == true)
      std::fprintf(stderr, "candidate %-20s shrink %5.1f %%  dBIC %8.1f  counts %s\n", c["effect"].get<std::string>().c_str(),
                   c["shrink_pct"].get<double>(), c["delta_bic"].get<double>(), c["counts"] == true ? "yes" : "no");
  std::fprintf(stderr, "verdict: %s\n", r["verdict"].dump().c_str());
}

}  // namespace

int cmd_diagnose(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "data", "data-format", "db", "out", "cache", "model"}, {"quiet"});
  if (args.help()) {
    std::printf(
        "usage: conedem diagnose --config FILE --data PROFILE --db FILE --out DIR [--cache DIR]\n"
        "                        [--model dem|surrogate] [--quiet]\n\n"
        "Calibrates the scenario's base model ('calibration' section, with replicate seeds) against\n"
        "the measured profile, tests whether the remaining misfit exceeds the noise (field standard\n"
        "error and simulated seed spread, neighbouring depths correlated), flags the depth intervals\n"
        "where it does, screens every candidate effect ('diagnosis.effects', default all; see\n"
        "'conedem synth --list-effects') by linearised sensitivities, recalibrates the best ones\n"
        "together with the base parameters, ranks them by BIC and held-out depth blocks, and writes\n"
        "DIR/report.json: verdict, flagged_intervals, candidates (effect, params, shrink_pct,\n"
        "criterion), the gap test and the profile. The run is stored in the database (type\n"
        "diagnosis). --model surrogate replaces the DEM by the closed-form stand-in of\n"
        "'conedem blindcheck' (a check of the statistics, not of the soil). See docs/diagnosis.md.\n");
    return 0;
  }
  const Scenario s = diagnosis_scenario_from_json(read_json_file(args.require("config")));
  validate_penetration(s);
  const std::string data_path = args.require("data");
  std::optional<ProfileFormat> fmt;
  if (args.has("data-format")) fmt = profile_format_from_string(args.get("data-format"));
  MeasuredProfile data;
  try {
    data = load_profile_file(data_path, fmt);
  } catch (const ProfileError& e) {
    throw UsageError(data_path + ": " + e.what());
  }
  comparison_set(calibration_spec_from_scenario(s), s, data);  // no usable depth: ConfigError now
  const std::string model = args.get("model", "dem");
  if (model != "dem" && model != "surrogate") throw UsageError("--model must be dem or surrogate (got '" + model + "')");
  const std::string out = args.require("out");
  if (std::filesystem::exists(out + "/report.json"))
    throw UsageError("output folder " + out + " already holds a diagnosis (report.json); choose another --out");
  const std::string db_path = args.require("db");
  RunStore store(db_path);
  const DatasetRecord rec = add_dataset_file(store, data_path, data);
  RunRecord run = store.create_run(NewRun{RunType::diagnosis, rec.id, scenario_to_json(s), CONEDEM_VERSION});
  run = store.update_status(run.id, RunStatus::running, "diagnosing");
  const bool quiet = args.has("quiet");
  RunContext ctx{out, {}, nullptr};
  DiagnosisCallbacks cb;
  if (model == "surrogate") cb.simulate = surrogate_penetration();
  cb.log = [&](const std::string& m) {
    if (!quiet) std::fprintf(stderr, "[diagnose] %s\n", m.c_str());
  };
  json report;
  try {
    report = run_diagnosis(s, data, ctx, cb, args.get("cache", out + "/sample_cache"));
  } catch (const std::exception& e) {
    store.fail_run(run.id, json{{"message", e.what()}}, std::string("failed: ") + e.what());
    throw;
  }
  store.complete_run(run.id, report, "verdict " + report["verdict"].dump());
  if (!quiet) print_report(report);
  std::printf("%s\n", json{{"run_id", run.id}, {"verdict", report["verdict"]}, {"flagged_intervals", report["flagged_intervals"]},
                           {"out", out + "/report.json"}}
                          .dump(2)
                          .c_str());
  return 0;
}

int cmd_blindcheck(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "cases", "seed", "out", "model", "probes", "probe-sd-mpa", "correlation-m", "probe-cv", "cache"},
            {"quiet"});
  if (args.help()) {
    std::printf(
        "usage: conedem blindcheck --cases K --seed S --out DIR [--config FILE] [--model dem|surrogate]\n"
        "                          [--probes P] [--probe-sd-mpa SD] [--correlation-m L]\n"
        "                          [--probe-cv C] [--cache DIR] [--quiet]\n\n"
        "Draws K cases (a random candidate effect or none, random parameters in a plausible range,\n"
        "a packing seed the diagnosis does not use), makes synthetic field data of each, diagnoses it\n"
        "without the answer and scores: top-1 identification (a class of indistinguishable effects\n"
        "counts when it holds the truth), overlap of flagged and truly affected depths, recovered\n"
        "parameter error, shrink, false-positive rate on no-effect cases. Writes DIR/blindcheck.json\n"
        "and each case's field.csv and report.json under DIR/cases/.\n"
        "  --config FILE   a diagnosis scenario ('calibration' with replicates >= 2, optional\n"
        "                  'diagnosis'); default: the built-in small case of docs/diagnosis.md\n"
        "  --model M       dem (default) or surrogate: a closed-form stand-in with the effects'\n"
        "                  documented signatures, to check the statistics in seconds\n"
        "  --probes P, --probe-sd-mpa SD   field-like noise of the synthetic data (16, 0.5 MPa)\n"
        "  --correlation-m L   correlation length of a probe's deviation along depth (0.03 m)\n"
        "  --probe-cv C        probe spread growing with the CI: sd = sqrt(SD^2 + (C CI)^2) (0)\n");
    return 0;
  }
  json config;
  if (args.has("config")) {
    config = read_json_file(args.get("config"));
  } else {
    config = json::parse(R"({
      "container": {"side_m": 0.06, "height_m": 0.08},
      "penetration": {"velocity_m_s": 0.03, "depth_m": 0.05, "comparison_step_m": 0.01},
      "output": {"vtu": false},
      "calibration": {
        "parameters": [{"name": "bond_strength", "lower": 1e5, "upper": 2e6, "log": true}],
        "global": null, "local": {"algorithm": "LN_SBPLX", "max_evals": 20}, "max_evals": 20, "replicates": 3}})");
  }
  const Scenario s = diagnosis_scenario_from_json(config);
  validate_penetration(s);
  BlindCheckOptions opt;
  opt.cases = static_cast<int>(args.get_int("cases", 10));
  if (opt.cases < 1 || opt.cases > 10000) throw UsageError("--cases must be in [1, 10000]");
  opt.seed = static_cast<std::uint64_t>(args.get_int("seed", 1));
  opt.noise.probes = static_cast<int>(args.get_int("probes", 16));
  opt.noise.sd_mpa = args.get_double("probe-sd-mpa", 0.5);
  if (opt.noise.probes < 2) throw UsageError("--probes must be >= 2");
  if (!(opt.noise.sd_mpa >= 0.0)) throw UsageError("--probe-sd-mpa must be >= 0");
  opt.noise.correlation_m = args.get_double("correlation-m", opt.noise.correlation_m);
  if (!(opt.noise.correlation_m > 0.0)) throw UsageError("--correlation-m must be > 0");
  opt.noise.cv = args.get_double("probe-cv", 0.0);
  if (!(opt.noise.cv >= 0.0)) throw UsageError("--probe-cv must be >= 0");
  const std::string model = args.get("model", "dem");
  if (model != "dem" && model != "surrogate") throw UsageError("--model must be dem or surrogate (got '" + model + "')");
  const std::string out = args.require("out");
  if (std::filesystem::exists(out + "/blindcheck.json"))
    throw UsageError("output folder " + out + " already holds a blind check; choose another --out");
  ProgressPrinter printer(args.has("quiet"));
  RunContext ctx{out, [&](const Progress& p) { printer(p); }, nullptr};
  const json r = run_blindcheck(s, opt, ctx, model == "surrogate" ? surrogate_penetration() : SimulateFn{},
                                args.get("cache", out + "/sample_cache"));
  printer.finish();
  json brief = r;
  brief.erase("cases");
  std::printf("%s\n", brief.dump(2).c_str());
  return 0;
}

}  // namespace conedem::cli
