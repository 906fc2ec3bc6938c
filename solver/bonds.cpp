#include "solver/bonds.hpp"

#include <algorithm>
#include <cmath>
#include <type_traits>

#include "solver/world.hpp"
#include "solver/force_sink.hpp"
#include "solver/gather.hpp"
#include "solver/tangent_plane.hpp"

namespace conedem {

std::vector<Vec3> Vec3Columns::rows() const {
  std::vector<Vec3> r(size());
  for (size_t k = 0; k < r.size(); ++k) r[k] = (*this)[k];
  return r;
}

void Vec3Columns::assign_rows(const std::vector<Vec3>& rows) {
  x.resize(rows.size()), y.resize(rows.size()), z.resize(rows.size());
  for (size_t k = 0; k < rows.size(); ++k) set(k, rows[k]);
}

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

void BondList::sort_by_first() {
  const size_t nb = size();
  if (std::is_sorted(i.begin(), i.end())) return;
  std::vector<size_t> order(nb);
  for (size_t k = 0; k < nb; ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return i[a] < i[b]; });
  auto permute = [&](auto& v) {
    std::remove_reference_t<decltype(v)> sorted(nb);
    for (size_t k = 0; k < nb; ++k) sorted[k] = v[order[k]];
    v.swap(sorted);
  };
  permute(i), permute(j), permute(layer), permute(state), permute(radius), permute(fn);
  permute(fs.x), permute(fs.y), permute(fs.z), permute(mt), permute(mb.x), permute(mb.y), permute(mb.z);
  permute(strength_scale);
}


namespace {

// The failure tests on the peripheral stresses, sigma = F_n / A + beta |M_b| R_b / I >= sigma_c and
// tau = |F_s| / A + beta |M_t| R_b / J >= tau_c (Mohr-Coulomb: tau_c - (F_n / A) tan phi, not below
// zero), multiplied by A and written without square roots: with R_b A / I = 4 / R_b and
// R_b A / J = 2 / R_b, tension fails when F_n + c |M_b| >= sigma_c A (c = 4 beta / R_b), that is
// when u = sigma_c A - F_n <= 0 or c^2 |M_b|^2 >= u^2; shear likewise with |F_s| >= tau_c A -
// (c / 2) |M_t|. The same decisions up to rounding, with one division and no square root
// instead of four divisions and two square roots (the batched law's failure loop was bound by
// them). bond_one and the batched law share these, so they stay bit for bit alike.
// sigma_area = sigma_c A, tau_area = tau_c A, c = 4 beta / R_b, formed in bond_one and in the
// batched law alike.
inline bool breaks_in_tension(double fn, double mb2, double sigma_area, double c) {
  const double u = sigma_area - fn;
  return (u <= 0.0) | ((c * c) * mb2 >= u * u);  // | not ||: no branch, so the loop vectorises
}

inline bool breaks_in_shear(double fn, double fs2, double mt, double tau_area, double c, double tan_phi) {
  const double reduced = tau_area - fn * tan_phi;
  const double limit = (0.0 < reduced ? reduced : 0.0) - (0.5 * c) * std::abs(mt);  // the tension test's factor halved
  return (limit <= 0.0) | (fs2 >= limit * limit);
}

}  // namespace

bool World::bond_one(size_t k, Vec3& f_j, Vec3& t_i, Vec3& t_j) {
  BondList& b = bonds;
  if (b.state[k] != kBondIntact) return false;
  const double dt = dt_s;
  const double beta = b.moment_factor;
  const int32_t i = b.i[k], j = b.j[k];
  const Vec3 d = p.pos[j] - p.pos[i];
  const double dist = d.norm();
  const Vec3 n = d * (1.0 / dist);  // one division, as the batched law
  const double gap = dist - p.radius[i] - p.radius[j];  // negative when overlapping
  // The bond acts at the middle of the gap (or overlap) between the two surfaces: the arms are
  // s_i n and -s_j n.
  const double si = p.radius[i] + 0.5 * gap, sj = p.radius[j] + 0.5 * gap;
  // The batched law's form (lane_contact_velocity): dv + n x (s_i w_i + s_j w_j).
  const Vec3 vrel = (p.vel[j] - p.vel[i]) + n.cross(si * p.angvel[i] + sj * p.angvel[j]);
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
  Vec3 fs = b.fs[k];
  double& mt = b.mt[k];
  Vec3 mb = b.mb[k];
  fn += pr.kn_pa_m * area * vn * dt;  // separating -> tension
  rotate_in_tangent_plane(fs, n, spin);
  fs -= pr.ks_pa_m * area * dt * vt;
  mt -= pr.ks_pa_m * polar * w_twist * dt;
  rotate_in_tangent_plane(mb, n, spin);
  mb -= pr.kn_pa_m * inertia * dt * w_bend;

  const double scale = b.strength_scale[k];
  const double c_fail = 4.0 * beta / rb;
  const bool tension = breaks_in_tension(fn, mb.squaredNorm(), (pr.tensile_strength_pa * scale) * area, c_fail);
  const bool shear = breaks_in_shear(fn, fs.squaredNorm(), mt, (pr.shear_strength_pa * scale) * area, c_fail,
                                     b.mohr_coulomb ? pr.tan_friction : 0.0);
  if (tension || shear) {
    b.state[k] = tension ? kBondBrokenTension : kBondBrokenShear;
    fn = 0.0;
    mt = 0.0;
    b.fs.set(k, Vec3::Zero());
    b.mb.set(k, Vec3::Zero());
    return false;
  }
  b.fs.set(k, fs);
  b.mb.set(k, mb);
  f_j = -fn * n + fs;          // on j
  const Vec3 m = mt * n + mb;  // on j
  const Vec3 c = n.cross(f_j);  // arm_i x f_j = s_i c, arm_j x f_j = -s_j c
  t_j = (-sj) * c + m;
  t_i = -(si * c + m);
  return true;
}

namespace {

#ifndef CONEDEM_BOND_LAW_CLONES
#define CONEDEM_BOND_LAW_CLONES __attribute__((noinline, target_clones("default", "avx2", "avx512f")))
#endif

// The Potyondy-Cundall law of World::bond_one on a batch of consecutive bonds: short branch-free
// loops over the lanes that vectorise, every lane doing bond_one's IEEE operations in its order,
// so the results are bit for bit those of one bond at a time (the tests compare the two). The
// stored forces and moments are read and written in place (v); lanes whose bond was broken
// before (b.lawd 0) leave theirs as they are, and a bond that fails now is left zeroed. Returns
// whether some bond failed (b.failed: 1 tension, 2 shear), for the caller to mark.
//
// kContact: the lanes also carry the linear contact of the bonded pair (World::bond_block), the
// law of pair_law on the bond's normal, contact point, relative velocity and spin, which are the
// contact's too (the arms r - overlap / 2 are the bond's r + gap / 2); the contact force joins the
// bond's before the torques. Lanes whose bond is broken or fails now carry the contact alone;
// lanes whose pair does not touch carry no contact and leave it no shear force.
template <bool kContact, bool kNormalDash, bool kShearDash>
CONEDEM_BOND_LAW_CLONES bool bond_law(BondBatch& b, const BondLanes& lanes, int m, double dt, double beta) {
  // A local copy: its pointers stay in registers, where the batch's stores could (for all the
  // compiler knows) overwrite the caller's.
  const BondLanes v = lanes;
  // The lanes' constants from the layer's properties and the bond's radius and strength scale,
  // bond_one's expressions. Formed here rather than read from a table kept in the bonds' order:
  // the table streamed 64 bytes more per bond and step, and the bonded model ran 1.07-1.10 x
  // faster without it in five of six runs (0.955 x in the host's fastest minutes;
  // docs/benchmarks.md, "Bonds in sweep order, read in place").
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double rb = v.rb[q], scale = v.scale[q];
    const double area = M_PI * rb * rb;
    const double inertia = 0.25 * M_PI * rb * rb * rb * rb;
    const double polar = 0.5 * M_PI * rb * rb * rb * rb;
    b.kn_area[q] = b.lkn[q] * area;
    b.ks_area[q] = b.lks[q] * area;
    b.kn_inertia[q] = b.lkn[q] * inertia;
    b.ks_polar[q] = b.lks[q] * polar;
    b.sigma_area[q] = (b.lsig[q] * scale) * area;
    b.tau_area[q] = (b.ltau[q] * scale) * area;
    b.fail_c[q] = 4.0 * beta / rb;
  }
  // The unit normal in a loop of its own, as in pair_law: its square root and divisions are one
  // chain per bond, and a short loop keeps more bonds' chains in flight (on AVX2, penetrate
  // 1.013 x; docs/benchmarks.md, "Whole-row loads").
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double dx = b.dx[q], dy = b.dy[q], dz = b.dz[q];
    const double dist = std::sqrt((dx * dx + dy * dy) + dz * dz);
    const double inv_dist = 1.0 / dist;  // one division for the three components, as pair_law (1.01 x)
    b.dx[q] = dx * inv_dist;
    b.dy[q] = dy * inv_dist;
    b.dz[q] = dz * inv_dist;
    b.dist[q] = dist;
    b.lawd[q] = v.state[q] == kBondIntact ? 1.0 : 0.0;
  }
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double dist = b.dist[q];
    const double nx = b.dx[q], ny = b.dy[q], nz = b.dz[q];
    const double ri = b.ri[q], rj = b.rj[q];
    const double gap = (dist - ri) - rj;
    const double si = ri + 0.5 * gap, sj = rj + 0.5 * gap;
    b.si[q] = si;
    b.sj[q] = sj;
    const double wix = b.wix[q], wiy = b.wiy[q], wiz = b.wiz[q];
    const double wjx = b.wjx[q], wjy = b.wjy[q], wjz = b.wjz[q];
    const Lane3 n{nx, ny, nz};
    const Lane3 vr = lane_contact_velocity({b.dvx[q], b.dvy[q], b.dvz[q]}, n, si, {wix, wiy, wiz}, sj, {wjx, wjy, wjz});
    const double vn = lane_dot(vr, n);
    const Lane3 vt = lane_less_along(vr, n, vn);
    b.vtx[q] = vt.x;
    b.vty[q] = vt.y;
    b.vtz[q] = vt.z;
    const Lane3 wr{wjx - wix, wjy - wiy, wjz - wiz};
    const double twist = lane_dot(wr, n);
    const Lane3 wb = lane_less_along(wr, n, twist);
    b.wtw[q] = twist;
    b.wbx[q] = wb.x;
    b.wby[q] = wb.y;
    b.wbz[q] = wb.z;
    b.spin[q] = 0.5 * lane_dot({wix + wjx, wiy + wjy, wiz + wjz}, n) * dt;
    b.fn[q] = v.fn[q] + b.kn_area[q] * vn * dt;
    if constexpr (kContact) {
      const double overlap = (ri + rj) - dist;
      double fn_c = b.ckn[q] * overlap;
      if constexpr (kNormalDash) fn_c -= b.ccn[q] * vn;
      b.cov[q] = overlap;
      b.cfn[q] = fn_c;
    }
  }
  // The shear force and the bending moment turn with the bond plane, then take their increments.
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const Lane3 n{b.dx[q], b.dy[q], b.dz[q]};
    const Lane3 fs = lane_turned_in_tangent_plane({v.fsx[q], v.fsy[q], v.fsz[q]}, n, b.spin[q]);
    const double cs = b.ks_area[q] * dt;
    b.fsx[q] = fs.x - cs * b.vtx[q];
    b.fsy[q] = fs.y - cs * b.vty[q];
    b.fsz[q] = fs.z - cs * b.vtz[q];
    b.mt[q] = v.mt[q] - b.ks_polar[q] * b.wtw[q] * dt;
    const Lane3 mb = lane_turned_in_tangent_plane({v.mbx[q], v.mby[q], v.mbz[q]}, n, b.spin[q]);
    const double cb = b.kn_inertia[q] * dt;
    b.mbx[q] = mb.x - cb * b.wbx[q];
    b.mby[q] = mb.y - cb * b.wby[q];
    b.mbz[q] = mb.z - cb * b.wbz[q];
  }
  if constexpr (kContact) {
    // The contact: stored shear force turned with the contact plane and incremented, Coulomb
    // slip, the force on j (pair_law's operations). The turn's rescale factors in a loop apart, as
    // in pair_law's turn_pass (penetrate 1.024-1.035 x; docs/benchmarks.md, "The turn's rescale
    // in a loop of its own").
    LaneTurns<BondBatch::kSize> turns;
    turns.project(b.csx, b.csy, b.csz, b.dx, b.dy, b.dz, b.spin, m);
#pragma omp simd
    for (int q = 0; q < m; ++q) {
      const Lane3 n{b.dx[q], b.dy[q], b.dz[q]};
      const Lane3 g = turns.chosen({b.csx[q], b.csy[q], b.csz[q]}, q);
      const double ksdt = b.cks[q] * dt;
      const Lane3 vt{b.vtx[q], b.vty[q], b.vtz[q]};
      const LaneContactForce c = lane_coulomb_contact<kShearDash>(
          {g.x - ksdt * vt.x, g.y - ksdt * vt.y, g.z - ksdt * vt.z}, n, b.cfn[q], b.cmu[q], vt, kShearDash ? b.ccs[q] : 0.0);
      const double gx = c.shear.x, gy = c.shear.y, gz = c.shear.z;
      const double fx = c.force.x, fy = c.force.y, fz = c.force.z;
      const bool touching = v.chas[q] != 0.0 && b.cov[q] > 0.0;
      b.csx[q] = touching ? gx : 0.0;
      b.csy[q] = touching ? gy : 0.0;
      b.csz[q] = touching ? gz : 0.0;
      b.cfx[q] = touching ? fx : 0.0;
      b.cfy[q] = touching ? fy : 0.0;
      b.cfz[q] = touching ? fz : 0.0;
      b.ctouch[q] = touching ? 1.0 : 0.0;
    }
  }
  // The failure test (tan_phi is zero unless the shear strength is Mohr-Coulomb, so the loop has
  // no branch on the law). A plain loop, not a lambda: an outlined lambda is compiled for the
  // baseline target, not for the clone that calls it, and this loop is the law's costliest.
  double worst = 0.0;
#pragma omp simd reduction(max : worst)
  for (int q = 0; q < m; ++q) {
    const double fsx = b.fsx[q], fsy = b.fsy[q], fsz = b.fsz[q];
    const double mbx = b.mbx[q], mby = b.mby[q], mbz = b.mbz[q];
    const double mb2 = (mbx * mbx + mby * mby) + mbz * mbz;
    const double fs2 = (fsx * fsx + fsy * fsy) + fsz * fsz;
    const double fn = b.fn[q], c = b.fail_c[q];
    const bool tension = breaks_in_tension(fn, mb2, b.sigma_area[q], c);
    const bool shear = breaks_in_shear(fn, fs2, b.mt[q], b.tau_area[q], c, b.tan_phi[q]);
    const double failed = b.lawd[q] == 0.0 ? 0.0 : (tension ? 1.0 : (shear ? 2.0 : 0.0));
    b.failed[q] = failed;
    worst = failed > worst ? failed : worst;
  }
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double nx = b.dx[q], ny = b.dy[q], nz = b.dz[q];
    const double fn = b.fn[q], mt = b.mt[q];
    double fx = -fn * nx + b.fsx[q], fy = -fn * ny + b.fsy[q], fz = -fn * nz + b.fsz[q];
    double mx = mt * nx + b.mbx[q], my = mt * ny + b.mby[q], mz = mt * nz + b.mbz[q];
    if constexpr (kContact) {
      const bool bond_on = b.lawd[q] != 0.0 && b.failed[q] == 0.0;
      fx = (bond_on ? fx : 0.0) + b.cfx[q];
      fy = (bond_on ? fy : 0.0) + b.cfy[q];
      fz = (bond_on ? fz : 0.0) + b.cfz[q];
      mx = bond_on ? mx : 0.0;
      my = bond_on ? my : 0.0;
      mz = bond_on ? mz : 0.0;
    }
    // arm_i x f = s_i (n x f), arm_j x f = -s_j (n x f), as pair_law's torques.
    const Lane3 c = lane_cross({nx, ny, nz}, {fx, fy, fz});
    const double si = b.si[q], msj = -b.sj[q];
    b.out[0][q] = fx;
    b.out[1][q] = fy;
    b.out[2][q] = fz;
    b.out[3][q] = -(si * c.x + mx);
    b.out[4][q] = -(si * c.y + my);
    b.out[5][q] = -(si * c.z + mz);
    b.out[6][q] = msj * c.x + mx;
    b.out[7][q] = msj * c.y + my;
    b.out[8][q] = msj * c.z + mz;
  }
  // The new forces and moments back in place: kept where the bond holds, zero where it fails now,
  // untouched where it was broken before.
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const bool on = b.lawd[q] != 0.0, holds = b.failed[q] == 0.0;
    v.fn[q] = on ? (holds ? b.fn[q] : 0.0) : v.fn[q];
    v.fsx[q] = on ? (holds ? b.fsx[q] : 0.0) : v.fsx[q];
    v.fsy[q] = on ? (holds ? b.fsy[q] : 0.0) : v.fsy[q];
    v.fsz[q] = on ? (holds ? b.fsz[q] : 0.0) : v.fsz[q];
    v.mt[q] = on ? (holds ? b.mt[q] : 0.0) : v.mt[q];
    v.mbx[q] = on ? (holds ? b.mbx[q] : 0.0) : v.mbx[q];
    v.mby[q] = on ? (holds ? b.mby[q] : 0.0) : v.mby[q];
    v.mbz[q] = on ? (holds ? b.mbz[q] : 0.0) : v.mbz[q];
  }
  return worst > 0.0;
}

// Lanes [0, m) of the batch as bonds [s, s + m): the two particles' kinematics by transposing
// gathers (solver/gather.hpp; the pass is bound by its count of memory operations), their radii
// and the bonds' layer properties. `top`: no particle index of these bonds exceeds it.
inline void gather_bonds(BondBatch& b, int m, const BondList& bl, size_t s, const ParticleStore& p, int32_t top) {
  const int32_t* const pi = bl.i.data() + s;
  const int32_t* const pj = bl.j.data() + s;
  const RowLoads particle_rows = row_loads(top, p.size());
  gather_rows3_diff(p.pos.data()->data(), pi, pj, m, b.dx, b.dy, b.dz, particle_rows);
  gather_rows3_diff(p.vel.data()->data(), pi, pj, m, b.dvx, b.dvy, b.dvz, particle_rows);
  gather_rows3(p.angvel.data()->data(), pi, m, b.wix, b.wiy, b.wiz, particle_rows);
  gather_rows3(p.angvel.data()->data(), pj, m, b.wjx, b.wjy, b.wjz, particle_rows);
  const double* const radius = p.radius.data();
  for (int q = 0; q < m; ++q) {
    b.ri[q] = radius[pi[q]];
    b.rj[q] = radius[pj[q]];
  }
  // The layers' properties: a batch of neighbouring bonds nearly always lies in one layer, whose
  // values fill the lanes; otherwise lane by lane.
  const uint8_t* const layer = bl.layer.data() + s;
  bool one_layer = true;
  for (int q = 1; q < m; ++q) one_layer &= layer[q] == layer[0];
  if (one_layer) {
    const BondLayerProps& pr = bl.props[layer[0]];
    const double tan_phi = bl.mohr_coulomb ? pr.tan_friction : 0.0;
    for (int q = 0; q < m; ++q) {
      b.lkn[q] = pr.kn_pa_m, b.lks[q] = pr.ks_pa_m, b.lsig[q] = pr.tensile_strength_pa;
      b.ltau[q] = pr.shear_strength_pa, b.tan_phi[q] = tan_phi;
    }
  } else {
    for (int q = 0; q < m; ++q) {
      const BondLayerProps& pr = bl.props[layer[q]];
      b.lkn[q] = pr.kn_pa_m, b.lks[q] = pr.ks_pa_m, b.lsig[q] = pr.tensile_strength_pa;
      b.ltau[q] = pr.shear_strength_pa, b.tan_phi[q] = bl.mohr_coulomb ? pr.tan_friction : 0.0;
    }
  }
}

// The bonds among [s, s + m) that failed in this batch, marked broken (bond_law zeroed them).
void mark_failures(const BondBatch& b, int m, BondList& bl, size_t s) {
  for (int q = 0; q < m; ++q)
    if (b.failed[q] != 0.0) bl.state[s + q] = b.failed[q] == 1.0 ? kBondBrokenTension : kBondBrokenShear;
}

}  // namespace

BondLanes::BondLanes(BondList& bl, size_t s)
    : rb(bl.radius.data() + s),
      scale(bl.strength_scale.data() + s),
      fn(bl.fn.data() + s),
      fsx(bl.fs.x.data() + s),
      fsy(bl.fs.y.data() + s),
      fsz(bl.fs.z.data() + s),
      mt(bl.mt.data() + s),
      mbx(bl.mb.x.data() + s),
      mby(bl.mb.y.data() + s),
      mbz(bl.mb.z.data() + s),
      state(bl.state.data() + s) {}

void World::bond_range(size_t k0, size_t k1, double* const out) {
  BondBatch b;
  const int32_t top = static_cast<int32_t>(p.size()) - 1;
  for (size_t s = k0; s < k1; s += BondBatch::kSize) {
    const int m = static_cast<int>(std::min<size_t>(BondBatch::kSize, k1 - s));
    gather_bonds(b, m, bonds, s, p, top);
    if (bond_law<false, false, false>(b, BondLanes(bonds, s), m, dt_s, bonds.moment_factor)) mark_failures(b, m, bonds, s);
    for (int q = 0; q < m; ++q) {
      if (b.lawd[q] == 0.0 || b.failed[q] != 0.0) continue;
      double* o = out + 9 * (s + q);
      for (int c = 0; c < 9; ++c) o[c] = b.out[c][q];
    }
  }
}

template <bool kNormalDash, bool kShearDash>
void World::bond_block(int t, int32_t i0, int32_t i1, int32_t top) {
  const int32_t k0 = bb_first_[i0], k1 = bb_first_[i1];
  if (k0 == k1) return;
  PartitionScratch& sc = scratch_[t];
  BondBatch& b = sc.bond_batch[0];
  Vec3* const force = p.force.data();
  Vec3* const torque = p.torque.data();
  Vec3* const shear = contacts.shear.data();
  uint8_t* const flag = c_flag_.data();
  const ForceSink sink{force, torque, sc.spill.data(), parts_[t].end};
  const bool fused = routed_;
  // A lane per bond of the block, consecutive in the list: intact bonds take the bond law, and
  // with fused contacts the bonded pair's contact goes on in its bond's lane, broken or not.
  for (int32_t s = k0; s < k1; s += BondBatch::kSize) {
    const int m = std::min<int32_t>(BondBatch::kSize, k1 - s);
    gather_bonds(b, m, bonds, static_cast<size_t>(s), p, top);
    BondLanes lanes(bonds, static_cast<size_t>(s));
    bool failures;
    if (fused) {
      // The bonded pairs' contacts in the same lanes: their stored shear forces and properties
      // (a pair that is not a candidate gathers contact 0 and is not used).
      const int32_t* const cidx = bond_cidx_.data() + s;
      lanes.chas = bond_chas_.data() + s;
      int32_t top_c = 0;
      for (int q = 0; q < m; ++q) top_c = std::max(top_c, cidx[q]);
      gather_rows3(shear->data(), cidx, m, b.csx, b.csy, b.csz, row_loads(top_c, contacts.shear.size()));
      contact_props<kNormalDash, kShearDash>(bonds.i.data() + s, bonds.j.data() + s, m, b.ckn, b.cks, b.cmu, b.ccn,
                                             b.ccs);
      failures = bond_law<true, kNormalDash, kShearDash>(b, lanes, m, dt_s, bonds.moment_factor);
      // Branch-free (about one bonded pair in five does not touch, at random): every lane with a
      // pair writes its shear force back (zero where it does not touch) and its flag; a lane
      // without one writes into a dummy.
      double dummy[3];
      uint8_t dummy_flag;
      for (int q = 0; q < m; ++q) {
        const bool has_pair = lanes.chas[q] != 0.0;
        double* const sh = has_pair ? shear[cidx[q]].data() : dummy;
        uint8_t* const fl = has_pair ? flag + cidx[q] : &dummy_flag;
        sh[0] = b.csx[q], sh[1] = b.csy[q], sh[2] = b.csz[q];
        *fl = static_cast<uint8_t>(b.ctouch[q] != 0.0);
      }
    } else {
      failures = bond_law<false, false, false>(b, lanes, m, dt_s, bonds.moment_factor);
    }
    if (failures) mark_failures(b, m, bonds, static_cast<size_t>(s));
    const int32_t* const pi = bonds.i.data() + s;
    const int32_t* const pj = bonds.j.data() + s;
    for (int q = 0; q < m; ++q) {
      // i is owned by this partition (the block's particle); j may lie beyond it. The lane's
      // loads are the bond's and its pair's contact together (the law summed them). Scalars,
      // not Vec3 temporaries (see ForceSink::add).
      const bool holds = b.lawd[q] != 0.0 && b.failed[q] == 0.0;
      if (!holds && !(fused && b.ctouch[q] != 0.0)) continue;
      const int32_t i = pi[q], j = pj[q];
      const double fx = b.out[0][q], fy = b.out[1][q], fz = b.out[2][q];
      double* const fi = force[i].data();
      double* const ti = torque[i].data();
      const double f0 = fi[0], f1 = fi[1], f2 = fi[2], t0 = ti[0], t1 = ti[1], t2 = ti[2];
      fi[0] = f0 - fx, fi[1] = f1 - fy, fi[2] = f2 - fz;
      ti[0] = t0 + b.out[3][q], ti[1] = t1 + b.out[4][q], ti[2] = t2 + b.out[5][q];
      sink.add(j, fx, fy, fz, b.out[6][q], b.out[7][q], b.out[8][q]);
    }
  }
}

template void World::bond_block<false, false>(int, int32_t, int32_t, int32_t);
template void World::bond_block<false, true>(int, int32_t, int32_t, int32_t);
template void World::bond_block<true, false>(int, int32_t, int32_t, int32_t);
template void World::bond_block<true, true>(int, int32_t, int32_t, int32_t);

}  // namespace conedem
