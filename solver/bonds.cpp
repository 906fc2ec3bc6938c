#include "solver/bonds.hpp"

#include <algorithm>
#include <cmath>
#include <type_traits>

#include "solver/world.hpp"
#include "solver/force_sink.hpp"
#include "solver/gather.hpp"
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


namespace {

// The failure tests on the peripheral stresses, sigma = F_n / A + beta |M_b| R_b / I >= sigma_c and
// tau = |F_s| / A + beta |M_t| R_b / J >= tau_c (Mohr-Coulomb: tau_c - (F_n / A) tan phi, not below
// zero), multiplied by A and written without square roots: with R_b A / I = 4 / R_b and
// R_b A / J = 2 / R_b, tension fails when F_n + c |M_b| >= sigma_c A (c = 4 beta / R_b), that is
// when u = sigma_c A - F_n <= 0 or c^2 |M_b|^2 >= u^2; shear likewise with |F_s| >= tau_c A -
// (c / 2) |M_t|. The same decisions up to rounding, with one division and no square root
// instead of four divisions and two square roots (the batched law's failure loop was bound by
// them). bond_one and the batched law share these, so they stay bit for bit alike.
inline bool breaks_in_tension(double fn, double mb2, double area, double rb, double beta, double sigma_c) {
  const double c = 4.0 * beta / rb;
  const double u = sigma_c * area - fn;
  return (u <= 0.0) | ((c * c) * mb2 >= u * u);  // | not ||: no branch, so the loop vectorises
}

inline bool breaks_in_shear(double fn, double fs2, double mt, double area, double rb, double beta, double tau_c,
                            double tan_phi) {
  const double c = 0.5 * (4.0 * beta / rb);  // the tension test's factor halved: one division
  const double reduced = tau_c * area - fn * tan_phi;
  const double limit = (0.0 < reduced ? reduced : 0.0) - c * std::abs(mt);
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
  Vec3& fs = b.fs[k];
  double& mt = b.mt[k];
  Vec3& mb = b.mb[k];
  fn += pr.kn_pa_m * area * vn * dt;  // separating -> tension
  rotate_in_tangent_plane(fs, n, spin);
  fs -= pr.ks_pa_m * area * dt * vt;
  mt -= pr.ks_pa_m * polar * w_twist * dt;
  rotate_in_tangent_plane(mb, n, spin);
  mb -= pr.kn_pa_m * inertia * dt * w_bend;

  const double scale = b.strength_scale[k];
  const bool tension = breaks_in_tension(fn, mb.squaredNorm(), area, rb, beta, pr.tensile_strength_pa * scale);
  const bool shear = breaks_in_shear(fn, fs.squaredNorm(), mt, area, rb, beta, pr.shear_strength_pa * scale,
                                     b.mohr_coulomb ? pr.tan_friction : 0.0);
  if (tension || shear) {
    b.state[k] = tension ? kBondBrokenTension : kBondBrokenShear;
    fn = 0.0;
    fs.setZero();
    mt = 0.0;
    mb.setZero();
    return false;
  }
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

// The Potyondy-Cundall law of World::bond_one on a batch: short branch-free loops over the
// lanes that vectorise, every lane doing bond_one's IEEE operations in its order, so the
// results are bit for bit those of one bond at a time (the tests compare the two).
//
// kContact: the lanes also carry the linear contact of the bonded pair (World::bond_block), the
// law of pair_law on the bond's normal, contact point, relative velocity and spin, which are the
// contact's too (the arms r - overlap / 2 are the bond's r + gap / 2); the contact force joins the
// bond's before the torques. Lanes whose bond is broken (lawd 0) or fails now carry the contact
// alone; lanes whose pair does not touch carry no contact and leave it no shear force.
template <bool kContact, bool kNormalDash, bool kShearDash>
CONEDEM_BOND_LAW_CLONES void bond_law(BondBatch& b, int m, double dt, double beta) {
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
  }
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double dist = b.dist[q];
    const double nx = b.dx[q], ny = b.dy[q], nz = b.dz[q];
    const double gap = (dist - b.ri[q]) - b.rj[q];
    const double si = b.ri[q] + 0.5 * gap, sj = b.rj[q] + 0.5 * gap;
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
    const double rb = b.rb[q];
    const double area = M_PI * rb * rb;
    b.area[q] = area;
    b.inertia[q] = 0.25 * M_PI * rb * rb * rb * rb;
    b.polar[q] = 0.5 * M_PI * rb * rb * rb * rb;
    b.spin[q] = 0.5 * lane_dot({wix + wjx, wiy + wjy, wiz + wjz}, n) * dt;
    b.fn[q] = b.fn[q] + b.kn[q] * area * vn * dt;
    if constexpr (kContact) {
      const double overlap = (b.ri[q] + b.rj[q]) - dist;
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
    const Lane3 fs = lane_turned_in_tangent_plane({b.fsx[q], b.fsy[q], b.fsz[q]}, n, b.spin[q]);
    const double cs = b.ks[q] * b.area[q] * dt;
    b.fsx[q] = fs.x - cs * b.vtx[q];
    b.fsy[q] = fs.y - cs * b.vty[q];
    b.fsz[q] = fs.z - cs * b.vtz[q];
    b.mt[q] = b.mt[q] - b.ks[q] * b.polar[q] * b.wtw[q] * dt;
    const Lane3 mb = lane_turned_in_tangent_plane({b.mbx[q], b.mby[q], b.mbz[q]}, n, b.spin[q]);
    const double cb = b.kn[q] * b.inertia[q] * dt;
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
      const bool touching = b.chas[q] != 0.0 && b.cov[q] > 0.0;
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
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double fsx = b.fsx[q], fsy = b.fsy[q], fsz = b.fsz[q];
    const double mbx = b.mbx[q], mby = b.mby[q], mbz = b.mbz[q];
    const double mb2 = (mbx * mbx + mby * mby) + mbz * mbz;
    const double fs2 = (fsx * fsx + fsy * fsy) + fsz * fsz;
    const bool tension = breaks_in_tension(b.fn[q], mb2, b.area[q], b.rb[q], beta, b.sigma_c[q]);
    const bool shear =
        breaks_in_shear(b.fn[q], fs2, b.mt[q], b.area[q], b.rb[q], beta, b.tau_c[q], b.tan_phi[q]);
    b.failed[q] = tension ? 1.0 : (shear ? 2.0 : 0.0);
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
}

}  // namespace

namespace {

// Lanes [0, m) of the batch from their bonds (b.bond): the two particles' kinematics, the bonds'
// properties and their stored forces and moments. One loop per source array, the Vec3 arrays by
// transposing gathers (solver/gather.hpp): the pass is bound by its count of memory operations.
inline void gather_bonds(BondBatch& b, int m, const BondList& bl, const ParticleStore& p) {
  const Vec3* const pos = p.pos.data();
  const Vec3* const vel = p.vel.data();
  const Vec3* const angvel = p.angvel.data();
  const double* const radius = p.radius.data();
  int32_t top_p = 0, top_b = 0;  // the largest indices, for the gathers' row loads
  for (int q = 0; q < m; ++q) {
    const int32_t k = b.bond[q], i = bl.i[k], j = bl.j[k];
    b.pi[q] = i;
    b.pj[q] = j;
    top_p = std::max(top_p, std::max(i, j));
    top_b = std::max(top_b, k);
  }
  const RowLoads particle_rows = row_loads(top_p, p.size());
  gather_rows3_diff(pos->data(), b.pi, b.pj, m, b.dx, b.dy, b.dz, particle_rows);
  for (int q = 0; q < m; ++q) {
    b.ri[q] = radius[b.pi[q]];
    b.rj[q] = radius[b.pj[q]];
  }
  gather_rows3_diff(vel->data(), b.pi, b.pj, m, b.dvx, b.dvy, b.dvz, particle_rows);
  gather_rows3(angvel->data(), b.pi, m, b.wix, b.wiy, b.wiz, particle_rows);
  gather_rows3(angvel->data(), b.pj, m, b.wjx, b.wjy, b.wjz, particle_rows);
  for (int q = 0; q < m; ++q) {
    const size_t k = static_cast<size_t>(b.bond[q]);
    b.rb[q] = bl.radius[k];
    const BondLayerProps& pr = bl.props[bl.layer[k]];
    const double scale = bl.strength_scale[k];
    b.kn[q] = pr.kn_pa_m;
    b.ks[q] = pr.ks_pa_m;
    b.sigma_c[q] = pr.tensile_strength_pa * scale;
    b.tau_c[q] = pr.shear_strength_pa * scale;
    b.tan_phi[q] = bl.mohr_coulomb ? pr.tan_friction : 0.0;
    b.fn[q] = bl.fn[k];
    b.mt[q] = bl.mt[k];
  }
  gather_rows3(bl.fs.data()->data(), b.bond, m, b.fsx, b.fsy, b.fsz, row_loads(top_b, bl.fs.size()));
  gather_rows3(bl.mb.data()->data(), b.bond, m, b.mbx, b.mby, b.mbz, row_loads(top_b, bl.mb.size()));
}

// The law's outcome for lane q back into bond k: broken for good, or its new forces and moments.
// True when the bond holds (its loads on the particles are then in b.out). Forced inline: GCC
// had kept it a call per bond lane (penetrate 1.01 x inlined, docs/benchmarks.md).
__attribute__((always_inline)) inline bool commit_bond(const BondBatch& b, int q, BondList& bl, size_t k) {
  if (b.failed[q] != 0.0) {
    bl.state[k] = b.failed[q] == 1.0 ? kBondBrokenTension : kBondBrokenShear;
    bl.fn[k] = 0.0;
    bl.fs[k].setZero();
    bl.mt[k] = 0.0;
    bl.mb[k].setZero();
    return false;
  }
  bl.fn[k] = b.fn[q];
  bl.fs[k] = Vec3(b.fsx[q], b.fsy[q], b.fsz[q]);
  bl.mt[k] = b.mt[q];
  bl.mb[k] = Vec3(b.mbx[q], b.mby[q], b.mbz[q]);
  return true;
}

// The bond law on the intact bonds among bond_at(q), q in [q0, q1), in batches; then
// loads(b, q) for every lane q whose bond holds (a breaking bond is marked and zeroed).
template <class BondAt, class Loads>
void run_bond_batches(World& w, BondBatch& b, size_t q0, size_t q1, BondAt bond_at, Loads loads) {
  BondList& bl = w.bonds;
  auto run = [&](int m) {
    gather_bonds(b, m, bl, w.p);
    bond_law<false, false, false>(b, m, w.dt_s, bl.moment_factor);
    for (int q = 0; q < m; ++q)
      if (commit_bond(b, q, bl, static_cast<size_t>(b.bond[q]))) loads(q);
  };
  int m = 0;
  for (size_t q = q0; q < q1; ++q) {
    const int32_t k = bond_at(q);
    b.bond[m] = k;
    m += bl.state[k] == kBondIntact;
    if (m == BondBatch::kSize) {
      run(m);
      m = 0;
    }
  }
  if (m > 0) run(m);
}

}  // namespace

void World::bond_range(size_t k0, size_t k1, double* const out) {
  BondBatch b;
  run_bond_batches(
      *this, b, k0, k1, [](size_t k) { return static_cast<int32_t>(k); },
      [&](int q) {
        double* o = out + 9 * static_cast<size_t>(b.bond[q]);
        for (int c = 0; c < 9; ++c) o[c] = b.out[c][q];
      });
}

template <bool kNormalDash, bool kShearDash>
void World::bond_block(int t, int32_t i0, int32_t i1) {
  const int32_t q0 = bb_first_[i0], q1 = bb_first_[i1];
  if (q0 == q1) return;
  PartitionScratch& sc = scratch_[t];
  BondBatch& b = sc.bond_batch[0];
  Vec3* const force = p.force.data();
  Vec3* const torque = p.torque.data();
  Vec3* const shear = contacts.shear.data();
  uint8_t* const flag = c_flag_.data();
  const ForceSink sink{force, torque, sc.spill.data(), parts_[t].end};
  const bool fused = routed_;
  auto run = [&](const int m) {
    gather_bonds(b, m, bonds, p);
    if (fused) {
      // The bonded pairs' contacts in the same lanes: their stored shear forces and properties.
      int32_t top_c = 0;
      for (int q = 0; q < m; ++q) top_c = std::max(top_c, b.cidx[q]);
      gather_rows3(shear->data(), b.cidx, m, b.csx, b.csy, b.csz, row_loads(top_c, contacts.shear.size()));
      contact_props<kNormalDash, kShearDash>(b.pi, b.pj, m, b.ckn, b.cks, b.cmu, b.ccn, b.ccs);
      bond_law<true, kNormalDash, kShearDash>(b, m, dt_s, bonds.moment_factor);
      // Branch-free (about one bonded pair in five does not touch, at random): every lane with a
      // pair writes its shear force back (zero where it does not touch) and its flag; a lane
      // without one writes into a dummy.
      double dummy[3];
      uint8_t dummy_flag;
      for (int q = 0; q < m; ++q) {
        const bool has_pair = b.chas[q] != 0.0;
        double* const sh = has_pair ? shear[b.cidx[q]].data() : dummy;
        uint8_t* const fl = has_pair ? flag + b.cidx[q] : &dummy_flag;
        sh[0] = b.csx[q], sh[1] = b.csy[q], sh[2] = b.csz[q];
        *fl = static_cast<uint8_t>(b.ctouch[q] != 0.0);
      }
    } else {
      bond_law<false, false, false>(b, m, dt_s, bonds.moment_factor);
    }
    for (int q = 0; q < m; ++q) {
      // i is owned by this partition (the block's particle); j may lie beyond it. The lane's
      // loads are the bond's and its pair's contact together (the law summed them). Scalars,
      // not Vec3 temporaries (see ForceSink::add).
      const bool holds = b.lawd[q] != 0.0 && commit_bond(b, q, bonds, static_cast<size_t>(b.bond[q]));
      if (!holds && !(fused && b.ctouch[q] != 0.0)) continue;
      const int32_t i = b.pi[q], j = b.pj[q];
      const double fx = b.out[0][q], fy = b.out[1][q], fz = b.out[2][q];
      double* const fi = force[i].data();
      double* const ti = torque[i].data();
      const double f0 = fi[0], f1 = fi[1], f2 = fi[2], t0 = ti[0], t1 = ti[1], t2 = ti[2];
      fi[0] = f0 - fx, fi[1] = f1 - fy, fi[2] = f2 - fz;
      ti[0] = t0 + b.out[3][q], ti[1] = t1 + b.out[4][q], ti[2] = t2 + b.out[5][q];
      sink.add(j, fx, fy, fz, b.out[6][q], b.out[7][q], b.out[8][q]);
    }
  };
  // A lane per intact bond, and with fused contacts per broken bond whose pair is a candidate
  // (its contact goes on in the bond's lane, without the bond law).
  const int32_t* const route = bond_contact_.data();
  int m = 0;
  for (int32_t q = q0; q < q1; ++q) {
    const int32_t kb = bond_by_i_[q];
    const bool intact = bonds.state[kb] == kBondIntact;
    const int32_t kc = fused ? route[q] : -1;
    b.bond[m] = kb;
    b.lawd[m] = intact ? 1.0 : 0.0;
    b.cidx[m] = kc < 0 ? 0 : kc;
    b.chas[m] = kc < 0 ? 0.0 : 1.0;
    m += intact || kc >= 0;
    if (m == BondBatch::kSize) {
      run(m);
      m = 0;
    }
  }
  if (m > 0) run(m);
}

template void World::bond_block<false, false>(int, int32_t, int32_t);
template void World::bond_block<false, true>(int, int32_t, int32_t);
template void World::bond_block<true, false>(int, int32_t, int32_t);
template void World::bond_block<true, true>(int, int32_t, int32_t);

}  // namespace conedem
