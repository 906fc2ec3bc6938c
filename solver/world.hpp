#pragma once
// The DEM world: particles, walls, contacts with history, and the time loop.
//
// Cycle (PFC-style centred differences): forces at time t from positions x(t) and the half-step
// velocities v(t - dt/2); then v(t + dt/2) = v(t - dt/2) + dt (F + F_damp)/m; x(t + dt) = x(t) +
// dt v(t + dt/2). Local non-viscous damping F_damp = -alpha |F| sign(v) per degree of freedom.
#include <algorithm>
#include <atomic>
#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include "solver/bonds.hpp"
#include "solver/line_allocator.hpp"
#include "solver/neighbor.hpp"
#include "solver/particles.hpp"
#include "solver/thread_team.hpp"
#include "solver/types.hpp"
#include "solver/walls.hpp"

namespace conedem {

// Operands and results of the contact law for a batch of touching pairs (structure of arrays;
// internal to World's force sweep).
struct PairBatch {
  static constexpr int kSize = 64;
  // Room past the batch for the touch test's last group of four (touch_compact_avx2 in
  // solver/world.cpp), carried over to the next batch.
  static constexpr int kSlack = 4;
  // in
  alignas(64) double dx[kSize + kSlack], dy[kSize + kSlack], dz[kSize + kSlack], ri[kSize + kSlack],
      rj[kSize + kSlack];
  alignas(64) double dvx[kSize], dvy[kSize], dvz[kSize];  // v_j - v_i
  alignas(64) double wix[kSize], wiy[kSize], wiz[kSize], wjx[kSize], wjy[kSize], wjz[kSize];
  alignas(64) double kn[kSize], ks[kSize], mu[kSize], cn[kSize], cs[kSize];  // cn, cs: dashpots
  // the pair's index in the list, its i and j
  alignas(64) int32_t pair[kSize + kSlack], first[kSize + kSlack], second[kSize + kSlack];
  // in and out: the stored shear force
  alignas(64) double sx[kSize], sy[kSize], sz[kSize];
  // intermediate
  alignas(64) double ov[kSize], vtx[kSize], vty[kSize], vtz[kSize], fn[kSize], twist[kSize];
  // out: force on j, torques on i (arm_i x f) and j (arm_j x f)
  alignas(64) double fx[kSize], fy[kSize], fz[kSize];
  alignas(64) double tix[kSize], tiy[kSize], tiz[kSize], tjx[kSize], tjy[kSize], tjz[kSize];
  // pair_law's checks for batches without slip: batches until the next one, and the last wait.
  int32_t slip_check_in = 0, slip_check_gap = 0;
};

// Per-body contact properties. Contact stiffnesses are the series combination of the two
// bodies' stiffnesses, the contact friction the smaller of the two.
struct Material {
  std::string name;
  double kn_n_m = 1e6;
  double ks_n_m = 1e6;
  double friction = 0.5;
  double rolling_friction = 0.0;  // dimensionless coefficient mu_r (rolling resistance part)
  // Interface adhesion c_a (Pa) of a wall material: the slip limit of its contacts becomes
  // mu Fn + c_a A with A = 2 pi R delta, the contact area of a sphere pressed delta into it.
  double adhesion_pa = 0.0;
  // A surface whose friction is that of the interface itself (the penetrometer's soil-metal
  // friction), not the smaller of the two materials' as between soil bodies.
  bool own_friction = false;
  // Matric suction s (Pa) between touching particles of this material: a cohesive pull
  // s pi R*^2 along the contact normal that needs no bond (a liquid bridge; docs/diagnosis.md).
  double suction_pa = 0.0;
};

struct PairProps {
  double kn = 0.0, ks = 0.0, mu = 0.0, mu_roll = 0.0, adhesion_pa = 0.0, suction_pa = 0.0;
};

// Candidate particle pairs (from the neighbour list) with their contact history. Stored
// contiguously, sorted by (i, j) with i < j; rebuilt with the list, history carried across
// rebuilds. The shear force of a pair that is not touching is zero.
struct ContactList {
  std::vector<int32_t> i, j;
  std::vector<Vec3> shear;  // stored elastic shear force on j (N), in the current tangent plane
  size_t size() const { return i.size(); }
};

// Candidate wall-particle pairs, sorted by (particle, wall), with their history.
struct WallContactList {
  std::vector<int32_t> wall, particle;
  std::vector<Vec3> shear;  // stored elastic shear force on the particle (N)
  size_t size() const { return wall.size(); }
};

enum class TouchTest : uint8_t { kAuto = 0, kCompact = 1, kBranch = 2 };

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
  int threads = 1;  // partitions of the force/integration sweep (results depend on it, bit for bit)
  // How the sweep finds the touching candidate pairs. Both forms fill the contact batches with
  // the same pairs in the same order, so results never depend on the choice (tested); only speed
  // does: the branch-free compaction never mispredicts and, with AVX2, tests four candidates at
  // a time (random packings, sparse contacts); the branch skips the stores of separated pairs and
  // wins where the touching pattern repeats and most candidates touch (ordered dense lattices).
  // Auto times both now and then and keeps the faster.
  TouchTest touch_test = TouchTest::kAuto;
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
  // Reorder particles spatially (cell order) for locality; remaps contact history, bonds, wall
  // contacts, motion flags and external forces. Particle indices change; p.id does not.
  void sort_spatially();
  // Sort spatially at every this many neighbour-list rebuilds (0: never, the default). Sorting
  // renumbers the particles, so leave it 0 when holding particle indices across steps. Saved in
  // the checkpoint.
  int sort_every_rebuilds = 0;
  // The linear contact of a bonded pair runs inside the bond law, in the bond's lane of the sweep
  // (the bond's normal, contact point, relative velocity and spin are the contact's too, and its
  // force joins the bond's before the torques and the loads onto the particles), instead of
  // through the touch test and a contact batch of its own: on a bonded sample the bonded pairs
  // are most of the candidates and all of the touching pairs (the paper model: 38 882 of 47 376
  // candidates, all 30 960 touching pairs). The same law on the same pairs; only rounding differs
  // (the arms and the sums in another order), so results move in their last bits. Off: every
  // candidate pair takes the touch test (the form before; used to compare the two). Not saved in
  // checkpoints. Pairs with rolling resistance or suction always take the touch test.
  bool fuse_bonded_contacts = true;
  // The touch test's compaction four candidates at a time, where the processor has AVX2 (the
  // same pairs in the same order as the scalar compaction, bit for bit). Off: the scalar
  // compaction, which processors without AVX2 run (used to compare the two). Not saved in
  // checkpoints.
  bool vector_compaction = true;
  double total_mass() const;
  // Install parallel bonds between all pairs whose surface gap is below `gap_m`. `layer_of`
  // maps the bond's midpoint to its layer index in bonds.props. Returns the number installed.
  size_t install_bonds(double gap_m, double radius_multiplier, const std::function<uint8_t(const Vec3&)>& layer_of);

  // The parallel-bond law at the current state and step dt_s. bond_one: bond k alone, false when
  // it is broken (now or before); force on j f_j (on i: -f_j) and the torques. bond_range: the
  // same law on the bonds [k0, k1) in vectorised batches, bit for bit bond_one's results; writes
  // (f_j, t_i, t_j) of each intact bond k to out[9 k .. 9 k + 8]. The step runs the same batches
  // inside its force sweep (bond_block).
  bool bond_one(size_t k, Vec3& f_j, Vec3& t_i, Vec3& t_j);
  void bond_range(size_t k0, size_t k1, double* out);

  uint64_t state_hash() const;
  void save(std::ostream& out) const;
  void load(std::istream& in);
  void save_file(const std::string& path) const;
  void load_file(const std::string& path);

  const PairProps& props(uint16_t a, uint16_t b) const { return pair_props_[a * n_materials_ + b]; }
  long long n_rebuilds() const { return n_rebuilds_; }
  // Steps whose sweep used the branching touch test (params.touch_test; the rest used the
  // branch-free compaction).
  long long touch_branch_steps() const { return touch_branch_steps_; }
  // Wall-clock seconds each thread of the sweep spent on partitions (sweeps and deferred
  // integrations), summed over the steps since the last reset: how evenly the work was shared,
  // and, against the loop's wall time, what waiting cost. Measured on the parallel path only
  // (empty otherwise); a diagnostic that never feeds back into the partitions.
  const std::vector<double>& sweep_busy_s() const { return sweep_busy_s_; }
  void reset_sweep_busy() { sweep_busy_s_.clear(); }
  // Partitions of the sweep: one per thread (two or four per thread measured slower,
  // docs/benchmarks.md).
  int partition_count() const { return std::max(1, params.threads); }

 private:
  // One step's forces and integration is a sweep over the particles in index order: the pair list
  // is a half list sorted by i (j > i), so once the sweep has passed particle i every force on i
  // is known and i is integrated while its data is in cache. With T partitions (partition_count)
  // partition t owns the particles [begin, end) and writes their forces directly; forces on
  // particles beyond its range (j >= end) go to its own buffer, which the owner adds once the
  // partitions writing into it are done, in a fixed order. The result depends on T only, never
  // on timing: the threads (a ThreadTeam) take the partitions in turn, whichever is free.
  static constexpr int32_t kBlock = 64;             // particles per block of the sweep
  static constexpr size_t kParallelMin = 1024;      // fewer particles: partitions run in turn
  static constexpr long long kRebalanceSteps = 50;  // re-balance the partitions this often
  // The automatic touch test: every kTouchRetuneSteps steps, one untimed step and then
  // kTouchProbeSteps timed ones in the order compact, branch, branch, compact, ... (drifts of the
  // machine's speed cancel); the faster form runs until the next probe.
  static constexpr long long kTouchRetuneSteps = 250;
  static constexpr int kTouchProbeSteps = 8;
  struct PartitionPlan {
    int32_t begin = 0, end = 0;  // owned particles
    int32_t hi = -1;             // largest particle index written (>= end - 1)
    int32_t defer_hi = -1;       // owned particles <= this receive forces from earlier partitions
    int spill_from = 0;          // the first earlier partition whose spill reaches the owned particles
    size_t wall_begin = 0, wall_end = 0;  // wall contacts of the owned particles
  };
  // Each partition's buffers in blocks of whole cache lines (solver/line_allocator.hpp): the
  // threads write them at every wall contact and pair, and must not share a line.
  template <class T>
  using LineVector = std::vector<T, LineAllocator<T>>;
  struct alignas(kCacheLineBytes) PartitionScratch {
    LineVector<double> spill;              // 6 doubles (force, torque) per particle in [end, hi], and one more
    LineVector<int32_t> block_hi;          // per block of kBlock owned particles: the largest index it writes to
    LineVector<PairBatch> batch = LineVector<PairBatch>(1);  // the contact law's operands
    LineVector<BondBatch> bond_batch = LineVector<BondBatch>(1);  // the bond law's operands
    LineVector<Vec3> wall_force;           // per wall
    LineVector<double> wall_normal;        // per wall: the normal parts of its contact forces
    LineVector<int> wall_contacts;
    double max_disp2 = 0.0;
  };
  template <bool kNormalDash, bool kShearDash, bool kExtras>
  void run_sweep();
  template <bool kNormalDash, bool kShearDash, bool kExtras>
  void sweep_partition(int t);
  void integrate_range(int t, int32_t i0, int32_t i1, bool add_spill);
  template <bool kWide>
  __attribute__((target("avx2"))) void integrate_range_avx2(int t, int32_t i0, int32_t i1, bool add_spill);  // the same, AVX2 rows
  // The bond law on the intact bonds whose first particle lies in [i0, i1) (partition t's block),
  // their loads added to the particles as the contact pairs' are.
  // With fused bonded contacts (routed_) the lanes also run the linear contact of the bonded pair.
  // top: the largest particle index the block's bonds touch.
  template <bool kNormalDash, bool kShearDash>
  void bond_block(int t, int32_t i0, int32_t i1, int32_t top);
  // The pairs' (first[q], second[q]) contact properties and dashpots into the arrays, q < n; with
  // one material the batch holds its properties already and only the dashpots are computed.
  template <bool kNormalDash, bool kShearDash>
  void contact_props(const int32_t* first, const int32_t* second, int n, double* kn, double* ks, double* mu,
                     double* cn, double* cs) const;
  // One material and an absolute normal dashpot without a shear dashpot: every pair's dashpot is
  // the same constant, which sweep_partition fills into its batches once, so that contact_props
  // has nothing to do per pair.
  template <bool kNormalDash, bool kShearDash>
  bool constant_dashpots() const {
    return kNormalDash && !kShearDash && uniform_material_ && params.dashpot_normal_pp_n_s_m > 0.0;
  }
  void force_sweep();
  bool choose_touch_test();  // this step's touch test; true when the probe times its sweep
  void plan(bool structure = true);  // structure: the lists by particle too (plan_lists), else the partitions only
  void plan_lists();                 // the pair and bond lists by particle, the shear flags
  void plan_walls();
  void rebuild_wall_candidates();
  void refresh_props();
  void check_cancel() const;

  // The next particle identity, valid while p.id still has id_scan_size_ entries.
  int64_t next_id_ = 0;
  size_t id_scan_size_ = static_cast<size_t>(-1);
  CellGrid grid_;
  std::vector<Vec3> ref_pos_;          // positions at the last pair-list build
  std::vector<Vec3> wall_ref_origin_;  // wall origins at the last wall-list build
  std::vector<double> wall_ref_radius_;  // wall radii at the last wall-list build (moving cylinders)
  double max_disp2_ = 0.0;             // max squared displacement since the last build
  bool need_rebuild_ = true;
  long long n_rebuilds_ = 0;
  bool touch_branch_ = false;         // this step's touch test (see WorldParams::touch_test)
  int touch_probe_ = -1;              // timed steps of the probe done so far, -1 outside it
  long long touch_next_probe_ = 0;    // step_index at which the next probe starts
  double touch_probe_s_[2] = {0.0, 0.0};  // the probe's sweep time with each form
  long long touch_branch_steps_ = 0;
  std::vector<double> sweep_busy_s_;
  TeamSlot team_;  // params.threads members, made at the first parallel step
  std::vector<TeamSignal> done_;  // per partition: the last sweep (sweep_seq_) it has finished
  uint32_t sweep_seq_ = 0;
  int rebuilds_since_sort_ = 0;
  std::vector<PairProps> pair_props_;
  size_t n_materials_ = 0;
  bool extras_ = false;  // some particle pair has rolling resistance or suction: those parts run
  bool uniform_material_ = false;  // every particle has one material: the batches hold its props
  // Derived from the lists (rebuilt with them, never saved).
  bool need_plan_ = true;
  bool bounds_valid_ = false;
  std::vector<int32_t> c_first_;       // CSR: contacts of particle i are [c_first_[i], c_first_[i+1])
  std::vector<uint8_t> c_flag_;        // 1: the pair's shear force may be non-zero
  // CSR of the bonds by their first particle i (< j), the bond list being kept in that order
  // (BondList::sort_by_first): bonds of i are [bb_first_[i], bb_first_[i+1]). The sweep runs them
  // with i's block, like i's contact pairs.
  std::vector<int32_t> bb_first_;
  size_t planned_bonds_ = 0;
  // Fused bonded contacts: bond_cidx_[k] is the contact-list index of bond k's pair where
  // bond_chas_[k] is 1 (0 and 0.0: not a candidate), and the
  // touch test runs over the other candidates only, by particle free_k_[free_first_[i] ..
  // free_first_[i+1]) (contact-list indices, ascending).
  bool routed_ = false;
  bool planned_fuse_ = false;
  std::vector<int32_t> bond_cidx_;
  std::vector<double> bond_chas_;
  std::vector<int32_t> free_first_, free_k_;
  std::vector<uint8_t> routed_pair_;
  std::vector<int32_t> part_bounds_;   // T + 1 partition boundaries (saved: restarts repeat them)
  std::vector<PartitionPlan> parts_;
  std::vector<PartitionScratch> scratch_;
  // Scratch of the list rebuilds and the time step estimate (kept to avoid re-allocation).
  std::vector<int32_t> new_i_, new_j_, fill_;
  std::vector<Vec3> new_shear_, new_wall_shear_;
  std::vector<int32_t> new_wall_, new_particle_;
  std::vector<std::vector<int32_t>> wall_parts_;
  std::vector<double> weight_;
  mutable std::vector<double> kt_, kr_;
};

}  // namespace conedem
