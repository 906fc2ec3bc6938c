#pragma once
// The DEM world: particles, walls, contacts with history, and the time loop.
//
// Cycle (PFC-style centred differences): forces at time t from positions x(t) and the half-step
// velocities v(t - dt/2); then v(t + dt/2) = v(t - dt/2) + dt (F + F_damp)/m; x(t + dt) = x(t) +
// dt v(t + dt/2). Local non-viscous damping F_damp = -alpha |F| sign(v) per degree of freedom.
#include <atomic>
#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include "solver/bonds.hpp"
#include "solver/neighbor.hpp"
#include "solver/particles.hpp"
#include "solver/types.hpp"
#include "solver/walls.hpp"

namespace conedem {

// Per-body contact properties. Contact stiffnesses are the series combination of the two
// bodies' stiffnesses, the contact friction the smaller of the two.
struct Material {
  std::string name;
  double kn_n_m = 1e6;
  double ks_n_m = 1e6;
  double friction = 0.5;
  double rolling_friction = 0.0;  // dimensionless coefficient mu_r (rolling resistance part)
};

struct PairProps {
  double kn = 0.0, ks = 0.0, mu = 0.0, mu_roll = 0.0;
};

// Candidate particle pairs (from the neighbour list) with their contact history. Stored
// contiguously, sorted by (i, j); rebuilt with the list, history carried across rebuilds.
struct ContactList {
  std::vector<int32_t> i, j;
  std::vector<Vec3> shear;  // stored elastic shear force on j (N), in the current tangent plane
  size_t size() const { return i.size(); }
};

struct WallContactList {
  std::vector<int32_t> wall, particle;
  std::vector<Vec3> shear;  // stored elastic shear force on the particle (N)
  size_t size() const { return wall.size(); }
};

struct WorldParams {
  Vec3 gravity = Vec3(0.0, 0.0, -9.81);
  double local_damping = 0.7;
  bool dt_auto = true;
  double dt_fixed_s = 1e-6;
  double dt_safety = 0.8;
  int dt_refresh_steps = 100;
  double skin_m = 5e-4;
  double damping_normal_ratio = 0.0;  // fraction of critical damping, normal dashpot
  double damping_shear_ratio = 0.0;   // fraction of critical damping, shear dashpot
  // Dashpot coefficients may be given absolutely instead (N s/m), e.g. to match another code's
  // deck: used when > 0, for particle-particle and particle-wall contacts respectively.
  double dashpot_normal_pp_n_s_m = 0.0;
  double dashpot_normal_pw_n_s_m = 0.0;
  int threads = 1;
};

struct Energy {
  double kinetic_translation_j = 0.0;
  double kinetic_rotation_j = 0.0;
  double gravity_j = 0.0;       // -sum m g.x (zero at the origin)
  double strain_contact_j = 0.0; // linear springs (normal + shear), particles and walls
  double total() const { return kinetic_translation_j + kinetic_rotation_j + gravity_j + strain_contact_j; }
};

struct PackingStats {
  size_t n_particles = 0;
  size_t n_contacts = 0;        // particle-particle pairs in touch
  size_t n_wall_contacts = 0;
  double mean_coordination = 0.0;  // 2 * n_contacts / n_particles
  double max_overlap_ratio = 0.0;  // largest overlap / mean radius (particles and walls)
};

enum Motion : uint8_t { kDynamic = 0, kKinematic = 1 };

class World {
 public:
  ParticleStore p;
  std::vector<uint8_t> motion;  // per particle: kDynamic or kKinematic (moves with its velocity)
  std::vector<Material> materials;
  std::vector<Wall> walls;
  ContactList contacts;
  WallContactList wall_contacts;
  BondList bonds;
  // Optional applied force per particle (N), added every step; empty when unused.
  std::vector<Vec3> external_force;
  WorldParams params;

  double time_s = 0.0;
  long long step_index = 0;
  double dt_s = 0.0;
  Rng rng{1};
  std::atomic<bool>* cancel = nullptr;  // checked by the run loops

  int add_particle(const Vec3& x, double radius, double density, uint16_t material);
  int add_material(const Material& m);
  int add_wall(const Wall& w);

  // One cycle. Rebuilds the neighbour list and refreshes the time step when needed.
  void step();
  // n cycles; `every` > 0 calls `observe` every that many steps. Throws Cancelled.
  void run(long long n_steps, long long every = 0, const std::function<void()>& observe = {});

  // Must be called after particles or materials were added, removed or reordered.
  void invalidate();
  void rebuild_neighbors();
  double estimate_dt() const;
  double kinetic_energy() const;
  Energy energy() const;
  // Mean unbalanced force over the dynamic particles / mean contact force (PFC's "mean ratio").
  double unbalanced_force_ratio() const;
  // Largest |F + m g| / (m |g|) over the dynamic particles: 1 for a particle in free fall, near 0
  // when every particle rests on something. The mean ratio alone is fooled by impact forces.
  double max_unbalanced_over_weight() const;
  PackingStats packing_stats() const;
  // Remove particles by flag, keeping contact history of the survivors.
  void remove_particles(const std::vector<uint8_t>& flag);
  // Reorder particles spatially (cell order) for locality; remaps contact history.
  void sort_spatially();
  double total_mass() const;
  // Install parallel bonds between all pairs whose surface gap is below `gap_m`. `layer_of`
  // maps the bond's midpoint to its layer index in bonds.props. Returns the number installed.
  size_t install_bonds(double gap_m, double radius_multiplier, const std::function<uint8_t(const Vec3&)>& layer_of);

  uint64_t state_hash() const;
  void save(std::ostream& out) const;
  void load(std::istream& in);
  void save_file(const std::string& path) const;
  void load_file(const std::string& path);

  const PairProps& props(uint16_t a, uint16_t b) const { return pair_props_[a * n_materials_ + b]; }
  long long n_rebuilds() const { return n_rebuilds_; }

 private:
  template <bool kDashpot>
  void particle_forces();
  template <bool kDashpot>
  void wall_forces();
  void compute_forces();
  void bond_forces();
  void integrate();
  void rebuild_wall_candidates();
  void refresh_props();
  void check_cancel() const;

  CellGrid grid_;
  std::vector<Vec3> ref_pos_;          // positions at the last pair-list build
  std::vector<Vec3> wall_ref_origin_;  // wall origins at the last wall-list build
  double max_disp2_ = 0.0;             // max squared displacement since the last build
  bool need_rebuild_ = true;
  long long n_rebuilds_ = 0;
  std::vector<PairProps> pair_props_;
  size_t n_materials_ = 0;
  // Scratch of the list rebuilds (kept to avoid re-allocation).
  std::vector<int32_t> new_i_, new_j_;
};

}  // namespace conedem
