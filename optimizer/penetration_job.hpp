#pragma once
// A penetration run as the CLI and the job service execute it: the solver's run, then the
// comparison with a measured profile (the paper's eq. 9 error and the mean absolute relative
// error of the trend line against the field mean), profile_binned.csv and summary.json.
#include <optional>

#include "optimizer/measured_profile.hpp"
#include "solver/penetration.hpp"

namespace conedem {

struct ProfileComparison {
  std::vector<double> depth_m, sim_mpa, field_mpa, field_sd_mpa, rel_err_pct;
  double mean_error_pct = 0.0;  // eq. 9 (signed)
  double mare_pct = 0.0;        // mean absolute relative error
};

// Compares the simulated trend at the measured depths that lie within the penetration depth.
ProfileComparison compare_with_profile(const BinnedProfile& sim, const MeasuredProfile& field);
// The measured depths usable for a run to `max_depth_m` (deeper than 0, not deeper than the run).
std::vector<double> usable_depths(const MeasuredProfile& field, double max_depth_m);

// `checkpoints`: the push's checkpoint file and interval, or its resume (run_penetration).
json penetration_job(const Scenario& s, const std::optional<MeasuredProfile>& data, const RunContext& ctx,
                     const std::string& sample_cache_dir = "", const PushCheckpointing& checkpoints = {});

}  // namespace conedem
