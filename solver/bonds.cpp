#include "solver/bonds.hpp"

#include <algorithm>
#include <cmath>

#include "solver/world.hpp"
#include "solver/tangent_plane.hpp"

namespace conedem {

void BondList::add(int32_t a, int32_t b, uint8_t layer_index, double bond_radius, double strength_factor) {
  if (a > b) std::swap(a, b);
  i.push_back(a);
  j.push_back(b);
  layer.push_back(layer_index);
  state.push_back(kBondIntact);
  radius.push_back(bond_radius);
  fn.push_back(0.0);
  fs.push_back(Vec3::Zero());
  mt.push_back(0.0);
  mb.push_back(Vec3::Zero());
  strength_scale.push_back(strength_factor);
}

BondCounts BondList::counts() const {
  BondCounts c;
  for (uint8_t s : state) {
    if (s == kBondIntact) ++c.intact;
    else if (s == kBondBrokenTension) ++c.broken_tension;
    else ++c.broken_shear;
  }
  return c;
}

void BondList::clear() { *this = BondList{}; }


bool World::bond_one(size_t k, Vec3& f_j, Vec3& t_i, Vec3& t_j) {
  BondList& b = bonds;
  if (b.state[k] != kBondIntact) return false;
  const double dt = dt_s;
  const double beta = b.moment_factor;
  const int32_t i = b.i[k], j = b.j[k];
  const Vec3 d = p.pos[j] - p.pos[i];
  const double dist = d.norm();
  const Vec3 n = d / dist;
  const double gap = dist - p.radius[i] - p.radius[j];  // negative when overlapping
  // The bond acts at the middle of the gap (or overlap) between the two surfaces.
  const Vec3 arm_i = n * (p.radius[i] + 0.5 * gap);
  const Vec3 arm_j = -n * (p.radius[j] + 0.5 * gap);
  const Vec3 vrel = (p.vel[j] + p.angvel[j].cross(arm_j)) - (p.vel[i] + p.angvel[i].cross(arm_i));
  const double vn = vrel.dot(n);
  const Vec3 vt = vrel - vn * n;
  const Vec3 wrel = p.angvel[j] - p.angvel[i];
  const double w_twist = wrel.dot(n);
  const Vec3 w_bend = wrel - w_twist * n;
  const BondLayerProps& pr = b.props[b.layer[k]];
  const double rb = b.radius[k];
  const double area = bond_area(rb), inertia = bond_inertia(rb), polar = bond_polar(rb);
  const double spin = 0.5 * (p.angvel[i] + p.angvel[j]).dot(n) * dt;

  double& fn = b.fn[k];
  Vec3& fs = b.fs[k];
  double& mt = b.mt[k];
  Vec3& mb = b.mb[k];
  fn += pr.kn_pa_m * area * vn * dt;  // separating -> tension
  rotate_in_tangent_plane(fs, n, spin);
  fs -= pr.ks_pa_m * area * dt * vt;
  mt -= pr.ks_pa_m * polar * w_twist * dt;
  rotate_in_tangent_plane(mb, n, spin);
  mb -= pr.kn_pa_m * inertia * dt * w_bend;

  const double sigma = fn / area + beta * mb.norm() * rb / inertia;
  const double tau = fs.norm() / area + beta * std::abs(mt) * rb / polar;
  const double scale = b.strength_scale[k];
  const double sigma_c = pr.tensile_strength_pa * scale;
  double tau_c = pr.shear_strength_pa * scale;
  if (b.mohr_coulomb) tau_c = std::max(0.0, tau_c - (fn / area) * pr.tan_friction);
  if (sigma >= sigma_c || tau >= tau_c) {
    b.state[k] = sigma >= sigma_c ? kBondBrokenTension : kBondBrokenShear;
    fn = 0.0;
    fs.setZero();
    mt = 0.0;
    mb.setZero();
    return false;
  }
  f_j = -fn * n + fs;          // on j
  const Vec3 m = mt * n + mb;  // on j
  t_j = arm_j.cross(f_j) + m;
  t_i = -(arm_i.cross(f_j) + m);
  return true;
}

}  // namespace conedem
