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

struct BondList {
  std::vector<int32_t> i, j;
  std::vector<uint8_t> layer;   // index into props
  std::vector<uint8_t> state;   // BondState
  std::vector<double> radius;   // bond radius Rb (m)
  std::vector<double> fn;       // normal force (N), tension positive
  std::vector<Vec3> fs;         // shear force on j (N), in the bond plane
  std::vector<double> mt;       // twisting moment on j about the normal (N m)
  std::vector<Vec3> mb;         // bending moment on j (N m), in the bond plane
  // Multiplies the layer's tensile and shear strength for this bond (1 by default): depth
  // effects such as a compacted layer or a strength gradient (solver/effects.hpp).
  std::vector<double> strength_scale;
  std::vector<BondLayerProps> props;
  double moment_factor = 1.0;   // beta: weight of the moments in the peripheral stresses
  bool mohr_coulomb = false;    // shear strength = c - sigma tan(phi) instead of constant

  size_t size() const { return i.size(); }
  void add(int32_t a, int32_t b, uint8_t layer_index, double bond_radius, double strength_factor = 1.0);
  BondCounts counts() const;
  void clear();
};

// Operands of the bond law for a batch of intact bonds, structure of arrays (internal to the
// World's force sweep and World::bond_range).
struct BondBatch {
  static constexpr int kSize = 64;
  alignas(64) double dx[kSize], dy[kSize], dz[kSize], ri[kSize], rj[kSize], rb[kSize];
  alignas(64) double dvx[kSize], dvy[kSize], dvz[kSize];  // v_j - v_i
  alignas(64) double wix[kSize], wiy[kSize], wiz[kSize], wjx[kSize], wjy[kSize], wjz[kSize];
  alignas(64) double kn[kSize], ks[kSize], sigma_c[kSize], tau_c[kSize], tan_phi[kSize];
  // in and out: the bond's stored forces and moments
  alignas(64) double fn[kSize], fsx[kSize], fsy[kSize], fsz[kSize], mt[kSize], mbx[kSize], mby[kSize], mbz[kSize];
  // intermediate
  alignas(64) double si[kSize], sj[kSize];  // the arms' lengths: arm_i = si n, arm_j = -sj n
  alignas(64) double dist[kSize], area[kSize], inertia[kSize], polar[kSize], spin[kSize];
  alignas(64) double vtx[kSize], vty[kSize], vtz[kSize], wtw[kSize], wbx[kSize], wby[kSize], wbz[kSize];
  // out: force on j, torques on i and j, and the failure (0 intact, 1 tension, 2 shear; a double
  // so that the failure test vectorises with the stresses it compares)
  alignas(64) double out[9][kSize];
  alignas(64) double failed[kSize];
  int32_t bond[kSize], pi[kSize], pj[kSize];  // the lane's bond and its two particles
  // The force sweep's lanes also carry the linear contact of the bonded pair: its index in the
  // contact list (0 where the pair is not a candidate, so that the gather stays in bounds), the
  // contact's properties, stored shear force (in and out) and intermediates. chas, lawd, ctouch:
  // 1 where the lane has a candidate pair, where the bond was intact when the lane was filled (the
  // bond law applies), where the pair touches.
  int32_t cidx[kSize];
  alignas(64) double ckn[kSize], cks[kSize], cmu[kSize], ccn[kSize], ccs[kSize];
  alignas(64) double csx[kSize], csy[kSize], csz[kSize];
  alignas(64) double cov[kSize], cfn[kSize], cfx[kSize], cfy[kSize], cfz[kSize];
  alignas(64) double chas[kSize], lawd[kSize], ctouch[kSize];
};

inline double bond_area(double rb) { return M_PI * rb * rb; }
inline double bond_inertia(double rb) { return 0.25 * M_PI * rb * rb * rb * rb; }
inline double bond_polar(double rb) { return 0.5 * M_PI * rb * rb * rb * rb; }

}  // namespace conedem
