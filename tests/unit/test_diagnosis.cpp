// The gap diagnosis (optimizer/diagnosis.hpp): its statistics against closed forms, and the
// whole procedure on a closed-form surrogate of the penetration test whose effects have known
// signatures: "no gap" on data drawn from the model itself, the planted effect found, bad
// input refused naming the field.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>

#include "db/store.hpp"
#include "optimizer/blindcheck.hpp"
#include "optimizer/diagnosis.hpp"
#include "solver/output.hpp"
#include "solver/types.hpp"
#include "test_util.hpp"
#include "optimizer/synth.hpp"

using namespace conedem;

namespace {

// The closed-form stand-in of optimizer/blindcheck.hpp: CI(z) = (layer tensile strength /
// 1e5 Pa) z MPa plus each effect's signature.
SimulateFn surrogate() { return surrogate_penetration(); }

// The stand-in with a packing's own roughness: each seed adds a fixed Gaussian deviation of sd
// c sqrt(CI) at every depth (var = c^2 CI, the pooled form of step 2), the same for every
// parameter set, as a packing's pattern is.
SimulateFn rough_surrogate(double c) {
  const SimulateFn clean = surrogate();
  return [clean, c](const Scenario& sc, const std::vector<double>& depths, std::atomic<bool>* cancel) {
    SimulatedProfile p = clean(sc, depths, cancel);
    Rng packing(static_cast<std::uint64_t>(sc.seed));
    for (double& ci : p.ci_mpa) ci += c * std::sqrt(std::max(ci, 0.0)) * packing.normal();
    return p;
  };
}

Scenario diagnosis_case(const json& diagnosis = json::object()) {
  json j = json::parse(R"({
    "container": {"side_m": 0.1, "height_m": 0.25},
    "penetration": {"depth_m": 0.15},
    "calibration": {
      "parameters": [{"name": "bond_strength", "lower": 1e5, "upper": 2e6, "log": true}],
      "global": null, "local": {"algorithm": "LN_SBPLX", "max_evals": 30}, "max_evals": 30, "replicates": 3
    }
  })");
  j["diagnosis"] = diagnosis;
  return diagnosis_scenario_from_json(j);
}

// Field data: the surrogate with the given effect on a packing seed the diagnosis does not
// use, 16 probes of sd 0.05 MPa.
MeasuredProfile field_of(const std::string& effect, const std::vector<std::pair<std::string, double>>& settings,
                         std::uint64_t noise_seed = 5) {
  Scenario s = with_effect(diagnosis_case(), effect, settings);
  s.seed = 77;
  for (auto& layer : s.layers) layer.bond_tensile_strength_pa = 8e5;  // a = 8 MPa/m at every depth
  std::vector<double> depths;
  for (int k = 1; k <= 15; ++k) depths.push_back(0.01 * k);
  const SimulatedProfile sim = surrogate()(s, depths, nullptr);
  ProbeNoise noise;
  noise.probes = 16;
  noise.sd_mpa = 0.05;
  noise.correlation_m = 0.02;
  noise.seed = noise_seed;
  return synthesize_probes(depths, sim.ci_mpa, noise);
}

}  // namespace

TEST_CASE("chi-square upper tail against tabulated and closed-form values", "[diagnosis][analytic]") {
  CHECK(chi_square_upper(3.841459, 1) == Approx(0.05).margin(1e-5));
  CHECK(chi_square_upper(18.307038, 10) == Approx(0.05).margin(1e-5));
  CHECK(chi_square_upper(37.566235, 20) == Approx(0.01).margin(1e-5));
  for (double x : {0.5, 2.0, 9.0}) CHECK(chi_square_upper(x, 2) == Approx(std::exp(-x / 2)).epsilon(1e-10));
  CHECK(chi_square_upper(0.0, 5) == 1.0);
}

TEST_CASE("F upper tail against tabulated and closed-form values", "[diagnosis][analytic]") {
  // 5 % critical values of F(dof1, dof2) from the standard tables.
  CHECK(f_upper(3.708, 3, 10) == Approx(0.05).margin(1e-4));
  CHECK(f_upper(2.073, 9, 50) == Approx(0.05).margin(2e-4));
  CHECK(f_upper(4.965, 1, 10) == Approx(0.05).margin(1e-4));
  CHECK(f_upper(6.552, 3, 10) == Approx(0.01).margin(1e-4));  // 1 %
  // dof1 = 2: P(F >= f) = (1 + 2 f / dof2)^(-dof2 / 2) in closed form.
  for (double f : {0.3, 1.0, 4.0})
    for (double d2 : {3.0, 10.0, 40.0}) CHECK(f_upper(f, 2, d2) == Approx(std::pow(1 + 2 * f / d2, -d2 / 2)).epsilon(1e-9));
  // An estimate with infinitely many dof is a known variance: the chi-square's tail.
  CHECK(f_upper(1.7, 9, std::numeric_limits<double>::infinity()) == chi_square_upper(1.7 * 9, 9));
  CHECK(f_upper(1.7, 9, 1e7) == Approx(chi_square_upper(1.7 * 9, 9)).epsilon(1e-4));
  CHECK(f_upper(0.0, 3, 10) == 1.0);
}

TEST_CASE("effective noise dof: the spread's dof over the squared mean share of simulated variance", "[diagnosis][analytic]") {
  // All of sigma^2 simulated: the spread's own dof; half of it: four times that; none: known.
  CHECK(effective_noise_dof({0.2, 0.3}, {0.2, 0.3}, 10.0) == Approx(10.0));
  CHECK(effective_noise_dof({0.2, 0.3}, {0.2 * std::sqrt(2.0), 0.3 * std::sqrt(2.0)}, 10.0) == Approx(40.0));
  CHECK(std::isinf(effective_noise_dof({0.0, 0.0}, {0.1, 0.1}, 10.0)));
  CHECK(std::isinf(effective_noise_dof({0.2, 0.3}, {0.2, 0.3}, 0.0)));  // no replicates
}

TEST_CASE("gap test: the level holds when the model's spread is estimated from two replicates", "[diagnosis][analytic]") {
  // The diagnosis' own noise model under the null: field = truth + its standard error (known),
  // the calibrated profile = truth + one packing's noise, whose spread is estimated from two
  // replicate packings (simulated_spread, pooled over the depths: 10 dof). Taking that estimate
  // as the true sigma (the chi-square) rejects far more often than alpha, because two packings
  // that happen to agree make sigma small; the F test with the estimate's dof keeps the level.
  Rng rng(23);
  auto normal = [&] { return rng.normal(); };
  const size_t n = 10;
  const double alpha = 0.05, field_se = 0.05, sim_sd = 0.2, truth = 1.0;
  std::vector<double> depth;
  for (size_t k = 1; k <= n; ++k) depth.push_back(0.01 * static_cast<double>(k));
  const int draws = 4000;
  int rejected_chi2 = 0, rejected_f = 0;
  double dof_seen = 0.0;
  for (int d = 0; d < draws; ++d) {
    std::vector<double> field(n), sim(n), sigma(n);
    std::vector<std::vector<double>> reps(2, std::vector<double>(n));
    for (size_t k = 0; k < n; ++k) {
      field[k] = truth + field_se * normal();
      sim[k] = truth + sim_sd * normal();
      for (auto& r : reps) r[k] = truth + sim_sd * normal();
    }
    const SimulatedSpread spread = simulated_spread(reps, n);
    for (size_t k = 0; k < n; ++k) sigma[k] = std::sqrt(field_se * field_se + spread.sd_mpa[k] * spread.sd_mpa[k]);
    const double dof = effective_noise_dof(spread.sd_mpa, sigma, spread.dof);
    dof_seen += dof / draws;
    rejected_chi2 += gap_test(depth, field, sim, sigma, 0.0, 0, alpha, 2.0).significant;
    rejected_f += gap_test(depth, field, sim, sigma, 0.0, 0, alpha, 2.0, dof).significant;
  }
  const double rate_chi2 = rejected_chi2 / double(draws), rate_f = rejected_f / double(draws);
  INFO("chi-square rate " << rate_chi2 << ", F rate " << rate_f << ", mean effective dof " << dof_seen);
  CHECK(dof_seen > 10.0);     // the field's known part adds some
  CHECK(rate_chi2 > 1.6 * alpha);  // the flaw this guards against (measured: twice alpha)
  // Bonferroni of two tests: at most alpha (binomial sd of 0.05 over 4000 draws: 0.0034).
  CHECK(rate_f < alpha + 0.012);
  CHECK(rate_f > 0.2 * alpha);  // not conservative to uselessness
}

TEST_CASE("pooled lag-1 correlation recovers the rho of AR(1) replicate profiles", "[diagnosis][analytic]") {
  Rng rng(3);
  auto normal = [&] { return rng.normal(); };
  std::vector<std::vector<double>> reps(400, std::vector<double>(30));
  for (auto& r : reps) {
    double e = normal();
    for (size_t k = 0; k < r.size(); ++k) {
      if (k) e = 0.6 * e + std::sqrt(1 - 0.36) * normal();
      r[k] = 1.0 + 0.1 * k + 0.2 * e;
    }
  }
  CHECK(pooled_lag1_correlation(reps) == Approx(0.6).margin(0.03));
}

TEST_CASE("simulated spread: pooled over depths as var = c2 mean, never below a depth's own", "[diagnosis][analytic]") {
  // Two replicates by hand: depth 1 equal in both (own sd 0), the others apart.
  // Reference: c2 = sum of squared deviations / sum of (R - 1) means, by hand.
  const std::vector<std::vector<double>> two = {{1.0, 2.0, 3.0}, {1.2, 2.0, 2.6}};
  const SimulatedSpread s2 = simulated_spread(two, 3);
  // deviations: 0.1^2 * 2, 0, 0.2^2 * 2; means 1.1, 2.0, 2.8
  const double c2 = (0.02 + 0.0 + 0.08) / (1.1 + 2.0 + 2.8);
  CHECK(s2.c2_mpa == Approx(c2).epsilon(1e-12));
  CHECK(s2.dof == 3.0);
  CHECK(s2.replicate_sd_mpa[1] == 0.0);
  CHECK(s2.sd_mpa[1] == Approx(std::sqrt(c2 * 2.0)).epsilon(1e-12));  // pooled where its own is 0
  CHECK(s2.sd_mpa[2] == Approx(std::sqrt(0.08)).epsilon(1e-12));      // its own where that is larger
  // Many replicates of a process whose variance is c2 times its mean recover c2.
  Rng rng(5);
  auto normal = [&] { return rng.normal(); };
  const double c2_true = 0.09;  // sd 0.3 sqrt(CI), as the DEM's replicates show
  std::vector<std::vector<double>> reps(1000, std::vector<double>(8));  // c2 to about 1.6 %
  for (auto& r : reps)
    for (size_t k = 0; k < r.size(); ++k) {
      const double mean = 0.2 + 0.2 * k;
      r[k] = mean + std::sqrt(c2_true * mean) * normal();
    }
  const SimulatedSpread many = simulated_spread(reps, 8);
  CHECK(many.c2_mpa == Approx(c2_true).epsilon(0.05));
  // Fewer than two replicates: no spread at all.
  CHECK(simulated_spread({{1.0, 2.0}}, 2).sd_mpa == std::vector<double>{0.0, 0.0});
}

TEST_CASE("gap test: whitened chi-square, flagged intervals with sign and size", "[diagnosis][analytic]") {
  const std::vector<double> depth = {0.01, 0.02, 0.03, 0.04, 0.05, 0.06};
  const std::vector<double> sim = {1, 1, 1, 1, 1, 1}, sigma = {0.1, 0.1, 0.1, 0.1, 0.1, 0.1};
  // The field is 0.5 MPa above the model at 0.03-0.04 m, a lone 0.25 MPa below at 0.06 m.
  const std::vector<double> field = {1.0, 1.05, 1.5, 1.5, 1.0, 0.75};
  const GapTest t = gap_test(depth, field, sim, sigma, 0.0, 1, 0.01, 2.0);
  CHECK(t.q_white == Approx(0.25 + 25 + 25 + 6.25));
  CHECK(t.dof == 5);
  CHECK(t.significant);
  // 0.06 m is a lone depth at |z| = 2.5: beyond z_flag, but a lone depth needs |z| > z_flag + 1.
  REQUIRE(t.flagged.size() == 1);
  CHECK(t.flagged[0]["top_m"] == 0.03);
  CHECK(t.flagged[0]["bottom_m"] == 0.04);
  CHECK(t.flagged[0]["sign"] == 1);
  CHECK(t.flagged[0]["size_mpa"].get<double>() == Approx(0.5));
  CHECK(t.flagged[0]["size_pct"].get<double>() == Approx(100.0 / 3.0));
  const GapTest lone = gap_test(depth, {1.0, 1.05, 1.5, 1.5, 1.0, 0.6}, sim, sigma, 0.0, 1, 0.01, 2.0);
  REQUIRE(lone.flagged.size() == 2);
  CHECK(lone.flagged[1]["sign"] == -1);
  CHECK(lone.flagged[1]["top_m"] == 0.06);
  // With correlated noise a smooth bump weighs less (neighbours repeat each other), a sign
  // change between neighbours more.
  const std::vector<double> bump = {1.0, 1.3, 1.5, 1.5, 1.3, 1.0}, zigzag = {1.0, 1.3, 0.7, 1.3, 0.7, 1.0};
  CHECK(gap_test(depth, bump, sim, sigma, 0.8, 1, 0.01, 2.0).q_white < gap_test(depth, bump, sim, sigma, 0.0, 1, 0.01, 2.0).q_white);
  CHECK(gap_test(depth, zigzag, sim, sigma, 0.8, 1, 0.01, 2.0).q_white >
        gap_test(depth, zigzag, sim, sigma, 0.0, 1, 0.01, 2.0).q_white);
  // Residuals within the noise: not significant, nothing flagged.
  const GapTest quiet = gap_test(depth, {1.05, 0.95, 1.02, 1.0, 0.9, 1.1}, sim, sigma, 0.0, 1, 0.01, 2.0);
  CHECK_FALSE(quiet.significant);
  CHECK(quiet.flagged.empty());
}

TEST_CASE("gap test: a smooth gap spread over many depths is found by the directed test", "[diagnosis][analytic]") {
  std::vector<double> depth, sim, sigma;
  for (int k = 1; k <= 10; ++k) {
    depth.push_back(0.01 * k);
    sim.push_back(1.0);
    sigma.push_back(0.1);
  }
  // The field 1.2 sigma below the model at every depth: Q = 14.4 on 9 dof (p = 0.11), but the
  // constant lies in the smooth basis, so q_smooth = 14.4 on 3 dof (p = 0.0024; combined 0.0048).
  std::vector<double> field(10, 1.0 - 0.12);
  const GapTest t = gap_test(depth, field, sim, sigma, 0.0, 1, 0.01, 2.0);
  CHECK(t.q_white == Approx(14.4));
  CHECK(t.p_omnibus == Approx(chi_square_upper(14.4, 9)));
  CHECK(t.p_omnibus > 0.1);
  CHECK(t.dof_smooth == 3);
  CHECK(t.q_smooth == Approx(14.4));
  CHECK(t.p_value == Approx(2.0 * chi_square_upper(14.4, 3)));
  CHECK(t.significant);
  // No depth is beyond z_flag: the interval is where the fitted smooth gap exceeds one sigma.
  REQUIRE(t.flagged.size() == 1);
  CHECK(t.flagged[0]["top_m"] == 0.01);
  CHECK(t.flagged[0]["bottom_m"].get<double>() == Approx(0.10));
  CHECK(t.flagged[0]["sign"] == -1);
  CHECK(t.flagged[0]["size_mpa"].get<double>() == Approx(-0.12));
  // One depth beyond z_flag but not clearly (a lone 2.5 sigma): no run of z flags anything, so
  // the smooth part still marks the interval.
  field[6] = 1.0 - 0.25;
  const GapTest lone = gap_test(depth, field, sim, sigma, 0.0, 1, 0.01, 2.0);
  CHECK(lone.significant);
  REQUIRE(lone.flagged.size() == 1);
  CHECK(lone.flagged[0]["sign"] == -1);
  CHECK(lone.flagged[0]["depths"].get<int>() >= 8);
  // A zigzag of the same size has no smooth part: the directed test sees nothing.
  for (size_t k = 0; k < field.size(); ++k) field[k] = 1.0 + (k % 2 ? 0.12 : -0.12);
  const GapTest zig = gap_test(depth, field, sim, sigma, 0.0, 1, 0.01, 2.0);
  CHECK(zig.q_smooth < 2.0);
  CHECK_FALSE(zig.significant);
}

TEST_CASE("residual correlation: field and simulation noise weighed by their variance", "[diagnosis][analytic]") {
  // Field only: the field's AR(1). Equal shares: the mean of the two correlations at each lag.
  const std::vector<double> se = {0.3, 0.3, 0.3, 0.3}, none = {0, 0, 0, 0}, sigma = {0.3, 0.3, 0.3, 0.3};
  const Eigen::MatrixXd field_only = residual_correlation(se, 0.8, none, 0.2, sigma);
  CHECK(field_only(0, 1) == Approx(0.8));
  CHECK(field_only(0, 3) == Approx(0.512));
  const std::vector<double> half = {0.3 / std::sqrt(2.0), 0.3 / std::sqrt(2.0), 0.3 / std::sqrt(2.0), 0.3 / std::sqrt(2.0)};
  const Eigen::MatrixXd mixed = residual_correlation(half, 0.8, half, 0.2, sigma);
  CHECK(mixed(1, 2) == Approx(0.5 * (0.8 + 0.2)));
  CHECK(mixed(0, 2) == Approx(0.5 * (0.64 + 0.04)));
  CHECK(mixed(2, 2) == 1.0);
  // Whitening by the Cholesky factor of an AR(1) correlation is the closed-form AR(1) filter.
  const std::vector<double> depth = {0.01, 0.02, 0.03, 0.04}, zero = {0, 0, 0, 0}, one = {1, 1, 1, 1};
  const std::vector<double> z = {0.5, -1.0, 2.0, 0.3};
  const double rho = 0.6, s = 1.0 / std::sqrt(1 - rho * rho);
  double q = z[0] * z[0];
  for (size_t k = 1; k < 4; ++k) q += std::pow((z[k] - rho * z[k - 1]) * s, 2);
  CHECK(gap_test(depth, z, zero, one, ar1_correlation(4, rho), 0, 0.01, 2.0).q_white == Approx(q));
}

TEST_CASE("gap test: the combined test keeps its level on correlated noise", "[diagnosis][analytic]") {
  // Null residuals: AR(1) with the rho the test whitens by, no base fit. Each test alone has
  // level alpha / 2 under Bonferroni, so the combined rejection rate lies in [alpha / 2, alpha].
  Rng rng(17);
  auto normal = [&] { return rng.normal(); };
  const double rho = 0.5, alpha = 0.05;
  std::vector<double> depth, sim, sigma;
  for (int k = 1; k <= 15; ++k) {
    depth.push_back(0.01 * k);
    sim.push_back(0.0);
    sigma.push_back(1.0);
  }
  const int draws = 4000;
  int rejected = 0, rejected_smooth = 0;
  std::vector<double> z(15);
  for (int d = 0; d < draws; ++d) {
    double e = normal();
    for (size_t k = 0; k < z.size(); ++k) {
      if (k) e = rho * e + std::sqrt(1 - rho * rho) * normal();
      z[k] = e;
    }
    const GapTest t = gap_test(depth, z, sim, sigma, rho, 0, alpha, 2.0);
    rejected += t.significant;
    rejected_smooth += t.p_smooth < alpha;
  }
  // Binomial sd of a rate of 0.05 over 4000 draws: 0.0034.
  CHECK(rejected_smooth / double(draws) == Approx(alpha).margin(0.012));
  CHECK(rejected / double(draws) > alpha / 2 - 0.01);
  CHECK(rejected / double(draws) < alpha + 0.01);
}

TEST_CASE("diagnosis spec errors name the field", "[diagnosis][config]") {
  auto field_of_error = [](const json& d) { return test::rejected_field_of([&] { diagnosis_case(d); }); };
  CHECK(field_of_error({{"effects", {"compacted_layer", "teleportation"}}}) == "diagnosis.effects[1]");
  CHECK(field_of_error({{"alpha", 2.0}}) == "diagnosis.alpha");
  CHECK(field_of_error({{"confrim", 2}}) == "diagnosis.confrim");
  CHECK(field_of_error({{"confirm_fresh", "yes"}}) == "diagnosis.confirm_fresh");
  CHECK(field_of_error({{"fresh_bic_margin", -1.0}}) == "diagnosis.fresh_bic_margin");
  CHECK(field_of_error({{"screen_on_replicates", 1}}) == "diagnosis.screen_on_replicates");
  CHECK(field_of_error({{"held_out_on_refit", "on"}}) == "diagnosis.held_out_on_refit");
  CHECK(field_of_error({{"effects", {"strength_gradient"}}, {"confirm", 1}}) == "(accepted)");
  Scenario s = diagnosis_case();
  json cal = s.extra["calibration"];
  cal["replicates"] = 0;
  s.extra["calibration"] = cal;
  CHECK_THROWS_WITH(run_diagnosis(diagnosis_scenario_from_json(scenario_to_json(s)), field_of("none", {}), RunContext{},
                                  {surrogate(), {}}),
                    Catch::Contains("replicate"));
}

TEST_CASE("diagnosis on data drawn from the model itself says there is no significant gap", "[diagnosis]") {
  const json report = run_diagnosis(diagnosis_case(), field_of("none", {}), RunContext{}, {surrogate(), {}});
  INFO(report.dump(1));
  CHECK(report["verdict"]["kind"] == "none");
  CHECK(report["gap_test"]["significant"] == false);
  CHECK(report["flagged_intervals"].empty());
  CHECK(report["candidates"].size() == effect_catalogue().size());
}

TEST_CASE("diagnosis finds a planted compacted layer, where it lies, and how far the gap shrinks", "[diagnosis]") {
  const MeasuredProfile field =
      field_of("compacted_layer", {{"top_depth_m", 0.06}, {"thickness_m", 0.04}, {"factor", 3.0}, {"edge_m", 0.005}});
  const json report = run_diagnosis(diagnosis_case(), field, RunContext{}, {surrogate(), {}});
  INFO(report.dump(1));
  REQUIRE(report["gap_test"]["significant"] == true);
  CHECK(report["verdict"]["kind"] == "effect");
  CHECK(report["verdict"]["effect"] == "compacted_layer");
  // The flagged interval covers the layer (0.06-0.10 m), field above the model.
  bool covered = false;
  for (const auto& f : report["flagged_intervals"])
    if (f["sign"] == 1 && f["top_m"].get<double>() <= 0.075 && f["bottom_m"].get<double>() >= 0.085) covered = true;
  CHECK(covered);
  for (const auto& c : report["candidates"]) {
    if (c["effect"] != "compacted_layer") continue;
    CHECK(c["shrink_pct"].get<double>() > 50.0);
    CHECK(c["params"]["compacted_layer.factor"].get<double>() == Approx(3.0).epsilon(0.25));
    CHECK(c["params"]["compacted_layer.top_depth_m"].get<double>() == Approx(0.06).margin(0.006));
    // A real effect stays ahead of the base on packings it was not fitted on.
    REQUIRE(c["fresh"].is_object());
    CHECK(c["fresh"]["stays_ahead"] == true);
    CHECK(c["fresh"]["delta_bic"].get<double>() < -report["spec"]["fresh_bic_margin"].get<double>());
  }
}

TEST_CASE("a nested candidate never fits worse than the base: a refit that ends worse falls back to it",
          "[diagnosis]") {
  // The refit is a short search and can end worse than the base (on the DEM each evaluation is a
  // chaotic draw, and the base kept its luckiest). Forced here: a stand-in whose rolling
  // resistance, once switched on, adds a large offset and a pseudo-random misfit, even at
  // mu_r = 0 (so every refit ends worse). The confirmed candidate must then report the base
  // point (mu_r = 0, the neutral value) with the base's Q, its BIC above the base's by the
  // penalty of its one extra parameter.
  const SimulateFn clean = surrogate();
  const SimulateFn rough = [clean](const Scenario& sc, const std::vector<double>& depths, std::atomic<bool>* cancel) {
    SimulatedProfile p = clean(sc, depths, cancel);
    const RollingResistanceEffect& rr = sc.effects.rolling_resistance;
    if (rr.enabled)
      for (size_t k = 0; k < p.ci_mpa.size(); ++k) p.ci_mpa[k] += 10.0 + std::sin(1e4 * rr.coefficient * (k + 1.0));
    return p;
  };
  const json report = run_diagnosis(diagnosis_case(json{{"effects", {"rolling_resistance"}}, {"confirm", 1}}),
                                    field_of("strength_gradient", {{"per_m", 15.0}}), RunContext{}, {rough, {}});
  INFO(report.dump(1));
  REQUIRE(report["candidates"].size() == 1);
  const json& c = report["candidates"][0];
  REQUIRE(c["confirmed"] == true);
  CHECK(c["fit_is_base"] == true);
  CHECK(c["params"]["rolling_resistance.coefficient"].get<double>() == 0.0);
  CHECK(c["q"].get<double>() == report["gap_test"]["q_whitened"].get<double>());
  const double n = static_cast<double>(report["profile"].size());
  CHECK(c["delta_bic"].get<double>() == Approx(std::log(n)));
  CHECK(c["shrink_pct"].get<double>() == Approx(0.0).margin(1e-9));
  CHECK(c["counts"] == false);
}

TEST_CASE("the model's spread is one packing's over sqrt(S) when each evaluation averages S packings",
          "[diagnosis][spread]") {
  // The rough stand-in (rough_surrogate). The replicates are single packings, the calibrated
  // profile the mean of four: the residuals' simulated part then has a quarter of a replicate's
  // variance, and the whitened z must be near unit normal. Counting a single packing's spread instead inflates sigma about
  // twofold and mean z^2 falls by a factor of about four.
  const SimulateFn rough = rough_surrogate(0.1);  // MPa^0.5: sd 0.08 MPa where CI = 0.64 MPa
  Scenario s = diagnosis_case(json{{"effects", {"compacted_layer"}}, {"confirm", 0}});
  json cal = s.extra["calibration"];
  cal["seeds"] = {1, 2, 3, 4};
  cal["replicates"] = 8;  // enough single packings to estimate c^2 well (8 x 14 degrees of freedom)
  cal["replicate_seeds"] = {1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008};
  s.extra["calibration"] = cal;
  s = diagnosis_scenario_from_json(scenario_to_json(s));
  double z2 = 0.0;
  int count = 0;
  for (std::uint64_t draw = 1; draw <= 4; ++draw) {
    const json report = run_diagnosis(s, field_of("none", {}, 100 + draw), RunContext{}, {rough, {}});
    INFO(report["gap_test"].dump());
    CHECK(report["gap_test"]["packings_per_evaluation"] == 4);
    for (const auto& row : report["profile"]) {
      // The model's spread used is the replicates' (at least their own sd at the depth) over 2.
      CHECK(2.0 * row["sim_sd_mpa"].get<double>() >= row["replicate_sd_mpa"].get<double>() * (1.0 - 1e-12));
      z2 += row["z"].get<double>() * row["z"].get<double>();
      ++count;
    }
  }
  // 60 z values. sigma is conservative by construction (each depth takes the larger of its own
  // replicate sd and the pooled one, and the fit takes one degree of freedom): measured 0.73.
  // Counting one packing's spread, as before this check, gives 0.20: the bounds sit between.
  INFO("mean z^2 " << z2 / count);
  CHECK(z2 / count > 0.4);
  CHECK(z2 / count < 1.5);
}

TEST_CASE("the gap test's noise dof comes from the replicates and a thin noise floor is reported",
          "[diagnosis][spread]") {
  // The rough stand-in (rough_surrogate), rougher (the packing noise dominating sigma, as on
  // the DEM), with two replicate packings: the spread's 15 x 1 degrees of freedom, diluted by
  // the field's known share of sigma^2 (effective_noise_dof), are the F tests' second dof.
  // Reference: the same formula on the report's own per-depth columns.
  const SimulateFn rough = rough_surrogate(0.3);
  Scenario s = diagnosis_case(json{{"effects", {"compacted_layer"}}, {"confirm", 0}});
  json cal = s.extra["calibration"];
  cal["replicates"] = 2;
  cal["replicate_seeds"] = {1001, 1002};
  s.extra["calibration"] = cal;
  s = diagnosis_scenario_from_json(scenario_to_json(s));
  const json report = run_diagnosis(s, field_of("none", {}, 101), RunContext{}, {rough, {}});
  const json& g = report["gap_test"];
  INFO(g.dump());
  CHECK(g["spread_dof"] == 15.0);  // 15 depths x (2 - 1)
  double share = 0.0;
  for (const auto& row : report["profile"]) {
    const double ss = row["sim_sd_mpa"].get<double>(), sg = row["sigma_mpa"].get<double>();
    share += ss * ss / (sg * sg) / static_cast<double>(report["profile"].size());
  }
  REQUIRE(g["noise_dof"].is_number());
  CHECK(g["noise_dof"].get<double>() == Approx(15.0 / (share * share)).epsilon(1e-9));
  // The p-values are the F tails at that dof, not the chi-square's.
  CHECK(g["p_omnibus"].get<double>() ==
        Approx(f_upper(g["q_whitened"].get<double>() / g["dof"].get<double>(), g["dof"].get<double>(),
                       g["noise_dof"].get<double>())).epsilon(1e-12));
  const double chi2_p = chi_square_upper(g["q_whitened"].get<double>(), g["dof"].get<double>());
  CHECK((g["p_omnibus"].get<double>() > chi2_p || g["q_whitened"].get<double>() < g["dof"].get<double>()));
  // Data of the model itself: no gap, and with so thin a noise floor the reason says so.
  CHECK(report["verdict"]["kind"] == "none");
  REQUIRE(g["noise_dof"].get<double>() < 40.0);
  CHECK(report["verdict"]["reason"].get<std::string>().find("more replicates sharpen the test") != std::string::npos);
}

TEST_CASE("diagnosis finds a planted strength gradient", "[diagnosis]") {
  const json report =
      run_diagnosis(diagnosis_case(), field_of("strength_gradient", {{"per_m", 15.0}}), RunContext{}, {surrogate(), {}});
  INFO(report.dump(1));
  CHECK(report["gap_test"]["significant"] == true);
  const json& v = report["verdict"];
  const bool found = (v["kind"] == "effect" && v["effect"] == "strength_gradient") ||
                     (v["kind"] == "class" &&
                      std::find(v["effects"].begin(), v["effects"].end(), "strength_gradient") != v["effects"].end());
  CHECK(found);
}

TEST_CASE("a profile-scaling effect is reported as indistinguishable from the base parameters", "[diagnosis]") {
  // In the stand-in, rolling resistance only scales CI(z) = a z, which the calibrated bond
  // strength reproduces exactly: no fit can see it, and the report must say so.
  const json report = run_diagnosis(diagnosis_case(), field_of("rolling_resistance", {{"coefficient", 0.4}}), RunContext{},
                                    {surrogate(), {}});
  CHECK(report["verdict"]["kind"] == "none");
  const json& absorbed = report["verdict"]["indistinguishable_from_base"];
  CHECK(std::find(absorbed.begin(), absorbed.end(), "rolling_resistance") != absorbed.end());
  CHECK(std::find(absorbed.begin(), absorbed.end(), "compacted_layer") == absorbed.end());
}

TEST_CASE("blind check on the stand-in: identifiable effects found, no false positives", "[diagnosis][blindcheck]") {
  BlindCheckOptions opt;
  opt.cases = 15;
  opt.seed = 3;
  opt.noise.sd_mpa = 0.05;
  const json r = run_blindcheck(diagnosis_case(), opt, RunContext{}, surrogate());
  INFO(r.dump(1));
  REQUIRE(r["cases"].size() == 15);
  CHECK(r["identifiable_effect_cases"].get<int>() >= 3);
  CHECK(r["top1_rate_identifiable"].get<double>() >= 0.8);
  REQUIRE(r["no_effect_cases"].get<int>() >= 1);
  CHECK(r["false_positive_rate"].get<double>() <= 0.1);
  // Every case names its hidden truth and the verdict it got. A case credited to the class of
  // effects the base reproduces is a miss of the strict score whose report listed the truth as
  // indistinguishable from the base, and so a truth the profile could not identify.
  int with_class = 0, wrong = 0;
  for (const auto& c : r["cases"]) {
    CHECK(c["truth"].is_string());
    CHECK(c["verdict"]["kind"].is_string());
    CHECK(c["stopped_by_fresh_check"].is_array());
    // A wrong effect is an effect case with an effect or class verdict that misses the truth.
    CHECK(c["wrong_effect"] == (c["truth"] != "none" && c["verdict"]["kind"] != "none" && c["correct"] == false));
    wrong += c["wrong_effect"] == true;
    if (c["in_base_class"] == true) {
      CHECK(c["correct"] == false);
      CHECK(c["identifiable"] == false);
      CHECK(c["verdict"]["kind"] == "none");
    }
    with_class += c["correct"] == true || c["in_base_class"] == true;
  }
  CHECK(r["top1_rate_with_base_class"].get<double>() == Approx(with_class / 15.0));
  CHECK(r["wrong_effect_cases"] == wrong);
  CHECK(r["fresh_check_stopped_cases"].is_number_integer());
  CHECK(r["top1_rate_with_base_class"].get<double>() >= r["top1_rate"].get<double>());
}

TEST_CASE("conedem diagnose: report.json with the interface names, the run stored, bad input exits 2", "[diagnosis][cli]") {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("conedem_diagnose_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string d = dir.string();
  using test::run_cli;
  json config = scenario_to_json(diagnosis_case());
  write_text_file(d + "/case.json", config.dump());
  const MeasuredProfile field =
      field_of("compacted_layer", {{"top_depth_m", 0.06}, {"thickness_m", 0.04}, {"factor", 3.0}, {"edge_m", 0.005}});
  write_text_file(d + "/field.csv", profile_to_csv(field));
  REQUIRE(run_cli("diagnose --config " + d + "/case.json --data " + d + "/field.csv --db " + d + "/runs.db --out " + d +
                      "/out --model surrogate --quiet",
                  d + "/log.txt") == 0);
  const json report = json::parse(read_text_file(d + "/out/report.json"));
  CHECK(report["verdict"]["kind"] == "effect");
  CHECK(report["verdict"]["effect"] == "compacted_layer");
  REQUIRE(report["flagged_intervals"].size() >= 1);
  for (const char* key : {"top_m", "bottom_m", "sign", "size_mpa"}) CHECK(report["flagged_intervals"][0].contains(key));
  for (const auto& c : report["candidates"])
    for (const char* key : {"effect", "params", "shrink_pct", "criterion"}) CHECK(c.contains(key));
  RunStore store(d + "/runs.db");
  RunFilter f;
  f.type = RunType::diagnosis;
  const auto page = store.list_runs(f);
  REQUIRE(page.total == 1);
  CHECK(page.items[0].status == RunStatus::succeeded);
  // An unknown candidate effect: exit 2 naming the key, nothing written.
  config["diagnosis"]["effects"] = {"warp_drive"};
  write_text_file(d + "/bad.json", config.dump());
  CHECK(run_cli("diagnose --config " + d + "/bad.json --data " + d + "/field.csv --db " + d + "/runs.db --out " + d +
                    "/bad --model surrogate --quiet",
                d + "/bad.txt") == 2);
  CHECK(read_text_file(d + "/bad.txt").find("diagnosis.effects[0]") != std::string::npos);
  CHECK_FALSE(fs::exists(d + "/bad/report.json"));
  // Blind check from the command line, on the stand-in.
  REQUIRE(run_cli("blindcheck --cases 4 --seed 2 --model surrogate --probe-sd-mpa 0.05 --config " + d +
                      "/case.json --out " + d + "/bc --quiet",
                  d + "/bc.txt") == 0);
  const json bc = json::parse(read_text_file(d + "/bc/blindcheck.json"));
  CHECK(bc["cases"].size() == 4);
  CHECK(bc.contains("top1_rate"));
  CHECK(bc.contains("false_positive_rate"));
  fs::remove_all(dir);
}

TEST_CASE("a planted lateral boundary is screened first and its refit recovers the held stress", "[diagnosis][lateral]") {
  // Walls held at 40 kPa: in the stand-in the relief starts where the rigid walls' stress
  // (100 kPa z / L, L = 0.05 m) passes it, at 0.02 m. The lateral boundary has no value that
  // gives the rigid walls back; its screening columns run from the strongest confinement down.
  const json report = run_diagnosis(diagnosis_case(), field_of("lateral_boundary", {{"lateral_stress_kpa", 40.0}}),
                                    RunContext{}, {surrogate(), {}});
  INFO(report.dump(1));
  REQUIRE(report["gap_test"]["significant"] == true);
  bool seen = false;
  for (const auto& c : report["candidates"]) {
    if (c["effect"] != "lateral_boundary") continue;
    seen = true;
    CHECK(c["screen_rank"] == 1);
    REQUIRE(c["confirmed"] == true);
    CHECK(c["counts"] == true);
  }
  CHECK(seen);
  // One noise draw's refit scatters by about 20 % (33-51 kPa over nine draws of the probes):
  // the recovery is judged on the median of nine.
  std::vector<double> recovered;
  for (std::uint64_t noise_seed = 1; noise_seed <= 9; ++noise_seed) {
    const json r = run_diagnosis(diagnosis_case(), field_of("lateral_boundary", {{"lateral_stress_kpa", 40.0}}, noise_seed),
                                 RunContext{}, {surrogate(), {}});
    for (const auto& c : r["candidates"])
      if (c["effect"] == "lateral_boundary" && c["confirmed"] == true && c["counts"] == true)
        recovered.push_back(c["params"]["lateral_boundary.lateral_stress_kpa"].get<double>());
  }
  INFO("recovered stresses: " << json(recovered).dump());
  REQUIRE(recovered.size() >= 7);
  std::sort(recovered.begin(), recovered.end());
  CHECK(recovered[recovered.size() / 2] == Approx(40.0).epsilon(0.10));
  for (double kpa : recovered) CHECK(kpa == Approx(40.0).epsilon(0.35));
}

TEST_CASE("a refit that wins only on the packings it was fitted on is not named: the fresh-packing check",
          "[diagnosis][fresh]") {
  // On the DEM a candidate's refit and the base calibration are different chaotic draws of the
  // same packings, and a refit can beat the base there by luck. Planted here in its plainest
  // form: on the calibration packing (seed 1) the stand-in's tool interface happens to look like
  // a strength gradient, which the field has (15 /m); on any other packing it is what it is, a
  // scaling of the profile, which the base strength already provides. The BIC and the held-out
  // blocks see only the calibration packing and count the tool interface; re-run on the
  // replicate packings it falls behind the base, and the verdict must not name it.
  const SimulateFn clean = surrogate();
  const SimulateFn lucky = [clean](const Scenario& sc, const std::vector<double>& depths, std::atomic<bool>* cancel) {
    if (!sc.effects.tool_interface.enabled || sc.seed >= 1000) return clean(sc, depths, cancel);
    Scenario as_gradient = sc;
    as_gradient.effects.tool_interface.enabled = false;
    as_gradient.effects.strength_gradient.enabled = true;
    as_gradient.effects.strength_gradient.per_m = 50.0 * std::max(0.0, sc.effects.tool_interface.friction - 0.3);
    return clean(as_gradient, depths, cancel);
  };
  const MeasuredProfile field = field_of("strength_gradient", {{"per_m", 15.0}});
  const json spec{{"effects", {"tool_interface"}}, {"confirm", 1}};
  json without_check = spec;
  without_check["confirm_fresh"] = false;
  const json fooled = run_diagnosis(diagnosis_case(without_check), field, RunContext{}, {lucky, {}});
  INFO(fooled.dump(1));
  REQUIRE(fooled["gap_test"]["significant"] == true);
  CHECK(fooled["verdict"]["kind"] == "effect");  // what the check is there to prevent
  CHECK(fooled["candidates"][0]["fresh"].is_null());

  const json report = run_diagnosis(diagnosis_case(spec), field, RunContext{}, {lucky, {}});
  INFO(report.dump(1));
  CHECK(report["spec"]["confirm_fresh"] == true);  // the default
  const json& c = report["candidates"][0];
  CHECK(c["delta_bic"].get<double>() < -6.0);  // ahead on its own packing, as above
  REQUIRE(c["fresh"].is_object());
  CHECK(c["fresh"]["seeds"] == json({1001, 1002, 1003}));
  CHECK(c["fresh"]["delta_bic"].get<double>() > 0.0);
  CHECK(c["fresh"]["stays_ahead"] == false);
  CHECK(c["counts"] == false);
  CHECK(report["verdict"]["kind"] == "none");
}

TEST_CASE("screening on the replicate packings too: a packing's own pattern cancels from every column",
          "[diagnosis][screen]") {
  // Each packing adds its own fixed pattern to the profile (up to 0.05 MPa), whatever the
  // parameters: a column is a difference of profiles on the same packings, so the pattern must
  // cancel whether the columns use the calibration packing alone or the replicates' too, which
  // holds only if the reference is the calibrated profile averaged over the same packings with the
  // same weights. The screening's fits then agree to rounding, and the layer is still named.
  const SimulateFn clean = surrogate();
  const SimulateFn patterned = [clean](const Scenario& sc, const std::vector<double>& depths, std::atomic<bool>* cancel) {
    SimulatedProfile out = clean(sc, depths, cancel);
    for (size_t k = 0; k < out.ci_mpa.size(); ++k) {
      const double own = 0.05 * std::sin(1.3 * static_cast<double>(sc.seed) + 90.0 * depths[k]);
      out.ci_mpa[k] += own;
      if (k < out.trend_mpa.size()) out.trend_mpa[k] += own;
    }
    return out;
  };
  const MeasuredProfile field =
      field_of("compacted_layer", {{"top_depth_m", 0.06}, {"thickness_m", 0.04}, {"factor", 3.0}, {"edge_m", 0.005}});
  const json alone = run_diagnosis(diagnosis_case(), field, RunContext{}, {patterned, {}});
  const json spec{{"screen_on_replicates", true}};
  const json together = run_diagnosis(diagnosis_case(spec), field, RunContext{}, {patterned, {}});
  INFO(together.dump(1));
  CHECK(alone["spec"]["screen_on_replicates"] == false);  // the default
  CHECK(together["spec"]["screen_on_replicates"] == true);
  REQUIRE(alone["candidates"].size() == together["candidates"].size());
  for (size_t c = 0; c < alone["candidates"].size(); ++c) {
    const json& a = alone["candidates"][c]["screen"];
    const json& b = together["candidates"][c]["screen"];
    INFO(alone["candidates"][c]["effect"]);
    CHECK(b["q_linear"].get<double>() == Approx(a["q_linear"].get<double>()).epsilon(1e-6));
    // (A scaling effect that the base strength reproduces exactly has no unique coefficient.)
    if (alone["candidates"][c]["absorbed_by_base"] == false)
      CHECK(b["value"].get<double>() == Approx(a["value"].get<double>()).epsilon(1e-6).margin(1e-9));
    CHECK(b["base_r2"].get<double>() == Approx(a["base_r2"].get<double>()).epsilon(1e-6).margin(1e-9));
  }
  CHECK(together["verdict"]["kind"] == "effect");
  CHECK(together["verdict"]["effect"] == "compacted_layer");
}

TEST_CASE("held-out blocks on the refit's own column agree with the screening's where the effect is linear",
          "[diagnosis][held_out]") {
  // The surrogate's strength gradient adds 20 g z^2 MPa whatever the base parameters: its
  // screening column (a finite difference at the base point) and the refit's secant column (the
  // refitted point less itself with g = 0) are the same shape, scaled by the fitted g. The held-out
  // fits then agree up to their coefficient grids. A secant built with the wrong sign (its
  // coefficient is bounded to [0, 2]) or not with the effect off would not.
  const MeasuredProfile field = field_of("strength_gradient", {{"per_m", 20.0}});
  const json spec{{"effects", {"strength_gradient", "rolling_resistance"}}, {"confirm", 1}};
  json on_refit = spec;
  on_refit["held_out_on_refit"] = true;
  const json tangent = run_diagnosis(diagnosis_case(spec), field, RunContext{}, {surrogate(), {}});
  const json secant = run_diagnosis(diagnosis_case(on_refit), field, RunContext{}, {surrogate(), {}});
  INFO(secant.dump(1));
  CHECK(tangent["spec"]["held_out_on_refit"] == false);  // the default
  CHECK(secant["spec"]["held_out_on_refit"] == true);
  auto confirmed = [](const json& report) {
    for (const json& c : report["candidates"])
      if (c["confirmed"] == true) return c;
    return json();
  };
  const json a = confirmed(tangent), b = confirmed(secant);
  REQUIRE(a.is_object());
  REQUIRE(b.is_object());
  CHECK(a["effect"] == "strength_gradient");
  CHECK(b["effect"] == "strength_gradient");
  CHECK(a["held_out_column"] == "screen");
  CHECK(b["held_out_column"] == "refit");
  CHECK(a["fit_is_base"] == false);
  CHECK(b["params"] == a["params"]);  // the refit itself is the same
  const double cv_base = a["held_out_error_base"].get<double>();
  CHECK(b["held_out_error_base"].get<double>() == cv_base);
  // The effect explains the gap (a 9 MPa gradient at the bottom on a 0.0125 MPa noise): both
  // columns predict the held-out blocks by orders of magnitude better than the base. What is left
  // is the coefficient grids' step (the screening's spans the whole range, the secant's twice the
  // fitted g), so the two errors agree only to within a factor of two.
  CHECK(a["held_out_error"].get<double>() < 1e-3 * cv_base);
  CHECK(b["held_out_error"].get<double>() < 1e-3 * cv_base);
  CHECK(b["held_out_error"].get<double>() < 2.0 * a["held_out_error"].get<double>());
  CHECK(a["held_out_error"].get<double>() < 2.0 * b["held_out_error"].get<double>());
  CHECK(secant["verdict"]["kind"] == "effect");
  CHECK(secant["verdict"]["effect"] == "strength_gradient");
}
