#pragma once
// Incremental tangential quantities (the contact shear force, a bond's shear force and
// bending moment) are stored in the plane normal to the pair's axis. As the pair turns, the
// stored vector is turned with the pair's mean spin about the normal (small angle), projected
// back onto the current plane, and given its old magnitude, so that a rigid rotation of the
// pair changes neither its magnitude nor its orientation relative to the pair (objectivity).
#include <cmath>

#include "solver/types.hpp"

namespace conedem {

inline void rotate_in_tangent_plane(Vec3& v, const Vec3& n, double twist_angle) {
  const double mag2 = v.squaredNorm();
  if (mag2 == 0.0) return;
  v += twist_angle * n.cross(v);
  v -= v.dot(n) * n;
  const double new2 = v.squaredNorm();
  if (new2 > 0.0) v *= std::sqrt(mag2 / new2);
}

// Lane forms for the batched contact and bond laws: three plain doubles and the operations of
// the Vec3 forms above in their order (Eigen's cross, dot and squaredNorm), so that a
// vectorised lane gives bit for bit what the scalar law gives.
struct Lane3 {
  double x, y, z;
};

inline Lane3 lane_cross(const Lane3& a, const Lane3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

inline double lane_dot(const Lane3& a, const Lane3& b) { return (a.x * b.x + a.y * b.y) + a.z * b.z; }

// v less `along` times the unit normal n: with along = lane_dot(v, n), v's part in the plane.
inline Lane3 lane_less_along(const Lane3& v, const Lane3& n, double along) {
  return {v.x - along * n.x, v.y - along * n.y, v.z - along * n.z};
}

// Velocity of j's surface point relative to i's at the contact point, (v_j - v_i) + (w_j x a_j -
// w_i x a_i) with the arms a_i = s_i n and a_j = -s_j n along the unit normal n, written as
// dv + n x (s_i w_i + s_j w_j): one cross product instead of two and no arms (the same vector,
// rounded otherwise; dense 1.016-1.019 x, settle 1.021-1.023 x in one process; docs/benchmarks.md,
// "Whole-row adds in the contact scatter; one cross product"). dv = v_j - v_i: the batches gather
// it as one difference.
inline Lane3 lane_contact_velocity(const Lane3& dv, const Lane3& n, double si, const Lane3& wi, double sj,
                                   const Lane3& wj) {
  const Lane3 c = lane_cross(n, {si * wi.x + sj * wj.x, si * wi.y + sj * wj.y, si * wi.z + sj * wj.z});
  return {dv.x + c.x, dv.y + c.y, dv.z + c.z};
}

// rotate_in_tangent_plane in three steps, for loops that take them apart: v turned and projected
// (not yet rescaled), with v's squared length mag2 and the result's new2; the rescale factor; and
// the choice among v, the projection and the rescaled projection.
inline Lane3 lane_turn_projected(const Lane3& v, const Lane3& n, double twist_angle, double& mag2, double& new2) {
  mag2 = lane_dot(v, v);
  const Lane3 c = lane_cross(n, v);
  const Lane3 turned{v.x + twist_angle * c.x, v.y + twist_angle * c.y, v.z + twist_angle * c.z};
  const Lane3 r = lane_less_along(turned, n, lane_dot(turned, n));
  new2 = lane_dot(r, r);
  return r;
}
inline double lane_turn_rescale(double mag2, double new2) { return std::sqrt(mag2 / new2); }
inline Lane3 lane_turn_chosen(const Lane3& v, const Lane3& r, double mag2, double new2, double keep) {
  const bool rotate = mag2 != 0.0, rescale = new2 > 0.0;
  return {rotate ? (rescale ? r.x * keep : r.x) : v.x, rotate ? (rescale ? r.y * keep : r.y) : v.y,
          rotate ? (rescale ? r.z * keep : r.z) : v.z};
}

// The first two steps for the lanes of a batch, each in a loop of its own (the rescale factors'
// division and square root are one long chain per lane; alone in a loop, many lanes' chains are
// in flight); then chosen(v, q) per lane. Always inlined, so that it is compiled for the
// processor of the batched law's clone that calls it.
template <int kLanes>
struct LaneTurns {
  alignas(64) double rx[kLanes], ry[kLanes], rz[kLanes], mag2[kLanes], new2[kLanes], keep[kLanes];
  __attribute__((always_inline)) inline void project(const double* vx, const double* vy, const double* vz,
                                                     const double* nx, const double* ny, const double* nz,
                                                     const double* angle, int m) {
#pragma omp simd
    for (int q = 0; q < m; ++q) {
      const Lane3 r = lane_turn_projected({vx[q], vy[q], vz[q]}, {nx[q], ny[q], nz[q]}, angle[q], mag2[q], new2[q]);
      rx[q] = r.x;
      ry[q] = r.y;
      rz[q] = r.z;
    }
#pragma omp simd
    for (int q = 0; q < m; ++q) keep[q] = lane_turn_rescale(mag2[q], new2[q]);
  }
  __attribute__((always_inline)) inline Lane3 chosen(const Lane3& v, int q) const {
    return lane_turn_chosen(v, {rx[q], ry[q], rz[q]}, mag2[q], new2[q], keep[q]);
  }
};

// rotate_in_tangent_plane, branch-free: both sides of its conditions computed, one selected.
inline Lane3 lane_turned_in_tangent_plane(const Lane3& v, const Lane3& n, double twist_angle) {
  double mag2, new2;
  const Lane3 r = lane_turn_projected(v, n, twist_angle, mag2, new2);
  return lane_turn_chosen(v, r, mag2, new2, lane_turn_rescale(mag2, new2));
}

// The linear contact's Coulomb slip and force, branch-free: the turned and incremented shear
// force g capped at mu |fn| (returned in `shear`), and the force on j, fn n + g, less the shear
// dashpot cs v_t while the pair sticks (kShearDash). pair_law's and the fused bond law's lanes.
struct LaneContactForce {
  Lane3 shear, force;
};

// Whether the shear force g exceeds the cap mu |fn| (lane_coulomb_contact's test).
inline bool lane_slips(const Lane3& g, double fn, double mu) {
  const double fs_max = mu * std::abs(fn);
  return (g.x * g.x + g.y * g.y) + g.z * g.z > fs_max * fs_max;
}

// kMaySlip false: the caller knows that g is within the cap (lane_slips is false), and the
// cap's square root and division are left out; the result is the same.
template <bool kShearDash, bool kMaySlip = true>
inline LaneContactForce lane_coulomb_contact(Lane3 g, const Lane3& n, double fn, double mu, const Lane3& vt,
                                             double cs) {
  bool slipping = false;
  if constexpr (kMaySlip) {
    slipping = lane_slips(g, fn, mu);
    const double cut = mu * std::abs(fn) / std::sqrt((g.x * g.x + g.y * g.y) + g.z * g.z);
    const double cx = g.x * cut, cy = g.y * cut, cz = g.z * cut;
    g.x = slipping ? cx : g.x;
    g.y = slipping ? cy : g.y;
    g.z = slipping ? cz : g.z;
  }
  Lane3 f{fn * n.x + g.x, fn * n.y + g.y, fn * n.z + g.z};
  if constexpr (kShearDash) {
    const double ex = f.x - cs * vt.x, ey = f.y - cs * vt.y, ez = f.z - cs * vt.z;
    f.x = slipping ? f.x : ex;
    f.y = slipping ? f.y : ey;
    f.z = slipping ? f.z : ez;
  }
  return {g, f};
}

}  // namespace conedem
