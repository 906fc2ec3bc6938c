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
//     error is lower by more than `cv_margin` (relative), and, re-run on the replicate packings
//     (`confirm_fresh`), it still beats the base's replicates by `fresh_bic_margin`.
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Dense>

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
  // A counting candidate is re-run on the replicate packings, which neither its refit nor the base
  // calibration has seen, and counts only if its BIC there is still below the base replicates'
  // by more than fresh_bic_margin. On a chaotic DEM a refit and the base are different draws of
  // the packings' noise: a refit can win by luck on the packings it was fitted on.
  bool confirm_fresh = true;
  double fresh_bic_margin = 2.0;     // "positive" evidence on the BIC scale
  // The screening's finite differences (the base parameters' columns and each effect's) on the
  // calibration packings and the replicate packings together, their profiles averaged, instead of
  // on the calibration packings alone: R more runs per column, and on a chaotic DEM a column whose
  // noise falls as 1 / sqrt(S + R) (the base's replicates are its reference, already run).
  bool screen_on_replicates = false;
  // A confirmed candidate's held-out blocks on its refit's own effect column (the secant): the
  // profile of its refitted point less that point with the effect switched off, one more run on
  // the calibration packings, instead of the screening's finite-difference column at the base
  // point (the tangent). Where the effect acts non-linearly (a large rolling resistance) the
  // tangent misstates its shape, and the held-out blocks then judge a shape the refit never had.
  bool held_out_on_refit = false;
  // Lag-1 correlation of the field noise between neighbouring compared depths, assumed where
  // the data carry no probe series (a profile of mean, sd and n only). Where they do (an
  // Eijkelkamp export, synthetic probes) the probes' own pooled correlation is used instead,
  // carried to the compared depth step as r^(step / probe step). The residuals' correlation
  // combines it with the replicates' (residual_correlation).
  double field_rho = 0.5;
};

DiagnosisSpec diagnosis_spec_from_scenario(const Scenario& s);  // ConfigError("diagnosis....")
json diagnosis_spec_to_json(const DiagnosisSpec& spec);
// A diagnosis scenario: `calibration` and `diagnosis` sections validated.
Scenario diagnosis_scenario_from_json(const json& j);

// The statistics of step 2, separately testable.
struct GapTest {
  std::vector<double> depth_m, residual_mpa, sigma_mpa, z;
  double rho = 0.0;            // mean correlation of neighbouring depths' z in the whitening
  double q_white = 0.0;        // sum of the whitened z^2
  int dof = 0;                 // depths minus fitted base parameters (at least 1)
  double p_omnibus = 1.0;      // P(chi2_dof >= q_white), or P(F(dof, noise_dof) >= q_white / dof)
  double noise_dof = std::numeric_limits<double>::infinity();  // sigma's estimation dof (gap_test)
  // The directed test against smooth gaps: the whitened residuals' projection on the whitened
  // Legendre polynomials P0..P2 in depth (dof_smooth = 3; 0 below five depths, test skipped).
  double q_smooth = 0.0;
  int dof_smooth = 0;
  double p_smooth = 1.0;       // P(chi2_dof_smooth >= q_smooth)
  std::vector<double> smooth_z;  // the fitted smooth gap in units of sigma, per depth
  double p_value = 1.0;        // both tests combined (Bonferroni): min(1, 2 min(p_omnibus, p_smooth))
  bool significant = false;
  // [{top_m, bottom_m, sign, size_mpa, size_pct, depths}]: empty unless the global test is significant.
  json flagged = json::array();
};
// corr: the correlation matrix of z_k = residual_k / sigma_k (unit diagonal); the residuals are
// whitened by its Cholesky factor.
//
// noise_dof: the degrees of freedom with which sigma was estimated (effective_noise_dof). sigma is
// not known but estimated from a few replicate packings, so Q / dof is not chi2(dof) / dof under
// the null but close to F(dof, noise_dof): a small replicate set that happens to agree makes
// sigma too small and Q too large. Both tests then use the F upper tail; infinity (the default,
// a known sigma) gives the chi-square.
GapTest gap_test(const std::vector<double>& depth_m, const std::vector<double>& field_mpa,
                 const std::vector<double>& sim_mpa, const std::vector<double>& sigma_mpa, const Eigen::MatrixXd& corr,
                 int n_params, double alpha, double z_flag,
                 double noise_dof = std::numeric_limits<double>::infinity());
// The same with an AR(1) correlation rho^|i - j| (rho clamped to [0, 0.9]).
GapTest gap_test(const std::vector<double>& depth_m, const std::vector<double>& field_mpa,
                 const std::vector<double>& sim_mpa, const std::vector<double>& sigma_mpa, double rho, int n_params,
                 double alpha, double z_flag, double noise_dof = std::numeric_limits<double>::infinity());
Eigen::MatrixXd ar1_correlation(size_t n, double rho);
// The correlation of z_k = r_k / sigma_k when r is the sum of two independent AR(1) noises, the
// field mean's (standard error field_se_k, lag-1 correlation field_rho) and the simulation's
// (sim_sd_k, sim_rho): C_ij = (rho_f^|i-j| se_i se_j + rho_s^|i-j| ss_i ss_j) / (sigma_i sigma_j),
// unit diagonal (sigma may be floored above the two's root sum of squares).
Eigen::MatrixXd residual_correlation(const std::vector<double>& field_se_mpa, double field_rho,
                                     const std::vector<double>& sim_sd_mpa, double sim_rho,
                                     const std::vector<double>& sigma_mpa);

// Upper tail of the chi-square distribution, P(X >= x) for `dof` degrees of freedom.
double chi_square_upper(double x, double dof);
// Upper tail of Fisher's F distribution, P(X >= f) for (dof1, dof2) degrees of freedom: the
// regularised incomplete beta I_x(dof2 / 2, dof1 / 2) at x = dof2 / (dof2 + dof1 f). An infinite
// dof2 gives the chi-square's tail of dof1 f.
double f_upper(double f, double dof1, double dof2);
// The effective degrees of freedom of sigma_k^2 = field_var_k + sim_sd_k^2 when the simulated part
// is estimated with spread_dof degrees of freedom and the field's is taken as known
// (Satterthwaite, with one common estimation error since the spread is pooled over the depths):
// spread_dof / phi^2, phi the mean share of the simulated variance in sigma^2 over the depths.
// Infinity where nothing is estimated (no replicates, or no simulated spread).
double effective_noise_dof(const std::vector<double>& sim_sd_mpa, const std::vector<double>& sigma_mpa,
                           double spread_dof);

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
