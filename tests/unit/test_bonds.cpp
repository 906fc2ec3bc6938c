// Parallel bonds (Potyondy & Cundall 2004) against closed forms.
#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <random>
#include <set>
#include <sstream>

#include "solver/sample.hpp"
#include "solver/world.hpp"
#include "test_util.hpp"

using namespace conedem;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kR = 0.005;

BondLayerProps props(double kn, double ks, double sigma_c, double tau_c) {
  BondLayerProps b;
  b.kn_pa_m = kn;
  b.ks_pa_m = ks;
  b.tensile_strength_pa = sigma_c;
  b.shear_strength_pa = tau_c;
  return b;
}

// Two kinematic spheres just touching (zero gap, so the linear contact carries nothing) joined by
// one bond. The tests then prescribe their motion and read the bond's force and moments.
World bonded_pair(const BondLayerProps& bp, double dt = 1e-6) {
  World w = test::gravity_free_world(0.0, dt);
  w.add_material({"ball", 2e6, 2e6, 0.5, 0.0});
  w.add_particle(Vec3(0, 0, 0), kR, 2650, 0);
  w.add_particle(Vec3(2 * kR, 0, 0), kR, 2650, 0);
  w.motion[0] = w.motion[1] = kKinematic;
  w.bonds.props.push_back(bp);
  w.bonds.add(0, 1, 0, kR);
  return w;
}

// Run until the bond breaks (or max steps); returns the number of steps taken.
long long run_until_broken(World& w, long long max_steps) {
  for (long long s = 0; s < max_steps; ++s) {
    w.step();
    if (w.bonds.state[0] != kBondIntact) return s + 1;
  }
  return -1;
}

const double kArea = kPi * kR * kR, kInertia = kPi * std::pow(kR, 4) / 4, kPolar = kPi * std::pow(kR, 4) / 2;

// A 11 x 11 x 10 lattice of touching 2 mm spheres (1210, enough for two partitions to run in
// parallel) with a bond between every nearest-neighbour pair, stirred by random velocities.
// gap_xy_m: a gap between neighbours in x and y, which then get no bond (only the columns do).
World stirred_bonded_lattice(const BondLayerProps& bp, uint64_t seed, size_t* n_bonds = nullptr,
                             double gap_xy_m = 0.0) {
  Scenario s;
  s.threads = 2;
  s.container.side_m = 0.05;
  s.container.height_m = 0.06;
  World w = make_world(s);
  for (int k = 0; k < 10; ++k)
    for (int iy = 0; iy < 11; ++iy)
      for (int ix = 0; ix < 11; ++ix)
        w.add_particle(Vec3(-0.02 + (0.004 + gap_xy_m) * ix, -0.02 + (0.004 + gap_xy_m) * iy, 0.002 + 0.004 * k),
                       0.002, 2650, 0);
  w.bonds.props.push_back(bp);
  const double bond_gap_m = gap_xy_m > 0.0 ? 0.5 * gap_xy_m : 1e-4;
  const size_t nb = w.install_bonds(bond_gap_m, 1.0, [](const Vec3&) { return uint8_t{0}; });
  if (n_bonds) *n_bonds = nb;
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<double> u(-0.05, 0.05);
  for (auto& v : w.p.vel) v = Vec3(u(gen), u(gen), u(gen));
  return w;
}

}  // namespace

TEST_CASE("bonded pair in pure tension: slope kn A, breaks at sigma_c A", "[bonds][analytic]") {
  // Reference: Potyondy & Cundall (2004) eqs. for the normal force, F = kn A u_n; tensile
  // failure when F / A exceeds sigma_c (no moment in pure tension).
  const double kn = 4e10, sigma_c = 4.27e5, v = 1e-3, dt = 1e-7;
  World w = bonded_pair(props(kn, kn, sigma_c, 1e12), dt);
  w.p.vel[1] = Vec3(v, 0, 0);
  w.run(100);
  // Force-displacement slope.
  const double u = (w.p.pos[1].x() - 2 * kR);
  CHECK(w.bonds.fn[0] == Approx(kn * kArea * u).epsilon(1e-6));
  CHECK(w.p.force[1].x() == Approx(-kn * kArea * u).epsilon(1e-6));  // pulls particle 1 back
  const long long steps = run_until_broken(w, 10000000);
  REQUIRE(steps > 0);
  CHECK(w.bonds.state[0] == kBondBrokenTension);
  // Load at failure: the last intact force step, within one increment (and 1 %).
  const double u_fail = w.p.pos[1].x() - 2 * kR - v * dt;
  CHECK(kn * kArea * u_fail == Approx(sigma_c * kArea).epsilon(1e-2));
}

TEST_CASE("pure shear breaks at tau_c A, pure twist at tau_c J / Rb, pure bending at sigma_c I / Rb", "[bonds][analytic]") {
  // Reference: peripheral stresses of the bond disc, tau = |Fs| / A + beta |Mt| Rb / J and
  // sigma = Fn / A + beta |Mb| Rb / I with beta = 1.
  const double kn = 4e10, ks = 2e10, sigma_c = 5e5, tau_c = 3e5;
  SECTION("shear") {
    World w = bonded_pair(props(kn, ks, 1e12, tau_c), 1e-7);
    const double v = 1e-3;
    w.p.vel[1] = Vec3(0, v, 0);
    REQUIRE(run_until_broken(w, 10000000) > 0);
    CHECK(w.bonds.state[0] == kBondBrokenShear);
    const double u_fail = w.p.pos[1].y() - v * 1e-7;
    CHECK(ks * kArea * u_fail == Approx(tau_c * kArea).epsilon(1e-2));
  }
  SECTION("twist") {
    World w = bonded_pair(props(kn, ks, 1e12, tau_c), 1e-7);
    const double omega = 0.5;  // rad/s about the bond axis
    w.p.angvel[1] = Vec3(omega, 0, 0);
    const long long steps = run_until_broken(w, 10000000);
    REQUIRE(steps > 0);
    CHECK(w.bonds.state[0] == kBondBrokenShear);
    const double theta_fail = omega * 1e-7 * (steps - 1);
    CHECK(ks * kPolar * theta_fail == Approx(tau_c * kPolar / kR).epsilon(1e-2));
  }
  SECTION("bending") {
    World w = bonded_pair(props(kn, ks, sigma_c, 1e12), 1e-7);
    // Opposite spins about z: the contact point stays put, so no shear, only bending.
    const double omega = 0.5;
    w.p.angvel[0] = Vec3(0, 0, -0.5 * omega);
    w.p.angvel[1] = Vec3(0, 0, 0.5 * omega);
    const long long steps = run_until_broken(w, 10000000);
    REQUIRE(steps > 0);
    CHECK(w.bonds.state[0] == kBondBrokenTension);
    const double theta_fail = omega * 1e-7 * (steps - 1);
    CHECK(kn * kInertia * theta_fail == Approx(sigma_c * kInertia / kR).epsilon(1e-2));
    CHECK(w.bonds.fs[0].norm() == 0.0);
  }
}

TEST_CASE("bonded chain under a tip load: springs in series, breaks at the weakest bond", "[bonds][analytic]") {
  // Own derivation: bonds k = 1..N-1 in series carry the same axial force F, each stretching
  // F / (kn A_k), so the tip moves u = F sum_k 1 / (kn A_k). The first bond to fail is the one with
  // the smallest area, at F = sigma_c A_min.
  const double kn = 4e10, sigma_c = 4e5;
  World w;
  w.params.gravity = Vec3::Zero();
  w.params.local_damping = 0.7;  // quasi-static loading
  w.params.dt_auto = true;
  w.params.dt_safety = 0.5;
  w.params.skin_m = 1e-4;
  w.add_material({"ball", 2e6, 2e6, 0.5, 0.0});
  const std::vector<double> radii = {0.005, 0.004, 0.006, 0.0045, 0.005};
  double x = 0.0;
  for (size_t k = 0; k < radii.size(); ++k) {
    if (k) x += radii[k - 1] + radii[k];
    w.add_particle(Vec3(x, 0, 0), radii[k], 2650, 0);
  }
  w.motion[0] = kKinematic;  // clamped end
  w.bonds.props.push_back(props(kn, kn, sigma_c, 1e12));
  double compliance = 0.0, area_min = 1e9;
  for (size_t k = 0; k + 1 < radii.size(); ++k) {
    const double rb = std::min(radii[k], radii[k + 1]);
    w.bonds.add(static_cast<int32_t>(k), static_cast<int32_t>(k + 1), 0, rb);
    compliance += 1.0 / (kn * kPi * rb * rb);
    area_min = std::min(area_min, kPi * rb * rb);
  }
  const size_t tip = radii.size() - 1;
  const double x_tip0 = w.p.pos[tip].x();
  w.external_force.assign(radii.size(), Vec3::Zero());
  const double f_test = 0.5 * sigma_c * area_min;
  w.external_force[tip] = Vec3(f_test, 0, 0);
  w.run(200000);
  CHECK(w.p.pos[tip].x() - x_tip0 == Approx(f_test * compliance).epsilon(1e-3));
  CHECK(w.bonds.counts().intact == 4);
  // Just below the predicted load nothing breaks; just above, exactly one weakest bond does. The
  // load is ramped slowly so that no dynamic overshoot adds to it.
  auto ramp = [&](double from, double to, long long steps) {
    for (long long k = 0; k < steps; k += 100) {
      w.external_force[tip] = Vec3(from + (to - from) * static_cast<double>(k) / steps, 0, 0);
      w.run(100);
    }
    w.external_force[tip] = Vec3(to, 0, 0);
  };
  ramp(f_test, 0.99 * sigma_c * area_min, 400000);
  w.run(100000);
  CHECK(w.bonds.counts().intact == 4);
  // Up to 1 % above: the first failure is one of the weakest bonds (Rb = 0.004 m: bonds 0 and 1).
  // The release then sends a stress wave that may break others; that is dynamics, not the limit.
  int first_broken = -1;
  for (long long k = 0; k < 100000 && first_broken < 0; ++k) {
    w.external_force[tip] = Vec3((0.99 + 0.02 * k / 100000.0) * sigma_c * area_min, 0, 0);
    w.step();
    for (size_t b = 0; b < w.bonds.size(); ++b)
      if (w.bonds.state[b] != kBondIntact) first_broken = static_cast<int>(b);
  }
  REQUIRE(first_broken >= 0);
  CHECK(w.bonds.counts().broken_tension == 1);
  CHECK((first_broken == 0 || first_broken == 1));
}

TEST_CASE("a broken bond never re-forms and the pair then obeys the linear contact law", "[bonds]") {
  World w = bonded_pair(props(4e10, 4e10, 4e5, 1e12), 1e-7);
  w.p.vel[1] = Vec3(1e-2, 0, 0);
  REQUIRE(run_until_broken(w, 10000000) > 0);
  // Push the pair back together through the original distance into overlap, and pull apart.
  w.p.vel[1] = Vec3(-1e-2, 0, 0);
  double max_tension = 0.0;
  for (int s = 0; s < 30000; ++s) {
    const double overlap = 2 * kR - (w.p.pos[1].x() - w.p.pos[0].x());  // at the force evaluation
    w.step();
    // Linear contact only: force on particle 1 = kn_contact * overlap (series of 2e6 and 2e6).
    const double expected = overlap > 0 ? 1e6 * overlap : 0.0;
    REQUIRE(w.p.force[1].x() == Approx(expected).margin(1e-9));
    max_tension = std::max(max_tension, -w.p.force[1].x());
  }
  w.p.vel[1] = Vec3(1e-2, 0, 0);
  w.run(30000);
  CHECK(w.bonds.state[0] == kBondBrokenTension);
  CHECK(w.bonds.counts().intact == 0);
  CHECK(max_tension == 0.0);
  CHECK(w.p.force[1].norm() == 0.0);  // apart again: nothing holds them
}

TEST_CASE("a bonded sample at rest stays at rest with the auto time step", "[bonds][stability]") {
  // Reference: an elastic, damped system at equilibrium has no energy source; an unstable time
  // step would make the kinetic energy grow exponentially. A too-large step must blow up, which
  // shows the check can fail.
  Scenario s;
  s.seed = 8;
  s.container.side_m = 0.03;
  s.container.height_m = 0.03;
  s.particles.radius_min_m = 0.0025;
  s.particles.radius_max_m = 0.003;
  s.settle.ratio_target = 1e-3;
  s.output.vtu = false;
  SampleInfo info;
  const World settled = prepare_sample(s, info);
  auto run_bonded = [&](double safety, long long steps) {
    World w = settled;
    REQUIRE(install_layered_bonds(w, s, s.container.height_m) > 100);
    w.params.dt_safety = safety;
    w.run(1);
    const double ke0 = w.kinetic_energy() + 1e-15;
    double ke_max = ke0;
    for (long long k = 0; k < steps; k += 1000) {
      w.run(1000);
      ke_max = std::max(ke_max, w.kinetic_energy());
      if (!std::isfinite(ke_max) || ke_max > 1e3 * ke0) break;
    }
    return std::make_pair(ke0, ke_max);
  };
  const auto stable = run_bonded(0.8, 100000);
  CHECK(stable.second <= stable.first * 1.0001);
  const auto unstable = run_bonded(4.0, 20000);
  CHECK((!std::isfinite(unstable.second) || unstable.second > 100 * unstable.first));
}

TEST_CASE("layers: bonds take the strength of the layer at their depth", "[bonds][layers]") {
  Scenario s;
  s.layers = paper_layers();
  CHECK(layer_index(s.layers, 0.0) == 0);
  CHECK(layer_index(s.layers, 0.0799) == 0);
  CHECK(layer_index(s.layers, 0.0801) == 1);
  CHECK(layer_index(s.layers, 50.0) == 1);
  World w;
  w.add_material({"ball", 2e6, 2e6, 0.5, 0.0});
  // A vertical column of touching spheres from z = 0.005 to 0.195 m; surface at 0.2 m.
  for (int k = 0; k < 20; ++k) w.add_particle(Vec3(0, 0, 0.005 + 0.01 * k), 0.005, 2650, 0);
  const size_t n = install_layered_bonds(w, s, 0.2);
  CHECK(n == 19);
  for (size_t k = 0; k < w.bonds.size(); ++k) {
    const double mid_z = 0.5 * (w.p.pos[w.bonds.i[k]].z() + w.p.pos[w.bonds.j[k]].z());
    const double expected = (0.2 - mid_z) < 0.08 ? 4.27e5 : 6.4e5;
    CHECK(w.bonds.props[w.bonds.layer[k]].tensile_strength_pa == expected);
  }
}

TEST_CASE("the batched bond law gives bond_one's results bit for bit, failures included", "[bonds][batch]") {
  // Random pairs near contact with random motion and stored loads, two layers, strengths that
  // break some bonds in tension and some in shear; more bonds than one batch holds.
  for (const bool mohr_coulomb : {false, true}) {
    INFO("mohr_coulomb " << mohr_coulomb);
    World w;
    w.add_material({"ball", 2e6, 2e6, 0.5, 0.0});
    Rng rng(17);
    auto u = [&](double a, double b) { return a + (b - a) * rng.uniform(); };
    auto vec = [&](double s) { return Vec3(u(-s, s), u(-s, s), u(-s, s)); };
    const int n_bonds = 301;
    for (int k = 0; k < n_bonds; ++k) {
      const double ri = u(2e-3, 4e-3), rj = u(2e-3, 4e-3);
      const Vec3 xi = vec(0.05);
      const Vec3 axis = vec(1.0).normalized();
      const int a = w.add_particle(xi, ri, 2650, 0);
      const int b = w.add_particle(xi + (ri + rj + u(-2e-4, 2e-4)) * axis, rj, 2650, 0);
      for (int q : {a, b}) {
        w.p.vel[q] = vec(0.05);
        w.p.angvel[q] = vec(20.0);
      }
      w.bonds.add(a, b, static_cast<uint8_t>(k % 2), 0.7 * std::min(ri, rj));
      w.bonds.fn[k] = u(-5.0, 5.0);
      const Vec3 fs = vec(3.0), mb = vec(2e-3);
      w.bonds.fs.set(k, k % 7 == 0 ? Vec3::Zero() : Vec3(fs - fs.dot(axis) * axis));
      w.bonds.mb.set(k, k % 5 == 0 ? Vec3::Zero() : Vec3(mb - mb.dot(axis) * axis));
      w.bonds.mt[k] = u(-1e-3, 1e-3);
      w.bonds.strength_scale[k] = u(0.5, 1.5);
      if (k % 11 == 0) w.bonds.state[k] = kBondBrokenShear;  // broken before: no output
    }
    w.bonds.props.push_back(props(4e10, 3e10, 2.0e5, 1.5e5));
    w.bonds.props.push_back(props(2e10, 2e10, 6.0e5, 5.0e5));
    w.bonds.props[1].tan_friction = 0.4;
    w.bonds.mohr_coulomb = mohr_coulomb;
    w.bonds.moment_factor = 0.8;
    w.dt_s = 2e-6;

    World scalar = w, batched = w;
    std::vector<double> out_scalar(9 * n_bonds, -7.0), out_batched(9 * n_bonds, -7.0);
    std::vector<uint8_t> intact(n_bonds);
    for (int k = 0; k < n_bonds; ++k) {
      Vec3 f, ti, tj;
      intact[k] = scalar.bond_one(k, f, ti, tj);
      if (!intact[k]) continue;
      double* o = out_scalar.data() + 9 * k;
      for (int c = 0; c < 3; ++c) o[c] = f[c], o[3 + c] = ti[c], o[6 + c] = tj[c];
    }
    batched.bond_range(0, n_bonds, out_batched.data());
    int n_tension = 0, n_shear = 0;
    for (int k = 0; k < n_bonds; ++k) {
      INFO("bond " << k);
      REQUIRE(batched.bonds.state[k] == scalar.bonds.state[k]);
      n_tension += scalar.bonds.state[k] == kBondBrokenTension;
      n_shear += scalar.bonds.state[k] == kBondBrokenShear && k % 11 != 0;
      CHECK(std::memcmp(&batched.bonds.fn[k], &scalar.bonds.fn[k], sizeof(double)) == 0);
      CHECK(std::memcmp(&batched.bonds.mt[k], &scalar.bonds.mt[k], sizeof(double)) == 0);
      CHECK(std::memcmp(batched.bonds.fs[k].data(), scalar.bonds.fs[k].data(), sizeof(Vec3)) == 0);
      CHECK(std::memcmp(batched.bonds.mb[k].data(), scalar.bonds.mb[k].data(), sizeof(Vec3)) == 0);
      CHECK(std::memcmp(out_batched.data() + 9 * k, out_scalar.data() + 9 * k, 9 * sizeof(double)) == 0);
    }
    // The case covers intact bonds and both failure modes.
    CHECK(n_tension > 5);
    CHECK(n_shear > 5);
    CHECK(n_bonds - n_tension - n_shear - (n_bonds + 10) / 11 > 30);
  }
}

TEST_CASE("a loaded bonded sample on two threads repeats and restarts bit for bit", "[bonds][determinism][checkpoint]") {
  // Enough particles (1210) for the partitions to run in parallel, bonds that carry load and some
  // that break while the step runs them inside the partitioned sweep.
  BondLayerProps weak;
  weak.tensile_strength_pa = weak.shear_strength_pa = 2e4;
  size_t n_bonds = 0;
  const World base = stirred_bonded_lattice(weak, 3, &n_bonds);
  REQUIRE(base.p.size() == 1210);
  REQUIRE(n_bonds == 2 * 10 * 11 * 10 + 11 * 11 * 9);  // the lattice's nearest neighbours

  World a = base, b = base;
  a.run(3000);
  b.run(3000);
  CHECK(a.state_hash() == b.state_hash());
  const BondCounts c = a.bonds.counts();
  CHECK(c.intact > 0);
  CHECK(c.broken_tension + c.broken_shear > 0);

  World first = base;
  first.run(1500);
  std::stringstream buf;
  first.save(buf);
  World resumed;
  resumed.load(buf);
  resumed.run(1500);
  CHECK(resumed.state_hash() == a.state_hash());
  CHECK(resumed.bonds.counts().intact == c.intact);
}

TEST_CASE("bonds listed in another order run the same once sorted by first particle", "[bonds][determinism]") {
  // The world keeps its bonds in the order of their first particle, stably, which is the order
  // its sweep runs them in. A list with the particles' runs of bonds reversed (each run's own
  // order kept) sorts back into the same list, so the run is the same bit for bit.
  BondLayerProps weak;
  weak.tensile_strength_pa = weak.shear_strength_pa = 2e4;
  const World base = stirred_bonded_lattice(weak, 5);
  const BondList& bl = base.bonds;
  REQUIRE(std::is_sorted(bl.i.begin(), bl.i.end()));
  std::vector<size_t> order(bl.size());
  for (size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return bl.i[a] > bl.i[b]; });
  World shuffled = base;
  BondList reordered;
  reordered.props = bl.props;
  reordered.moment_factor = bl.moment_factor;
  reordered.mohr_coulomb = bl.mohr_coulomb;
  for (size_t k : order) reordered.add(bl.i[k], bl.j[k], bl.layer[k], bl.radius[k], bl.strength_scale[k]);
  shuffled.bonds = reordered;
  REQUIRE_FALSE(std::is_sorted(shuffled.bonds.i.begin(), shuffled.bonds.i.end()));

  World straight = base;
  straight.run(2000);
  shuffled.run(2000);
  CHECK(std::is_sorted(shuffled.bonds.i.begin(), shuffled.bonds.i.end()));
  CHECK(shuffled.bonds.j == straight.bonds.j);
  CHECK(shuffled.bonds.state == straight.bonds.state);
  CHECK(shuffled.state_hash() == straight.state_hash());
  const BondCounts c = straight.bonds.counts();
  CHECK(c.broken_tension + c.broken_shear > 0);  // the failures' bookkeeping is in the comparison
}

TEST_CASE("on a bonded sample the touch test's forms find the same free pairs, bit for bit",
          "[bonds][determinism][fused]") {
  // With fused bonded contacts the touch test runs over the pairs without a bond (their own
  // list). Its forms (the compaction four candidates at a time, the scalar compaction, the
  // branch) must fill the batches with the same pairs in the same order. The columns are bonded,
  // their neighbours in x and y 0.05 mm apart and free: stirred, they collide and part.
  BondLayerProps weak;
  weak.tensile_strength_pa = weak.shear_strength_pa = 2e4;
  size_t n_bonds = 0;
  World base = stirred_bonded_lattice(weak, 3, &n_bonds, 5e-5);
  REQUIRE(n_bonds == 11 * 11 * 9);
  for (auto& v : base.p.vel) v *= 4.0;  // up to 0.2 m/s
  World vector = base, scalar = base, branch = base;
  vector.params.touch_test = scalar.params.touch_test = TouchTest::kCompact;
  scalar.vector_compaction = false;
  branch.params.touch_test = TouchTest::kBranch;
  REQUIRE(vector.fuse_bonded_contacts);
  REQUIRE(base.sort_every_rebuilds == 0);  // particle indices stay put, so pairs can be followed
  std::set<std::pair<int32_t, int32_t>> bonded;
  for (size_t b = 0; b < n_bonds; ++b) bonded.insert({base.bonds.i[b], base.bonds.j[b]});
  // The free pairs touching (a stored shear force) step by step, and how often one parted.
  size_t free_touching = 0, free_parted = 0;
  std::set<std::pair<int32_t, int32_t>> before;
  for (int s = 0; s < 2000; ++s) {
    vector.step();
    std::set<std::pair<int32_t, int32_t>> now;
    for (size_t k = 0; k < vector.contacts.size(); ++k) {
      const std::pair<int32_t, int32_t> pair{vector.contacts.i[k], vector.contacts.j[k]};
      if (vector.contacts.shear[k].norm() > 0.0 && !bonded.count(pair)) now.insert(pair);
    }
    free_touching += now.size();
    for (const auto& pair : before) free_parted += !now.count(pair);
    before.swap(now);
  }
  scalar.run(2000);
  branch.run(2000);
  CHECK(free_touching > 1000);
  CHECK(free_parted > 100);
  CHECK(branch.touch_branch_steps() == 2000);
  CHECK(vector.touch_branch_steps() == 0);
  CHECK(scalar.state_hash() == vector.state_hash());
  CHECK(branch.state_hash() == vector.state_hash());
}

TEST_CASE("a bonded pair pressed and sheared: bond and linear contact act in parallel, fused or not",
          "[bonds][analytic][fused]") {
  // Bond kn = ks = 4e10 Pa/m over A = pi R^2, contact kn = ks = 1e6 N/m (2e6 in series with 2e6).
  // Pressed by delta the pair pushes back with kn_b A delta (the bond, incremental) + kn_c delta (the
  // contact, from the overlap); sheared by u below the contact's slip limit, -(ks_b A + ks_c) u.
  // The fused form runs the contact in the bond's lane, the separate one through the touch test.
  const double kn_c = 1e6, ks_c = 1e6, v = 1e-3, dt = 1e-6;
  for (const bool fused : {true, false}) {
    CAPTURE(fused);
    World w = bonded_pair(props(4e10, 4e10, 1e12, 1e12), dt);
    w.fuse_bonded_contacts = fused;
    w.p.vel[1] = Vec3(-v, 0, 0);
    for (int s = 0; s < 10000; ++s) {  // delta grows to 1e-5 m
      const double overlap = 2 * kR - (w.p.pos[1].x() - w.p.pos[0].x());
      w.step();
      // The bond's own part from its stored force, the contact's from the overlap: each once.
      REQUIRE(w.p.force[1].x() == Approx(-w.bonds.fn[0] + (overlap > 0 ? kn_c * overlap : 0.0)).epsilon(1e-12));
    }
    const double delta = 2 * kR - (w.p.pos[1].x() - w.p.pos[0].x());
    CHECK(delta == Approx(1e-5).epsilon(1e-9));
    CHECK(w.p.force[1].x() == Approx((4e10 * kArea + kn_c) * delta).epsilon(2e-4));
    // Shear by u = 2e-6 m (the contact would slip at 0.5 kn_c delta / ks_c = 5e-6 m).
    w.p.vel[1] = Vec3(0, v, 0);
    w.run(2000);
    const double u = w.p.pos[1].y() - w.p.pos[0].y();
    CHECK(u == Approx(2e-6).epsilon(1e-9));
    CHECK(w.p.force[1].y() == Approx(-(4e10 * kArea + ks_c) * u).epsilon(2e-3));
    REQUIRE(w.contacts.size() == 1);
    CHECK(w.contacts.shear[0].y() == Approx(-ks_c * u).epsilon(2e-3));  // the contact's history alone
    CHECK(w.bonds.state[0] == kBondIntact);
    // Pulled apart: the contact lets go and forgets its shear force, the bond holds the pair.
    w.p.vel[1] = Vec3(v, 0, 0);
    w.run(20000);
    CHECK(2 * kR - (w.p.pos[1].x() - w.p.pos[0].x()) < 0.0);
    CHECK(w.contacts.shear[0].norm() == 0.0);
    const Vec3 n = (w.p.pos[1] - w.p.pos[0]).normalized();
    CHECK((w.p.force[1] - (-w.bonds.fn[0] * n + w.bonds.fs[0])).norm() < 1e-9 * w.p.force[1].norm());
  }
}

TEST_CASE("a bonded pair sheared past its contact's slip limit: the contact slides at mu fn, fused or not",
          "[bonds][analytic][fused]") {
  // Pressed by delta = 1e-5 m, then sheared by u = 1.5e-5 m: the contact (kn = ks = 1e6 N/m,
  // mu = 0.5) sticks up to 0.5 kn delta / ks = 5e-6 m and then slides with its shear force at
  // mu kn delta (about 5 N), while the strong bond stays elastic, -ks_b A u.
  const double kn_c = 1e6, v = 1e-3, dt = 1e-6;
  for (const bool fused : {true, false}) {
    CAPTURE(fused);
    World w = bonded_pair(props(4e10, 4e10, 1e12, 1e12), dt);
    w.fuse_bonded_contacts = fused;
    w.p.vel[1] = Vec3(-v, 0, 0);
    w.run(10000);
    const double delta = 2 * kR - (w.p.pos[1].x() - w.p.pos[0].x());
    REQUIRE(delta == Approx(1e-5).epsilon(1e-9));
    w.p.vel[1] = Vec3(0, v, 0);
    // The limit follows the overlap, which shrinks a little as the pair shears (by u^2 / 4R).
    double overlap = delta, ratio_max = 0.0;
    for (int s = 0; s < 15000; ++s) {
      overlap = 2 * kR - (w.p.pos[1] - w.p.pos[0]).norm();  // at the force evaluation
      w.step();
      REQUIRE(w.contacts.size() == 1);
      ratio_max = std::max(ratio_max, w.contacts.shear[0].norm() / (0.5 * kn_c * overlap));
    }
    const double u = w.p.pos[1].y() - w.p.pos[0].y();
    CHECK(u == Approx(1.5e-5).epsilon(1e-9));
    const double slide = 0.5 * kn_c * overlap;
    CHECK(ratio_max == Approx(1.0).epsilon(1e-12));                 // never above the limit
    CHECK(w.contacts.shear[0].norm() == Approx(slide).epsilon(1e-12));  // sliding at it,
    CHECK(w.contacts.shear[0].y() < -0.999 * slide);                     // against the motion
    CHECK(w.p.force[1].y() == Approx(-(4e10 * kArea * u + slide)).epsilon(2e-3));
    CHECK(w.bonds.state[0] == kBondIntact);
  }
}

TEST_CASE("bonded contacts fused into the bond lanes follow the separate form to rounding", "[bonds][fused]") {
  // A loaded bonded sample (1210 particles, two partitions) stirred and run both ways: the same
  // law on the same pairs, only the order of each particle's sums differs, so the states agree to
  // rounding (the run is short enough that the differences do not grow to the packing's scale).
  const World base = stirred_bonded_lattice(BondLayerProps{}, 5);
  World fused = base, separate = base;
  separate.fuse_bonded_contacts = false;
  auto max_differences = [&](double& dx, double& df_over_f) {
    double max_force = 0.0, df = 0.0;
    dx = 0.0;
    for (size_t i = 0; i < base.p.size(); ++i) {
      dx = std::max(dx, (fused.p.pos[i] - separate.p.pos[i]).norm());
      max_force = std::max(max_force, separate.p.force[i].norm());
      df = std::max(df, (fused.p.force[i] - separate.p.force[i]).norm());
    }
    df_over_f = df / max_force;
  };
  double dx, df_over_f;
  fused.step();
  separate.step();
  max_differences(dx, df_over_f);
  CHECK(df_over_f < 1e-13);  // one step: rounding (measured 1.1e-16)
  fused.run(199);
  separate.run(199);
  max_differences(dx, df_over_f);
  // 200 steps: measured 2.6e-16 m. Later the rounding differences grow (a contact's slip or touch
  // decision at its threshold flips: at 300 steps forces differ by about 1 % where positions still
  // agree to 4e-12 m), as between any two summation orders of a chaotic packing.
  CHECK(dx < 1e-13);
  size_t touching = 0;
  for (size_t k = 0; k < fused.contacts.size(); ++k) touching += fused.contacts.shear[k].norm() > 0.0;
  CHECK(touching > 100);  // contacts with shear history: the fused lanes ran them
  CHECK(fused.bonds.counts().intact == separate.bonds.counts().intact);
  CHECK(fused.state_hash() != separate.state_hash());  // two forms indeed (sums in another order)
}
