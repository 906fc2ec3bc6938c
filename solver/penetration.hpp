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

// Adds the penetrometer to a prepared, bonded world and pushes it to the target depth.
// `frame(world, depth)` is called at `n_frames` evenly spaced depths (VTU output).
// `max_steps` > 0 stops the push after that many steps even above the target depth (the
// throughput benchmark times a part of the push).
PenetrationRun push_cone(World& w, const Scenario& s, double surface_m, std::atomic<bool>* cancel,
                         const ProgressFn& progress, int n_frames,
                         const std::function<void(const World&, double)>& frame, long long max_steps = 0);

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
PenetrationOutcome run_penetration(const Scenario& s, const RunContext& ctx, const std::vector<double>& binned_depths,
                                   const std::string& sample_cache_dir = "");

// Settled samples keyed by the inputs that shape them (not bonds, not the test): a calibration
// that changes bond parameters reuses one packing.
std::string sample_key(const Scenario& s);
World load_or_prepare_sample(const Scenario& s, const std::string& cache_dir, SampleInfo& info,
                             const ProgressFn& progress, std::atomic<bool>* cancel, bool* from_cache = nullptr);

}  // namespace conedem
