// Verification of the DEM core against closed-form solutions. Each test names its reference.
#include <catch2/catch.hpp>
#include <cmath>
#include <sstream>

#include "solver/gather.hpp"
#include "solver/neighbor.hpp"
#include "solver/sample.hpp"
#include "solver/world.hpp"

using namespace conedem;

namespace {

constexpr double kPi = 3.14159265358979323846;

// A world with one ball material (index 0) and one wall material (index 1), no damping.
World bare_world(double kn_ball, double ks_ball, double mu, double gravity = 0.0) {
  World w;
  w.params.gravity = Vec3(0, 0, -gravity);
  w.params.local_damping = 0.0;
  w.params.dt_auto = false;
  w.params.skin_m = 1e-4;
  w.add_material({"ball", kn_ball, ks_ball, mu, 0.0});
  w.add_material({"wall", kn_ball, ks_ball, mu, 0.0});
  return w;
}

double sphere_mass(double r, double rho) { return rho * 4.0 / 3.0 * kPi * r * r * r; }

}  // namespace

TEST_CASE("free fall under gravity matches x0 + v0 t - g t^2 / 2 exactly", "[core][analytic]") {
  // Reference: uniform acceleration. Centred differences integrate a constant force exactly
  // once the velocity is started at t = -dt/2.
  World w = bare_world(1e6, 1e6, 0.5, 9.81);
  const double dt = 1e-4, g = 9.81, v0 = 1.5;
  w.params.dt_fixed_s = dt;
  w.add_particle(Vec3(0, 0, 10.0), 0.01, 2500, 0);
  w.p.vel[0] = Vec3(0.3, 0, v0 + 0.5 * g * dt);  // v(-dt/2)
  const int n = 20000;
  w.run(n);
  const double t = n * dt;
  CHECK(w.p.pos[0].z() == Approx(10.0 + v0 * t - 0.5 * g * t * t).epsilon(1e-10));
  CHECK(w.p.pos[0].x() == Approx(0.3 * t).epsilon(1e-10));
  // The stored velocity is v(t - dt/2).
  CHECK(w.p.vel[0].z() == Approx(v0 - g * (t - 0.5 * dt)).epsilon(1e-10));
  CHECK(w.time_s == Approx(t).epsilon(1e-12));
}

namespace {

struct ImpactResult {
  double duration_s = 0.0;
  double rebound_speed = 0.0;
};

// Two identical spheres approaching head-on, each at speed v, measured until they separate.
// damping_ratio: the normal dashpot as a fraction of critical; dashpot_n_s_m > 0 instead gives
// its coefficient outright (the peer decks' form).
ImpactResult pair_impact(double kn_ball, double v, double damping_ratio, double dt, double dashpot_n_s_m = 0.0) {
  World w = bare_world(kn_ball, kn_ball, 0.0);
  w.params.dt_fixed_s = dt;
  w.params.damping_normal_ratio = damping_ratio;
  w.params.dashpot_normal_pp_n_s_m = dashpot_n_s_m;
  const double r = 0.005;
  w.add_particle(Vec3(-r - 1e-6, 0, 0), r, 2650, 0);
  w.add_particle(Vec3(r + 1e-6, 0, 0), r, 2650, 0);
  w.p.vel[0] = Vec3(v, 0, 0);
  w.p.vel[1] = Vec3(-v, 0, 0);
  long long in_contact = 0;
  for (int s = 0; s < 2000000; ++s) {
    w.step();
    const bool touching = (w.p.pos[1] - w.p.pos[0]).norm() < 2 * r;
    if (touching) ++in_contact;
    if (!touching && in_contact > 0) break;
  }
  return {in_contact * dt, 0.5 * (w.p.vel[1].x() - w.p.vel[0].x())};
}

}  // namespace

TEST_CASE("normal impact of two identical spheres: duration pi sqrt(m*/kn), elastic rebound", "[core][analytic]") {
  // Reference: linear spring contact, half a period of a harmonic oscillator with the reduced
  // mass m* = m/2 and the series stiffness of the two balls (kn_ball / 2).
  const double kn_ball = 2e6, r = 0.005, m = sphere_mass(r, 2650);
  const double kn = kn_ball / 2, m_star = m / 2;
  const double period = kPi * std::sqrt(m_star / kn);
  const ImpactResult res = pair_impact(kn_ball, 0.2, 0.0, period / 2000);
  CHECK(res.duration_s == Approx(period).epsilon(2e-3));
  CHECK(res.rebound_speed == Approx(0.2).epsilon(1e-4));
}

TEST_CASE("normal impact with a viscous dashpot rebounds with e = exp(-zeta pi / sqrt(1 - zeta^2))", "[core][analytic]") {
  // Reference: damped linear oscillator (the restitution the peer benchmark deck is built on).
  const double zeta = 0.215453762;  // e = 0.5
  const double r = 0.005;
  const double dt = kPi * std::sqrt(sphere_mass(r, 2650) / 2 / 1e6) / 2000;
  const ImpactResult res = pair_impact(2e6, 0.2, zeta, dt);
  const double e = std::exp(-zeta * kPi / std::sqrt(1 - zeta * zeta));
  CHECK(e == Approx(0.5).epsilon(1e-6));
  CHECK(res.rebound_speed / 0.2 == Approx(e).epsilon(3e-3));
}

TEST_CASE("an absolute pair dashpot c_n = 2 zeta sqrt(m* k_n) rebounds with the same e", "[core][analytic]") {
  // Reference: the damped oscillator again, its dashpot given in N s/m (one material and no shear
  // dashpot: the batches hold the constant, contact_props skips it). e = 0.5 and e = 0.8.
  const double r = 0.005, m_star = sphere_mass(r, 2650) / 2, kn = 1e6;  // balls of 2e6 in series
  const double dt = kPi * std::sqrt(m_star / kn) / 2000;
  for (const double zeta : {0.215453762, 0.0708}) {
    const double c_n = 2.0 * zeta * std::sqrt(m_star * kn);
    const ImpactResult res = pair_impact(2e6, 0.2, 0.0, dt, c_n);
    const double e = std::exp(-zeta * kPi / std::sqrt(1 - zeta * zeta));
    CHECK(res.rebound_speed / 0.2 == Approx(e).epsilon(3e-3));
  }
}

TEST_CASE("sphere-wall normal impact: duration pi sqrt(m/kn), elastic rebound", "[core][analytic]") {
  // Reference: as the pair impact with m* = m; ball and wall stiffness in series.
  const double kn_ball = 2e6, r = 0.005, m = sphere_mass(r, 2650);
  World w = bare_world(kn_ball, kn_ball, 0.0);
  const double kn = kn_ball / 2;
  const double period = kPi * std::sqrt(m / kn);
  w.params.dt_fixed_s = period / 2000;
  w.add_wall(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), 1));
  w.add_particle(Vec3(0, 0, r + 1e-6), r, 2650, 0);
  w.p.vel[0] = Vec3(0, 0, -0.3);
  long long in_contact = 0;
  for (int s = 0; s < 1000000; ++s) {
    w.step();
    const bool touching = w.p.pos[0].z() < r;
    if (touching) ++in_contact;
    if (!touching && in_contact > 0) break;
  }
  CHECK(in_contact * w.params.dt_fixed_s == Approx(period).epsilon(2e-3));
  CHECK(w.p.vel[0].z() == Approx(0.3).epsilon(1e-4));
  w.step();
  CHECK(w.walls[0].force.z() == 0.0);  // released: no force left on the wall
  CHECK(w.walls[0].n_contacts == 0);
}

namespace {

struct Oblique {
  double vt_after, spin_after;
};

// Sphere hitting the floor with normal speed vn and tangential speed vt (along x), no spin.
Oblique oblique_impact(double mu, double kn_ball, double ks_ball, double vn, double vt, double period_steps) {
  World w = bare_world(kn_ball, ks_ball, mu);
  const double r = 0.005, m = sphere_mass(r, 2650);
  w.params.dt_fixed_s = kPi * std::sqrt(m / (kn_ball / 2)) / period_steps;
  w.add_wall(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), 1));
  w.add_particle(Vec3(0, 0, r + 1e-9), r, 2650, 0);
  w.p.vel[0] = Vec3(vt, 0, -vn);
  bool touched = false;
  for (int s = 0; s < 1000000; ++s) {
    w.step();
    const bool touching = w.p.pos[0].z() < r;
    touched = touched || touching;
    if (touched && !touching) break;
  }
  return {w.p.vel[0].x(), w.p.angvel[0].y()};
}

}  // namespace

TEST_CASE("oblique sphere-wall impact, gross sliding: impulse ratio mu", "[core][analytic]") {
  // Reference: Chung & Ooi (2011) test 6 regime of gross sliding. With e = 1 the normal impulse
  // is 2 m vn; the tangential impulse is mu times it, so vt' = vt - 2 mu vn and the spin is
  // w' = 5 mu vn / r (I = 2/5 m r^2), as long as vt / vn > 7/2 mu (1 + e).
  const double mu = 0.1, vn = 0.2, vt = 0.6, r = 0.005;
  REQUIRE(vt / vn > 3.5 * mu * 2);
  const Oblique o = oblique_impact(mu, 2e6, 2e6, vn, vt, 2000);
  CHECK(o.vt_after == Approx(vt - 2 * mu * vn).epsilon(2e-3));
  // Positive x velocity and a friction force along -x at the bottom give a spin about +y.
  CHECK(o.spin_after == Approx(5 * mu * vn / r).epsilon(3e-3));
}

TEST_CASE("oblique sphere-wall impact, sticking: tangential spring closed form", "[core][analytic]") {
  // Own derivation. Without slip the contact point's tangential velocity u obeys
  // m_t du/dt = -ks x_t with the effective mass m_t = m / (1 + m r^2 / I) = 2 m / 7, so
  // u(t) = u0 cos(w_t t), w_t = sqrt(ks / m_t); the contact lasts T = pi / w_n, w_n = sqrt(kn / m).
  // The tangential impulse J = m_t u0 (cos(w_t T) - 1) then gives vt' = vt + J / m and the spin
  // w' = -J r / I about y (a force along +x at the bottom spins the sphere about -y).
  const double r = 0.005, m = sphere_mass(r, 2650), inertia = 0.4 * m * r * r;
  // ks chosen so that w_t T = 1.25 pi: the impulse is then insensitive to the discretisation of
  // the contact duration (near w_t T = 2 pi it would be a small difference of large numbers).
  const double kn_ball = 2e6, ks_ball = kn_ball * 2.0 / 7.0 * 1.5625, vn = 0.2, vt = 0.05;
  const double kn = kn_ball / 2, ks = ks_ball / 2;
  const double m_t = 2.0 * m / 7.0;
  const double w_n = std::sqrt(kn / m), w_t = std::sqrt(ks / m_t);
  const double jt = m_t * vt * (std::cos(w_t * kPi / w_n) - 1.0);
  const Oblique o = oblique_impact(1e6, kn_ball, ks_ball, vn, vt, 4000);  // friction never limits
  CHECK(o.vt_after == Approx(vt + jt / m).epsilon(3e-3));
  CHECK(o.spin_after == Approx(-jt * r / inertia).epsilon(3e-3));
  // The regime differs clearly from gross sliding, so the test tells the two apart.
  CHECK(std::abs(o.vt_after - (vt - 2 * 0.1 * vn)) > 0.01);
}

namespace {

// A sphere resting on an inclined plane (tilt theta about y), released from rest with the static
// overlap, returns its displacement along the slope after time t.
double incline_run(double mu, double theta, double t_end) {
  const double g = 9.81, r = 0.005, kn_ball = 2e7;
  World w = bare_world(kn_ball, kn_ball, mu, 0.0);
  w.params.gravity = Vec3(g * std::sin(theta), 0, -g * std::cos(theta));  // slope along +x
  const double m = sphere_mass(r, 2650);
  w.params.dt_fixed_s = 0.02 * std::sqrt(m / (kn_ball / 2));
  w.add_wall(make_plane("slope", Vec3::Zero(), Vec3::UnitZ(), 1));
  const double overlap = m * g * std::cos(theta) / (kn_ball / 2);
  w.add_particle(Vec3(0, 0, r - overlap), r, 2650, 0);
  const long long n = static_cast<long long>(t_end / w.params.dt_fixed_s);
  w.run(n);
  return w.p.pos[0].x();
}

}  // namespace

TEST_CASE("sphere on an incline rolls at 5/7 g sin(theta) or slides at g (sin - mu cos)", "[core][analytic]") {
  // Reference: rigid-body mechanics of a solid sphere on a slope. Rolling without slip needs
  // mu >= 2/7 tan(theta).
  const double g = 9.81, theta = 20.0 * kPi / 180.0, t = 0.2;
  SECTION("rolling") {
    const double mu = 0.5;
    REQUIRE(mu > 2.0 / 7.0 * std::tan(theta));
    const double a = 5.0 / 7.0 * g * std::sin(theta);
    CHECK(incline_run(mu, theta, t) == Approx(0.5 * a * t * t).epsilon(5e-3));
  }
  SECTION("sliding") {
    const double mu = 0.05;
    REQUIRE(mu < 2.0 / 7.0 * std::tan(theta));
    const double a = g * (std::sin(theta) - mu * std::cos(theta));
    CHECK(incline_run(mu, theta, t) == Approx(0.5 * a * t * t).epsilon(5e-3));
  }
}

TEST_CASE("settled pile: floor and wall loads add up to the weight, frictional walls carry part", "[core][conservation]") {
  // Reference: static equilibrium of the whole sample (sum of external forces = 0); with
  // frictional side walls part of the weight goes into them (Janssen's silo effect).
  // The share the side walls carry after a deposit alone has no fixed sign: the pile's last
  // elastic rebound can reverse the wall friction (measured: -0.08 to +0.25 of the weight over
  // seeds and rounding). So the settled pile is then loaded by gravity raised by half: every
  // particle moves down against the walls, which mobilises their friction upwards on the pile
  // and the walls' share downwards, whatever the deposit left.
  // Dashpots of 0.2 of critical damping: with local damping alone the top layer's rattlers kept
  // the unbalanced ratio above 1e-4 for 0.8 M steps or more, and whether it got below within the
  // budget turned on rounding (a change of operation order in the contact law tipped it).
  Scenario s;
  s.seed = 3;
  s.container.side_m = 0.03;
  s.container.height_m = 0.045;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.003;
  s.particles.friction = 0.5;
  s.walls.friction = 0.5;
  s.contact.damping_normal_ratio = 0.2;
  s.contact.damping_shear_ratio = 0.2;
  s.settle.ratio_target = 1e-4;
  World w = make_world(s);
  w.params.local_damping = 0.3;
  generate_particles(w, s, 250);
  const SettleReport rep = settle(w, s.settle, 1000000);
  REQUIRE(rep.converged);
  const Vec3 g0 = w.params.gravity;
  for (int k = 1; k <= 100; ++k) {  // slowly, so that the pile is loaded, not shaken
    w.params.gravity = g0 * (1.0 + 0.5 * k / 100.0);
    w.run(1000);
  }
  const SettleReport loaded = settle(w, s.settle, 400000);
  REQUIRE(loaded.converged);
  const double weight = w.total_mass() * -w.params.gravity.z();
  double floor_z = 0.0, sides_z = 0.0;
  for (const auto& wall : w.walls) {
    (wall.name == "floor" ? floor_z : sides_z) += -wall.force.z();
    // Coulomb's bound on each wall: every contact's shear spring is capped at mu_w times its
    // normal force, and the normal forces on a plane all point one way, so the sums obey it too
    // (the shear dashpots add c_s v_t to sticking contacts, nothing measurable at rest; the walls
    // measured at 0.06-0.50 of the bound).
    const Vec3 normal = wall.force.dot(wall.normal) * wall.normal;
    CHECK((wall.force - normal).norm() <= s.walls.friction * normal.norm() * (1.0 + 1e-6));
  }
  CHECK((floor_z + sides_z) == Approx(weight).epsilon(1e-3));
  CHECK(sides_z > 0.02 * weight);  // the side walls hold a visible share
  CHECK(floor_z < weight);
}

TEST_CASE("energy of frictionless undamped spheres bouncing in a box is conserved", "[core][conservation]") {
  // Reference: a conservative system (gravity, linear springs, no friction, no damping). The
  // centred-difference invariant is KE(v at t+dt/2) + PE at the mean of x(t) and x(t+dt),
  // evaluated when no spring is loaded.
  World w = bare_world(2e5, 2e5, 0.0, 9.81);
  const double r = 0.004, m = sphere_mass(r, 2650);
  w.params.dt_fixed_s = 0.01 * kPi * std::sqrt(m / 2 / 1e5);
  const double side = 0.06;
  w.add_wall(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), 1));
  w.add_wall(make_plane("roof", Vec3(0, 0, 0.08), -Vec3::UnitZ(), 1));
  w.add_wall(make_plane("x-", Vec3(-side / 2, 0, 0), Vec3::UnitX(), 1));
  w.add_wall(make_plane("x+", Vec3(side / 2, 0, 0), -Vec3::UnitX(), 1));
  w.add_wall(make_plane("y-", Vec3(0, -side / 2, 0), Vec3::UnitY(), 1));
  w.add_wall(make_plane("y+", Vec3(0, side / 2, 0), -Vec3::UnitY(), 1));
  Rng rng(7);
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b)
      for (int c = 0; c < 2; ++c) {
        const int k = w.add_particle(Vec3(-0.018 + a * 0.018, -0.018 + b * 0.018, 0.02 + c * 0.03), r, 2650, 0);
        w.p.vel[k] = Vec3(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
      }
  auto invariant = [&](const std::vector<Vec3>& x_prev) {
    double e = 0.0;
    for (size_t i = 0; i < w.p.size(); ++i) {
      e += 0.5 * w.p.mass[i] * w.p.vel[i].squaredNorm() + 0.5 / w.p.inv_inertia[i] * w.p.angvel[i].squaredNorm();
      e += w.p.mass[i] * 9.81 * 0.5 * (w.p.pos[i].z() + x_prev[i].z());
    }
    return e;
  };
  auto loaded = [&]() { return w.energy().strain_contact_j > 0.0; };
  std::vector<Vec3> prev = w.p.pos;
  w.step();
  const double e0 = invariant(prev);
  double max_dev = 0.0;
  int samples = 0, collisions_seen = 0;
  bool was_loaded = false;
  for (int s = 0; s < 100000; ++s) {
    prev = w.p.pos;
    w.step();
    const bool now_loaded = loaded();
    if (now_loaded && !was_loaded) ++collisions_seen;
    was_loaded = now_loaded;
    if (!now_loaded) {
      max_dev = std::max(max_dev, std::abs(invariant(prev) - e0) / e0);
      ++samples;
    }
  }
  CHECK(collisions_seen > 20);
  CHECK(samples > 1000);
  CHECK(max_dev < 1e-3);
}

TEST_CASE("objectivity: a contact pair rotated rigidly keeps its shear force magnitude and frame", "[core][objectivity]") {
  // Reference: material frame indifference. Build a shear force, then turn the pair as a rigid
  // body about an axis with components along and across the normal: the stored force must keep
  // its magnitude and turn with the pair.
  World w = bare_world(2e6, 2e6, 10.0);
  const double r = 0.005, dt = 1e-6;
  w.params.dt_fixed_s = dt;
  w.add_particle(Vec3(0, 0, 0), r, 2650, 0);
  w.add_particle(Vec3(2 * r - 1e-5, 0, 0), r, 2650, 0);
  w.motion[0] = w.motion[1] = kKinematic;
  // Slide particle 1 along y for a while: shear force builds along -y on particle 1.
  w.p.vel[1] = Vec3(0, 1e-3, 0);
  w.run(200);
  w.p.vel[1].setZero();
  REQUIRE(w.contacts.size() == 1);
  const Vec3 fs0 = w.contacts.shear[0];
  REQUIRE(fs0.norm() > 0.0);
  REQUIRE(fs0.y() < 0.0);
  // Rigid rotation about an oblique axis through the pair's centre.
  const Vec3 omega = Vec3(0.6, 0.3, 0.75).normalized() * 50.0;  // rad/s
  const Vec3 centre0 = 0.5 * (w.p.pos[0] + w.p.pos[1]);
  const Vec3 n0 = (w.p.pos[1] - w.p.pos[0]).normalized();
  const int n_steps = 20000;  // 1 rad in total
  for (int s = 0; s < n_steps; ++s) {
    const Vec3 c = 0.5 * (w.p.pos[0] + w.p.pos[1]);
    for (int i = 0; i < 2; ++i) {
      w.p.vel[i] = omega.cross(w.p.pos[i] - c);
      w.p.angvel[i] = omega;
    }
    w.step();
  }
  const Vec3 fs1 = w.contacts.shear[0];
  CHECK(fs1.norm() == Approx(fs0.norm()).epsilon(1e-9));
  // Compare with the initial force turned by the same rotation (Rodrigues).
  const double angle = omega.norm() * n_steps * dt;
  const Eigen::AngleAxisd rot(angle, omega.normalized());
  const Vec3 expected = rot * fs0;
  CHECK((fs1 - expected).norm() / fs0.norm() < 2e-3);
  // And the pair did turn: the normal moved by about a radian's worth.
  const Vec3 n1 = (w.p.pos[1] - w.p.pos[0]).normalized();
  CHECK(std::acos(n0.dot(n1)) > 0.3);
  (void)centre0;
}

namespace {

World small_sample(int threads, long long seed) {
  Scenario s;
  s.seed = seed;
  s.threads = threads;
  s.container.side_m = 0.03;
  s.container.height_m = 0.03;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.0032;
  World w = make_world(s);
  generate_particles(w, s, 150);
  return w;
}

}  // namespace

TEST_CASE("determinism: same config, seed and thread count give a bit-identical state", "[core][determinism]") {
  for (int threads : {1, 2}) {
    World a = small_sample(threads, 11), b = small_sample(threads, 11);
    a.run(3000);
    b.run(3000);
    CHECK(a.state_hash() == b.state_hash());
  }
  World c = small_sample(1, 12), d = small_sample(1, 11);
  c.run(3000);
  d.run(3000);
  CHECK(c.state_hash() != d.state_hash());  // the hash does see the seed
}

TEST_CASE("the sweep's two touch tests and the timed choice between them give the same state bit for bit",
          "[core][determinism]") {
  // The branch-free compaction (four candidates at a time with AVX2, else one at a time) and the
  // branch fill the contact batches with the same pairs in the same order; the automatic mode
  // switches between them on timings, which must never show in a result. The particles are
  // stirred (random velocities up to 0.5 m/s) so that in 1200 steps contacts form, slide and
  // break, and the automatic mode probes five times.
  auto stirred = [](int threads) {
    World w = small_sample(threads, 21);
    Rng rng(3);
    for (auto& v : w.p.vel) v = Vec3(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
    return w;
  };
  for (int threads : {1, 2}) {
    World compact = stirred(threads), branch = stirred(threads), automatic = stirred(threads);
    World scalar = stirred(threads);
    compact.params.touch_test = scalar.params.touch_test = TouchTest::kCompact;
    scalar.vector_compaction = false;
    scalar.run(1200);
    branch.params.touch_test = TouchTest::kBranch;
    automatic.params.touch_test = TouchTest::kAuto;
    compact.run(1200);
    branch.run(1200);
    automatic.run(1200);
    CHECK(compact.touch_branch_steps() == 0);
    CHECK(branch.touch_branch_steps() == 1200);
    // Each probe runs the branch on half of its eight timed steps.
    CHECK(automatic.touch_branch_steps() >= 4 * 5);
    CHECK(automatic.touch_branch_steps() < 1200);
    // One probe alone (an untimed step, then eight timed ones, half of them on the branch):
    // exactly four branch steps, whichever form won.
    World probe = stirred(threads);
    probe.run(9);
    CHECK(probe.touch_branch_steps() == 4);
    CHECK(compact.contacts.size() > 0);
    CHECK(branch.state_hash() == compact.state_hash());
    CHECK(automatic.state_hash() == compact.state_hash());
    CHECK(scalar.state_hash() == compact.state_hash());
  }
}

TEST_CASE("restart: run(2N) equals run(N) + save + load + run(N) bit for bit", "[core][checkpoint]") {
  World straight = small_sample(1, 5);
  straight.run(4000);
  World first = small_sample(1, 5);
  first.run(2000);
  std::stringstream buf;
  first.save(buf);
  World resumed;
  resumed.load(buf);
  resumed.run(2000);
  straight.run(0);
  CHECK(resumed.state_hash() == straight.state_hash());
  CHECK(resumed.step_index == 4000);
  CHECK(resumed.contacts.size() == straight.contacts.size());
  // A corrupt checkpoint is refused, not half-loaded.
  std::stringstream bad("not a checkpoint");
  World w;
  CHECK_THROWS(w.load(bad));
}

TEST_CASE("neighbour search finds the same candidate pairs as brute force", "[core][neighbour]") {
  // Reference: the O(N^2) all-pairs test.
  // Odd trials search with a team of two, which splits the search once there are 2000 particles.
  Rng rng(99);
  ThreadTeam team(2);
  for (int trial = 0; trial < 6; ++trial) {
    std::vector<Vec3> pos;
    std::vector<double> radius;
    const int n = trial < 5 ? 300 + 150 * trial : 4500;
    for (int k = 0; k < n; ++k) {
      pos.emplace_back(rng.uniform(0, 0.1), rng.uniform(0, 0.05 + 0.05 * trial), rng.uniform(0, 0.1));
      radius.push_back(rng.uniform(0.002, 0.006));
    }
    std::vector<int32_t> gi, gj, bi, bj;
    CellGrid grid;
    const double skin = 0.001;
    grid.build_pairs(pos, radius, skin, gi, gj, trial % 2 ? &team : nullptr);
    brute_force_pairs(pos, radius, skin, bi, bj);
    REQUIRE(bi.size() > 0);
    CHECK(gi == bi);
    CHECK(gj == bj);
  }
}

TEST_CASE("contact history survives neighbour list rebuilds", "[core][neighbour]") {
  World w = bare_world(2e6, 2e6, 10.0);
  w.params.dt_fixed_s = 1e-6;
  w.params.skin_m = 1e-5;  // tiny skin: the list is rebuilt often
  const double r = 0.005;
  w.add_particle(Vec3(0, 0, 0), r, 2650, 0);
  w.add_particle(Vec3(2 * r - 1e-5, 0, 0), r, 2650, 0);
  w.motion[0] = w.motion[1] = kKinematic;
  w.p.vel[1] = Vec3(0, 0.01, 0);  // 10 nm per step: rebuild every ~500 steps
  w.run(5000);
  CHECK(w.n_rebuilds() > 5);
  // Stick: shear force = ks * sliding distance, accumulated across every rebuild.
  const double ks = 1e6, slid = 0.01 * 5000 * 1e-6;
  CHECK(w.contacts.shear[0].norm() == Approx(ks * slid).epsilon(1e-3));
}

TEST_CASE("auto time step counts every active spring", "[core][timestep]") {
  World w = bare_world(2e6, 2e6, 0.5);
  w.params.dt_auto = true;
  w.params.dt_safety = 1.0;
  const double r = 0.005, m = sphere_mass(r, 2650);
  w.add_particle(Vec3(0, 0, 0), r, 2650, 0);
  w.rebuild_neighbors();
  // Alone: one contact of its own material, k = 1e6.
  CHECK(w.estimate_dt() == Approx(std::sqrt(std::min(m / 1e6, 0.4 * m * r * r / (1e6 * r * r)))));
  // Sandwiched between two neighbours: the stiffness doubles.
  w.add_particle(Vec3(2 * r - 1e-5, 0, 0), r, 2650, 0);
  w.add_particle(Vec3(-2 * r + 1e-5, 0, 0), r, 2650, 0);
  w.rebuild_neighbors();
  const double k_rot = 2 * 1e6 * r * r;
  CHECK(w.estimate_dt() == Approx(std::sqrt(std::min(m / 2e6, 0.4 * m * r * r / k_rot))));
}

TEST_CASE("the sweep's transposing gathers copy and subtract rows exactly, the array's last row and every tail length included",
          "[core][gather]") {
  // The transposed path loads four rows whole (masked loads that must not touch past the last
  // row, or plain 32-byte loads where no index is the last row) and handles the m % 4 tail apart:
  // every length 0..13, both load forms, indices that include the last row of the array, against
  // the element-by-element copy.
  const int n_rows = 1001;
  std::vector<double> rows(3 * n_rows);
  for (size_t k = 0; k < rows.size(); ++k) rows[k] = std::sin(0.37 * static_cast<double>(k)) * 1e3 + 1e-9 * k;
  std::vector<int32_t> ia(13), ib(13);
  for (int q = 0; q < 13; ++q) {
    ia[q] = (q * 389 + 17) % n_rows;
    ib[q] = q % 3 == 0 ? n_rows - 1 : (q * 611 + 5) % n_rows;
  }
  // Whole-row loads read one double past a row, so they are only for indices below the last row;
  // row_loads says which form a batch may use from its largest index.
  CHECK(row_loads(n_rows - 1, n_rows) == RowLoads::kMasked);
  CHECK(row_loads(n_rows - 2, n_rows) == RowLoads::kWide);
  CHECK(row_loads(0, 1) == RowLoads::kMasked);
  std::vector<int32_t> ic(13);  // as ib, without the last row
  for (int q = 0; q < 13; ++q) ic[q] = ib[q] == n_rows - 1 ? n_rows - 2 - q : ib[q];
  for (int m = 0; m <= 13; ++m) {
    for (const RowLoads loads : {RowLoads::kMasked, RowLoads::kWide}) {
      INFO("m = " << m << ", whole-row loads " << (loads == RowLoads::kWide));
      const std::vector<int32_t>& ib_m = loads == RowLoads::kWide ? ic : ib;
      std::vector<double> x(13, -1.0), y(13, -1.0), z(13, -1.0), dx(13, -1.0), dy(13, -1.0), dz(13, -1.0);
      gather_rows3(rows.data(), ib_m.data(), m, x.data(), y.data(), z.data(), loads);
      gather_rows3_diff(rows.data(), ia.data(), ib_m.data(), m, dx.data(), dy.data(), dz.data(), loads);
      for (int q = 0; q < 13; ++q) {
        const double* a = rows.data() + 3 * ia[q];
        const double* b = rows.data() + 3 * ib_m[q];
        if (q < m) {
          CHECK(x[q] == b[0]);
          CHECK(y[q] == b[1]);
          CHECK(z[q] == b[2]);
          CHECK(dx[q] == b[0] - a[0]);
          CHECK(dy[q] == b[1] - a[1]);
          CHECK(dz[q] == b[2] - a[2]);
        } else {  // nothing written past m
          CHECK(x[q] == -1.0);
          CHECK(dz[q] == -1.0);
        }
      }
    }
  }
}
