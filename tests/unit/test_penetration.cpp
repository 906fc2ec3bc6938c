// The cone penetration test: penetrometer geometry, contact force, CI, sweep, bad input.
#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <unistd.h>

#include "optimizer/sweep_job.hpp"
#include "test_util.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"
#include "solver/sample.hpp"

using namespace conedem;

namespace {

constexpr double kPi = 3.14159265358979323846;

std::string rejected_field(const Scenario& s) {
  return test::rejected_field_of([&] { validate_penetration(s); });
}

}  // namespace

TEST_CASE("penetrometer geometry: 2 cm^2, 60 degrees gives the Eijkelkamp cone", "[penetration]") {
  const PenetrometerGeometry g = penetrometer_geometry(PenetrationConfig{});
  CHECK(2 * g.base_radius_m == Approx(0.01596).epsilon(1e-3));  // 15.96 mm base diameter
  CHECK(g.cone_height_m == Approx(g.base_radius_m / std::tan(kPi / 6)));
  CHECK(g.shaft_radius_m == Approx(0.005));
}

TEST_CASE("sphere-cone closest point agrees with brute-force sampling of the surface", "[penetration][geometry]") {
  // Reference: the minimum distance to a dense sampling of the cone surface (generator and
  // shoulder, all around the axis).
  const double R = 0.008, r_shaft = 0.005, alpha = kPi / 6;
  const Vec3 apex(0.01, -0.02, 0.05);
  const Wall cone = make_cone("cone", apex, 2 * alpha, R, r_shaft, 0);
  const double h = R / std::tan(alpha);
  std::vector<Vec3> surface;
  const int n_phi = 720, n_t = 300;
  for (int a = 0; a < n_phi; ++a) {
    const double phi = 2 * kPi * a / n_phi;
    const Vec3 er(std::cos(phi), std::sin(phi), 0);
    for (int t = 0; t <= n_t; ++t) {
      const double f = static_cast<double>(t) / n_t;
      surface.push_back(apex + er * (f * R) + Vec3::UnitZ() * (f * h));                    // generator
      surface.push_back(apex + er * (r_shaft + f * (R - r_shaft)) + Vec3::UnitZ() * h);    // shoulder
    }
  }
  Rng rng(5);
  int checked = 0;
  for (int q = 0; q < 40; ++q) {
    const Vec3 x = apex + Vec3(rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(-0.01, 0.013));
    double gap;
    Vec3 n, cp;
    const bool ok = wall_geometry(cone, x, gap, n, cp);
    const Vec3 d = x - apex;
    const double rho = std::hypot(d.x(), d.y());
    const bool inside = d.z() >= 0 && d.z() <= h && rho < d.z() * std::tan(alpha);
    if (!ok || inside) continue;  // points over the shaft or inside the solid are not sampled here
    double best = 1e9;
    for (const auto& s : surface) best = std::min(best, (x - s).norm());
    CHECK(gap == Approx(best).margin(2e-5));          // sampling resolution ~ 2 pi R / 720, R / 300
    CHECK((cp - x).norm() == Approx(gap).margin(1e-12));
    CHECK((x - n * gap - cp).norm() < 1e-9);          // the normal points from the surface to the centre
    ++checked;
  }
  CHECK(checked > 20);
}

TEST_CASE("a cone pressed onto one fixed sphere gives the analytic force along the face normal", "[penetration][analytic]") {
  // Reference: linear contact with overlap delta = r - d_perp, where d_perp = |rho cos(a) - z sin(a)|
  // is the distance of the centre to the generator line, force kn delta along the face normal
  // (cos a, -sin a) in the meridian plane; axial component kn delta sin(a). CI = F_z / A.
  World w = test::gravity_free_world(0.0, 1e-6);
  w.add_material({"soil", 2e6, 2e6, 0.5, 0.0});
  w.add_material({"container", 2e6, 2e6, 0.5, 0.0});
  w.add_material({"tool", 2e6, 2e6, 0.0, 0.0});  // frictionless: the force is purely normal
  const double r = 0.003, alpha = kPi / 6, area = 2e-4;
  const PenetrometerGeometry g = penetrometer_geometry(PenetrationConfig{});
  const Vec3 apex0(0, 0, 0.002);
  // Just clear of the face: the descending cone closes a 0.2 um gap, then loads the sphere.
  const double rho0 = 0.006;
  w.add_particle(Vec3(rho0, 0.0, apex0.z() + (rho0 * std::cos(alpha) - r - 2e-7) / std::sin(alpha)), r, 2650, 0);
  w.motion[0] = kKinematic;
  const int cone = w.add_wall(make_cone("cone", apex0, 2 * alpha, g.base_radius_m, g.shaft_radius_m, 2));
  w.walls[cone].velocity = Vec3(0, 0, -0.01);
  const double kn = 1e6;  // series of 2e6 and 2e6
  int compared = 0;
  for (int s = 0; s < 1500; ++s) {
    const Vec3 apex = w.walls[cone].origin;  // position at the force evaluation of this step
    w.step();
    const Vec3 d = w.p.pos[0] - apex;
    const double rho = std::hypot(d.x(), d.y());
    const double t = (rho * std::sin(alpha) + d.z() * std::cos(alpha));  // along the generator
    if (t <= 0 || t >= g.base_radius_m / std::sin(alpha)) continue;     // on the face only
    const double d_perp = std::abs(rho * std::cos(alpha) - d.z() * std::sin(alpha));
    const double delta = r - d_perp;
    const Vec3 f_on_cone = w.walls[cone].force;
    if (delta <= 0) {
      CHECK(f_on_cone.norm() == 0.0);
      continue;
    }
    const Vec3 normal(std::cos(alpha), 0, -std::sin(alpha));  // meridian plane y = 0, towards the sphere
    const Vec3 expected = -kn * delta * normal;
    CHECK((f_on_cone - expected).norm() < 1e-9 * (1 + expected.norm()));
    CHECK(f_on_cone.z() == Approx(kn * delta * std::sin(alpha)));
    const double ci_mpa = f_on_cone.z() / area / 1e6;
    CHECK(ci_mpa == Approx(kn * delta * 0.5 / area / 1e6));
    CHECK(w.walls[cone].n_contacts == 1);
    ++compared;
  }
  CHECK(compared > 100);
}

TEST_CASE("penetration rejects bad input naming the key", "[penetration][config]") {
  Scenario s;
  CHECK(rejected_field(s) == "(accepted)");
  s.penetration.projected_area_m2 = 0.02;  // 16 cm wide cone in a 12 cm box
  CHECK(rejected_field(s) == "penetration.projected_area_m2");
  s = Scenario{};
  s.penetration.depth_m = 0.3;
  CHECK(rejected_field(s) == "penetration.depth_m");
  CHECK_THROWS_WITH(scenario_from_json(json::parse(R"({"penetration": {"velocity_m_s": 0}})")),
                    Catch::Contains("penetration.velocity_m_s"));
  CHECK_THROWS_WITH(scenario_from_json(json::parse(R"({"penetration": {"velocity_m_s": -0.1}})")),
                    Catch::Contains("penetration.velocity_m_s"));
}

TEST_CASE("binning and trend: bins average the samples, the trend is the OLS line", "[penetration]") {
  std::vector<PenetrationSample> raw;
  for (int k = 0; k <= 100; ++k) {
    PenetrationSample s;
    s.depth_m = 0.001 * k;
    s.ci_mpa = 0.5 + 10.0 * s.depth_m + ((k % 2) ? 0.1 : -0.1);  // line plus alternating noise
    raw.push_back(s);
  }
  const BinnedProfile b = bin_profile(raw, comparison_depths(0.01, 0.1), 0.01, 1);
  REQUIRE(b.depth_m.size() == 10);
  CHECK(b.trend_coeffs[1] == Approx(10.0).epsilon(1e-2));
  CHECK(b.trend_coeffs[0] == Approx(0.5).margin(0.01));
  CHECK(b.trend_mpa[4] == Approx(1.0).margin(0.01));
  CHECK(b.n_samples[0] == 11);  // depths 0.005..0.015 inclusive
}

TEST_CASE("a sweep of two tiny models writes both rows", "[penetration][sweep]") {
  namespace fs = std::filesystem;
  Scenario s;
  s.seed = 3;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.003;
  s.penetration.depth_m = 0.015;
  s.penetration.velocity_m_s = 0.3;
  s.penetration.comparison_step_m = 0.005;
  s.settle.ratio_target = 1e-2;
  s.output.vtu = false;
  s.sweep.shapes = {"box", "cylinder"};
  s.sweep.area_ratios = {12.5};
  s.sweep.heights_m = {0.045};
  const std::string dir = (fs::temp_directory_path() / ("conedem_sweep_" + std::to_string(::getpid()))).string();
  fs::remove_all(dir);
  RunContext ctx;
  ctx.out_dir = dir;
  const json summary = sweep_job(s, std::nullopt, ctx, dir + "/cache");
  REQUIRE(summary["models"].size() == 2);
  const std::string csv = read_text_file(dir + "/sweep.csv");
  size_t lines = 0;
  for (char c : csv) lines += c == '\n';
  CHECK(lines == 3);  // header + two models
  CHECK(csv.find("\nbox,") != std::string::npos);
  CHECK(csv.find("\ncylinder,") != std::string::npos);
  for (const auto& m : summary["models"]) {
    CHECK(m["n_particles"].get<int>() > 50);
    CHECK(m["area_ratio"].get<double>() == Approx(12.5));
  }
  // Equal area: the cylinder's diameter gives the box's section.
  const auto models = sweep_models(s);
  CHECK(models[1].scenario.container.section_area_m2() == Approx(models[0].scenario.container.section_area_m2()));
  fs::remove_all(dir);
}

TEST_CASE("sweep rejects a model that cannot hold the penetration, naming the sweep key", "[penetration][sweep][config]") {
  Scenario s;
  s.sweep.heights_m = {0.2, 0.12};
  CHECK_THROWS_WITH(sweep_models(s), Catch::Contains("sweep.heights_m[1]"));
  s = Scenario{};
  s.sweep.area_ratios = {2.0};
  CHECK_THROWS_WITH(sweep_models(s), Catch::Contains("sweep.area_ratios[0]"));
}

TEST_CASE("a push interrupted after a checkpoint and resumed repeats the straight push bit for bit",
          "[penetration][checkpoint]") {
  namespace fs = std::filesystem;
  Scenario s;
  s.seed = 4;
  s.threads = 2;  // the partitions' bounds travel with the checkpoint
  s.container.side_m = 0.05;
  s.container.height_m = 0.05;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.0035;
  s.settle.ratio_target = 1e-2;
  s.penetration.depth_m = 0.02;
  s.penetration.velocity_m_s = 0.3;
  s.penetration.comparison_step_m = 0.005;
  s.output.vtu = true;
  s.output.vtu_frames = 4;
  const std::string dir = (fs::temp_directory_path() / ("conedem_push_ckpt_" + std::to_string(::getpid()))).string();
  fs::remove_all(dir);
  const std::string cache = dir + "/cache";

  RunContext straight_ctx;
  straight_ctx.out_dir = dir + "/straight";
  const PenetrationOutcome straight = run_penetration(s, straight_ctx, {}, cache);
  REQUIRE(straight.run.samples.size() > 20);

  // The same push, checkpointed every 4 mm and cancelled once the second checkpoint is written.
  std::atomic<bool> cancel{false};
  int written = 0;
  RunContext ctx;
  ctx.out_dir = dir + "/split";
  ctx.cancel = &cancel;
  ctx.progress = [&](const Progress& p) {
    if (p.message.rfind("checkpoint", 0) == 0 && ++written == 2) cancel = true;
  };
  PushCheckpointing ck{dir + "/split/push.ckpt", 0.004, false};
  CHECK_THROWS_AS(run_penetration(s, ctx, {}, cache, ck), Cancelled);
  REQUIRE(written == 2);
  World stored;
  const json doc = read_push_checkpoint(ck.path, stored);
  const PushState at = push_state_from_json(doc["state"]);
  CHECK(at.samples.size() < straight.run.samples.size());
  CHECK(stored.walls[at.cone_wall].name == "cone");

  // A different config is refused naming the field; the checkpoint stays as it was.
  const auto size_before = fs::file_size(ck.path);
  Scenario other = s;
  other.penetration.velocity_m_s = 0.2;
  ck.resume = true;
  ctx.cancel = nullptr;
  ctx.progress = {};
  CHECK_THROWS_WITH(run_penetration(other, ctx, {}, cache, ck), Catch::StartsWith("penetration.velocity_m_s"));
  CHECK(fs::file_size(ck.path) == size_before);

  const PenetrationOutcome resumed = run_penetration(s, ctx, {}, cache, ck);
  REQUIRE(resumed.run.samples.size() == straight.run.samples.size());
  for (size_t k = 0; k < straight.run.samples.size(); ++k) {
    CHECK(resumed.run.samples[k].depth_m == straight.run.samples[k].depth_m);
    CHECK(resumed.run.samples[k].cone_force_n == straight.run.samples[k].cone_force_n);
    CHECK(resumed.run.samples[k].shaft_force_n == straight.run.samples[k].shaft_force_n);
    CHECK(resumed.run.samples[k].n_tip_contacts == straight.run.samples[k].n_tip_contacts);
  }
  CHECK(resumed.run.steps == straight.run.steps);
  CHECK(resumed.run.bonds_end.intact == straight.run.bonds_end.intact);
  CHECK(resumed.summary["push_segments"] == 2);
  CHECK(resumed.summary["n_particles"] == straight.summary["n_particles"]);
  CHECK(resumed.summary["n_bonds"] == straight.summary["n_bonds"]);
  // The files: the same raw profile and the same frames, the ParaView index continued.
  for (const char* f : {"profile.csv", "particles.pvd", "penetrometer.pvd", "particles_00004.vtu", "bonds.vtu"})
    CHECK(read_text_file(dir + "/straight/" + f) == read_text_file(dir + "/split/" + f));

  // Not a checkpoint: a clear error naming the file.
  write_text_file(dir + "/bad.ckpt", "not a checkpoint");
  ck.path = dir + "/bad.ckpt";
  CHECK_THROWS_WITH(run_penetration(s, ctx, {}, cache, ck), Catch::Contains("bad.ckpt"));
  fs::remove_all(dir);
}
