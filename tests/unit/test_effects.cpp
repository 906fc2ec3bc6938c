// The candidate effects of solver/effects.hpp: closed forms for each part (the rolling torque
// on a pressed pair, the adhesion in a wall contact's slip limit, the depth factor of the bond
// strengths, the equilibrium of the lateral boundary's servo walls), validation naming the key,
// and each effect's documented direction on a small penetration run against the same packing.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <sstream>

#include "solver/effects.hpp"
#include "solver/lateral_boundary.hpp"
#include "solver/penetration.hpp"
#include "solver/scenario.hpp"
#include "solver/walls.hpp"
#include "solver/world.hpp"
#include "test_util.hpp"

using namespace conedem;

namespace {

std::string rejected_field(const json& j) {
  return test::rejected_field_of([&] { scenario_from_json(j); });
}

// The small bonded penetration run of the direction tests: a 0.05 x 0.05 x 0.06 m box of about
// 1000 particles pushed 0.03 m at 0.3 m/s (about 10 s a run here).
Scenario small_penetration_case() {
  Scenario base;
  base.seed = 4;
  base.container.side_m = 0.05;
  base.container.height_m = 0.06;
  base.particles.radius_min_m = 0.0025;
  base.particles.radius_max_m = 0.003;
  base.settle.ratio_target = 1e-2;
  base.penetration.velocity_m_s = 0.3;
  base.penetration.depth_m = 0.03;
  base.penetration.comparison_step_m = 0.005;
  base.output.vtu = false;
  return base;
}

// A settled-sample cache of its own for a test (removed by the caller).
std::string scratch_cache(const std::string& tag) {
  namespace fs = std::filesystem;
  return (fs::temp_directory_path() / ("conedem_" + tag + "_" + std::to_string(::getpid()))).string();
}

// The mean of the raw CI samples within a depth window: single binned values of an
// 800-particle model scatter by tens of per cent, so each effect is set strongly enough to
// stand clear of that scatter.
double mean_ci(const PenetrationOutcome& o, double lo, double hi) {
  double sum = 0;
  int n = 0;
  for (const auto& smp : o.run.samples)
    if (smp.depth_m > lo && smp.depth_m <= hi) sum += smp.ci_mpa, ++n;
  return sum / n;
}

// Frictionless spheres of radius r in one layer (centres at z = r, no gravity) inside the
// container's side walls, which start `gap` clear of them: a 3 x 3 square grid in the box, a
// hexagon around a centre sphere in the cylinder of radius 3 r.
World servo_cell(bool box, double r, double kn, double gap) {
  World w = test::gravity_free_world(0.7, 2e-6, 2e-4);
  // Frictionless: no tangential force locked in while the walls close in, so the walls carry the
  // rows' forces alone.
  w.add_material({"ball", kn, kn, 0.0, 0.0});
  w.add_material({"container", kn, kn, 0.0, 0.0});
  if (box) {
    for (int a = -1; a <= 1; ++a)
      for (int b = -1; b <= 1; ++b) w.add_particle(Vec3(2 * r * a, 2 * r * b, r), r, 2500, 0);
    const double h = 3 * r + gap;
    w.add_wall(make_plane("wall_x-", Vec3(-h, 0, 0), Vec3::UnitX(), 1));
    w.add_wall(make_plane("wall_x+", Vec3(h, 0, 0), -Vec3::UnitX(), 1));
    w.add_wall(make_plane("wall_y-", Vec3(0, -h, 0), Vec3::UnitY(), 1));
    w.add_wall(make_plane("wall_y+", Vec3(0, h, 0), -Vec3::UnitY(), 1));
  } else {
    w.add_particle(Vec3(0, 0, r), r, 2500, 0);
    for (int k = 0; k < 6; ++k)
      w.add_particle(Vec3(2 * r * std::cos(k * M_PI / 3), 2 * r * std::sin(k * M_PI / 3), r), r, 2500, 0);
    w.add_wall(make_cylinder_inner("wall_cylinder", 0, 0, 3 * r + gap, 1));
  }
  return w;
}

}  // namespace

TEST_CASE("effects: every catalogue parameter has bounds, a unit and a default inside them", "[effects][config]") {
  const Scenario s;
  const json defaults = scenario_to_json(s)["effects"];
  for (const auto& e : effect_catalogue()) {
    INFO(e.name);
    REQUIRE(defaults.contains(e.name));
    CHECK(defaults[e.name]["enabled"] == false);
    for (const auto& p : e.parameters) {
      INFO(p.key);
      CHECK(p.lower < p.upper);
      CHECK(std::string(p.unit).size() > 0);
      const double v = defaults[e.name][p.key].get<double>();
      CHECK(v >= p.lower);
      CHECK(v <= p.upper);
    }
  }
  CHECK(s.effects.enabled().empty());
}

TEST_CASE("effects: out-of-range and unknown keys are rejected naming the key", "[effects][config]") {
  CHECK(rejected_field({{"effects", {{"compacted_layer", {{"factor", 9.0}}}}}}) == "effects.compacted_layer.factor");
  CHECK(rejected_field({{"effects", {{"rolling_resistance", {{"coefficient", -0.1}}}}}}) ==
        "effects.rolling_resistance.coefficient");
  CHECK(rejected_field({{"effects", {{"moisture", {{"enabled", true}}}}}}) == "effects.moisture");
  CHECK(rejected_field({{"effects", {{"tool_interface", {{"adhesion", 3}}}}}}) == "effects.tool_interface.adhesion");
  CHECK(rejected_field({{"effects", {{"compacted_layer", {{"thickness_m", 0.01}, {"edge_m", 0.02}}}}}}) ==
        "effects.compacted_layer.edge_m");
  CHECK(rejected_field({{"effects", {{"strength_gradient", {{"enabled", true}, {"per_m", 12.5}}}}}}) == "(accepted)");
  CHECK(rejected_field({{"effects", {{"lateral_boundary", {{"lateral_stress_kpa", 0.1}}}}}}) ==
        "effects.lateral_boundary.lateral_stress_kpa");
  CHECK(rejected_field({{"effects", {{"lateral_boundary", {{"lateral_stress_kpa", 150.0}}}}}}) ==
        "effects.lateral_boundary.lateral_stress_kpa");
  CHECK(rejected_field({{"effects", {{"lateral_boundary", {{"k0", 0.5}}}}}}) == "effects.lateral_boundary.k0");
  CHECK(rejected_field({{"effects", {{"lateral_boundary", {{"enabled", true}, {"lateral_stress_kpa", 20}}}}}}) ==
        "(accepted)");
}

TEST_CASE("depth factor of the bond strengths: gradient and compacted layer with raised-cosine edges", "[effects][analytic]") {
  EffectsConfig e;
  CHECK(bond_strength_factor(e, 0.07) == 1.0);
  e.strength_gradient.enabled = true;
  e.strength_gradient.per_m = 10.0;
  CHECK(bond_strength_factor(e, 0.0) == Approx(1.0));
  CHECK(bond_strength_factor(e, 0.05) == Approx(1.5));
  e.strength_gradient.per_m = -5.0;
  CHECK(bond_strength_factor(e, 0.3) == Approx(0.05));  // floored, never zero or negative
  e.strength_gradient.enabled = false;

  auto& c = e.compacted_layer;
  c.enabled = true;
  c.top_depth_m = 0.05;
  c.thickness_m = 0.03;
  c.factor = 3.0;
  c.edge_m = 0.01;
  CHECK(bond_strength_factor(e, 0.02) == Approx(1.0));
  CHECK(bond_strength_factor(e, 0.0449) == Approx(1.0));
  CHECK(bond_strength_factor(e, 0.05) == Approx(2.0));  // half way up the edge: (1 + 3) / 2
  CHECK(bond_strength_factor(e, 0.065) == Approx(3.0));
  CHECK(bond_strength_factor(e, 0.08) == Approx(2.0));
  CHECK(bond_strength_factor(e, 0.0851) == Approx(1.0));
  // The edge is a raised cosine: a quarter of the way up it, (1 - sin(pi/4)) / 2 of the step.
  CHECK(bond_strength_factor(e, 0.0475) == Approx(1.0 + 2.0 * (0.5 - 0.5 * std::sin(M_PI * 0.25))));
  c.edge_m = 0.0;
  CHECK(bond_strength_factor(e, 0.0499) == 1.0);
  CHECK(bond_strength_factor(e, 0.05) == 3.0);
}

TEST_CASE("rolling resistance: a pressed pair's relative rolling stops at the rate mu_r R* Fn (1/I1 + 1/I2)",
          "[effects][analytic]") {
  // Two spheres held together by opposite external forces F (no gravity, no damping, no
  // friction: the only torque is the rolling part). Reference: constant torque M = mu_r R* F on
  // the relative rotation, so w_rel(t) = w0 - M (1/I1 + 1/I2) t until it is zero, then zero;
  // the total angular momentum is conserved throughout.
  const double kn = 2e6, r1 = 0.004, r2 = 0.006, rho = 2500, force = 5.0, mu_r = 0.2, w0 = 40.0;
  World w = test::gravity_free_world(0.0, 2e-7);
  w.add_material({"ball", kn, kn, 0.0, mu_r});
  const double overlap = force / (kn / 2);
  w.add_particle(Vec3(0, 0, 0), r1, rho, 0);
  w.add_particle(Vec3(0, 0, r1 + r2 - overlap), r2, rho, 0);
  w.external_force = {Vec3(0, 0, force), Vec3(0, 0, -force)};
  w.p.angvel[0] = Vec3(w0, 0, 0);
  const double i1 = 0.4 * w.p.mass[0] * r1 * r1, i2 = 0.4 * w.p.mass[1] * r2 * r2;
  const double r_star = r1 * r2 / (r1 + r2);
  const double rate = mu_r * r_star * force * (1 / i1 + 1 / i2);
  const double t_stop = w0 / rate;
  const double l0 = i1 * w0;
  const int half = static_cast<int>(0.5 * t_stop / w.params.dt_fixed_s);
  w.run(half);
  const double t = half * w.params.dt_fixed_s;
  const double w_rel = w.p.angvel[0].x() - w.p.angvel[1].x();
  CHECK(w_rel == Approx(w0 - rate * t).epsilon(2e-3));
  CHECK(i1 * w.p.angvel[0].x() + i2 * w.p.angvel[1].x() == Approx(l0).epsilon(1e-9));
  w.run(2 * half);  // well past t_stop: rolling has stopped and stays stopped, no reversal
  CHECK(std::abs(w.p.angvel[0].x() - w.p.angvel[1].x()) < 1e-9 * w0);
  CHECK(i1 * w.p.angvel[0].x() + i2 * w.p.angvel[1].x() == Approx(l0).epsilon(1e-9));
  CHECK(w.p.angvel[0].x() == Approx(l0 / (i1 + i2)).epsilon(1e-6));
}

TEST_CASE("suction pulls a touching pair to the overlap s pi R*^2 / k", "[effects][analytic]") {
  // Two free spheres just touching, no gravity: the suction pull s pi R*^2 is balanced by the
  // series contact spring kn / 2 at the overlap delta = s pi R*^2 / (kn / 2). Local damping
  // brings them to rest there; the pull is internal, so the centre of mass does not move.
  const double kn = 2e6, r1 = 0.003, r2 = 0.0045, rho = 2500, s = 1e5;
  World w = test::gravity_free_world(0.7, 2e-7);
  Material soil{"ball", kn, kn, 0.5, 0.0};
  soil.suction_pa = s;
  w.add_material(soil);
  w.add_particle(Vec3(0, 0, 0), r1, rho, 0);
  w.add_particle(Vec3(0, 0, r1 + r2 - 1e-9), r2, rho, 0);
  const double m1 = w.p.mass[0], m2 = w.p.mass[1];
  const double com0 = m2 * w.p.pos[1].z() / (m1 + m2);
  w.run(200000);
  const double r_star = r1 * r2 / (r1 + r2);
  const double overlap = r1 + r2 - (w.p.pos[1] - w.p.pos[0]).norm();
  CHECK(overlap == Approx(s * M_PI * r_star * r_star / (kn / 2)).epsilon(1e-3));
  CHECK((m1 * w.p.pos[0].z() + m2 * w.p.pos[1].z()) / (m1 + m2) == Approx(com0).margin(1e-12));
  // Apart (not touching), no pull: a pair 1 mm apart stays where it is.
  World far;
  far.params = w.params;
  far.add_material(soil);
  far.add_particle(Vec3(0, 0, 0), r1, rho, 0);
  far.add_particle(Vec3(0, 0, r1 + r2 + 1e-3), r2, rho, 0);
  far.run(1000);
  CHECK(far.p.vel[0].norm() == 0.0);
}

TEST_CASE("tool adhesion raises a wall contact's slip limit by c_a 2 pi R delta", "[effects][analytic]") {
  // A sphere pressed into a plane by F and pulled sideways by a force between the plain
  // Coulomb limit mu F and the adhesive limit mu F + c_a 2 pi R delta: it slides without
  // adhesion and sticks with it. Reference: the slip limit of the linear contact.
  const double kn = 2e6, r = 0.005, rho = 2500, force = 4.0, mu = 0.3, ca = 5e5;
  const double overlap = force / (kn / 2);
  const double adhesive_limit = mu * force + ca * 2 * M_PI * r * overlap;
  const double pull = 0.5 * (mu * force + adhesive_limit);
  for (const double adhesion : {0.0, ca}) {
    // Damped: no overshoot of the tangential spring past the limit.
    World w = test::gravity_free_world(0.7, 2e-7);
    w.add_material({"ball", kn, kn, mu, 0.0});
    w.add_material({"tool", kn, kn, mu, 0.0, adhesion});
    w.add_wall(make_plane("plate", Vec3::Zero(), Vec3::UnitZ(), 1));
    w.add_particle(Vec3(0, 0, r - overlap), r, rho, 0);
    w.p.inv_inertia[0] = 0.0;  // no rolling: the pull acts on the contact alone
    // The pull ramps up slowly (no overshoot of the tangential spring), then holds.
    for (int stage = 1; stage <= 40; ++stage) {
      w.external_force = {Vec3(pull * stage / 40.0, 0, -force)};
      w.run(500);
    }
    w.run(10000);
    INFO("adhesion " << adhesion);
    const double x_static = pull / (kn / 2);  // the tangential spring's stretch at rest
    if (adhesion == 0.0) CHECK(w.p.pos[0].x() > 10 * x_static);           // sliding away
    else CHECK(w.p.pos[0].x() == Approx(x_static).epsilon(0.05));         // held by the spring
  }
}

TEST_CASE("each effect changes a small penetration run in its documented direction", "[effects][penetration]") {
  namespace fs = std::filesystem;
  const Scenario base = small_penetration_case();
  const std::string cache = scratch_cache("effects");
  auto run = [&](const Scenario& s) { return run_penetration(s, RunContext{}, {}, cache); };
  const PenetrationOutcome plain = run(base);
  REQUIRE(plain.summary["effects"].empty());

  // A compacted layer between 0.015 and 0.03 m (three times stronger): higher CI within it.
  Scenario layer = base;
  layer.effects.compacted_layer = {true, 0.015, 0.015, 3.0, 0.002};
  const PenetrationOutcome compacted = run(layer);
  CHECK(compacted.summary["sample_from_cache"] == true);  // the same packing
  CHECK(compacted.summary["effects"] == json::array({"compacted_layer"}));
  CHECK(mean_ci(compacted, 0.02, 0.03) > 1.2 * mean_ci(plain, 0.02, 0.03));

  // A strength gradient of +30 % per cm: CI higher, the more so the deeper.
  Scenario gradient = base;
  gradient.effects.strength_gradient = {true, 30.0};
  const PenetrationOutcome graded = run(gradient);
  CHECK(mean_ci(graded, 0.02, 0.03) > 1.2 * mean_ci(plain, 0.02, 0.03));

  // Rolling resistance: grains that cannot roll resist the cone more.
  Scenario rolling = base;
  rolling.effects.rolling_resistance = {true, 0.5};
  const PenetrationOutcome rough = run(rolling);
  CHECK(mean_ci(rough, 0.015, 0.03) > 1.1 * mean_ci(plain, 0.015, 0.03));

  // Moisture suction: the failed soil keeps a cohesion, the cone meets more resistance.
  Scenario moist = base;
  moist.effects.moisture_suction = {true, 200.0};
  const PenetrationOutcome wet = run(moist);
  CHECK(mean_ci(wet, 0.015, 0.03) > 1.1 * mean_ci(plain, 0.015, 0.03));
  fs::remove_all(cache);
}

TEST_CASE("the tool interface raises CI on a small penetration run, on average over packings", "[effects][penetration]") {
  // Soil-metal friction 0 -> 1 with 50 kPa adhesion: the friction on the cone's face adds up to
  // mu cos(30 deg) / sin(30 deg) = 1.7 times the normal part to its axial force. The cone meets
  // a handful of grains on this 800-particle model, so one packing does not show it reliably:
  // the ratio over 0.015-0.03 m measured 1.54, 1.44, 1.11, 1.72, 1.36, 0.86, 1.52, 1.36 on
  // packing seeds 1-8 (mean 1.36, sd 0.26). The mean over four packings (seeds 4-7) has a
  // standard error of about 0.13; the check asks for 1.1, two of them below the mean.
  namespace fs = std::filesystem;
  const std::string cache = scratch_cache("tool_interface");
  double sum_ratio = 0.0;
  const int packings = 4;
  std::ostringstream seen;
  for (int k = 0; k < packings; ++k) {
    Scenario tool = small_penetration_case();
    tool.seed += k;
    tool.penetration.tool_friction = 0.0;
    const PenetrationOutcome smooth = run_penetration(tool, RunContext{}, {}, cache);
    tool.effects.tool_interface = {true, 1.0, 50.0};
    const PenetrationOutcome sticky = run_penetration(tool, RunContext{}, {}, cache);
    CHECK(sticky.summary["sample_from_cache"] == true);  // the same packing
    const double ratio = mean_ci(sticky, 0.015, 0.03) / mean_ci(smooth, 0.015, 0.03);
    seen << " seed " << tool.seed << ": " << ratio;
    sum_ratio += ratio;
  }
  INFO("ratios:" << seen.str());
  CHECK(sum_ratio / packings > 1.1);
  fs::remove_all(cache);
}

TEST_CASE("lateral boundary: servo side walls settle at the target stress on a pressed cell of spheres",
          "[effects][analytic][lateral]") {
  // Gravity-free spheres in one layer, the side walls starting clear of them by more than the
  // skin (so the walls must find them through the candidate list). The servo closes in and
  // holds sigma_t on every wall: in the box each of the three rows of the grid carries
  // F = sigma_t D H / 3 through two wall and two sphere contacts, so the walls stand
  // D = 6 r / (1 + 2 sigma_t H (1/k_w + 1/k_pp) / 3) apart (k the series contact stiffnesses,
  // H = 2 r); in the cylinder the wall's normal force is sigma_t 2 pi R H.
  const double r = 0.005, kn = 2e6, target = 20e3, height = 2 * r, gap = 1e-3;
  for (const bool box : {true, false}) {
    INFO((box ? "box" : "cylinder"));
    World w = servo_cell(box, r, kn, gap);
    LateralServo servo = make_lateral_servo(w, target, height, 0.05);
    REQUIRE(servo.walls.size() == (box ? 4u : 1u));
    for (int k = 0; k < 30000; ++k) {
      w.step();
      update_lateral_servo(w, servo);
    }
    for (int k : servo.walls) {
      INFO(w.walls[k].name);
      CHECK(w.walls[k].n_contacts == (box ? 3 : 6));
      CHECK(side_wall_stress(w, servo, k) == Approx(target).epsilon(1e-6));
      CHECK(w.walls[k].velocity.norm() < 1e-4);
      CHECK(std::abs(w.walls[k].radius_rate) < 1e-4);
    }
    if (box) {
      const double kw = kn / 2, kpp = kn / 2;  // series: ball with wall, ball with ball
      const double d = 6 * r / (1 + 2 * target * height * (1 / kw + 1 / kpp) / 3);
      const double across = w.walls[1].origin.x() - w.walls[0].origin.x();
      CHECK(6 * r - across == Approx(6 * r - d).epsilon(1e-3));  // the overlaps
      CHECK(w.walls[3].origin.y() - w.walls[2].origin.y() == Approx(across).epsilon(1e-9));
    } else {
      const Wall& c = w.walls[servo.walls[0]];
      CHECK(c.normal_force == Approx(target * 2 * M_PI * c.radius * height).epsilon(1e-6));
      CHECK(c.force.norm() < 1e-6 * c.normal_force);  // the vector sum cancels on a cylinder
      CHECK(c.radius < 3 * r);
      // A restart repeats the moving cylinder bit for bit (radius rate and reference radii saved).
      World straight = w;
      for (int k = 0; k < 500; ++k) {
        w.walls[servo.walls[0]].radius_rate = 0.02 * std::sin(k * 0.05);
        straight.walls[servo.walls[0]].radius_rate = w.walls[servo.walls[0]].radius_rate;
        if (k == 250) {
          std::stringstream buf;
          w.save(buf);
          World resumed;
          resumed.load(buf);
          w = resumed;
        }
        w.step();
        straight.step();
      }
      CHECK(w.state_hash() == straight.state_hash());
      CHECK(w.walls[servo.walls[0]].radius == straight.walls[servo.walls[0]].radius);
    }
  }
}

TEST_CASE("lateral boundary: side walls holding a low stress give a lower CI than rigid walls",
          "[effects][penetration][lateral]") {
  namespace fs = std::filesystem;
  const Scenario base = small_penetration_case();
  const std::string cache = scratch_cache("lateral");
  const PenetrationOutcome rigid = run_penetration(base, RunContext{}, {}, cache);
  Scenario soft = base;
  soft.effects.lateral_boundary = {true, 5.0};
  const PenetrationOutcome yielding = run_penetration(soft, RunContext{}, {}, cache);
  CHECK(yielding.summary["sample_from_cache"] == true);  // the same packing
  CHECK(yielding.summary["effects"] == json::array({"lateral_boundary"}));
  // Rigid walls carry tens of kPa under the push in this small box; held at 5 kPa they yield
  // and the soil around the cone is less confined.
  CHECK(mean_ci(yielding, 0.015, 0.03) < 0.7 * mean_ci(rigid, 0.015, 0.03));
  fs::remove_all(cache);
}
