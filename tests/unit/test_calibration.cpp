// Calibration: spec validation, the objective's closed forms, determinism under common random
// numbers, identifiability on a synthetic target, and kill/resume from the run store (library
// and CLI). The DEM cases use one tiny model (box 0.05 m, height 0.06 m, radii 2.5-3.5 mm,
// about 720 particles) whose settled packing is shared through one sample cache.
#include <catch2/catch.hpp>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <set>
#include <thread>

#include "db/store.hpp"
#include "optimizer/calibration.hpp"
#include "optimizer/diagnosis.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

using namespace conedem;
namespace fs = std::filesystem;

namespace {

std::string temp_dir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("conedem_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

// One settled packing per seed for every DEM case (and every test process): packings depend on
// the container, particles, walls, solver and settle sections only, which all cases share.
std::string shared_cache() {
  const fs::path p = fs::temp_directory_path() / "conedem_test_calibration_cache";
  fs::create_directories(p);
  return p.string();
}

// The tiny two-layer model (examples/tiny_two_layer_model.json, shared with
// bench/identifiability.py): top 0.015 m with weak bonds, stronger below.
json tiny_model(double depth_m) {
  std::ifstream in(CONEDEM_EXAMPLES_DIR "/tiny_two_layer_model.json");
  json j = json::parse(in);
  j["penetration"]["depth_m"] = depth_m;
  return j;
}

// A valid spec to mutate in the validation cases.
json base_spec() {
  return json::parse(R"({
    "parameters": [
      {"name": "bond_strength", "layer": 0, "lower": 1e5, "upper": 1e6, "log": true},
      {"name": "bond_strength", "layer": 1, "lower": 1e5, "upper": 2e6, "log": true, "start": 5e5},
      {"name": "bond_stiffness", "lower": 1e10, "upper": 1e11, "log": true}
    ],
    "max_evals": 10
  })");
}

std::string rejected_field(const json& spec, const json& model = tiny_model(0.03)) {
  json j = model;
  j["calibration"] = spec;
  try {
    calibration_scenario_from_json(j);
  } catch (const ConfigError& e) {
    return e.field();
  }
  return "(accepted)";
}

MeasuredProfile profile_of(const std::vector<double>& depth, const std::vector<double>& ci) {
  MeasuredProfile m;
  m.depth_m = depth;
  m.ci_mpa = ci;
  m.sd_mpa.assign(depth.size(), 0.0);
  m.n.assign(depth.size(), 1);
  m.format = "csv";
  return m;
}

// A closed-form "penetration": CI(z) = a z + b z^2 + c (MPa, z in m) from the first three
// parameters, plus a seed-dependent wiggle so that replicate seeds differ. The optimum of a
// calibration against CI generated at (a0, b0, c0) with the calibration seed is exact.
SimulateFn surrogate() {
  return [](const Scenario& s, const std::vector<double>& depths, std::atomic<bool>*) {
    SimulatedProfile p;
    const double a = s.layers[0].bond_tensile_strength_pa / 1e5;  // 1..10 MPa/m
    const double b = s.layers[1].bond_tensile_strength_pa / 1e5;  // 1..20 MPa/m^2 x 100
    const double c = s.penetration.tool_friction;                  // 0..1 MPa offset
    for (double z : depths) {
      const double v = a * z + 100.0 * b * z * z + c + 0.01 * std::sin(1e3 * z + static_cast<double>(s.seed));
      p.depth_m.push_back(z);
      p.ci_mpa.push_back(v);
      p.trend_mpa.push_back(v);
    }
    return p;
  };
}

int run_cli(const std::string& args, const std::string& log) {
  const std::string cmd = std::string(CONEDEM_BINARY) + " " + args + " >" + log + " 2>&1";
  const int status = std::system(cmd.c_str());
  return WEXITSTATUS(status);
}

}  // namespace

TEST_CASE("calibration spec errors name the field", "[calibration][spec]") {
  CHECK(rejected_field(base_spec()) == "(accepted)");
  json s;
  s = base_spec();
  s.erase("parameters");
  CHECK(rejected_field(s) == "calibration.parameters");
  s = base_spec();
  s["parameters"] = json::array();
  CHECK(rejected_field(s) == "calibration.parameters");
  s = base_spec();
  s["parameters"][0]["name"] = "bond_strenght";
  CHECK(rejected_field(s) == "calibration.parameters[0].name");
  s = base_spec();
  s["parameters"][0].erase("name");
  CHECK(rejected_field(s) == "calibration.parameters[0].name");
  s = base_spec();
  s["parameters"][2]["upper"] = 1e9;  // below lower
  CHECK(rejected_field(s) == "calibration.parameters[2].upper");
  s = base_spec();
  s["parameters"][2].erase("upper");
  CHECK(rejected_field(s) == "calibration.parameters[2].upper");
  s = base_spec();
  s["parameters"][2]["upper"] = "1e11";
  CHECK(rejected_field(s) == "calibration.parameters[2].upper");
  s = base_spec();
  s["parameters"][1]["start"] = 5e6;
  CHECK(rejected_field(s) == "calibration.parameters[1].start");
  s = base_spec();
  s["parameters"][0]["layer"] = 2;  // the model has two layers
  CHECK(rejected_field(s) == "calibration.parameters[0].layer");
  s = base_spec();
  s["parameters"][2]["layers"] = {0, 5};
  CHECK(rejected_field(s) == "calibration.parameters[2].layers[1]");
  s = base_spec();
  s["parameters"].push_back({{"name", "tool_friction"}, {"layer", 0}, {"lower", 0.1}, {"upper", 0.5}});
  CHECK(rejected_field(s) == "calibration.parameters[3].layer");
  s = base_spec();
  s["parameters"].push_back({{"name", "ball_friction"}, {"lower", 0.0}, {"upper", 0.5}, {"log", true}});
  CHECK(rejected_field(s) == "calibration.parameters[3].lower");
  s = base_spec();
  s["parameters"].push_back({{"name", "local_damping"}, {"lower", 0.2}, {"upper", 1.0}});
  CHECK(rejected_field(s) == "calibration.parameters[3].upper");
  s = base_spec();
  s["parameters"].push_back({{"name", "bond_tensile_strength"}, {"layer", 1}, {"lower", 1e5}, {"upper", 1e6}});
  CHECK(rejected_field(s) == "calibration.parameters[3].name");  // layer 1 tensile strength set twice
  s = base_spec();
  s["parameters"][1]["id"] = "bond_strength[0]";
  CHECK(rejected_field(s) == "calibration.parameters[1].id");
  s = base_spec();
  s["parameters"][0]["scale"] = "log";
  CHECK(rejected_field(s) == "calibration.parameters[0].scale");
  s = base_spec();
  s["global"] = {{"algorithm", "LN_BOBYQA"}};
  CHECK(rejected_field(s) == "calibration.global.algorithm");
  s = base_spec();
  s["local"] = {{"algorithm", "GN_DIRECT_L"}};
  CHECK(rejected_field(s) == "calibration.local.algorithm");
  s = base_spec();
  s["local"] = "LN_FROBNICATE";
  CHECK(rejected_field(s) == "calibration.local");
  s = base_spec();
  s["global"] = {{"algorithm", "GN_CRS2_LM"}, {"max_evals", 0}};
  CHECK(rejected_field(s) == "calibration.global.max_evals");
  s = base_spec();
  s["global"] = {{"algorithm", "GN_CRS2_LM"}, {"population", 2}};
  CHECK(rejected_field(s) == "calibration.global.population");
  s = base_spec();
  s["global"] = nullptr;
  s["local"] = false;
  CHECK(rejected_field(s) == "calibration.local");
  s = base_spec();
  s["parameters"] = {base_spec()["parameters"][0]};
  s["local"] = {{"algorithm", "LN_BOBYQA"}};  // BOBYQA needs two parameters
  CHECK(rejected_field(s) == "calibration.local.algorithm");
  s = base_spec();
  s["objective"] = {{"kind", "chi2"}};
  CHECK(rejected_field(s) == "calibration.objective.kind");
  s = base_spec();
  s["objective"] = {{"sd_floor_mpa", 0.0}, {"sd_floor_fraction", 0.0}};
  CHECK(rejected_field(s) == "calibration.objective.sd_floor_mpa");
  s = base_spec();
  s["depth_max_m"] = 0.05;  // deeper than penetration.depth_m = 0.03
  CHECK(rejected_field(s) == "calibration.depth_max_m");
  s = base_spec();
  s["depth_min_m"] = 0.03;
  CHECK(rejected_field(s) == "calibration.depth_max_m");
  s = base_spec();
  s["max_evals"] = 0;
  CHECK(rejected_field(s) == "calibration.max_evals");
  s = base_spec();
  s["seeds"] = {1, 1};
  CHECK(rejected_field(s) == "calibration.seeds[1]");
  s = base_spec();
  s["replicates"] = 2;
  s["replicate_seeds"] = {1, 7};  // 1 is the calibration seed
  CHECK(rejected_field(s) == "calibration.replicate_seeds[0]");
  s = base_spec();
  s["replicates"] = 2;
  s["replicate_seeds"] = {5};
  CHECK(rejected_field(s) == "calibration.replicate_seeds");
  s = base_spec();
  s["packing_mode"] = "reuse";
  CHECK(rejected_field(s) == "calibration.packing_mode");
  s = base_spec();
  s["maxevals"] = 3;
  CHECK(rejected_field(s) == "calibration.maxevals");
  // The scenario around the spec is still validated by the scenario schema.
  json bad_model = tiny_model(0.03);
  bad_model["container"]["side_m"] = -1.0;
  CHECK(rejected_field(base_spec(), bad_model) == "container.side_m");
}

TEST_CASE("calibration spec: defaults, round trip, transforms and applied parameters", "[calibration][spec]") {
  json j = tiny_model(0.03);
  j["calibration"] = base_spec();
  const Scenario s = calibration_scenario_from_json(j);
  const CalibrationSpec spec = calibration_spec_from_scenario(s);
  REQUIRE(spec.size() == 3);
  CHECK(spec.parameters[0].id == "bond_strength[0]");
  CHECK(spec.parameters[1].id == "bond_strength[1]");
  CHECK(spec.parameters[2].id == "bond_stiffness");  // all layers
  CHECK(spec.parameters[2].layers == std::vector<int>{0, 1});
  CHECK(spec.parameters[0].start == Approx(std::sqrt(1e5 * 1e6)));  // log: geometric mid-point
  CHECK(spec.global.algorithm == "GN_CRS2_LM");
  CHECK(spec.local.algorithm == "LN_BOBYQA");
  CHECK(spec.depth_max_m == 0.03);
  CHECK(spec.seeds == std::vector<long long>{1});
  CHECK(spec.replicate_seeds == std::vector<long long>{1001, 1002, 1003});
  // The resolved spec parses back to itself.
  const json resolved = calibration_spec_to_json(spec);
  CHECK(calibration_spec_to_json(calibration_spec_from_json(resolved, s)) == resolved);
  // u in [0, 1] <-> value: log scale maps 0.5 to the geometric mean, and back.
  for (const auto& p : spec.parameters)
    for (double u : {0.0, 0.25, 0.5, 1.0}) CHECK(to_unit(p, to_value(p, u)) == Approx(u).margin(1e-12));
  CHECK(to_value(spec.parameters[2], 0.5) == Approx(std::sqrt(1e10 * 1e11)));
  // Tied fields: strength sets tensile and shear of its layer only; stiffness kn and ks of all.
  const Scenario t = apply_parameters(s, spec, {2e5, 9e5, 3e10});
  CHECK(t.layers[0].bond_tensile_strength_pa == 2e5);
  CHECK(t.layers[0].bond_shear_strength_pa == 2e5);
  CHECK(t.layers[1].bond_tensile_strength_pa == 9e5);
  CHECK(t.layers[1].bond_shear_strength_pa == 9e5);
  for (const auto& l : t.layers) {
    CHECK(l.bond_kn_pa_m == 3e10);
    CHECK(l.bond_ks_pa_m == 3e10);
  }
  json k = tiny_model(0.03);
  k["calibration"] = {{"parameters", {{{"name", "ball_stiffness"}, {"lower", 1e6}, {"upper", 4e6}}}}};
  const Scenario ks = calibration_scenario_from_json(k);
  const CalibrationSpec kspec = calibration_spec_from_scenario(ks);
  CHECK(kspec.local.algorithm == "LN_SBPLX");  // one parameter: BOBYQA is not usable
  CHECK(kspec.tunes_packing());
  const Scenario kt = apply_parameters(ks, kspec, {3e6});
  CHECK(kt.particles.kn_n_m == 3e6);
  CHECK(kt.particles.ks_n_m == 3e6);
}

TEST_CASE("objective: weighted misfit with the sd floor, eq. 9 and MARE by hand", "[calibration][objective]") {
  // Reference: the formulas of docs/calibration.md evaluated by hand.
  json j = tiny_model(0.03);
  j["calibration"] = base_spec();
  const Scenario s = calibration_scenario_from_json(j);
  CalibrationSpec spec = calibration_spec_from_scenario(s);
  MeasuredProfile data = profile_of({0.0, 0.01, 0.02, 0.03, 0.04}, {0.0, 1.0, 2.0, 0.2, 9.0});
  data.sd_mpa = {0.0, 0.5, 0.0, 0.0, 1.0};
  const ComparisonSet cmp = comparison_set(spec, s, data);
  // Depth 0 (no CI) and 0.04 (below the 0.03 m penetration) are not compared.
  REQUIRE(cmp.depth_m == std::vector<double>{0.01, 0.02, 0.03});
  // sigma = max(sd, 0.05 MPa, 0.1 ci): 0.5 (measured), 0.2 (10 % of 2), 0.05 (absolute floor).
  CHECK(cmp.sigma_mpa[0] == Approx(0.5));
  CHECK(cmp.sigma_mpa[1] == Approx(0.2));
  CHECK(cmp.sigma_mpa[2] == Approx(0.05));
  SimulatedProfile sim;
  sim.depth_m = cmp.depth_m;
  sim.ci_mpa = {1.5, 1.8, 0.25};
  sim.trend_mpa = {1.0, 2.0, 0.3};
  Score sc = score_profile(spec, cmp, sim);
  const double w = (1.0 * 1.0 + 1.0 * 1.0 + 1.0 * 1.0) / 3.0;  // z = 0.5/0.5, -0.2/0.2, 0.05/0.05
  CHECK(sc.objective == Approx(w));
  CHECK(sc.metrics["eq9_binned_pct"].get<double>() == Approx((50.0 - 10.0 + 25.0) / 3.0));
  CHECK(sc.metrics["mare_binned_pct"].get<double>() == Approx((50.0 + 10.0 + 25.0) / 3.0));
  CHECK(sc.metrics["eq9_trend_pct"].get<double>() == Approx(50.0 / 3.0));
  spec.objective.kind = ObjectiveKind::mare;
  spec.objective.profile = ProfileSource::trend;
  CHECK(score_profile(spec, cmp, sim).objective == Approx(50.0 / 3.0));
  spec.objective.kind = ObjectiveKind::eq9;
  spec.objective.profile = ProfileSource::binned;
  CHECK(score_profile(spec, cmp, sim).objective == Approx(65.0 / 3.0));
  // A missing bin makes the evaluation fail (NaN), not silently smaller.
  sim.ci_mpa[1] = std::nan("");
  sc = score_profile(spec, cmp, sim);
  CHECK(std::isnan(sc.objective));
  CHECK(sc.metrics.contains("error"));
}

TEST_CASE("objective is identical for identical parameters and seeds (common random numbers)",
          "[calibration][dem]") {
  // Reference: determinism. Every evaluation restarts from the same packing bytes, so the same
  // parameter vector gives bit-identical profiles, in one evaluator and in a fresh one that
  // loads the packing from the disk cache.
  json j = tiny_model(0.02);
  j["calibration"] = base_spec();
  const Scenario s = calibration_scenario_from_json(j);
  const CalibrationSpec spec = calibration_spec_from_scenario(s);
  const MeasuredProfile data = profile_of({0.005, 0.01, 0.015, 0.02}, {0.05, 0.2, 0.4, 0.6});
  const std::vector<double> v = {3e5, 8e5, 4e10};
  CalibrationEvaluator a(s, spec, data, shared_cache());
  a.prepare(spec.seeds);
  const EvaluationResult r1 = a.evaluate(v, spec.seeds);
  const EvaluationResult r2 = a.evaluate(v, spec.seeds);
  CalibrationEvaluator b(s, spec, data, shared_cache());
  const EvaluationResult r3 = b.evaluate(v, spec.seeds);
  REQUIRE(std::isfinite(r1.objective));
  CHECK(r1.objective == r2.objective);
  CHECK(r1.objective == r3.objective);
  CHECK(r1.profile.ci_mpa == r2.profile.ci_mpa);
  CHECK(r1.profile.ci_mpa == r3.profile.ci_mpa);
  CHECK(r1.profile.trend_mpa == r3.profile.trend_mpa);
  // ... and the parameters do act: a weaker bond gives another profile.
  const EvaluationResult r4 = a.evaluate({3e5, 4e5, 4e10}, spec.seeds);
  CHECK(r4.profile.ci_mpa != r1.profile.ci_mpa);
}

TEST_CASE("identifiability: a synthetic target's bottom-layer bond strength is recovered within 25 %",
          "[calibration][dem]") {
  // Reference: the target is the solver's own profile at known parameters (two layers,
  // strengths 3e5 / 8e5 Pa, bond stiffness 4e10 Pa/m), averaged over the four packings that
  // every evaluation also uses, so the objective is exactly 0 at the truth. Budget: the
  // strongest-signal parameter (the bottom layer's strength) from a start 35 % low, LN_SBPLX
  // with at most 8 evaluations. Why four packings and 25 %: bond breakage is chaotic, so away
  // from the truth the objective carries the packing noise of the profile. With one packing the
  // same search ended 7, 25, 14, 25, 35 and 25 % off on packing seeds 1-6 (one never left its
  // start); with four per evaluation 0.4, 7 and 20 % on seeds 1-4, 5-8 and 9-12
  // (docs/calibration.md, "Identifiability, honestly").
  const std::vector<int> seeds = {1, 2, 3, 4};
  RunContext none;
  const std::vector<double> depths = comparison_depths(0.005, 0.03);
  std::vector<double> target_ci(depths.size(), 0.0);
  for (const int seed : seeds) {
    json t = tiny_model(0.03);
    t["seed"] = seed;
    const PenetrationOutcome target = run_penetration(scenario_from_json(t), none, depths, shared_cache());
    REQUIRE(target.binned.ci_mpa.size() == depths.size());
    for (size_t k = 0; k < depths.size(); ++k) target_ci[k] += target.binned.ci_mpa[k] / seeds.size();
  }
  const MeasuredProfile data = profile_of(depths, target_ci);

  json j = tiny_model(0.03);
  j["calibration"] = json::parse(R"({
    "parameters": [{"name": "bond_strength", "layer": 1, "lower": 3e5, "upper": 2e6, "log": true, "start": 5.2e5}],
    "global": null,
    "local": {"algorithm": "LN_SBPLX", "max_evals": 8, "initial_step": 0.15, "xtol_rel": 0.01},
    "max_evals": 8, "replicates": 0
  })");
  j["calibration"]["seeds"] = seeds;  // the target's packings
  const Scenario s = calibration_scenario_from_json(j);
  RunStore store(":memory:");
  const RunRecord run = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  const json summary = run_calibration(s, data, store, run.id, RunContext{}, {}, shared_cache());
  INFO(summary.dump(1));
  REQUIRE(summary["status"] == "completed");
  const double found = summary["best"]["parameters"]["bond_strength[1]"].get<double>();
  CHECK(std::abs(found / 8e5 - 1.0) < 0.25);
  CHECK(summary["evaluations"]["new"].get<int>() <= 8);
  CHECK(store.count_iterations(run.id) == summary["evaluations"]["total_stored"].get<int>());
}

TEST_CASE("kill and resume (DEM): the resumed run equals the uninterrupted one, no evaluation repeated",
          "[calibration][dem][resume]") {
  // Reference: an uninterrupted run of the same spec. The kill is the cancel flag raised after
  // the second evaluation; the resume replays the two stored evaluations from the store.
  json j = tiny_model(0.02);
  j["calibration"] = json::parse(R"({
    "parameters": [{"name": "bond_strength", "layer": 1, "lower": 3e5, "upper": 2e6, "log": true, "start": 5e5}],
    "global": null, "local": {"algorithm": "LN_SBPLX", "max_evals": 4, "initial_step": 0.2},
    "max_evals": 4, "replicates": 0
  })");
  const Scenario s = calibration_scenario_from_json(j);
  const MeasuredProfile data = profile_of({0.005, 0.01, 0.015, 0.02}, {0.05, 0.3, 0.5, 0.9});
  RunStore store(":memory:");
  const auto a = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  const json full = run_calibration(s, data, store, a.id, RunContext{}, {}, shared_cache());
  REQUIRE(full["status"] == "completed");

  const auto b = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  std::atomic<bool> cancel{false};
  RunContext ctx;
  ctx.cancel = &cancel;
  CalibrationCallbacks cb;
  int seen = 0;
  cb.on_evaluation = [&](const EvaluationRecord&) {
    if (++seen == 2) cancel = true;
  };
  const json killed = run_calibration(s, data, store, b.id, ctx, cb, shared_cache());
  CHECK(killed["status"] == "cancelled");
  CHECK(store.count_iterations(b.id) == 2);
  cancel = false;
  const json resumed = run_calibration(s, data, store, b.id, ctx, {}, shared_cache());
  REQUIRE(resumed["status"] == "completed");
  CHECK(resumed["evaluations"]["replayed"] == 2);
  CHECK(resumed["evaluations"]["new"] == 2);
  CHECK(resumed["best"]["objective"].get<double>() == full["best"]["objective"].get<double>());
  CHECK(resumed["best"]["parameters"] == full["best"]["parameters"]);
  const auto ia = store.list_iterations(a.id), ib = store.list_iterations(b.id);
  REQUIRE(ia.size() == ib.size());
  for (size_t k = 0; k < ia.size(); ++k) {
    CHECK(ib[k].eval_index == static_cast<int64_t>(k));
    CHECK(ib[k].parameters == ia[k].parameters);
    CHECK(ib[k].objective == ia[k].objective);
  }
}

TEST_CASE("kill and resume (surrogate): global + local stages, killed twice, same history as uninterrupted",
          "[calibration][resume]") {
  // Reference: the uninterrupted run. The closed-form surrogate makes 30 evaluations cheap; the
  // replay must reproduce the optimiser's path exactly (CRS2's random numbers included).
  json j = tiny_model(0.03);
  j["calibration"] = json::parse(R"({
    "parameters": [
      {"name": "bond_tensile_strength", "layer": 0, "lower": 1e5, "upper": 1e6, "log": true},
      {"name": "bond_tensile_strength", "layer": 1, "lower": 1e5, "upper": 2e6, "log": true},
      {"name": "tool_friction", "lower": 0.0, "upper": 1.0}
    ],
    "global": {"algorithm": "GN_CRS2_LM", "max_evals": 14, "population": 8},
    "local": {"algorithm": "LN_BOBYQA", "max_evals": 16},
    "max_evals": 30, "replicates": 2
  })");
  const Scenario s = calibration_scenario_from_json(j);
  const std::vector<double> depths = {0.005, 0.01, 0.015, 0.02, 0.025, 0.03};
  // Data from the surrogate at a = 4, b = 6, c = 0.2 on seed 1.
  Scenario truth = s;
  truth.layers[0].bond_tensile_strength_pa = 4e5;
  truth.layers[1].bond_tensile_strength_pa = 6e5;
  truth.penetration.tool_friction = 0.2;
  const SimulatedProfile t = surrogate()(truth, depths, nullptr);
  const MeasuredProfile data = profile_of(depths, t.ci_mpa);

  CalibrationCallbacks cb;
  cb.simulate = surrogate();
  RunStore store(":memory:");
  const auto a = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  const json full = run_calibration(s, data, store, a.id, RunContext{}, cb);
  REQUIRE(full["status"] == "completed");
  CHECK(full["evaluations"]["total_stored"].get<int>() <= 30);
  CHECK(full["stages"].size() == 2);
  REQUIRE(full["replicates"].is_object());
  CHECK(full["replicates"]["objective"].size() == 2);
  CHECK(full["replicates"]["objective_sd"].get<double>() >= 0.0);

  const auto b = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  std::atomic<bool> cancel{false};
  RunContext ctx;
  ctx.cancel = &cancel;
  int kill_at = 5;  // in the global stage, then in the local one
  CalibrationCallbacks kcb = cb;
  kcb.on_evaluation = [&](const EvaluationRecord& r) {
    if (r.eval_index + 1 == kill_at) cancel = true;
  };
  const json first = run_calibration(s, data, store, b.id, ctx, kcb);
  CHECK(first["status"] == "cancelled");
  CHECK(store.count_iterations(b.id) == 5);
  cancel = false;
  kill_at = 20;
  const json second = run_calibration(s, data, store, b.id, ctx, kcb);
  CHECK(second["status"] == "cancelled");
  CHECK(second["evaluations"]["replayed"].get<int>() >= 5);  // the 5 stored (+ points asked twice)
  CHECK(store.count_iterations(b.id) == 20);
  cancel = false;
  const json resumed = run_calibration(s, data, store, b.id, ctx, cb);
  REQUIRE(resumed["status"] == "completed");
  CHECK(resumed["evaluations"]["replayed"].get<int>() >= 20);
  // Every evaluation was simulated exactly once over the three sessions.
  CHECK(first["evaluations"]["new"].get<int>() + second["evaluations"]["new"].get<int>() +
            resumed["evaluations"]["new"].get<int>() ==
        full["evaluations"]["total_stored"].get<int>());
  CHECK(resumed["evaluations"]["optimizer_calls"] == full["evaluations"]["optimizer_calls"]);
  CHECK(resumed["best"]["objective"].get<double>() == full["best"]["objective"].get<double>());
  const auto ia = store.list_iterations(a.id), ib = store.list_iterations(b.id);
  REQUIRE(ia.size() == ib.size());
  for (size_t k = 0; k < ia.size(); ++k) {
    CHECK(ib[k].parameters == ia[k].parameters);
    CHECK(ib[k].objective == ia[k].objective);
  }

  // resume = "best": the local stage restarts from the best stored point with the budget left;
  // the history is kept and nothing is re-evaluated.
  json jb = j;
  jb["calibration"]["resume"] = "best";
  const Scenario sb = calibration_scenario_from_json(jb);
  const auto c = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(sb), "test"});
  kill_at = 10;
  CHECK(run_calibration(sb, data, store, c.id, ctx, kcb)["status"] == "cancelled");
  const double best_at_kill = store.best_iteration(c.id)->objective;
  cancel = false;
  const json rb = run_calibration(sb, data, store, c.id, ctx, cb);
  REQUIRE(rb["status"] == "completed");
  CHECK(rb["evaluations"]["stored_before"] == 10);
  // Only the restart point itself (the best stored one) may be answered from the store.
  CHECK(rb["evaluations"]["replayed"].get<int>() <= 1);
  CHECK(store.count_iterations(c.id) == 10 + rb["evaluations"]["new"].get<int>());
  CHECK(store.count_iterations(c.id) <= 30);
  CHECK(rb["best"]["objective"].get<double>() <= best_at_kill);
  CHECK(rb["stages"][0]["stage"] == "local");
  std::set<std::vector<double>> seen_x;
  for (const auto& it : store.list_iterations(c.id)) seen_x.insert(it.metrics["x"].get<std::vector<double>>());
  CHECK(seen_x.size() == static_cast<size_t>(store.count_iterations(c.id)));  // none repeated
}

TEST_CASE("multi-start local stage runs its starts in parallel threads with unique evaluation indices",
          "[calibration]") {
  json j = tiny_model(0.03);
  j["calibration"] = json::parse(R"({
    "parameters": [
      {"name": "bond_tensile_strength", "layer": 0, "lower": 1e5, "upper": 1e6, "log": true},
      {"name": "bond_tensile_strength", "layer": 1, "lower": 1e5, "upper": 2e6, "log": true}
    ],
    "global": {"algorithm": "GN_DIRECT_L", "max_evals": 9},
    "local": {"algorithm": "LN_NELDERMEAD", "max_evals": 8, "starts": 2},
    "max_evals": 40, "replicates": 0, "parallel": 2
  })");
  const Scenario s = calibration_scenario_from_json(j);
  const std::vector<double> depths = {0.01, 0.02, 0.03};
  const MeasuredProfile data = profile_of(depths, surrogate()(s, depths, nullptr).ci_mpa);
  CalibrationCallbacks cb;
  cb.simulate = surrogate();
  std::mutex m;
  std::set<std::string> stages;
  cb.on_evaluation = [&](const EvaluationRecord& r) {
    std::lock_guard lock(m);
    stages.insert(r.stage);
  };
  RunStore store(":memory:");
  const auto run = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(s), "test"});
  const json out = run_calibration(s, data, store, run.id, RunContext{}, cb);
  CHECK(out["status"] == "completed");
  CHECK(stages.count("global") == 1);
  CHECK(stages.count("local#0") == 1);
  CHECK(stages.count("local#1") == 1);
  const auto its = store.list_iterations(run.id);
  for (size_t k = 0; k < its.size(); ++k) CHECK(its[k].eval_index == static_cast<int64_t>(k));
}

TEST_CASE("conedem calibrate: bad spec exits 2 naming the field, killed with SIGKILL --resume finishes it",
          "[calibration][cli][dem]") {
  const std::string dir = temp_dir("calibrate_cli");
  json j = tiny_model(0.02);
  j["calibration"] = json::parse(R"({
    "parameters": [{"name": "bond_strength", "layer": 1, "lower": 3e5, "upper": 2e5}]})");
  write_text_file(dir + "/bad.json", j.dump());
  write_text_file(dir + "/data.csv", "depth_m,ci_mpa,sd_mpa,n\n0.005,0.05,0.01,3\n0.01,0.3,0.1,3\n0.015,0.5,0.2,3\n0.02,0.9,0,1\n");
  CHECK(run_cli("calibrate --config " + dir + "/bad.json --data " + dir + "/data.csv --db " + dir + "/runs.db --out " +
                    dir + "/bad",
                dir + "/bad.log") == 2);
  CHECK(read_text_file(dir + "/bad.log").find("calibration.parameters[0].upper") != std::string::npos);
  CHECK_FALSE(fs::exists(dir + "/runs.db"));

  j["calibration"] = json::parse(R"({
    "parameters": [{"name": "bond_strength", "layer": 1, "lower": 3e5, "upper": 2e6, "log": true, "start": 5e5}],
    "global": null, "local": {"algorithm": "LN_SBPLX", "max_evals": 3, "initial_step": 0.2},
    "max_evals": 3, "replicates": 0})");
  write_text_file(dir + "/cal.json", j.dump());
  const std::string common = " --db " + dir + "/runs.db --out " + dir + "/out --cache " + shared_cache() + " --quiet";
  std::fflush(stdout);  // the child must not flush the parent's buffered output again
  std::fflush(stderr);
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    const std::string log = dir + "/first.log";
    freopen(log.c_str(), "w", stdout);
    freopen(log.c_str(), "a", stderr);
    execl(CONEDEM_BINARY, CONEDEM_BINARY, "calibrate", "--config", (dir + "/cal.json").c_str(), "--data",
          (dir + "/data.csv").c_str(), "--db", (dir + "/runs.db").c_str(), "--out", (dir + "/out").c_str(), "--cache",
          shared_cache().c_str(), "--quiet", static_cast<char*>(nullptr));
    _exit(127);
  }
  // Kill it (no clean-up possible) once its first evaluation is stored.
  bool stored = false;
  for (int k = 0; k < 1200 && !stored; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    if (fs::exists(dir + "/out")) {  // created after the run is in the database
      RunStore peek(dir + "/runs.db");
      stored = peek.get_run(1) && peek.count_iterations(1) >= 1;
    }
    int st = 0;
    if (waitpid(pid, &st, WNOHANG) == pid) break;  // finished early (should not happen)
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  REQUIRE(stored);
  std::string first_created;
  {
    RunStore peek(dir + "/runs.db");
    CHECK(to_string(peek.get_run(1)->status) == "running");  // as the killed process left it
    first_created = peek.list_iterations(1).at(0).created_at;
  }
  CHECK(run_cli("runs list --db " + dir + "/runs.db", dir + "/list1.log") == 0);
  CHECK(read_text_file(dir + "/list1.log").find("running") != std::string::npos);
  CHECK(run_cli("calibrate --resume 1" + common, dir + "/resume.log") == 0);
  {
    RunStore peek(dir + "/runs.db");
    CHECK(to_string(peek.get_run(1)->status) == "succeeded");
    const auto its = peek.list_iterations(1);
    CHECK(its.size() == 3);
    CHECK(its.at(0).created_at == first_created);  // the stored evaluation was not redone
  }
  const json cal = json::parse(read_text_file(dir + "/out/calibration.json"));
  CHECK(cal["evaluations"]["total_stored"] == 3);
  CHECK(cal["evaluations"]["replayed"].get<int>() >= 1);
  CHECK(fs::exists(dir + "/out/iterations.csv"));
  CHECK(fs::exists(dir + "/out/best_profile.csv"));
  CHECK(run_cli("runs show 1 --db " + dir + "/runs.db", dir + "/show.log") == 0);
  CHECK(json::parse(read_text_file(dir + "/show.log"))["iterations"] == 3);
  CHECK(run_cli("runs show 1 --iterations --db " + dir + "/runs.db", dir + "/its.csv") == 0);
  CHECK(read_text_file(dir + "/its.csv").rfind("eval_index,stage,objective", 0) == 0);
  // A finished run is not resumed again; an unknown run is a usage error.
  CHECK(run_cli("calibrate --resume 1" + common, dir + "/again.log") == 2);
  CHECK(run_cli("calibrate --resume 7" + common, dir + "/none.log") == 2);
  CHECK(run_cli("runs show 7 --db " + dir + "/runs.db", dir + "/none2.log") == 2);
  fs::remove_all(dir);
}

TEST_CASE("every example config in examples/ is accepted by the command it is written for", "[calibration][examples]") {
  // The docs' measured runs point at these files: a renamed key or a tightened bound must not
  // leave a documented command failing. Reference: the same validation the CLI applies.
  int n = 0;
  for (const auto& entry : fs::directory_iterator(CONEDEM_EXAMPLES_DIR)) {
    if (entry.path().extension() != ".json") continue;
    INFO(entry.path().string());
    std::ifstream in(entry.path());
    const json j = json::parse(in);
    if (j.contains("diagnosis")) {
      const Scenario s = diagnosis_scenario_from_json(j);
      CHECK_NOTHROW(validate_penetration(s));
      CHECK_NOTHROW(diagnosis_spec_from_scenario(s));
    } else if (j.contains("calibration")) {
      const Scenario s = calibration_scenario_from_json(j);
      CHECK_NOTHROW(validate_penetration(s));
      CHECK(calibration_spec_from_scenario(s).size() > 0);
    } else {
      CHECK_NOTHROW(scenario_from_json(j));
    }
    ++n;
  }
  CHECK(n >= 3);
}
