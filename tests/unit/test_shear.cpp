// The virtual direct shear test: servo accuracy, the peak rule, the Mohr-Coulomb fit, bad input.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>

#include "test_util.hpp"
#include "solver/analysis.hpp"
#include "solver/shear.hpp"

using namespace conedem;

namespace {

std::string rejected_field(const Scenario& s) {
  return test::rejected_field_of([&] { validate_shear(s); });
}

}  // namespace

TEST_CASE("line fit recovers an exact line and reports R^2", "[analysis]") {
  const LineFit f = fit_line({480, 615, 750, 885}, {100 + 0.8 * 480, 100 + 0.8 * 615, 100 + 0.8 * 750, 100 + 0.8 * 885});
  CHECK(f.intercept == Approx(100.0));
  CHECK(f.slope == Approx(0.8));
  CHECK(f.r2 == Approx(1.0));
  const LineFit g = fit_line({0, 1, 2, 3}, {0, 1, 0, 1});
  CHECK(g.r2 < 0.5);
}

TEST_CASE("direct shear rejects bad input naming the key", "[shear][config]") {
  Scenario s;
  CHECK(rejected_field(s) == "(accepted)");
  s.shear.box_side_m = 0.02;
  CHECK(rejected_field(s) == "shear.box_side_m");
  s = Scenario{};
  s.shear.normal_loads_n = {480, -5};
  CHECK(rejected_field(s) == "shear.normal_loads_n[1]");
  s = Scenario{};
  s.shear.shear_distance_m = 0.05;
  CHECK(rejected_field(s) == "shear.shear_distance_m");
  s = Scenario{};
  s.shear.layer = 5;
  CHECK(rejected_field(s) == "shear.layer");
  CHECK_THROWS_AS(scenario_from_json(json::parse(R"({"shear": {"normal_loads_n": [480, 0]}})")), ConfigError);
}

TEST_CASE("a small direct shear run: servo holds the load, peaks and fit are consistent", "[shear]") {
  Scenario s;
  s.seed = 2;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.003;
  s.shear.box_side_m = 0.032;
  s.shear.box_height_m = 0.026;
  s.shear.normal_loads_n = {100.0, 250.0};
  s.shear.shear_distance_m = 0.002;
  s.shear.shear_velocity_m_s = 0.05;
  s.shear.max_consolidation_steps = 60000;
  s.settle.ratio_target = 1e-2;
  const json r = run_shear(s, RunContext{});
  REQUIRE(r["peaks"].size() == 2);
  std::vector<double> normals, peaks, normal_errors;
  for (const auto& p : r["peaks"]) {
    CHECK(p["peak_shear_n"].get<double>() > 0.0);
    CHECK(p["peak_shear_n"].get<double>() <= p["max_shear_n"].get<double>());
    normals.push_back(p["normal_n"].get<double>());
    peaks.push_back(p["peak_shear_n"].get<double>());
    normal_errors.push_back(p["normal_mean_error"].get<double>());
  }
  // Two points: the Mohr-Coulomb line passes through both (by hand: slope and intercept).
  const double slope = (peaks[1] - peaks[0]) / (normals[1] - normals[0]);
  const double intercept = peaks[0] - slope * normals[0];
  const double area = 0.032 * 0.032;
  CHECK(r["friction_deg"].get<double>() == Approx(std::atan(slope) * 180 / M_PI));
  CHECK(r["cohesion_kpa"].get<double>() == Approx(intercept / area / 1000).margin(1e-9));
  CHECK(r["r2"].get<double>() == Approx(1.0));
  CHECK(r["n_bonds"].get<int>() > 0);
  // More normal load, more shear resistance.
  CHECK(peaks[1] > peaks[0]);

  // The servo holds the mean normal force while shearing. On a specimen of about 200 particles
  // one packing's mean error is itself a draw with a long tail: over seeds 2-11 and both loads
  // most draws are 0.0-0.03, but a dilating packing can outrun the servo's velocity cap and give
  // 0.07-0.15 (seeds 6 and 10 of one build, seed 2 of a build that differs from it only by
  // rounding; docs/direct-shear.md). So the bound is on the median over four packings and both loads,
  // with a loose cap on every draw: a servo that lost the load would miss both by far (a mean
  // error near 1).
  for (const long long seed : {3LL, 4LL, 5LL}) {
    s.seed = seed;
    const json other = run_shear(s, RunContext{});
    for (const auto& p : other["peaks"]) normal_errors.push_back(p["normal_mean_error"].get<double>());
  }
  REQUIRE(normal_errors.size() == 8);
  for (double e : normal_errors) CHECK(e < 0.3);
  std::sort(normal_errors.begin(), normal_errors.end());
  const double median_error = 0.5 * (normal_errors[3] + normal_errors[4]);
  CHECK(median_error < 0.02);
}
