#include "solver/sample.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>

namespace conedem {

World make_world(const Scenario& s) {
  World w;
  w.rng.reseed(static_cast<uint64_t>(s.seed));
  w.params.gravity = Vec3(0.0, 0.0, -s.solver.gravity_m_s2);
  w.params.local_damping = s.solver.local_damping;
  w.params.dt_auto = s.solver.dt_mode == "auto";
  w.params.dt_fixed_s = s.solver.dt_s;
  w.params.dt_safety = s.solver.dt_safety;
  w.params.dt_refresh_steps = s.solver.dt_refresh_steps;
  w.params.skin_m = s.solver.skin_ratio * 2.0 * s.mean_radius_m();
  w.params.damping_normal_ratio = s.contact.damping_normal_ratio;
  w.params.damping_shear_ratio = s.contact.damping_shear_ratio;
  w.params.threads = s.threads;

  Material soil{"soil", s.particles.kn_n_m, s.particles.ks_n_m, s.particles.friction, 0.0};
  Material container{"container", s.walls.kn_n_m, s.walls.ks_n_m, s.walls.friction, 0.0};
  w.add_material(soil);
  w.add_material(container);

  w.add_wall(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), kContainerMaterial));
  if (s.container.shape == "box") {
    const double h = 0.5 * s.container.side_m;
    w.add_wall(make_plane("wall_x-", Vec3(-h, 0, 0), Vec3::UnitX(), kContainerMaterial));
    w.add_wall(make_plane("wall_x+", Vec3(h, 0, 0), -Vec3::UnitX(), kContainerMaterial));
    w.add_wall(make_plane("wall_y-", Vec3(0, -h, 0), Vec3::UnitY(), kContainerMaterial));
    w.add_wall(make_plane("wall_y+", Vec3(0, h, 0), -Vec3::UnitY(), kContainerMaterial));
  } else {
    w.add_wall(make_cylinder_inner("wall_cylinder", 0.0, 0.0, 0.5 * s.container.diameter_m, kContainerMaterial));
  }
  return w;
}

void generate_particles(World& w, const Scenario& s, size_t count) {
  const double r_min = s.particles.radius_min_m, r_max = s.particles.radius_max_m;
  const double spacing = 2.0 * r_max * (1.0 + s.settle.lattice_gap_ratio);
  const double half = s.container.half_width_m();
  const bool box = s.container.shape == "box";
  // Lattice sites of one layer whose whole cell lies inside the section.
  std::vector<std::pair<double, double>> sites;
  const int n_side = static_cast<int>(std::floor(2.0 * half / spacing));
  const double start = -0.5 * n_side * spacing + 0.5 * spacing;
  for (int a = 0; a < n_side; ++a)
    for (int b = 0; b < n_side; ++b) {
      const double x = start + a * spacing, y = start + b * spacing;
      if (!box && std::hypot(x, y) + 0.5 * spacing * std::sqrt(2.0) > half) continue;
      sites.emplace_back(x, y);
    }
  if (sites.empty()) throw ConfigError(box ? "container.side_m" : "container.diameter_m", "too small for one particle");
  size_t placed = 0;
  for (int layer = 0; placed < count; ++layer) {
    const double z = (layer + 0.5) * spacing;
    for (const auto& [x, y] : sites) {
      if (placed == count) break;
      const double r = w.rng.uniform(r_min, r_max);
      // Jitter inside the cell keeps the sphere clear of its neighbours' cells.
      const double room = std::max(0.0, 0.5 * spacing - r);
      const Vec3 c(x + w.rng.uniform(-room, room), y + w.rng.uniform(-room, room), z + w.rng.uniform(-room, room));
      w.add_particle(c, r, s.particles.density_kg_m3, kSoilMaterial);
      ++placed;
    }
  }
}

SettleReport settle(World& w, const SettleConfig& cfg, long long max_steps,
                    const std::function<void(const SettleReport&)>& on_check) {
  SettleReport rep;
  while (rep.steps < max_steps) {
    const long long chunk = std::min<long long>(cfg.check_every_steps, max_steps - rep.steps);
    w.run(chunk);
    rep.steps += chunk;
    rep.final_ratio = w.unbalanced_force_ratio();
    if (on_check) on_check(rep);
    // Both: the mean ratio small, and no particle still in free fall.
    if (rep.final_ratio < cfg.ratio_target && w.max_unbalanced_over_weight() < 0.5) {
      rep.converged = true;
      break;
    }
  }
  return rep;
}

double surface_height(const World& w) {
  double top = 0.0;
  for (size_t i = 0; i < w.p.size(); ++i) top = std::max(top, w.p.pos[i].z() + w.p.radius[i]);
  return top;
}

double porosity(const World& w, const Scenario& s, double height_m) {
  double solid = 0.0;
  for (size_t i = 0; i < w.p.size(); ++i) {
    const double r = w.p.radius[i], z = w.p.pos[i].z();
    if (z - r >= height_m) continue;
    if (z + r <= height_m) {
      solid += 4.0 / 3.0 * M_PI * r * r * r;
    } else {
      const double h = height_m - (z - r);  // height of the cap below the plane
      solid += M_PI * h * h * (3.0 * r - h) / 3.0;
    }
  }
  const double total = s.container.section_area_m2() * height_m;
  return 1.0 - solid / total;
}

World prepare_sample(const Scenario& s, SampleInfo& info, const ProgressFn& progress,
                     const std::function<void(const World&)>& frame) {
  const auto t0 = std::chrono::steady_clock::now();
  World w = make_world(s);
  const size_t count = s.particles.count > 0
                           ? static_cast<size_t>(s.particles.count)
                           : static_cast<size_t>(std::ceil(s.expected_particle_count() * s.settle.fill_factor));
  generate_particles(w, s, count);
  info.n_generated = w.p.size();

  // Deposition with the (usually reduced) deposition friction: frictionless spheres pack
  // densely, which is how the sample approaches the paper's porosity.
  w.materials[kSoilMaterial].friction = s.settle.deposit_friction;
  w.params.local_damping = s.settle.deposit_damping;
  w.invalidate();
  const long long budget = s.settle.max_steps;
  auto report = [&](const char* stage, double base, const SettleReport& r) {
    if (frame) frame(w);
    if (progress) {
      // Progress in log-ratio: from 1 down to the target.
      const double f = std::clamp(std::log(std::max(r.final_ratio, 1e-12)) / std::log(s.settle.ratio_target), 0.0, 1.0);
      progress({base + 0.5 * f, stage,
                "step " + std::to_string(w.step_index) + ", ratio " + std::to_string(r.final_ratio)});
    }
  };
  const SettleReport dep = settle(w, s.settle, budget, [&](const SettleReport& r) { report("deposit", 0.0, r); });
  info.deposit_steps = dep.steps;
  info.deposit_ratio = dep.final_ratio;

  // Trim to the model height: particles whose centre is above it go.
  std::vector<uint8_t> remove(w.p.size(), 0);
  for (size_t i = 0; i < w.p.size(); ++i) remove[i] = w.p.pos[i].z() > s.container.height_m;
  w.remove_particles(remove);
  w.materials[kSoilMaterial].friction = s.particles.friction;
  w.params.local_damping = s.solver.local_damping;
  w.invalidate();
  const SettleReport fin =
      settle(w, s.settle, std::max<long long>(budget - dep.steps, s.settle.check_every_steps),
             [&](const SettleReport& r) { report("settle", 0.5, r); });
  info.final_steps = fin.steps;
  info.final_ratio = fin.final_ratio;
  info.converged = dep.converged && fin.converged;
  for (size_t i = 0; i < w.p.size(); ++i) w.p.pos0[i] = w.p.pos[i];
  info.n_particles = w.p.size();
  info.stats = w.packing_stats();
  info.surface_m = surface_height(w);
  info.porosity = porosity(w, s, std::min(s.container.height_m, info.surface_m));
  info.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (progress) progress({1.0, "settle", "done"});
  return w;
}

BondLayerProps bond_props(const Scenario& s, const LayerConfig& l) {
  BondLayerProps b;
  b.kn_pa_m = l.bond_kn_pa_m;
  b.ks_pa_m = l.bond_ks_pa_m;
  b.tensile_strength_pa = l.bond_tensile_strength_pa;
  b.shear_strength_pa = l.bond_shear_strength_pa;
  b.tan_friction = std::tan(l.bond_friction_angle_deg * M_PI / 180.0);
  (void)s;
  return b;
}

size_t install_layered_bonds(World& w, const Scenario& s, double surface_m) {
  w.bonds.clear();
  for (const auto& l : s.layers) w.bonds.props.push_back(bond_props(s, l));
  w.bonds.moment_factor = s.bonds.moment_factor;
  w.bonds.mohr_coulomb = s.bonds.strength_model == "mohr_coulomb";
  for (size_t i = 0; i < w.p.size(); ++i)
    w.p.layer[i] = static_cast<uint8_t>(layer_index(s.layers, surface_m - w.p.pos[i].z()));
  if (!s.bonds.enabled) return 0;
  const double gap = s.bonds.install_gap_ratio * s.mean_radius_m();
  const size_t n = w.install_bonds(gap, s.bonds.radius_multiplier, [&](const Vec3& mid) {
    return static_cast<uint8_t>(layer_index(s.layers, surface_m - mid.z()));
  });
  // Depth effects (compacted layer, strength gradient) scale each bond's strengths.
  if (s.effects.compacted_layer.enabled || s.effects.strength_gradient.enabled)
    for (size_t k = 0; k < w.bonds.size(); ++k) {
      const double mid_z = 0.5 * (w.p.pos[w.bonds.i[k]].z() + w.p.pos[w.bonds.j[k]].z());
      w.bonds.strength_scale[k] = bond_strength_factor(s.effects, surface_m - mid_z);
    }
  w.invalidate();
  return n;
}

}  // namespace conedem
