#pragma once
// Sim-to-real gap diagnosis (docs/diagnosis.md): where the calibrated model misses the field
// profile, which candidate effect (solver/effects.hpp) explains the miss, and how far the gap
// shrinks once the effect is fitted together with the base parameters.
//
//  1. base calibration (the scenario's `calibration` section) with replicate seeds;
//  2. noise per depth: sigma_k^2 = sd_k^2 / n_k + s_sim,k^2 (standard error of the field mean
//     and the replicate spread of the simulated profile), residual r_k = field_k - sim_k,
//     z_k = r_k / sigma_k; neighbouring depths are correlated (AR(1) with rho estimated from the
//     replicate profiles), so the global test whitens z before its chi-square;
//  3. flagged intervals: runs of depths with |z| > z_flag;
//  4. screening: linearised sensitivities of the profile to every base parameter and to each
//     candidate's main parameter (one DEM evaluation each), a bounded linear refit per
//     candidate; the best `confirm` candidates are recalibrated in full (base + effect
//     parameters, so that the base cannot silently absorb the effect);
//  5. ranking by BIC = Q + k ln n and by the error on held-out depth blocks; a candidate counts
//     only when its BIC is lower than the base's by more than `bic_margin` and its held-out
//     error is lower by more than `cv_margin` (relative).
#include <string>
#include <vector>

#include "optimizer/calibration_objective.hpp"
#include "optimizer/measured_profile.hpp"
#include "solver/runs.hpp"
#include "solver/scenario.hpp"

namespace conedem {

// The scenario's optional `diagnosis` section.
struct DiagnosisSpec {
  std::vector<std::string> effects;  // candidates (default: the whole catalogue)
  int confirm = 2;                   // candidates recalibrated in full
  int confirm_max_evals = 40;        // evaluations of each confirming calibration
  double alpha = 0.01;               // significance level of the global test
  double z_flag = 2.0;               // |z| above which a depth is flagged
  int blocks = 3;                    // held-out depth blocks
  double bic_margin = 6.0;           // "strong" evidence on the BIC scale
  double cv_margin = 0.2;            // held-out error at least 20 % lower
  double class_bic_window = 2.0;     // candidates within this BIC of the best are indistinguishable
  // Lag-1 correlation assumed for the field noise of neighbouring depths (a profile gives only
  // mean, sd and n, not the probes' own correlation); the larger of it and the replicates' is used.
  double field_rho = 0.5;
};

DiagnosisSpec diagnosis_spec_from_scenario(const Scenario& s);  // ConfigError("diagnosis....")
json diagnosis_spec_to_json(const DiagnosisSpec& spec);
// A diagnosis scenario: `calibration` and `diagnosis` sections validated.
Scenario diagnosis_scenario_from_json(const json& j);

// The statistics of step 2, separately testable.
struct GapTest {
  std::vector<double> depth_m, residual_mpa, sigma_mpa, z;
  double rho = 0.0;            // AR(1) correlation of neighbouring depths used for whitening
  double q_white = 0.0;        // sum of the whitened z^2
  int dof = 0;                 // depths minus fitted base parameters (at least 1)
  double p_value = 1.0;        // P(chi2_dof >= q_white)
  bool significant = false;
  // [{top_m, bottom_m, sign, size_mpa, size_pct, depths}]: empty unless the global test is significant.
  json flagged = json::array();
};
GapTest gap_test(const std::vector<double>& depth_m, const std::vector<double>& field_mpa,
                 const std::vector<double>& sim_mpa, const std::vector<double>& sigma_mpa, double rho, int n_params,
                 double alpha, double z_flag);

// Upper tail of the chi-square distribution, P(X >= x) for `dof` degrees of freedom.
double chi_square_upper(double x, double dof);
// Lag-1 correlation of replicate deviations from their per-depth mean, pooled, in [0, 0.9].
double pooled_lag1_correlation(const std::vector<std::vector<double>>& replicate_profiles);

// The simulated seed-to-seed spread per depth from R replicate profiles of n depths. Each
// depth's own sample sd has R - 1 degrees of freedom (one for two replicates: often far too
// small); the spread is also pooled over the depths under var_k = c2 m_k (m_k the replicates'
// mean CI, the variance of a sum of many discrete failures growing like its mean), with
// n (R - 1) degrees of freedom. sd_k = max(own, pooled); all zero for fewer than two replicates.
struct SimulatedSpread {
  std::vector<double> replicate_sd_mpa, sd_mpa;  // each depth's own sd, and the one used
  double c2_mpa = 0.0;  // pooled variance per MPa of mean CI
  double dof = 0.0;     // degrees of freedom of c2
};
SimulatedSpread simulated_spread(const std::vector<std::vector<double>>& replicate_profiles, size_t n_depths);

struct DiagnosisCallbacks {
  SimulateFn simulate;  // a surrogate for the DEM (tests); empty: the DEM
  std::function<void(const std::string&)> log;
};

// Runs the whole diagnosis; with ctx.out_dir set writes report.json there. Throws
// ConfigError for a bad spec, Cancelled when ctx.cancel is raised.
json run_diagnosis(const Scenario& s, const MeasuredProfile& data, const RunContext& ctx,
                   const DiagnosisCallbacks& callbacks = {}, const std::string& sample_cache_dir = "");

}  // namespace conedem
