// Synthetic field data (optimizer/synth.hpp, `conedem synth`): the probe statistics against
// the noise model they are drawn from, effect settings validated like any scenario key, and the
// command's output readable by the profile parser.
#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "optimizer/measured_profile.hpp"
#include "optimizer/synth.hpp"
#include "solver/output.hpp"
#include "test_util.hpp"

using namespace conedem;
namespace fs = std::filesystem;

namespace {

using test::run_cli;

std::string rejected_field(const std::string& effect, const std::vector<std::pair<std::string, double>>& settings) {
  return test::rejected_field_of([&] { with_effect(Scenario{}, effect, settings); });
}

}  // namespace

TEST_CASE("synthetic probes: mean, sd and depth correlation of the AR(1) noise model", "[synth]") {
  // Reference: e_k(z) stationary Gaussian with sd s and corr(e(z1), e(z2)) = exp(-|dz| / L)
  // between neighbours; the profile is far above zero, so the clipping never acts.
  const std::vector<double> depth = {0.01, 0.02, 0.03, 0.04};
  const std::vector<double> sim = {3.0, 3.5, 4.0, 4.5};
  ProbeNoise noise;
  noise.probes = 20000;
  noise.sd_mpa = 0.2;
  noise.correlation_m = 0.02;
  noise.seed = 11;
  const MeasuredProfile m = synthesize_probes(depth, sim, noise);
  REQUIRE(m.size() == 4);
  for (size_t k = 0; k < 4; ++k) {
    CHECK(m.n[k] == 20000);
    CHECK(m.ci_mpa[k] == Approx(sim[k]).margin(4 * 0.2 / std::sqrt(20000.0)));
    CHECK(m.sd_mpa[k] == Approx(0.2).epsilon(0.03));
  }
  // The same seed gives the same field, another seed another one.
  CHECK(synthesize_probes(depth, sim, noise).ci_mpa == m.ci_mpa);
  noise.seed = 12;
  CHECK(synthesize_probes(depth, sim, noise).ci_mpa != m.ci_mpa);
  // Two probes' worth of the correlation: the sd of the difference of neighbouring depths is
  // s sqrt(2 (1 - rho)); with one probe per "field" we read it off many two-depth fields.
  noise.probes = 2;
  double sum = 0.0, sum2 = 0.0;
  const int fields = 4000;
  for (int f = 0; f < fields; ++f) {
    noise.seed = 100 + f;
    const MeasuredProfile two = synthesize_probes({0.01, 0.03}, {3.0, 3.0}, noise);
    const double d = two.ci_mpa[1] - two.ci_mpa[0];  // mean of two probes each
    sum += d;
    sum2 += d * d;
  }
  const double var = sum2 / fields - (sum / fields) * (sum / fields);
  const double rho = std::exp(-0.02 / 0.02);
  CHECK(var == Approx(0.2 * 0.2 * 2 * (1 - rho) / 2).epsilon(0.1));  // the mean of 2 halves it
  // The probes' correlation as a diagnosis reads it from an export: exp(-dz / L) between
  // neighbours, estimated from 400 probes over 40 depths (sd of the estimate about 0.01).
  std::vector<double> many_depths, flat;
  for (int k = 1; k <= 40; ++k) {
    many_depths.push_back(0.01 * k);
    flat.push_back(5.0);
  }
  noise.probes = 400;
  noise.correlation_m = 0.03;
  noise.seed = 21;
  const MeasuredProfile series = synthesize_probes(many_depths, flat, noise);
  CHECK(series.metadata["probe_lag1_correlation"].get<double>() == Approx(std::exp(-0.01 / 0.03)).margin(0.03));
  CHECK(series.metadata["probe_lag_m"].get<double>() == Approx(0.01));
  // A spread growing with the cone index: sd = sqrt(sd_mpa^2 + (cv sim)^2) at each depth.
  noise.probes = 20000;
  noise.cv = 0.2;
  noise.seed = 31;
  const std::vector<double> deep = {10.0, 20.0};
  const MeasuredProfile cv_field = synthesize_probes({0.01, 0.02}, deep, noise);
  for (size_t k = 0; k < 2; ++k) {
    CHECK(cv_field.ci_mpa[k] == Approx(deep[k]).margin(0.02 * deep[k]));
    CHECK(cv_field.sd_mpa[k] == Approx(std::sqrt(0.2 * 0.2 + 0.04 * deep[k] * deep[k])).epsilon(0.03));
  }
  noise.cv = -0.1;
  CHECK_THROWS_AS(synthesize_probes(depth, sim, noise), std::invalid_argument);
  noise.cv = 0.0;
  // Bad noise settings.
  noise.probes = 1;
  CHECK_THROWS_AS(synthesize_probes(depth, sim, noise), std::invalid_argument);
}

TEST_CASE("synthetic probes are clipped at zero like a penetrologger's readings", "[synth]") {
  ProbeNoise noise;
  noise.probes = 500;
  noise.sd_mpa = 1.0;
  const MeasuredProfile m = synthesize_probes({0.01}, {0.0}, noise);
  // Half the readings are clipped to 0: the mean of max(0, N(0, 1)) is 1 / sqrt(2 pi).
  CHECK(m.ci_mpa[0] == Approx(1.0 / std::sqrt(2.0 * M_PI)).margin(0.08));
}

TEST_CASE("effect settings are validated like scenario keys, naming the field", "[synth][config]") {
  CHECK(rejected_field("warp_drive", {}) == "effect");
  CHECK(rejected_field("compacted_layer", {{"factor", 7.0}}) == "effects.compacted_layer.factor");
  CHECK(rejected_field("compacted_layer", {{"colour", 1.0}}) == "effects.compacted_layer.colour");
  CHECK(rejected_field("none", {{"factor", 2.0}}) == "set");
  const Scenario s = with_effect(Scenario{}, "compacted_layer", {{"factor", 2.0}, {"top_depth_m", 0.06}});
  CHECK(s.effects.enabled() == std::vector<std::string>{"compacted_layer"});
  CHECK(s.effects.compacted_layer.factor == 2.0);
  CHECK(s.effects.compacted_layer.top_depth_m == 0.06);
  CHECK(with_effect(s, "none", {}).effects.enabled().empty());
}

TEST_CASE("conedem synth: --list-effects, a synthetic profile the parser reads, bad input exits 2", "[synth][cli]") {
  const fs::path dir = fs::temp_directory_path() / ("conedem_synth_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string d = dir.string();
  REQUIRE(run_cli("synth --list-effects", d + "/effects.json") == 0);
  const json effects = json::parse(read_text_file(d + "/effects.json"));
  REQUIRE(effects.size() == effect_catalogue().size());
  CHECK(effects[1]["name"] == "compacted_layer");
  CHECK(effects[1]["parameters"][0]["unit"] == "m");

  write_text_file(d + "/tiny.json", R"({"container": {"side_m": 0.05, "height_m": 0.05},
    "particles": {"radius_min_m": 0.0025, "radius_max_m": 0.003}, "settle": {"ratio_target": 0.01},
    "penetration": {"velocity_m_s": 0.3, "depth_m": 0.02, "comparison_step_m": 0.005}, "output": {"vtu": false}})");
  CHECK(run_cli("synth --config " + d + "/tiny.json --effect compacted_layer --set factor=9 --seed 5 --out " + d +
                    "/x.csv",
                d + "/bad.txt") == 2);
  CHECK(read_text_file(d + "/bad.txt").find("effects.compacted_layer.factor") != std::string::npos);
  CHECK_FALSE(fs::exists(d + "/x.csv"));
  REQUIRE(run_cli("synth --config " + d + "/tiny.json --effect compacted_layer --set factor=3 top_depth_m=0.01 "
                  "thickness_m=0.01 --seed 5 --probes 8 --probe-sd-mpa 0.05 --quiet --out " + d + "/field.csv",
                  d + "/log.txt") == 0);
  const MeasuredProfile field = load_profile_file(d + "/field.csv", std::nullopt);
  REQUIRE(field.size() == 4);
  CHECK(field.depth_m[0] == Approx(0.005));
  for (size_t k = 0; k < field.size(); ++k) {
    CHECK(field.n[k] == 8);
    CHECK(field.sd_mpa[k] >= 0.0);
  }
  CHECK(read_text_file(d + "/field.csv").find("compacted_layer") != std::string::npos);
  fs::remove_all(dir);
}
