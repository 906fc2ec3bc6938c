#pragma once
// The cone penetration test: a rigid 60-degree cone on a cylindrical shaft pushed at a prescribed
// velocity from the sample surface into a bonded, layered sample. The cone index is the axial
// force on the cone over its projected area.
#include <vector>

#include "solver/runs.hpp"

namespace conedem {

struct PenetrationSample {
  double time_s = 0.0;
  double depth_m = 0.0;        // cone tip below the initial surface
  double cone_force_n = 0.0;   // axial (upward) force of the soil on the cone
  double shaft_force_n = 0.0;  // axial force on the shaft (friction)
  double ci_mpa = 0.0;         // cone force / projected area
  int n_tip_contacts = 0;      // particles touching the cone
  double inertial_number = 0.0;
};

struct PenetrometerGeometry {
  double base_radius_m = 0.0, cone_height_m = 0.0, shaft_radius_m = 0.0, half_angle_rad = 0.0;
};
PenetrometerGeometry penetrometer_geometry(const PenetrationConfig& c);

// Bad input: a cone wider than the container, a depth the sample cannot hold, velocity <= 0.
void validate_penetration(const Scenario& s);

struct PenetrationRun {
  std::vector<PenetrationSample> samples;
  long long steps = 0;
  double dt_s = 0.0, wall_s = 0.0, surface_m = 0.0;
  BondCounts bonds_end;
};

// A push between two steps: with the world, everything needed to continue it bit for bit (the
// sampling, frame and checkpoint schedules, the samples so far).
struct PushState {
  double surface_m = 0.0;
  int cone_wall = -1, shaft_wall = -1;
  long long start_step = 0;  // the world's step index when the push began
  double next_frame_m = 0.0, next_sample_m = 0.0, next_checkpoint_m = 0.0;
  long long since_sample = 0;
  std::vector<PenetrationSample> samples;
  double wall_s_before = 0.0;  // wall time of the push's earlier segments (before a resume)
  int segments = 1;            // 1 + the number of resumes
};
json push_state_to_json(const PushState& st);
PushState push_state_from_json(const json& j);  // throws ConfigError naming the field

// Checkpoints of a push: every `every_m` of depth the world and the push's state go to one file
// (written under a temporary name, then renamed: a crash leaves the previous checkpoint whole).
struct PushCheckpointing {
  std::string path;     // empty: no checkpoints
  double every_m = 0.0;  // > 0 with a path; on resume 0 keeps the interval stored in the file
  bool resume = false;   // continue the push stored at `path` instead of starting one
};
using PushCheckpointFn = std::function<void(const World&, const PushState&)>;

// Adds the penetrometer to a prepared, bonded world (tool material, cone and shaft at the
// surface) and returns the state of a push that has not moved yet (its first of `n_frames`
// frames due one frame step down).
PushState begin_push(World& w, const Scenario& s, double surface_m, int n_frames);

// Pushes from `st` to the target depth. `frame(world, depth)` is called at `n_frames` evenly
// spaced depths (VTU output), `checkpoint(world, st)` every `checkpoint_every_m` of depth (> 0).
// `max_steps` > 0 stops the push after that many steps of this call even above the target depth
// (the throughput benchmark times a part of the push).
PenetrationRun continue_push(World& w, const Scenario& s, PushState& st, std::atomic<bool>* cancel,
                             const ProgressFn& progress, int n_frames,
                             const std::function<void(const World&, double)>& frame, long long max_steps = 0,
                             double checkpoint_every_m = 0.0, const PushCheckpointFn& checkpoint = {});

// begin_push, a frame at depth 0, continue_push.
PenetrationRun push_cone(World& w, const Scenario& s, double surface_m, std::atomic<bool>* cancel,
                         const ProgressFn& progress, int n_frames,
                         const std::function<void(const World&, double)>& frame, long long max_steps = 0);

// One file: a header, the JSON document (the push's state and what the run needs around it) and
// the world's checkpoint. read_push_checkpoint throws std::runtime_error naming the file.
void write_push_checkpoint(const std::string& path, const json& doc, const World& w);
json read_push_checkpoint(const std::string& path, World& w);
// The JSON document alone (throws like read_push_checkpoint), and whether `path` is a readable
// push checkpoint written with config `s` (false when absent, unreadable or of another config).
json read_push_checkpoint_header(const std::string& path);
bool push_checkpoint_matches(const std::string& path, const Scenario& s);

// Binned CI on comparison depths (mean of the raw samples within +-half a step) and the OLS
// trend evaluated there.
struct BinnedProfile {
  std::vector<double> depth_m, ci_mpa, trend_mpa;
  std::vector<int> n_samples;
  std::vector<double> trend_coeffs;  // lowest order first, CI in MPa vs depth in m
};
BinnedProfile bin_profile(const std::vector<PenetrationSample>& raw, const std::vector<double>& depths_m,
                          double bin_width_m, int trend_degree);
std::vector<double> comparison_depths(double step_m, double max_depth_m);

// Full run into a folder: sample (from the cache when present), bonds, penetration, outputs
// (profile.csv, VTU series of particles and penetrometer, broken bonds, contact forces).
// Returns the summary without data-comparison fields; `binned_depths` empty = default depths.
struct PenetrationOutcome {
  json summary;
  BinnedProfile binned;
  PenetrationRun run;
};
// With `checkpoints.path` set the push is checkpointed (and, with `resume`, continued from the
// file: its stored config must equal `s`, else ConfigError naming the first field that differs).
PenetrationOutcome run_penetration(const Scenario& s, const RunContext& ctx, const std::vector<double>& binned_depths,
                                   const std::string& sample_cache_dir = "", const PushCheckpointing& checkpoints = {});

// Settled samples keyed by the inputs that shape them (not bonds, not the test): a calibration
// that changes bond parameters reuses one packing.
std::string sample_key(const Scenario& s);
World load_or_prepare_sample(const Scenario& s, const std::string& cache_dir, SampleInfo& info,
                             const ProgressFn& progress, std::atomic<bool>* cancel, bool* from_cache = nullptr);

}  // namespace conedem
