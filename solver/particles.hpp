#pragma once
// Particle store: structure of arrays, integer indices. Hot arrays (touched every step by the
// force and integration loops) are kept apart from cold ones (identity, bookkeeping).
#include <cstdint>
#include <vector>

#include "solver/types.hpp"

namespace conedem {

struct ParticleStore {
  // --- hot: kinematics and forces
  std::vector<Vec3> pos;      // m
  std::vector<Vec3> vel;      // m/s, at the half step t - dt/2 between steps
  std::vector<Vec3> angvel;   // rad/s, half step
  std::vector<Vec3> force;    // N, contact + body forces of the current step (without gravity)
  std::vector<Vec3> torque;   // N m
  std::vector<double> radius; // m
  std::vector<double> inv_mass;     // 1/kg (0 for a fixed particle)
  std::vector<double> inv_inertia;  // 1/(kg m^2), sphere: I = 2/5 m r^2
  std::vector<uint16_t> material;   // index into the material table

  // --- cold
  std::vector<int64_t> id;    // stable identity, survives reordering and trimming
  std::vector<double> mass;   // kg
  std::vector<Vec3> pos0;     // m, reference position for the displacement output
  std::vector<uint8_t> layer; // depth layer index (set when layers are assigned)

  size_t size() const { return pos.size(); }

  int add(const Vec3& x, double r, double density, uint16_t mat, int64_t identity);
  // Remove the particles whose flag is set; keeps order of the others. Returns the old->new
  // index map (-1 for removed) so that contact lists can be remapped.
  std::vector<int> remove_if(const std::vector<uint8_t>& flag);
  // Apply a permutation: new index k holds old particle order[k].
  void permute(const std::vector<int>& order);
  void set_density(int i, double density);
};

}  // namespace conedem
