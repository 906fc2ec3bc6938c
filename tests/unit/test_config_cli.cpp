// Scenario validation and the command-line interface: bad input is rejected with the key named,
// a non-zero exit code, and nothing written.
#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <unistd.h>
#include <sys/wait.h>

#include "test_util.hpp"
#include "solver/output.hpp"
#include "solver/scenario.hpp"

using namespace conedem;
namespace fs = std::filesystem;

namespace {

std::string rejected_field(const json& j) {
  return test::rejected_field_of([&] { scenario_from_json(j); });
}

std::string temp_dir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() / ("conedem_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

using test::run_cli;

}  // namespace

TEST_CASE("defaults round-trip: the resolved config parses back to itself", "[config]") {
  const json d = scenario_to_json(Scenario{});
  const Scenario s = scenario_from_json(d);
  CHECK(scenario_to_json(s) == d);
  CHECK(d["container"]["shape"] == "box");
  CHECK(d["solver"]["local_damping"] == 0.7);
}

TEST_CASE("missing keys take their defaults", "[config]") {
  const Scenario s = scenario_from_json(json::parse(R"({"container": {"side_m": 0.08}})"));
  CHECK(s.container.side_m == 0.08);
  CHECK(s.container.height_m == Scenario{}.container.height_m);
  CHECK(s.particles.density_kg_m3 == Scenario{}.particles.density_kg_m3);
}

TEST_CASE("bad scenario values are rejected with the key named", "[config]") {
  CHECK(rejected_field(json::parse(R"({"contianer": {}})")) == "contianer");
  CHECK(rejected_field(json::parse(R"({"container": {"sid_m": 0.1}})")) == "container.sid_m");
  CHECK(rejected_field(json::parse(R"({"container": {"side_m": "wide"}})")) == "container.side_m");
  CHECK(rejected_field(json::parse(R"({"container": {"shape": "sphere"}})")) == "container.shape");
  CHECK(rejected_field(json::parse(R"({"particles": {"radius_min_m": -0.001}})")) == "particles.radius_min_m");
  CHECK(rejected_field(json::parse(R"({"particles": {"density_kg_m3": 0}})")) == "particles.density_kg_m3");
  CHECK(rejected_field(json::parse(R"({"particles": {"friction": -0.1}})")) == "particles.friction");
  CHECK(rejected_field(json::parse(R"({"particles": {"radius_min_m": 0.004, "radius_max_m": 0.003}})")) ==
        "particles.radius_max_m");
  CHECK(rejected_field(json::parse(R"({"container": {"side_m": 0.01}})")) == "container.side_m");
  CHECK(rejected_field(json::parse(R"({"container": {"shape": "cylinder", "diameter_m": 0.01}})")) ==
        "container.diameter_m");
  CHECK(rejected_field(json::parse(R"({"threads": 1.5})")) == "threads");
  CHECK(rejected_field(json::parse(R"({"solver": {"local_damping": 1.0}})")) == "solver.local_damping");
  CHECK(rejected_field(json::parse(R"([1, 2])")) == "(root)");
  json nan_config;
  nan_config["particles"]["kn_n_m"] = std::numeric_limits<double>::quiet_NaN();
  CHECK(rejected_field(nan_config) == "particles.kn_n_m");
}

TEST_CASE("conedem defaults prints a config that the settle command accepts", "[cli]") {
  const std::string dir = temp_dir("defaults");
  REQUIRE(run_cli("defaults", dir + "/defaults.json") == 0);
  const json d = json::parse(read_text_file(dir + "/defaults.json"));
  CHECK(d.contains("seed"));
  CHECK(d["container"].contains("side_m"));
  CHECK(d["particles"].contains("radius_min_m"));
  CHECK(scenario_to_json(scenario_from_json(d)) == d);
}

TEST_CASE("conedem settle rejects a bad config with the key, exit code 2, nothing written", "[cli]") {
  const std::string dir = temp_dir("badcfg");
  write_text_file(dir + "/bad.json", R"({"particles": {"density_kg_m3": -5}})");
  const std::string out = dir + "/out";
  CHECK(run_cli("settle --config " + dir + "/bad.json --out " + out, dir + "/log.txt") == 2);
  CHECK(read_text_file(dir + "/log.txt").find("particles.density_kg_m3") != std::string::npos);
  CHECK_FALSE(fs::exists(out));
  write_text_file(dir + "/broken.json", R"({"particles": {)");
  CHECK(run_cli("settle --config " + dir + "/broken.json --out " + out, dir + "/log2.txt") == 2);
  CHECK(read_text_file(dir + "/log2.txt").find("malformed JSON") != std::string::npos);
  CHECK_FALSE(fs::exists(out));
  CHECK(run_cli("settle --bogus 1", dir + "/log3.txt") == 2);
  CHECK(run_cli("frobnicate", dir + "/log4.txt") == 2);
}

TEST_CASE("conedem penetrate refuses bad checkpoint options with the flag, exit code 2, nothing overwritten", "[cli][checkpoint]") {
  const std::string dir = temp_dir("pushckpt");
  const std::string out = dir + "/out";
  CHECK(run_cli("penetrate --out " + out + " --checkpoint-every-m 0", dir + "/log1.txt") == 2);
  CHECK(read_text_file(dir + "/log1.txt").find("--checkpoint-every-m") != std::string::npos);
  CHECK(run_cli("penetrate --out " + out + " --checkpoint-every-m 5", dir + "/log2.txt") == 2);  // deeper than the push
  CHECK(read_text_file(dir + "/log2.txt").find("--checkpoint-every-m") != std::string::npos);
  CHECK(run_cli("penetrate --out " + out + " --resume", dir + "/log3.txt") == 2);
  CHECK(read_text_file(dir + "/log3.txt").find("--resume") != std::string::npos);
  CHECK_FALSE(fs::exists(out));
  // A folder holding an interrupted push is not started over.
  fs::create_directories(out);
  write_text_file(out + "/push.ckpt", "kept");
  CHECK(run_cli("penetrate --out " + out + " --checkpoint-every-m 0.01", dir + "/log4.txt") == 2);
  CHECK(read_text_file(dir + "/log4.txt").find("--resume") != std::string::npos);
  CHECK(read_text_file(out + "/push.ckpt") == "kept");
}

TEST_CASE("every subcommand answers --help", "[cli]") {
  const std::string dir = temp_dir("help");
  for (const char* c : {"defaults", "settle", "bench"}) {
    INFO(c);
    CHECK(run_cli(std::string(c) + " --help", dir + "/h.txt") == 0);
    CHECK(read_text_file(dir + "/h.txt").find("usage: conedem") != std::string::npos);
  }
}

TEST_CASE("conedem settle writes the summary, checkpoint and ParaView series of a small sample", "[cli][settle]") {
  const std::string dir = temp_dir("settle");
  write_text_file(dir + "/small.json", R"({
    "seed": 4,
    "container": {"side_m": 0.03, "height_m": 0.03},
    "particles": {"radius_min_m": 0.0025, "radius_max_m": 0.003},
    "settle": {"ratio_target": 0.01}
  })");
  const std::string out = dir + "/out";
  REQUIRE(run_cli("settle --config " + dir + "/small.json --out " + out + " --quiet", dir + "/log.txt") == 0);
  const json summary = json::parse(read_text_file(out + "/summary.json"));
  for (const char* key : {"n_particles", "porosity", "mean_coordination", "max_overlap_ratio", "steps", "dt_s", "wall_s"})
    CHECK(summary.contains(key));
  CHECK(summary["n_particles"].get<int>() > 50);
  const double porosity = summary["porosity"].get<double>();
  CHECK(porosity > 0.3);  // spheres cannot pack denser than ~0.26 porosity
  CHECK(porosity < 0.6);
  CHECK(summary["max_overlap_ratio"].get<double>() < 0.05);
  CHECK(summary["mean_coordination"].get<double>() > 2.0);
  CHECK(fs::exists(out + "/sample.ckpt"));
  const std::string pvd = read_text_file(out + "/settle.pvd");
  CHECK(pvd.find("settle_00000.vtu") != std::string::npos);
  const std::string csv = read_text_file(out + "/settle.csv");
  CHECK(csv.rfind("step,time_s,unbalanced_ratio", 0) == 0);
  // A second run into the same folder is refused rather than overwriting the first.
  CHECK(run_cli("settle --config " + dir + "/small.json --out " + out + " --quiet", dir + "/log2.txt") == 2);
}

TEST_CASE("conedem bench penetrate times a part of the push on a bonded model", "[cli][bench]") {
  const std::string dir = temp_dir("bench_penetrate");
  write_text_file(dir + "/small.json", R"({
    "seed": 4,
    "container": {"side_m": 0.035, "height_m": 0.04},
    "particles": {"radius_min_m": 0.0025, "radius_max_m": 0.003},
    "settle": {"ratio_target": 0.01},
    "penetration": {"depth_m": 0.02}
  })");
  const std::string cmd = "bench penetrate --config " + dir + "/small.json --steps 40 --fast --json --cache " + dir + "/cache";
  REQUIRE(run_cli(cmd, dir + "/first.txt") == 0);
  REQUIRE(run_cli(cmd, dir + "/second.txt") == 0);
  const json first = json::parse(read_text_file(dir + "/first.txt"));
  const json b = json::parse(read_text_file(dir + "/second.txt"));
  CHECK_FALSE(first["sample_from_cache"].get<bool>());
  CHECK(b["sample_from_cache"].get<bool>());
  // The same sample either way: the timed steps repeat bit for bit.
  CHECK(b["n"] == first["n"]);
  CHECK(b["bonds_intact_end"] == first["bonds_intact_end"]);
  CHECK(b["n_bonds"].get<int>() > 0);
  CHECK(b["steps"].get<long long>() == 40);
  const double n = b["n"].get<double>(), wall = b["wall_s"].get<double>(), dt = b["dt_s"].get<double>();
  CHECK(n > 50);
  CHECK(b["velocity_m_s"].get<double>() == Approx(0.03));
  CHECK(b["particle_steps_per_s"].get<double>() == Approx(n * 40 / wall).epsilon(1e-9));
  // The whole push is depth / (v dt) steps; the projection scales the measured time to it.
  const double full = 0.02 / (0.03 * dt);
  CHECK(b["steps_full_push"].get<double>() == Approx(full).epsilon(1e-9));
  CHECK(b["projected_full_push_wall_s"].get<double>() == Approx(full * wall / 40).epsilon(1e-6));
  // The cone moved 40 steps at v, not to the target depth.
  CHECK(b["depth_reached_m"].get<double>() <= 40 * 0.03 * dt * (1 + 1e-9));
  CHECK(b["peak_rss_mb"].get<double>() > 0);
  CHECK(run_cli("bench penetrate --steps -1", dir + "/bad.txt") == 2);
  CHECK(read_text_file(dir + "/bad.txt").find("--steps") != std::string::npos);
  // The touch test can be forced; an unknown form is refused naming the flag.
  REQUIRE(run_cli("bench settle --n 200 --steps 5 --json --touch-test branch", dir + "/branch.txt") == 0);
  CHECK(json::parse(read_text_file(dir + "/branch.txt"))["touch_branch_fraction"].get<double>() == 1.0);
  CHECK(json::parse(read_text_file(dir + "/branch.txt"))["thread_busy_s"].empty());  // one thread
  // Two threads on a lattice large enough for the parallel sweep: each thread's busy time is
  // positive and no more than the loop's wall time.
  REQUIRE(run_cli("bench settle --n 2000 --steps 20 --threads 2 --json", dir + "/two.txt") == 0);
  const json two = json::parse(read_text_file(dir + "/two.txt"));
  REQUIRE(two["thread_busy_s"].size() == 2);
  for (const auto& busy : two["thread_busy_s"]) {
    CHECK(busy.get<double>() > 0.0);
    CHECK(busy.get<double>() <= two["wall_s"].get<double>());
  }
  CHECK(run_cli("bench settle --n 200 --steps 5 --touch-test fast", dir + "/bad_touch.txt") == 2);
  CHECK(read_text_file(dir + "/bad_touch.txt").find("--touch-test") != std::string::npos);
  // The bonded pairs' contacts in either form (the default is fused); an unknown form, or the flag
  // on a problem without bonds, is refused naming the flag.
  CHECK(b["bonded_contacts"] == "fused");
  REQUIRE(run_cli(cmd + " --bonded-contacts separate", dir + "/separate.txt") == 0);
  const json separate = json::parse(read_text_file(dir + "/separate.txt"));
  CHECK(separate["bonded_contacts"] == "separate");
  CHECK(separate["n"] == b["n"]);
  CHECK(separate["steps"].get<long long>() == 40);
  CHECK(run_cli(cmd + " --bonded-contacts sometimes", dir + "/bad_bonded.txt") == 2);
  CHECK(read_text_file(dir + "/bad_bonded.txt").find("--bonded-contacts") != std::string::npos);
  CHECK(run_cli("bench settle --n 200 --steps 5 --bonded-contacts fused", dir + "/bad_bonded2.txt") == 2);
  CHECK(read_text_file(dir + "/bad_bonded2.txt").find("--bonded-contacts") != std::string::npos);
}
