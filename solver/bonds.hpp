#pragma once
// Potyondy & Cundall (2004) parallel bonds: an elastic cemented disc of radius Rb = lambda
// min(R1, R2) between two particles, acting in parallel with their linear contact. It carries
// force and moment incrementally; it breaks for good when the peripheral tensile stress exceeds
// its tensile strength or the peripheral shear stress its shear strength.
#include <cstdint>
#include <vector>

#include "solver/types.hpp"

namespace conedem {

struct BondLayerProps {
  double kn_pa_m = 4e10;       // normal stiffness per unit area (Pa/m)
  double ks_pa_m = 4e10;       // shear stiffness per unit area (Pa/m)
  double tensile_strength_pa = 4.27e5;
  double shear_strength_pa = 4.27e5;  // cohesion when the strength is Mohr-Coulomb
  double tan_friction = 0.0;          // tan(friction angle), Mohr-Coulomb shear strength
};

enum BondState : uint8_t { kBondIntact = 0, kBondBrokenTension = 1, kBondBrokenShear = 2 };

struct BondCounts {
  size_t intact = 0, broken_tension = 0, broken_shear = 0;
};

// A Vec3 per bond stored as three coordinate arrays, so that the batched law reads and writes
// them in place, four bonds to a vector register, without transposing (the bonds are kept in the
// order of the force sweep, solver/world.hpp). Reads by index give a Vec3; writes go through set.
struct Vec3Columns {
  std::vector<double> x, y, z;
  size_t size() const { return x.size(); }
  Vec3 operator[](size_t k) const { return Vec3(x[k], y[k], z[k]); }
  void set(size_t k, const Vec3& v) { x[k] = v.x(), y[k] = v.y(), z[k] = v.z(); }
  void push_back(const Vec3& v) { x.push_back(v.x()), y.push_back(v.y()), z.push_back(v.z()); }
  // Interleaved rows, as checkpoints and the state hash store them.
  std::vector<Vec3> rows() const;
  void assign_rows(const std::vector<Vec3>& rows);
};

// The World keeps its bonds in the order of their first particle (i < j), the order in which its
// force sweep runs them: it reorders them (sort_by_first) when it plans after bonds were added
// or particles renumbered, so a bond's index holds only while neither happens.
struct BondList {
  std::vector<int32_t> i, j;
  std::vector<uint8_t> layer;   // index into props
  std::vector<uint8_t> state;   // BondState
  std::vector<double> radius;   // bond radius Rb (m)
  std::vector<double> fn;       // normal force (N), tension positive
  Vec3Columns fs;               // shear force on j (N), in the bond plane
  std::vector<double> mt;       // twisting moment on j about the normal (N m)
  Vec3Columns mb;               // bending moment on j (N m), in the bond plane
  // Multiplies the layer's tensile and shear strength for this bond (1 by default): depth
  // effects such as a compacted layer or a strength gradient (solver/effects.hpp).
  std::vector<double> strength_scale;
  std::vector<BondLayerProps> props;
  double moment_factor = 1.0;   // beta: weight of the moments in the peripheral stresses
  bool mohr_coulomb = false;    // shear strength = c - sigma tan(phi) instead of constant

  size_t size() const { return i.size(); }
  // Reorders the bonds by their first particle, keeping the order of those with the same one
  // (the force sweep's order).
  void sort_by_first();
  void add(int32_t a, int32_t b, uint8_t layer_index, double bond_radius, double strength_factor = 1.0);
  BondCounts counts() const;
  void clear();
};

// The lanes [0, m) of a batch as bonds [s, s + m) of the list: pointers to their radii and
// strength scales and, read and written in place, their stored forces and moments.
struct BondLanes {
  const double *rb, *scale;
  double *fn, *fsx, *fsy, *fsz, *mt, *mbx, *mby, *mbz;
  const uint8_t* state;          // BondState: the law applies to the intact bonds only
  const double* chas = nullptr;  // fused contacts: 1 where the bonded pair is a candidate
  BondLanes(BondList& bl, size_t s);
};

// Operands and intermediates of the bond law for a batch of consecutive bonds, structure of
// arrays (internal to the World's force sweep and World::bond_range).
struct BondBatch {
  static constexpr int kSize = 64;
  alignas(64) double dx[kSize], dy[kSize], dz[kSize];
  alignas(64) double dvx[kSize], dvy[kSize], dvz[kSize];  // v_j - v_i
  alignas(64) double wix[kSize], wiy[kSize], wiz[kSize], wjx[kSize], wjy[kSize], wjz[kSize];
  alignas(64) double ri[kSize], rj[kSize];  // the particles' radii
  // the layer's properties (k_n, k_s, sigma_c, tau_c; tan phi, zero unless Mohr-Coulomb) and the
  // constants the law forms from them with the bond's radius and strength scale (k_n A, k_s A,
  // k_n I, k_s J, sigma_c A, tau_c A, 4 beta / R_b), as bond_one forms them
  alignas(64) double lkn[kSize], lks[kSize], lsig[kSize], ltau[kSize], tan_phi[kSize];
  alignas(64) double kn_area[kSize], ks_area[kSize], kn_inertia[kSize], ks_polar[kSize];
  alignas(64) double sigma_area[kSize], tau_area[kSize], fail_c[kSize];
  // the bond's new forces and moments, before the failure test
  alignas(64) double fn[kSize], fsx[kSize], fsy[kSize], fsz[kSize], mt[kSize], mbx[kSize], mby[kSize], mbz[kSize];
  // intermediate
  alignas(64) double si[kSize], sj[kSize];  // the arms' lengths: arm_i = si n, arm_j = -sj n
  alignas(64) double dist[kSize], spin[kSize];
  alignas(64) double vtx[kSize], vty[kSize], vtz[kSize], wtw[kSize], wbx[kSize], wby[kSize], wbz[kSize];
  // out: force on j, torques on i and j, and the failure (0 intact, 1 tension, 2 shear; a double
  // so that the failure test vectorises with the stresses it compares)
  alignas(64) double out[9][kSize];
  alignas(64) double failed[kSize];
  // 1 where the bond was intact when the batch began (the bond law applies; else the lane carries
  // at most the pair's contact, or nothing).
  alignas(64) double lawd[kSize];
  // The force sweep's lanes also carry the linear contact of the bonded pair (BondLanes::chas): the
  // contact's properties, stored shear force (in and out) and intermediates; ctouch: 1 where the
  // pair touches.
  alignas(64) double ckn[kSize], cks[kSize], cmu[kSize], ccn[kSize], ccs[kSize];
  alignas(64) double csx[kSize], csy[kSize], csz[kSize];
  alignas(64) double cov[kSize], cfn[kSize], cfx[kSize], cfy[kSize], cfz[kSize];
  alignas(64) double ctouch[kSize];
};

inline double bond_area(double rb) { return M_PI * rb * rb; }
inline double bond_inertia(double rb) { return 0.25 * M_PI * rb * rb * rb * rb; }
inline double bond_polar(double rb) { return 0.5 * M_PI * rb * rb * rb * rb; }

}  // namespace conedem
