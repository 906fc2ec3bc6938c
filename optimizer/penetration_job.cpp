#include "optimizer/penetration_job.hpp"

#include <cmath>

#include "optimizer/metrics.hpp"
#include "solver/output.hpp"

namespace conedem {

std::vector<double> usable_depths(const MeasuredProfile& field, double max_depth_m) {
  std::vector<double> d;
  for (double z : field.depth_m)
    if (z > 0.0 && z <= max_depth_m + 1e-9) d.push_back(z);
  return d;
}

ProfileComparison compare_with_profile(const BinnedProfile& sim, const MeasuredProfile& field) {
  ProfileComparison c;
  for (size_t k = 0; k < sim.depth_m.size(); ++k) {
    // Match the simulated depth to the measured one (same grid by construction).
    for (size_t m = 0; m < field.depth_m.size(); ++m) {
      if (std::abs(field.depth_m[m] - sim.depth_m[k]) > 1e-9) continue;
      c.depth_m.push_back(sim.depth_m[k]);
      c.sim_mpa.push_back(sim.trend_mpa[k]);
      c.field_mpa.push_back(field.ci_mpa[m]);
      c.field_sd_mpa.push_back(field.sd_mpa.empty() ? 0.0 : field.sd_mpa[m]);
      c.rel_err_pct.push_back(field.ci_mpa[m] != 0.0 ? 100.0 * (sim.trend_mpa[k] - field.ci_mpa[m]) / field.ci_mpa[m]
                                                      : std::nan(""));
      break;
    }
  }
  c.mean_error_pct = mean_relative_error_pct(c.sim_mpa, c.field_mpa);
  c.mare_pct = mean_abs_relative_error_pct(c.sim_mpa, c.field_mpa);
  return c;
}

json penetration_job(const Scenario& s, const std::optional<MeasuredProfile>& data, const RunContext& ctx,
                     const std::string& sample_cache_dir, const PushCheckpointing& checkpoints) {
  std::vector<double> depths;
  if (data) {
    depths = usable_depths(*data, s.penetration.depth_m);
    if (depths.empty()) throw ConfigError("data", "the measured profile has no depth within penetration.depth_m");
  }
  PenetrationOutcome out = run_penetration(s, ctx, depths, sample_cache_dir, checkpoints);
  json summary = out.summary;
  std::optional<ProfileComparison> cmp;
  if (data) {
    cmp = compare_with_profile(out.binned, *data);
    summary["mean_error_pct"] = cmp->mean_error_pct;
    summary["mare_pct"] = cmp->mare_pct;
    summary["n_compared"] = cmp->depth_m.size();
  }
  json binned = json::array();
  for (size_t k = 0; k < out.binned.depth_m.size(); ++k) {
    json row{{"depth_m", out.binned.depth_m[k]},
             {"ci_mpa", std::isfinite(out.binned.ci_mpa[k]) ? json(out.binned.ci_mpa[k]) : json(nullptr)},
             {"trend_mpa", out.binned.trend_mpa[k]}};
    if (cmp && k < cmp->depth_m.size()) {
      row["field_mpa"] = cmp->field_mpa[k];
      row["field_sd_mpa"] = cmp->field_sd_mpa[k];
      row["rel_err_pct"] = cmp->rel_err_pct[k];
    }
    binned.push_back(row);
  }
  summary["binned"] = binned;
  summary["config"] = scenario_to_json(s);
  if (!ctx.out_dir.empty()) {
    std::vector<std::string> cols = {"depth_m", "ci_mpa", "trend_mpa"};
    if (cmp) cols.insert(cols.end(), {"field_mpa", "field_sd_mpa", "rel_err_pct"});
    CsvWriter csv(ctx.out_dir + "/profile_binned.csv", cols);
    for (size_t k = 0; k < out.binned.depth_m.size(); ++k) {
      std::vector<double> row = {out.binned.depth_m[k], out.binned.ci_mpa[k], out.binned.trend_mpa[k]};
      if (cmp) row.insert(row.end(), {cmp->field_mpa[k], cmp->field_sd_mpa[k], cmp->rel_err_pct[k]});
      csv.row(row);
    }
    json files = {"summary.json", "profile.csv", "profile_binned.csv"};
    if (s.output.vtu) files.insert(files.end(), {"particles.pvd", "penetrometer.pvd", "bonds.vtu", "contact_forces.vtu"});
    if (!checkpoints.path.empty()) files.push_back("push.ckpt");
    summary["files"] = files;
    write_text_file(ctx.out_dir + "/summary.json", summary.dump(2) + "\n");
  }
  return summary;
}

}  // namespace conedem
