#include "solver/world.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <istream>
#include <ostream>
#include <stdexcept>

namespace conedem {

static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 must be three packed doubles");

namespace {

inline double series(double a, double b) { return (a > 0.0 && b > 0.0) ? a * b / (a + b) : 0.0; }

inline double sgn(double x) { return (x > 0.0) - (x < 0.0); }

// Keep the stored shear force in the current tangent plane: rotate it with the pair's mean spin
// about the normal (small-angle), project it onto the plane, and restore its magnitude, so that a
// rigid rotation of the pair changes neither its magnitude nor its orientation relative to the
// pair (objectivity).
inline void rotate_shear(Vec3& fs, const Vec3& n, double twist_angle) {
  const double mag2 = fs.squaredNorm();
  if (mag2 == 0.0) return;
  fs += twist_angle * n.cross(fs);
  fs -= fs.dot(n) * n;
  const double new2 = fs.squaredNorm();
  if (new2 > 0.0) fs *= std::sqrt(mag2 / new2);
}

// Carry the history of pairs present in both the old and the new sorted lists.
template <class Key>
void merge_history(const std::vector<Key>& old_keys, const std::vector<Vec3>& old_shear,
                   const std::vector<Key>& new_keys, std::vector<Vec3>& new_shear) {
  new_shear.assign(new_keys.size(), Vec3::Zero());
  size_t a = 0;
  for (size_t b = 0; b < new_keys.size() && a < old_keys.size(); ++b) {
    while (a < old_keys.size() && old_keys[a] < new_keys[b]) ++a;
    if (a < old_keys.size() && old_keys[a] == new_keys[b]) new_shear[b] = old_shear[a];
  }
}

inline uint64_t pair_key(int32_t i, int32_t j) {
  return (static_cast<uint64_t>(static_cast<uint32_t>(i)) << 32) | static_cast<uint32_t>(j);
}

}  // namespace

int World::add_particle(const Vec3& x, double radius, double density, uint16_t material) {
  const int64_t identity = p.id.empty() ? 0 : *std::max_element(p.id.begin(), p.id.end()) + 1;
  const int k = p.add(x, radius, density, material, identity);
  motion.push_back(kDynamic);
  invalidate();
  return k;
}

int World::add_material(const Material& m) {
  materials.push_back(m);
  invalidate();
  return static_cast<int>(materials.size() - 1);
}

int World::add_wall(const Wall& w) {
  walls.push_back(w);
  invalidate();
  return static_cast<int>(walls.size() - 1);
}

void World::invalidate() {
  need_rebuild_ = true;
  pair_props_.clear();
}

void World::refresh_props() {
  n_materials_ = materials.size();
  pair_props_.assign(n_materials_ * n_materials_, PairProps{});
  for (size_t a = 0; a < n_materials_; ++a)
    for (size_t b = 0; b < n_materials_; ++b) {
      PairProps& pp = pair_props_[a * n_materials_ + b];
      pp.kn = series(materials[a].kn_n_m, materials[b].kn_n_m);
      pp.ks = series(materials[a].ks_n_m, materials[b].ks_n_m);
      pp.mu = std::min(materials[a].friction, materials[b].friction);
      pp.mu_roll = std::min(materials[a].rolling_friction, materials[b].rolling_friction);
    }
}

void World::check_cancel() const {
  if (cancel && cancel->load(std::memory_order_relaxed)) throw Cancelled();
}

void World::rebuild_neighbors() {
  if (pair_props_.empty() || n_materials_ != materials.size()) refresh_props();
  // Pairs: build the new sorted list, then carry history from the old one.
  grid_.build_pairs(p.pos, p.radius, params.skin_m, new_i_, new_j_, params.threads);
  std::vector<uint64_t> old_keys(contacts.size()), new_keys(new_i_.size());
  for (size_t k = 0; k < contacts.size(); ++k) old_keys[k] = pair_key(contacts.i[k], contacts.j[k]);
  for (size_t k = 0; k < new_i_.size(); ++k) new_keys[k] = pair_key(new_i_[k], new_j_[k]);
  std::vector<Vec3> new_shear;
  merge_history(old_keys, contacts.shear, new_keys, new_shear);
  contacts.i.swap(new_i_);
  contacts.j.swap(new_j_);
  contacts.shear.swap(new_shear);
  ref_pos_ = p.pos;
  max_disp2_ = 0.0;
  rebuild_wall_candidates();
  need_rebuild_ = false;
  ++n_rebuilds_;
}

void World::rebuild_wall_candidates() {
  std::vector<uint64_t> old_keys(wall_contacts.size());
  for (size_t k = 0; k < wall_contacts.size(); ++k)
    old_keys[k] = pair_key(wall_contacts.wall[k], wall_contacts.particle[k]);
  std::vector<int32_t> nw, np;
  for (size_t w = 0; w < walls.size(); ++w) {
    if (!walls[w].active) continue;
    for (size_t i = 0; i < p.size(); ++i) {
      double gap;
      Vec3 n, cp;
      if (wall_geometry(walls[w], p.pos[i], gap, n, cp) && gap - p.radius[i] < params.skin_m) {
        nw.push_back(static_cast<int32_t>(w));
        np.push_back(static_cast<int32_t>(i));
      }
    }
  }
  std::vector<uint64_t> new_keys(nw.size());
  for (size_t k = 0; k < nw.size(); ++k) new_keys[k] = pair_key(nw[k], np[k]);
  std::vector<Vec3> new_shear;
  merge_history(old_keys, wall_contacts.shear, new_keys, new_shear);
  wall_contacts.wall.swap(nw);
  wall_contacts.particle.swap(np);
  wall_contacts.shear.swap(new_shear);
  wall_ref_origin_.resize(walls.size());
  for (size_t w = 0; w < walls.size(); ++w) wall_ref_origin_[w] = walls[w].origin;
}

template <bool kDashpot>
void World::particle_forces() {
  const size_t nc = contacts.size();
  const double dt = dt_s;
  const double zeta_n = params.damping_normal_ratio, zeta_s = params.damping_shear_ratio;
  const double cn_abs = params.dashpot_normal_pp_n_s_m;
  for (size_t k = 0; k < nc; ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const Vec3 d = p.pos[j] - p.pos[i];
    const double rsum = p.radius[i] + p.radius[j];
    const double dist2 = d.squaredNorm();
    if (dist2 >= rsum * rsum) {
      contacts.shear[k].setZero();  // separated: the contact and its history end
      continue;
    }
    const double dist = std::sqrt(dist2);
    const Vec3 n = d / dist;
    const double overlap = rsum - dist;
    const PairProps& pp = props(p.material[i], p.material[j]);
    // Contact point in the middle of the overlap: a rigid motion of the pair gives zero relative
    // velocity there.
    const Vec3 arm_i = n * (p.radius[i] - 0.5 * overlap);
    const Vec3 arm_j = -n * (p.radius[j] - 0.5 * overlap);
    const Vec3 vrel = (p.vel[j] + p.angvel[j].cross(arm_j)) - (p.vel[i] + p.angvel[i].cross(arm_i));
    const double vn = vrel.dot(n);
    const Vec3 vt = vrel - vn * n;

    // Normal part: linear spring (never tensile) + optional dashpot.
    double fn = pp.kn * overlap;
    double cn = 0.0, cs = 0.0;
    if constexpr (kDashpot) {
      const double m_eff = 1.0 / (p.inv_mass[i] + p.inv_mass[j]);
      cn = cn_abs > 0.0 ? cn_abs : 2.0 * zeta_n * std::sqrt(m_eff * pp.kn);
      cs = 2.0 * zeta_s * std::sqrt(m_eff * pp.ks);
      fn -= cn * vn;
    }
    // Tangential part: incremental spring, rotated with the contact plane, Coulomb slip.
    Vec3 fs = contacts.shear[k];
    rotate_shear(fs, n, 0.5 * (p.angvel[i] + p.angvel[j]).dot(n) * dt);
    fs -= pp.ks * dt * vt;
    const double fs_max = pp.mu * std::abs(fn);
    const double fs2 = fs.squaredNorm();
    bool slipping = false;
    if (fs2 > fs_max * fs_max) {
      fs *= fs_max / std::sqrt(fs2);
      slipping = true;
    }
    contacts.shear[k] = fs;
    Vec3 f = fn * n + fs;
    if constexpr (kDashpot) {
      if (!slipping) f -= cs * vt;
    }
    p.force[j] += f;
    p.force[i] -= f;
    p.torque[j] += arm_j.cross(f);
    p.torque[i] -= arm_i.cross(f);
  }
}

template <bool kDashpot>
void World::wall_forces() {
  const double dt = dt_s;
  const double zeta_n = params.damping_normal_ratio, zeta_s = params.damping_shear_ratio;
  const double cn_abs = params.dashpot_normal_pw_n_s_m;
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) {
      wall_contacts.shear[k].setZero();
      continue;
    }
    const double overlap = p.radius[i] - gap;
    const PairProps& pp = props(p.material[i], w.material);
    const Vec3 arm = -n * (p.radius[i] - 0.5 * overlap);
    const Vec3 vrel = p.vel[i] + p.angvel[i].cross(arm) - w.velocity;  // particle relative to wall
    const double vn = vrel.dot(n);
    const Vec3 vt = vrel - vn * n;
    double fn = pp.kn * overlap;
    double cs = 0.0;
    if constexpr (kDashpot) {
      const double m_eff = p.mass[i];
      const double cn = cn_abs > 0.0 ? cn_abs : 2.0 * zeta_n * std::sqrt(m_eff * pp.kn);
      cs = 2.0 * zeta_s * std::sqrt(m_eff * pp.ks);
      fn -= cn * vn;
    }
    Vec3 fs = wall_contacts.shear[k];
    rotate_shear(fs, n, p.angvel[i].dot(n) * 0.5 * dt);
    fs -= pp.ks * dt * vt;
    const double fs_max = pp.mu * std::abs(fn);
    const double fs2 = fs.squaredNorm();
    bool slipping = false;
    if (fs2 > fs_max * fs_max) {
      fs *= fs_max / std::sqrt(fs2);
      slipping = true;
    }
    wall_contacts.shear[k] = fs;
    Vec3 f = fn * n + fs;
    if constexpr (kDashpot) {
      if (!slipping) f -= cs * vt;
    }
    p.force[i] += f;
    p.torque[i] += arm.cross(f);
    w.force -= f;
    ++w.n_contacts;
  }
}

void World::compute_forces() {
  for (size_t i = 0; i < p.size(); ++i) {
    p.force[i].setZero();
    p.torque[i].setZero();
  }
  for (auto& w : walls) {
    w.force.setZero();
    w.n_contacts = 0;
  }
  // The contact law's parts are chosen once per step, not per pair.
  const bool dashpot = params.damping_normal_ratio > 0.0 || params.damping_shear_ratio > 0.0 ||
                       params.dashpot_normal_pp_n_s_m > 0.0 || params.dashpot_normal_pw_n_s_m > 0.0;
  if (dashpot) {
    particle_forces<true>();
    wall_forces<true>();
  } else {
    particle_forces<false>();
    wall_forces<false>();
  }
  if (bonds.size()) bond_forces();
  if (!external_force.empty())
    for (size_t i = 0; i < p.size() && i < external_force.size(); ++i) p.force[i] += external_force[i];
}

void World::integrate() {
  const double dt = dt_s;
  const double alpha = params.local_damping;
  const Vec3 g = params.gravity;
  double max_d2 = max_disp2_;
  for (size_t i = 0; i < p.size(); ++i) {
    if (motion[i] == kDynamic) {
      Vec3 f = p.force[i] + p.mass[i] * g;
      Vec3 t = p.torque[i];
      if (alpha > 0.0) {
        for (int c = 0; c < 3; ++c) {
          f[c] -= alpha * std::abs(f[c]) * sgn(p.vel[i][c]);
          t[c] -= alpha * std::abs(t[c]) * sgn(p.angvel[i][c]);
        }
      }
      p.vel[i] += (dt * p.inv_mass[i]) * f;
      p.angvel[i] += (dt * p.inv_inertia[i]) * t;
    }
    p.pos[i] += dt * p.vel[i];
    max_d2 = std::max(max_d2, (p.pos[i] - ref_pos_[i]).squaredNorm());
  }
  max_disp2_ = max_d2;
  for (auto& w : walls) w.origin += dt * w.velocity;
}

double World::estimate_dt() const {
  // Every active spring of a body counts: translational sum of max(kn, ks) per contact, rotational
  // sum of ks * arm^2. A body without contacts is given one contact of its own material so that
  // free-flying bodies never get a step that the first impact cannot survive.
  const size_t n = p.size();
  if (n == 0) return params.dt_fixed_s;
  std::vector<double> kt(n, 0.0), kr(n, 0.0);
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double rsum = p.radius[i] + p.radius[j];
    if ((p.pos[j] - p.pos[i]).squaredNorm() >= rsum * rsum) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    const double k_t = std::max(pp.kn, pp.ks);
    kt[i] += k_t;
    kt[j] += k_t;
    kr[i] += pp.ks * p.radius[i] * p.radius[i];
    kr[j] += pp.ks * p.radius[j] * p.radius[j];
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 nn, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, nn, cp) || gap >= p.radius[i]) continue;
    const PairProps& pp = props(p.material[i], w.material);
    kt[i] += std::max(pp.kn, pp.ks);
    kr[i] += pp.ks * p.radius[i] * p.radius[i];
  }
  for (size_t k = 0; k < bonds.size(); ++k) {
    if (bonds.state[k] != kBondIntact) continue;
    const int32_t i = bonds.i[k], j = bonds.j[k];
    const BondLayerProps& pr = bonds.props[bonds.layer[k]];
    const double rb = bonds.radius[k];
    const double k_t = std::max(pr.kn_pa_m, pr.ks_pa_m) * bond_area(rb);
    const double k_r = std::max(pr.kn_pa_m * bond_inertia(rb), pr.ks_pa_m * bond_polar(rb));
    kt[i] += k_t;
    kt[j] += k_t;
    kr[i] += k_r + pr.ks_pa_m * bond_area(rb) * p.radius[i] * p.radius[i];
    kr[j] += k_r + pr.ks_pa_m * bond_area(rb) * p.radius[j] * p.radius[j];
  }
  double dt2_min = 1e300;
  for (size_t i = 0; i < n; ++i) {
    if (motion[i] != kDynamic) continue;
    double k_t = kt[i], k_r = kr[i];
    if (k_t == 0.0) {
      const PairProps& pp = props(p.material[i], p.material[i]);
      k_t = std::max(pp.kn, pp.ks);
      k_r = pp.ks * p.radius[i] * p.radius[i];
    }
    dt2_min = std::min(dt2_min, p.mass[i] / k_t);
    if (k_r > 0.0) dt2_min = std::min(dt2_min, 1.0 / (p.inv_inertia[i] * k_r));
  }
  if (dt2_min >= 1e300) return params.dt_fixed_s;
  return params.dt_safety * std::sqrt(dt2_min);
}

void World::step() {
  if (pair_props_.empty() || n_materials_ != materials.size()) refresh_props();
  if (ref_pos_.size() != p.size()) need_rebuild_ = true;
  const double half_skin = 0.5 * params.skin_m;
  if (need_rebuild_ || max_disp2_ > half_skin * half_skin) {
    rebuild_neighbors();
    if (params.dt_auto) dt_s = estimate_dt();
  } else {
    // Walls move too: a wall and a particle approaching each other close the gap together.
    double wall_move2 = 0.0;
    for (size_t w = 0; w < walls.size(); ++w)
      wall_move2 = std::max(wall_move2, (walls[w].origin - wall_ref_origin_[w]).squaredNorm());
    if (wall_move2 > 0.0 && std::sqrt(wall_move2) + std::sqrt(max_disp2_) > half_skin) rebuild_wall_candidates();
    if (params.dt_auto && step_index % params.dt_refresh_steps == 0) dt_s = estimate_dt();
  }
  if (!params.dt_auto) dt_s = params.dt_fixed_s;
  if (dt_s <= 0.0) dt_s = estimate_dt();
  compute_forces();
  integrate();
  time_s += dt_s;
  ++step_index;
}

void World::run(long long n_steps, long long every, const std::function<void()>& observe) {
  for (long long s = 0; s < n_steps; ++s) {
    step();
    if ((s & 127) == 0) check_cancel();
    if (every > 0 && observe && (s + 1) % every == 0) observe();
  }
}

double World::kinetic_energy() const {
  double ke = 0.0;
  for (size_t i = 0; i < p.size(); ++i)
    ke += 0.5 * p.mass[i] * p.vel[i].squaredNorm() + 0.5 / p.inv_inertia[i] * p.angvel[i].squaredNorm();
  return ke;
}

Energy World::energy() const {
  Energy e;
  for (size_t i = 0; i < p.size(); ++i) {
    e.kinetic_translation_j += 0.5 * p.mass[i] * p.vel[i].squaredNorm();
    e.kinetic_rotation_j += 0.5 / p.inv_inertia[i] * p.angvel[i].squaredNorm();
    e.gravity_j -= p.mass[i] * params.gravity.dot(p.pos[i]);
  }
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double dist = (p.pos[j] - p.pos[i]).norm();
    const double overlap = p.radius[i] + p.radius[j] - dist;
    if (overlap <= 0.0) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    e.strain_contact_j += 0.5 * pp.kn * overlap * overlap;
    if (pp.ks > 0.0) e.strain_contact_j += 0.5 * contacts.shear[k].squaredNorm() / pp.ks;
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    const double overlap = p.radius[i] - gap;
    const PairProps& pp = props(p.material[i], w.material);
    e.strain_contact_j += 0.5 * pp.kn * overlap * overlap;
    if (pp.ks > 0.0) e.strain_contact_j += 0.5 * wall_contacts.shear[k].squaredNorm() / pp.ks;
  }
  return e;
}

double World::unbalanced_force_ratio() const {
  double sum_unbalanced = 0.0;
  size_t n_dyn = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    if (motion[i] != kDynamic) continue;
    sum_unbalanced += (p.force[i] + p.mass[i] * params.gravity).norm();
    ++n_dyn;
  }
  double sum_contact = 0.0;
  size_t n_c = 0;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double overlap = p.radius[i] + p.radius[j] - (p.pos[j] - p.pos[i]).norm();
    if (overlap <= 0.0) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    sum_contact += std::hypot(pp.kn * overlap, contacts.shear[k].norm());
    ++n_c;
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    const PairProps& pp = props(p.material[i], w.material);
    sum_contact += std::hypot(pp.kn * (p.radius[i] - gap), wall_contacts.shear[k].norm());
    ++n_c;
  }
  if (n_dyn == 0) return 0.0;
  if (n_c == 0) return 1.0;  // nothing carries load yet: not in equilibrium
  return (sum_unbalanced / n_dyn) / (sum_contact / n_c);
}

double World::max_unbalanced_over_weight() const {
  const double g = params.gravity.norm();
  if (g == 0.0) return 0.0;
  double worst = 0.0;
  for (size_t i = 0; i < p.size(); ++i) {
    if (motion[i] != kDynamic) continue;
    worst = std::max(worst, (p.force[i] + p.mass[i] * params.gravity).norm() / (p.mass[i] * g));
  }
  return worst;
}

PackingStats World::packing_stats() const {
  PackingStats s;
  s.n_particles = p.size();
  double r_mean = 0.0;
  for (double r : p.radius) r_mean += r;
  if (!p.radius.empty()) r_mean /= p.radius.size();
  double max_overlap = 0.0;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double overlap = p.radius[i] + p.radius[j] - (p.pos[j] - p.pos[i]).norm();
    if (overlap <= 0.0) continue;
    ++s.n_contacts;
    max_overlap = std::max(max_overlap, overlap);
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    ++s.n_wall_contacts;
    max_overlap = std::max(max_overlap, p.radius[i] - gap);
  }
  s.mean_coordination = s.n_particles ? 2.0 * s.n_contacts / s.n_particles : 0.0;
  s.max_overlap_ratio = r_mean > 0.0 ? max_overlap / r_mean : 0.0;
  return s;
}

size_t World::install_bonds(double gap_m, double radius_multiplier,
                            const std::function<uint8_t(const Vec3&)>& layer_of) {
  std::vector<int32_t> ci, cj;
  grid_.build_pairs(p.pos, p.radius, std::max(gap_m, 0.0), ci, cj, params.threads);
  size_t added = 0;
  for (size_t k = 0; k < ci.size(); ++k) {
    const int32_t i = ci[k], j = cj[k];
    const double gap = (p.pos[j] - p.pos[i]).norm() - p.radius[i] - p.radius[j];
    if (gap >= gap_m) continue;
    const Vec3 mid = 0.5 * (p.pos[i] + p.pos[j]);
    bonds.add(i, j, layer_of(mid), radius_multiplier * std::min(p.radius[i], p.radius[j]));
    ++added;
  }
  return added;
}

double World::total_mass() const {
  double m = 0.0;
  for (double x : p.mass) m += x;
  return m;
}

void World::remove_particles(const std::vector<uint8_t>& flag) {
  const std::vector<int> map = p.remove_if(flag);
  std::vector<uint8_t> new_motion;
  for (size_t i = 0; i < motion.size(); ++i)
    if (map[i] >= 0) new_motion.push_back(motion[i]);
  motion.swap(new_motion);
  ContactList c;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int a = map[contacts.i[k]], b = map[contacts.j[k]];
    if (a < 0 || b < 0) continue;
    c.i.push_back(a);
    c.j.push_back(b);
    c.shear.push_back(contacts.shear[k]);
  }
  contacts = std::move(c);
  WallContactList wc;
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const int a = map[wall_contacts.particle[k]];
    if (a < 0) continue;
    wc.wall.push_back(wall_contacts.wall[k]);
    wc.particle.push_back(a);
    wc.shear.push_back(wall_contacts.shear[k]);
  }
  wall_contacts = std::move(wc);
  BondList nb;
  nb.props = bonds.props;
  nb.moment_factor = bonds.moment_factor;
  nb.mohr_coulomb = bonds.mohr_coulomb;
  for (size_t k = 0; k < bonds.size(); ++k) {
    const int a = map[bonds.i[k]], b = map[bonds.j[k]];
    if (a < 0 || b < 0) continue;
    nb.add(a, b, bonds.layer[k], bonds.radius[k]);
    const size_t q = nb.size() - 1;
    nb.state[q] = bonds.state[k];
    nb.fn[q] = bonds.fn[k];
    nb.fs[q] = bonds.fs[k];
    nb.mt[q] = bonds.mt[k];
    nb.mb[q] = bonds.mb[k];
  }
  bonds = std::move(nb);
  if (!external_force.empty()) {
    std::vector<Vec3> ef;
    for (size_t i = 0; i < map.size() && i < external_force.size(); ++i)
      if (map[i] >= 0) ef.push_back(external_force[i]);
    external_force.swap(ef);
  }
  need_rebuild_ = true;
}

void World::sort_spatially() {
  if (p.size() < 2) return;
  const double r_max = *std::max_element(p.radius.begin(), p.radius.end());
  const std::vector<int> order = grid_.spatial_order(p.pos, 2.0 * r_max + params.skin_m);
  std::vector<int> inverse(order.size());
  for (size_t k = 0; k < order.size(); ++k) inverse[order[k]] = static_cast<int>(k);
  p.permute(order);
  std::vector<uint8_t> m2(order.size());
  for (size_t k = 0; k < order.size(); ++k) m2[k] = motion[order[k]];
  motion.swap(m2);
  // Remap and re-sort the contact history by the new indices (i < j kept).
  struct Item {
    uint64_t key;
    Vec3 shear;
  };
  std::vector<Item> items;
  items.reserve(contacts.size());
  for (size_t k = 0; k < contacts.size(); ++k) {
    int a = inverse[contacts.i[k]], b = inverse[contacts.j[k]];
    Vec3 s = contacts.shear[k];
    if (a > b) {
      std::swap(a, b);
      s = -s;  // the stored force acts on the second particle of the pair
    }
    items.push_back({pair_key(a, b), s});
  }
  std::sort(items.begin(), items.end(), [](const Item& x, const Item& y) { return x.key < y.key; });
  for (size_t k = 0; k < items.size(); ++k) {
    contacts.i[k] = static_cast<int32_t>(items[k].key >> 32);
    contacts.j[k] = static_cast<int32_t>(items[k].key & 0xffffffffu);
    contacts.shear[k] = items[k].shear;
  }
  for (size_t k = 0; k < bonds.size(); ++k) {
    int a = inverse[bonds.i[k]], b = inverse[bonds.j[k]];
    if (a > b) {
      std::swap(a, b);
      bonds.fs[k] = -bonds.fs[k];  // forces and moments are stored as acting on the second particle
      bonds.mb[k] = -bonds.mb[k];
      // the twist about the (reversed) normal keeps its sign: -(-m) along -n
    }
    bonds.i[k] = a;
    bonds.j[k] = b;
  }
  if (!external_force.empty()) {
    std::vector<Vec3> ef(order.size());
    for (size_t k = 0; k < order.size(); ++k) ef[k] = external_force[order[k]];
    external_force.swap(ef);
  }
  std::vector<Item> witems;
  for (size_t k = 0; k < wall_contacts.size(); ++k)
    witems.push_back({pair_key(wall_contacts.wall[k], inverse[wall_contacts.particle[k]]), wall_contacts.shear[k]});
  std::sort(witems.begin(), witems.end(), [](const Item& x, const Item& y) { return x.key < y.key; });
  for (size_t k = 0; k < witems.size(); ++k) {
    wall_contacts.wall[k] = static_cast<int32_t>(witems[k].key >> 32);
    wall_contacts.particle[k] = static_cast<int32_t>(witems[k].key & 0xffffffffu);
    wall_contacts.shear[k] = witems[k].shear;
  }
  need_rebuild_ = true;
}

// ---------------------------------------------------------------- checkpoint and hash

namespace {

constexpr char kMagic[8] = {'C', 'D', 'E', 'M', 'C', 'K', 'P', '2'};

struct Writer {
  std::ostream& out;
  template <class T>
  void pod(const T& v) {
    out.write(reinterpret_cast<const char*>(&v), sizeof(T));
  }
  template <class T>
  void vec(const std::vector<T>& v) {
    const uint64_t n = v.size();
    pod(n);
    if (n) out.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(n * sizeof(T)));
  }
  void str(const std::string& s) {
    const uint64_t n = s.size();
    pod(n);
    out.write(s.data(), static_cast<std::streamsize>(n));
  }
};

struct Reader {
  std::istream& in;
  template <class T>
  void pod(T& v) {
    in.read(reinterpret_cast<char*>(&v), sizeof(T));
    if (!in) throw std::runtime_error("checkpoint: truncated file");
  }
  template <class T>
  void vec(std::vector<T>& v) {
    uint64_t n = 0;
    pod(n);
    if (n > (1ull << 34) / sizeof(T)) throw std::runtime_error("checkpoint: corrupt array size");
    v.resize(n);
    if (n) in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(n * sizeof(T)));
    if (!in) throw std::runtime_error("checkpoint: truncated file");
  }
  void str(std::string& s) {
    uint64_t n = 0;
    pod(n);
    if (n > (1u << 20)) throw std::runtime_error("checkpoint: corrupt string");
    s.resize(n);
    in.read(s.data(), static_cast<std::streamsize>(n));
  }
};

template <class A, class W>
void wall_fields(A& a, W& w) {
  a.pod(w.type);
  a.str(w.name);
  a.pod(w.origin);
  a.pod(w.normal);
  a.pod(w.u_axis);
  a.pod(w.half_u);
  a.pod(w.half_v);
  a.pod(w.radius);
  a.pod(w.half_angle_rad);
  a.pod(w.inner_radius);
  a.pod(w.z_min);
  a.pod(w.z_max);
  a.pod(w.velocity);
  a.pod(w.material);
  a.pod(w.active);
  a.pod(w.force);
  a.pod(w.n_contacts);
}

template <class A, class M>
void material_fields(A& a, M& m) {
  a.str(m.name);
  a.pod(m.kn_n_m);
  a.pod(m.ks_n_m);
  a.pod(m.friction);
  a.pod(m.rolling_friction);
}

}  // namespace

void World::save(std::ostream& out) const {
  Writer w{out};
  out.write(kMagic, sizeof kMagic);
  w.pod(time_s);
  w.pod(step_index);
  w.pod(dt_s);
  uint64_t rs[4];
  std::memcpy(rs, rng.raw_state(), sizeof rs);
  w.pod(rs);
  w.pod(params);
  w.vec(p.pos);
  w.vec(p.vel);
  w.vec(p.angvel);
  w.vec(p.force);
  w.vec(p.torque);
  w.vec(p.radius);
  w.vec(p.inv_mass);
  w.vec(p.inv_inertia);
  w.vec(p.material);
  w.vec(p.id);
  w.vec(p.mass);
  w.vec(p.pos0);
  w.vec(p.layer);
  w.vec(motion);
  const uint64_t nm = materials.size();
  w.pod(nm);
  for (const auto& m : materials) material_fields(w, m);
  const uint64_t nw = walls.size();
  w.pod(nw);
  for (const auto& wl : walls) wall_fields(w, wl);
  w.vec(contacts.i);
  w.vec(contacts.j);
  w.vec(contacts.shear);
  w.vec(wall_contacts.wall);
  w.vec(wall_contacts.particle);
  w.vec(wall_contacts.shear);
  w.vec(bonds.i);
  w.vec(bonds.j);
  w.vec(bonds.layer);
  w.vec(bonds.state);
  w.vec(bonds.radius);
  w.vec(bonds.fn);
  w.vec(bonds.fs);
  w.vec(bonds.mt);
  w.vec(bonds.mb);
  w.vec(bonds.props);
  w.pod(bonds.moment_factor);
  w.pod(bonds.mohr_coulomb);
  w.vec(external_force);
  w.vec(ref_pos_);
  w.vec(wall_ref_origin_);
  w.pod(max_disp2_);
  const uint8_t nr = need_rebuild_;
  w.pod(nr);
  if (!out) throw std::runtime_error("checkpoint: write failed");
}

void World::load(std::istream& in) {
  char magic[8];
  in.read(magic, sizeof magic);
  if (!in || std::memcmp(magic, kMagic, sizeof magic) != 0) throw std::runtime_error("checkpoint: not a ConeDEM checkpoint");
  Reader r{in};
  r.pod(time_s);
  r.pod(step_index);
  r.pod(dt_s);
  uint64_t rs[4];
  r.pod(rs);
  rng.set_raw_state(rs);
  r.pod(params);
  r.vec(p.pos);
  r.vec(p.vel);
  r.vec(p.angvel);
  r.vec(p.force);
  r.vec(p.torque);
  r.vec(p.radius);
  r.vec(p.inv_mass);
  r.vec(p.inv_inertia);
  r.vec(p.material);
  r.vec(p.id);
  r.vec(p.mass);
  r.vec(p.pos0);
  r.vec(p.layer);
  r.vec(motion);
  uint64_t nm = 0;
  r.pod(nm);
  if (nm > 65535) throw std::runtime_error("checkpoint: corrupt material count");
  materials.assign(nm, Material{});
  for (auto& m : materials) material_fields(r, m);
  uint64_t nw = 0;
  r.pod(nw);
  if (nw > 65535) throw std::runtime_error("checkpoint: corrupt wall count");
  walls.assign(nw, Wall{});
  for (auto& wl : walls) wall_fields(r, wl);
  r.vec(contacts.i);
  r.vec(contacts.j);
  r.vec(contacts.shear);
  r.vec(wall_contacts.wall);
  r.vec(wall_contacts.particle);
  r.vec(wall_contacts.shear);
  r.vec(bonds.i);
  r.vec(bonds.j);
  r.vec(bonds.layer);
  r.vec(bonds.state);
  r.vec(bonds.radius);
  r.vec(bonds.fn);
  r.vec(bonds.fs);
  r.vec(bonds.mt);
  r.vec(bonds.mb);
  r.vec(bonds.props);
  r.pod(bonds.moment_factor);
  r.pod(bonds.mohr_coulomb);
  r.vec(external_force);
  r.vec(ref_pos_);
  r.vec(wall_ref_origin_);
  r.pod(max_disp2_);
  uint8_t nr = 0;
  r.pod(nr);
  need_rebuild_ = nr != 0;
  const size_t n = p.pos.size();
  if (p.vel.size() != n || p.radius.size() != n || motion.size() != n || contacts.i.size() != contacts.shear.size())
    throw std::runtime_error("checkpoint: inconsistent array sizes");
  refresh_props();
}

void World::save_file(const std::string& path) const {
  std::ofstream out(path, std::ios::binary);
  if (!out) throw std::runtime_error("cannot write checkpoint " + path);
  save(out);
}

void World::load_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read checkpoint " + path);
  load(in);
}

uint64_t World::state_hash() const {
  uint64_t h = 1469598103934665603ull;
  auto mix = [&](const void* data, size_t bytes) {
    const auto* c = static_cast<const unsigned char*>(data);
    for (size_t k = 0; k < bytes; ++k) {
      h ^= c[k];
      h *= 1099511628211ull;
    }
  };
  mix(p.pos.data(), p.pos.size() * sizeof(Vec3));
  mix(p.vel.data(), p.vel.size() * sizeof(Vec3));
  mix(p.angvel.data(), p.angvel.size() * sizeof(Vec3));
  mix(contacts.shear.data(), contacts.shear.size() * sizeof(Vec3));
  mix(wall_contacts.shear.data(), wall_contacts.shear.size() * sizeof(Vec3));
  mix(bonds.fn.data(), bonds.fn.size() * sizeof(double));
  mix(bonds.fs.data(), bonds.fs.size() * sizeof(Vec3));
  mix(bonds.state.data(), bonds.state.size());
  mix(&step_index, sizeof step_index);
  mix(&time_s, sizeof time_s);
  return h;
}

}  // namespace conedem
