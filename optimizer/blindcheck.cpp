#include "optimizer/blindcheck.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>

#include "optimizer/calibration_objective.hpp"
#include "solver/effects.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

namespace conedem {

SimulateFn surrogate_penetration() {
  return [](const Scenario& s, const std::vector<double>& depths, std::atomic<bool>*) {
    SimulatedProfile p;
    const EffectsConfig& e = s.effects;
    for (double z : depths) {
      const double strength = s.layers[layer_index(s.layers, z)].bond_tensile_strength_pa;
      double ci = strength / 1e5 * z;
      if (e.rolling_resistance.enabled) ci *= 1.0 + 2.0 * e.rolling_resistance.coefficient;
      if (e.compacted_layer.enabled) ci += 0.4 * (bond_strength_factor(e, z) - 1.0);
      if (e.strength_gradient.enabled) ci += 20.0 * e.strength_gradient.per_m * z * z;
      if (e.tool_interface.enabled) ci *= 1.0 + e.tool_interface.friction - 0.3 + e.tool_interface.adhesion_kpa / 100.0;
      // Suction: a cohesion that the failed soil keeps, growing with depth below the cone.
      if (e.moisture_suction.enabled) ci += 0.002 * e.moisture_suction.suction_kpa * std::sqrt(z / 0.1);
      // Lateral boundary: rigid walls would carry a stress growing with the push, about
      // 100 kPa z / L (L the container's half-width; as measured on the small DEM box); walls that
      // hold sigma_h relieve the part above it, CI losing up to 60 % where the relief is complete.
      if (e.lateral_boundary.enabled && z > 0.0) {
        const double rigid_kpa = 100.0 * z / s.container.half_width_m();
        ci *= 1.0 - 0.6 * std::max(0.0, 1.0 - e.lateral_boundary.lateral_stress_kpa / rigid_kpa);
      }
      ci += 0.004 * std::sin(1000.0 * z + 0.7 * static_cast<double>(s.seed));
      p.depth_m.push_back(z);
      p.ci_mpa.push_back(ci);
      p.trend_mpa.push_back(ci);
    }
    return p;
  };
}

namespace {

// The plausible range each case draws its effect's parameters from: large enough to matter
// on a penetrometer profile, inside the catalogue bounds.
// A compacted layer lies within the compared depths (depth_m: the deepest of them).
std::vector<std::pair<std::string, double>> draw_settings(const std::string& effect, Rng& rng, double depth_m) {
  if (effect == "rolling_resistance") return {{"coefficient", rng.uniform(0.1, 0.5)}};
  if (effect == "compacted_layer") {
    const double top = rng.uniform(0.1, 0.55) * depth_m, thickness = rng.uniform(0.2, 0.4) * depth_m;
    return {{"top_depth_m", top}, {"thickness_m", thickness}, {"factor", rng.uniform(1.8, 4.0)}, {"edge_m", 0.005}};
  }
  if (effect == "strength_gradient") return {{"per_m", rng.uniform(8.0, 30.0)}};
  if (effect == "moisture_suction") return {{"suction_kpa", rng.uniform(30.0, 150.0)}};
  if (effect == "lateral_boundary") return {{"lateral_stress_kpa", rng.uniform(5.0, 50.0)}};
  return {{"friction", rng.uniform(0.6, 1.0)}, {"adhesion_kpa", rng.uniform(0.0, 30.0)}};
}

std::string main_key(const std::string& effect) {
  if (effect == "rolling_resistance") return "coefficient";
  if (effect == "compacted_layer") return "factor";
  if (effect == "strength_gradient") return "per_m";
  if (effect == "moisture_suction") return "suction_kpa";
  if (effect == "lateral_boundary") return "lateral_stress_kpa";
  return "friction";
}

}  // namespace

json run_blindcheck(const Scenario& s, const BlindCheckOptions& opt, const RunContext& ctx, const SimulateFn& simulate,
                    const std::string& sample_cache_dir) {
  if (opt.cases < 1 || opt.cases > 10000) throw ConfigError("cases", "must be in [1, 10000]");
  const auto t0 = std::chrono::steady_clock::now();
  const CalibrationSpec spec = calibration_spec_from_scenario(s);
  std::vector<std::string> choices = diagnosis_spec_from_scenario(s).effects;
  choices.push_back("none");
  Rng rng(opt.seed);
  const SimulateFn sim = simulate;
  const std::string cache = sample_cache_dir.empty() && !ctx.out_dir.empty() ? ctx.out_dir + "/sample_cache" : sample_cache_dir;
  json cases = json::array();
  int correct = 0, correct_with_base_class = 0, none_cases = 0, false_pos = 0, identifiable_cases = 0, identifiable_correct = 0,
      wrong_effects = 0, fresh_stopped = 0;
  std::vector<double> overlaps, param_err, shrinks;
  for (int c = 0; c < opt.cases; ++c) {
    if (ctx.cancel && ctx.cancel->load()) throw Cancelled();
    const std::string truth = choices[static_cast<size_t>(rng.uniform() * choices.size()) % choices.size()];
    const double dmax = spec.depth_max_m > 0 ? spec.depth_max_m : s.penetration.depth_m;
    const auto settings =
        truth == "none" ? std::vector<std::pair<std::string, double>>{} : draw_settings(truth, rng, dmax);
    // The field's base parameters are drawn inside the calibration's bounds, so that the base
    // model can represent the field once the effect is accounted for.
    std::vector<double> base_u(spec.size()), base_values;
    for (auto& u : base_u) u = rng.uniform(0.25, 0.75);
    base_values = to_values(spec, base_u);
    Scenario field_s = with_effect(apply_parameters(s, spec, base_values), truth, settings);
    field_s.seed = s.seed + opt.field_seed_offset + c;
    // The field's profile on the compared depths (the calibration's range, every comparison step).
    std::vector<double> depths;
    for (double z = s.penetration.comparison_step_m; z <= dmax + 1e-9; z += s.penetration.comparison_step_m)
      if (z > spec.depth_min_m) depths.push_back(std::round(z * 1e6) / 1e6);
    auto profile_of = [&](const Scenario& sc) {
      if (sim) return sim(sc, depths, ctx.cancel).ci_mpa;
      const PenetrationOutcome out = run_penetration(sc, RunContext{"", {}, ctx.cancel}, depths, cache);
      return out.binned.ci_mpa;
    };
    const std::vector<double> with = profile_of(field_s);
    ProbeNoise noise = opt.noise;
    noise.seed = opt.seed * 1000003u + static_cast<std::uint64_t>(c);
    const MeasuredProfile field = synthesize_probes(depths, with, noise);
    // Depths the effect truly moves: beyond two standard errors of the field mean.
    std::set<double> affected;
    if (truth != "none") {
      const std::vector<double> without = profile_of(with_effect(field_s, "none", {}));
      for (size_t k = 0; k < depths.size(); ++k)
        if (std::abs(with[k] - without[k]) > 2.0 * std::max(field.sd_mpa[k], 0.05) / std::sqrt(field.n[k]))
          affected.insert(depths[k]);
    }
    RunContext sub{ctx.out_dir.empty() ? "" : ctx.out_dir + "/cases/" + std::to_string(c), {}, ctx.cancel};
    if (!sub.out_dir.empty()) {
      ensure_directory(sub.out_dir);
      write_text_file(sub.out_dir + "/field.csv", profile_to_csv(field));
    }
    DiagnosisCallbacks cb;
    cb.simulate = sim;
    const json report = run_diagnosis(s, field, sub, cb, cache);
    const json& v = report["verdict"];
    bool ok = false;
    if (truth == "none") {
      ok = v["kind"] == "none";
      ++none_cases;
      if (!ok) ++false_pos;
    } else if (v["kind"] == "effect") {
      ok = v["effect"] == truth;
    } else if (v["kind"] == "class") {
      ok = std::find(v["effects"].begin(), v["effects"].end(), truth) != v["effects"].end();
    }
    correct += ok;
    // An effect case given an effect (or class) that is not its truth: the worst outcome, worse
    // than an honest "none".
    const bool wrong_effect = truth != "none" && v["kind"] != "none" && !ok;
    wrong_effects += wrong_effect;
    // Candidates that counted on their own packings and fell behind the base on fresh ones.
    json stopped = json::array();
    for (const auto& cand : report["candidates"])
      if (cand.contains("fresh") && cand["fresh"].is_object() && cand["fresh"]["stays_ahead"] == false)
        stopped.push_back(cand["effect"]);
    fresh_stopped += !stopped.empty();
    // The report may also say that no profile of this kind tells the truth from a change of the
    // base parameters (verdict none, the truth listed as indistinguishable from the base): a class
    // {no effect, those effects} that holds the truth. Scored apart from the strict top-1.
    bool in_base_class = false;
    if (truth != "none" && v["kind"] == "none" && v.contains("indistinguishable_from_base")) {
      const json& absorbed = v["indistinguishable_from_base"];
      in_base_class = std::find(absorbed.begin(), absorbed.end(), truth) != absorbed.end();
    }
    correct_with_base_class += ok || in_base_class;
    // Whether this profile can show the truth at all: not when the base parameters reproduce
    // its signature (the diagnosis reports such effects as indistinguishable from the base).
    bool identifiable = true;
    for (const auto& cand : report["candidates"])
      if (cand["effect"] == truth && cand["absorbed_by_base"] == true) identifiable = false;
    if (truth != "none") {
      identifiable_cases += identifiable;
      identifiable_correct += identifiable && ok;
    }
    json row{{"case", c}, {"truth", truth}, {"settings", json::object()}, {"verdict", v}, {"correct", ok},
             {"in_base_class", in_base_class}, {"identifiable", identifiable}, {"wrong_effect", wrong_effect},
             {"stopped_by_fresh_check", stopped}, {"base_parameters", parameters_json(spec, base_values)}};
    for (const auto& [k, x] : settings) row["settings"][k] = x;
    if (truth != "none") {
      std::set<double> flagged;
      for (const auto& f : report["flagged_intervals"])
        for (double z : depths)
          if (z >= f["top_m"].get<double>() - 1e-9 && z <= f["bottom_m"].get<double>() + 1e-9) flagged.insert(z);
      std::set<double> uni = flagged;
      uni.insert(affected.begin(), affected.end());
      size_t inter = 0;
      for (double z : flagged) inter += affected.count(z);
      const double overlap = uni.empty() ? 1.0 : static_cast<double>(inter) / uni.size();
      row["flagged_overlap"] = overlap;
      overlaps.push_back(overlap);
      for (const auto& cand : report["candidates"]) {
        if (cand["effect"] != truth || cand["confirmed"] != true) continue;
        const std::string key = main_key(truth);
        const EffectParameter& range = effect_parameter(truth, key);
        double true_value = 0.0;
        for (const auto& [k, x] : settings)
          if (k == key) true_value = x;
        const double got = cand["params"][truth + "." + key].get<double>();
        row["parameter_error"] = std::abs(got - true_value) / (range.upper - range.lower);
        row["shrink_pct"] = cand["shrink_pct"];
        param_err.push_back(row["parameter_error"]);
        shrinks.push_back(cand["shrink_pct"]);
      }
    }
    if (ctx.progress) ctx.progress({(c + 1.0) / opt.cases, "blindcheck", "case " + std::to_string(c + 1) + ": " + truth});
    cases.push_back(row);
  }
  auto mean = [](const std::vector<double>& v) { return v.empty() ? json(nullptr) : json([&] {
    double m = 0.0;
    for (double x : v) m += x;
    return m / v.size();
  }()); };
  json out{{"cases", cases},
           {"n_cases", opt.cases},
           {"top1_rate", static_cast<double>(correct) / opt.cases},
           {"top1_rate_with_base_class", static_cast<double>(correct_with_base_class) / opt.cases},
           {"false_positive_rate", none_cases ? json(static_cast<double>(false_pos) / none_cases) : json(nullptr)},
           // Effect cases whose signature the base parameters cannot reproduce, and the top-1
           // rate among them.
           {"identifiable_effect_cases", identifiable_cases},
           {"top1_rate_identifiable",
            identifiable_cases ? json(static_cast<double>(identifiable_correct) / identifiable_cases) : json(nullptr)},
           {"no_effect_cases", none_cases},
           // Effect cases named a wrong effect or a class without the truth, and the cases in
           // which the confirmation on fresh packings stopped a candidate that had counted.
           {"wrong_effect_cases", wrong_effects},
           {"fresh_check_stopped_cases", fresh_stopped},
           {"mean_flagged_overlap", mean(overlaps)},
           {"mean_parameter_error", mean(param_err)},
           {"mean_shrink_pct", mean(shrinks)},
           {"model", sim ? "surrogate" : "dem"},
           {"seed", opt.seed},
           {"wall_s", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()}};
  if (!ctx.out_dir.empty()) {
    ensure_directory(ctx.out_dir);
    write_text_file(ctx.out_dir + "/blindcheck.json", out.dump(2) + "\n");
  }
  return out;
}

}  // namespace conedem
