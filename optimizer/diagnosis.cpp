#include "optimizer/diagnosis.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <set>

#include <Eigen/Dense>
#include <unsupported/Eigen/SpecialFunctions>

#include "db/store.hpp"
#include "optimizer/calibration.hpp"
#include "optimizer/calibration_spec.hpp"
#include "optimizer/metrics.hpp"
#include "solver/effects.hpp"
#include "solver/output.hpp"

namespace conedem {

// ------------------------------------------------------------------------------ spec

namespace {

double number_in(const json& o, const char* key, double fallback, double lo, double hi) {
  if (!o.contains(key)) return fallback;
  const json& v = o[key];
  const std::string path = std::string("diagnosis.") + key;
  if (!v.is_number()) throw ConfigError(path, "must be a number");
  const double x = v.get<double>();
  if (!(x >= lo && x <= hi)) throw ConfigError(path, "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return x;
}

}  // namespace

DiagnosisSpec diagnosis_spec_from_scenario(const Scenario& s) {
  DiagnosisSpec d;
  for (const auto& e : effect_catalogue()) d.effects.push_back(e.name);
  if (!s.extra.contains("diagnosis") || s.extra["diagnosis"].is_null()) return d;
  const json& o = s.extra["diagnosis"];
  if (!o.is_object()) throw ConfigError("diagnosis", "must be an object");
  static const std::set<std::string> known = {"effects", "confirm", "confirm_max_evals", "alpha", "z_flag", "blocks",
                                              "bic_margin", "cv_margin", "class_bic_window", "field_rho",
                                              "confirm_fresh", "fresh_bic_margin", "screen_on_replicates",
                                              "held_out_on_refit"};
  for (auto it = o.begin(); it != o.end(); ++it)
    if (!known.count(it.key())) throw ConfigError("diagnosis." + it.key(), "unknown key");
  if (o.contains("effects")) {
    const json& list = o["effects"];
    if (!list.is_array() || list.empty()) throw ConfigError("diagnosis.effects", "must be a non-empty array of effect names");
    d.effects.clear();
    for (size_t k = 0; k < list.size(); ++k) {
      const std::string path = "diagnosis.effects[" + std::to_string(k) + "]";
      if (!list[k].is_string() || !find_effect(list[k].get<std::string>()))
        throw ConfigError(path, "must name an effect of the catalogue (conedem synth --list-effects)");
      if (std::find(d.effects.begin(), d.effects.end(), list[k].get<std::string>()) != d.effects.end())
        throw ConfigError(path, "repeats an effect");
      d.effects.push_back(list[k].get<std::string>());
    }
  }
  d.confirm = static_cast<int>(number_in(o, "confirm", d.confirm, 0, 10));
  d.confirm_max_evals = static_cast<int>(number_in(o, "confirm_max_evals", d.confirm_max_evals, 2, 1000));
  d.alpha = number_in(o, "alpha", d.alpha, 1e-6, 0.5);
  d.z_flag = number_in(o, "z_flag", d.z_flag, 0.5, 10);
  d.blocks = static_cast<int>(number_in(o, "blocks", d.blocks, 2, 20));
  d.bic_margin = number_in(o, "bic_margin", d.bic_margin, 0, 100);
  d.cv_margin = number_in(o, "cv_margin", d.cv_margin, 0, 0.99);
  d.class_bic_window = number_in(o, "class_bic_window", d.class_bic_window, 0, 100);
  d.field_rho = number_in(o, "field_rho", d.field_rho, 0, 0.9);
  if (o.contains("confirm_fresh")) {
    if (!o["confirm_fresh"].is_boolean()) throw ConfigError("diagnosis.confirm_fresh", "must be true or false");
    d.confirm_fresh = o["confirm_fresh"].get<bool>();
  }
  d.fresh_bic_margin = number_in(o, "fresh_bic_margin", d.fresh_bic_margin, 0, 100);
  if (o.contains("screen_on_replicates")) {
    if (!o["screen_on_replicates"].is_boolean())
      throw ConfigError("diagnosis.screen_on_replicates", "must be true or false");
    d.screen_on_replicates = o["screen_on_replicates"].get<bool>();
  }
  if (o.contains("held_out_on_refit")) {
    if (!o["held_out_on_refit"].is_boolean()) throw ConfigError("diagnosis.held_out_on_refit", "must be true or false");
    d.held_out_on_refit = o["held_out_on_refit"].get<bool>();
  }
  return d;
}

json diagnosis_spec_to_json(const DiagnosisSpec& d) {
  return {{"effects", d.effects},       {"confirm", d.confirm}, {"confirm_max_evals", d.confirm_max_evals},
          {"alpha", d.alpha},           {"z_flag", d.z_flag},   {"blocks", d.blocks},
          {"bic_margin", d.bic_margin}, {"cv_margin", d.cv_margin}, {"class_bic_window", d.class_bic_window},
          {"field_rho", d.field_rho},   {"confirm_fresh", d.confirm_fresh}, {"fresh_bic_margin", d.fresh_bic_margin},
          {"screen_on_replicates", d.screen_on_replicates}, {"held_out_on_refit", d.held_out_on_refit}};
}

Scenario diagnosis_scenario_from_json(const json& j) {
  json without = j;
  json diag = without.contains("diagnosis") ? without["diagnosis"] : json(nullptr);
  without.erase("diagnosis");
  Scenario s = calibration_scenario_from_json(without);
  s.extra["diagnosis"] = diag;
  s.extra["diagnosis"] = diagnosis_spec_to_json(diagnosis_spec_from_scenario(s));
  return s;
}

// ------------------------------------------------------------------------ statistics

double chi_square_upper(double x, double dof) {
  // Q(a, y) = Gamma(a, y) / Gamma(a) with a = dof / 2, y = x / 2: a series below a + 1, a
  // continued fraction (modified Lentz) above it.
  if (!(x > 0.0)) return 1.0;
  const double a = 0.5 * dof, y = 0.5 * x;
  const double log_pref = a * std::log(y) - y - std::lgamma(a);
  if (y < a + 1.0) {
    double term = 1.0 / a, sum = term;
    for (int n = 1; n < 1000; ++n) {
      term *= y / (a + n);
      sum += term;
      if (std::abs(term) < 1e-15 * std::abs(sum)) break;
    }
    return std::clamp(1.0 - sum * std::exp(log_pref), 0.0, 1.0);
  }
  const double tiny = 1e-300;
  double b = y + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
  for (int i = 1; i < 1000; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < tiny) d = tiny;
    c = b + an / c;
    if (std::abs(c) < tiny) c = tiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < 1e-15) break;
  }
  return std::clamp(std::exp(log_pref) * h, 0.0, 1.0);
}

namespace {
// Below this many degrees of freedom of the noise floor the F test's tail is much heavier than
// the chi-square's (F(3, 30) needs 2.9 where chi2(3) / 3 needs 2.6 at 5 %; F(3, 10) 3.7).
constexpr double kFewNoiseDof = 40.0;
}  // namespace

double f_upper(double f, double dof1, double dof2) {
  if (!(f > 0.0)) return 1.0;
  if (!std::isfinite(dof2)) return chi_square_upper(f * dof1, dof1);
  const double x = dof2 / (dof2 + dof1 * f);
  return std::clamp(Eigen::numext::betainc(0.5 * dof2, 0.5 * dof1, x), 0.0, 1.0);
}

double effective_noise_dof(const std::vector<double>& sim_sd_mpa, const std::vector<double>& sigma_mpa,
                           double spread_dof) {
  const size_t n = std::min(sim_sd_mpa.size(), sigma_mpa.size());
  if (!(spread_dof > 0.0) || n == 0) return std::numeric_limits<double>::infinity();
  double share = 0.0;
  for (size_t k = 0; k < n; ++k)
    if (sigma_mpa[k] > 0.0) share += std::min(1.0, sim_sd_mpa[k] * sim_sd_mpa[k] / (sigma_mpa[k] * sigma_mpa[k]));
  share /= static_cast<double>(n);
  if (!(share > 0.0)) return std::numeric_limits<double>::infinity();
  return spread_dof / (share * share);
}

SimulatedSpread simulated_spread(const std::vector<std::vector<double>>& reps, size_t n) {
  SimulatedSpread out;
  out.replicate_sd_mpa.assign(n, 0.0);
  out.sd_mpa.assign(n, 0.0);
  if (reps.size() < 2) return out;
  const double r = static_cast<double>(reps.size());
  std::vector<double> mean(n, 0.0);
  double ss = 0.0, scale = 0.0;
  for (size_t k = 0; k < n; ++k) {
    double v = 0.0;
    for (const auto& p : reps) mean[k] += p.at(k) / r;
    for (const auto& p : reps) v += (p[k] - mean[k]) * (p[k] - mean[k]);
    out.replicate_sd_mpa[k] = std::sqrt(v / (r - 1.0));
    ss += v;
    scale += (r - 1.0) * std::max(mean[k], 0.0);
  }
  out.c2_mpa = scale > 0.0 ? ss / scale : 0.0;
  out.dof = static_cast<double>(n) * (r - 1.0);
  for (size_t k = 0; k < n; ++k)
    out.sd_mpa[k] = std::max(out.replicate_sd_mpa[k], std::sqrt(out.c2_mpa * std::max(mean[k], 0.0)));
  return out;
}

namespace {

// w = W z with W = L^-1, C = L L^T: whitened residuals are N(0, I) when z ~ N(0, C). For the
// AR(1) correlation rho^|i-j| this W is the familiar w_1 = z_1, w_k = (z_k - rho z_{k-1}) /
// sqrt(1 - rho^2).
Eigen::MatrixXd whitener(const Eigen::MatrixXd& corr) {
  const Eigen::LLT<Eigen::MatrixXd> llt(corr);
  if (llt.info() != Eigen::Success) throw std::runtime_error("the residuals' correlation matrix is not positive definite");
  return llt.matrixL().solve(Eigen::MatrixXd::Identity(corr.rows(), corr.cols()));
}

double whitened_q(const std::vector<double>& z, const Eigen::MatrixXd& w) {
  return (w * Eigen::Map<const Eigen::VectorXd>(z.data(), static_cast<Eigen::Index>(z.size()))).squaredNorm();
}

}  // namespace

Eigen::MatrixXd ar1_correlation(size_t n, double rho) {
  const auto ni = static_cast<Eigen::Index>(n);
  Eigen::MatrixXd c(ni, ni);
  for (Eigen::Index i = 0; i < ni; ++i)
    for (Eigen::Index j = 0; j < ni; ++j) c(i, j) = std::pow(rho, static_cast<double>(std::abs(i - j)));
  return c;
}

Eigen::MatrixXd residual_correlation(const std::vector<double>& field_se_mpa, double field_rho,
                                     const std::vector<double>& sim_sd_mpa, double sim_rho,
                                     const std::vector<double>& sigma_mpa) {
  const size_t n = sigma_mpa.size();
  const Eigen::MatrixXd cf = ar1_correlation(n, std::clamp(field_rho, 0.0, 0.9));
  const Eigen::MatrixXd cs = ar1_correlation(n, std::clamp(sim_rho, 0.0, 0.9));
  Eigen::MatrixXd c(cf.rows(), cf.cols());
  for (size_t i = 0; i < n; ++i)
    for (size_t j = 0; j < n; ++j) {
      const auto a = static_cast<Eigen::Index>(i), b = static_cast<Eigen::Index>(j);
      c(a, b) = i == j ? 1.0
                       : (cf(a, b) * field_se_mpa[i] * field_se_mpa[j] + cs(a, b) * sim_sd_mpa[i] * sim_sd_mpa[j]) /
                             (sigma_mpa[i] * sigma_mpa[j]);
    }
  return c;
}

GapTest gap_test(const std::vector<double>& depth_m, const std::vector<double>& field_mpa,
                 const std::vector<double>& sim_mpa, const std::vector<double>& sigma_mpa, double rho, int n_params,
                 double alpha, double z_flag, double noise_dof) {
  return gap_test(depth_m, field_mpa, sim_mpa, sigma_mpa, ar1_correlation(depth_m.size(), std::clamp(rho, 0.0, 0.9)),
                  n_params, alpha, z_flag, noise_dof);
}

GapTest gap_test(const std::vector<double>& depth_m, const std::vector<double>& field_mpa,
                 const std::vector<double>& sim_mpa, const std::vector<double>& sigma_mpa, const Eigen::MatrixXd& corr,
                 int n_params, double alpha, double z_flag, double noise_dof) {
  GapTest t;
  t.noise_dof = noise_dof;
  t.depth_m = depth_m;
  const size_t n = depth_m.size();
  for (size_t k = 0; k + 1 < n; ++k)
    t.rho += corr(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k + 1)) / static_cast<double>(n - 1);
  const Eigen::MatrixXd L = whitener(corr);
  for (size_t k = 0; k < n; ++k) {
    t.residual_mpa.push_back(field_mpa[k] - sim_mpa[k]);
    t.sigma_mpa.push_back(sigma_mpa[k]);
    t.z.push_back(t.residual_mpa[k] / sigma_mpa[k]);
  }
  t.q_white = whitened_q(t.z, L);
  t.dof = std::max(1, static_cast<int>(n) - n_params);
  t.p_omnibus = f_upper(t.q_white / t.dof, t.dof, noise_dof);
  t.p_value = t.p_omnibus;
  // Every candidate effect moves the profile smoothly with depth, and a smooth gap spread over
  // many depths is diluted in the omnibus chi-square's n degrees of freedom (ten independent
  // depths at z = -1 give Q = 10 on 9 dof: p = 0.35, though ten equal signs are unlikely). Its projection on
  // three smooth functions of depth keeps such a gap in 3 degrees of freedom. Under the null
  // the whitened residuals are N(0, I), so the squared norm of their projection on any fixed
  // 3-dimensional subspace is chi2(3); the base fit only removes part of that subspace (the
  // test is then conservative). The basis is whitened like the residuals.
  t.smooth_z.assign(n, 0.0);
  if (n >= 5) {
    const auto ni = static_cast<Eigen::Index>(n);
    Eigen::MatrixXd basis(ni, 3);
    const double d0 = depth_m.front(), d1 = depth_m.back();
    for (Eigen::Index k = 0; k < ni; ++k) {
      const double x = d1 > d0 ? 2.0 * (depth_m[static_cast<size_t>(k)] - d0) / (d1 - d0) - 1.0 : 0.0;
      basis(k, 0) = 1.0;
      basis(k, 1) = x;
      basis(k, 2) = 0.5 * (3.0 * x * x - 1.0);
    }
    const Eigen::VectorXd z = Eigen::Map<const Eigen::VectorXd>(t.z.data(), ni);
    const Eigen::MatrixXd bw = L * basis;
    const Eigen::VectorXd w = L * z;
    const Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(bw);
    const Eigen::VectorXd coef = qr.solve(w);
    t.dof_smooth = static_cast<int>(qr.rank());
    t.q_smooth = (bw * coef).squaredNorm();
    t.p_smooth = t.dof_smooth > 0 ? f_upper(t.q_smooth / t.dof_smooth, t.dof_smooth, noise_dof) : 1.0;
    const Eigen::VectorXd fit = basis * coef;
    for (size_t k = 0; k < n; ++k) t.smooth_z[k] = fit(static_cast<Eigen::Index>(k));
    t.p_value = std::min(1.0, 2.0 * std::min(t.p_omnibus, t.p_smooth));
  }
  t.significant = t.p_value < alpha;
  if (!t.significant) return t;  // single depths beyond z_flag are expected by chance then
  // Runs of same-sign depths beyond z_flag; a lone depth counts only when clearly beyond it.
  // A significant gap that no such run shows (the directed test finds a gap spread thinly over
  // many depths) is flagged where its fitted smooth part exceeds one sigma.
  auto flag_runs = [&](const std::vector<double>& zs, double threshold, bool lone_ok) {
    size_t k = 0;
    while (k < n) {
      if (std::abs(zs[k]) <= threshold) {
        ++k;
        continue;
      }
      const int sign = zs[k] > 0 ? 1 : -1;
      size_t e = k;
      while (e + 1 < n && std::abs(zs[e + 1]) > threshold && (zs[e + 1] > 0 ? 1 : -1) == sign) ++e;
      double size = 0.0, rel = 0.0, zmax = 0.0;
      for (size_t q = k; q <= e; ++q) {
        size += t.residual_mpa[q];
        rel += field_mpa[q] != 0.0 ? t.residual_mpa[q] / field_mpa[q] : 0.0;
        zmax = std::max(zmax, std::abs(t.z[q]));
      }
      const size_t count = e - k + 1;
      if (count >= 2 || zmax > z_flag + 1.0 || lone_ok)
        t.flagged.push_back({{"top_m", depth_m[k]},
                             {"bottom_m", depth_m[e]},
                             {"sign", sign},
                             {"size_mpa", size / count},
                             {"size_pct", 100.0 * rel / count},
                             {"depths", count},
                             {"max_abs_z", zmax}});
      k = e + 1;
    }
  };
  flag_runs(t.z, z_flag, false);
  if (t.flagged.empty()) flag_runs(t.smooth_z, 1.0, true);
  return t;
}

// ------------------------------------------------------------------------- diagnosis

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::vector<double> doubles_of(const json& a) {
  std::vector<double> v;
  for (const auto& x : a) v.push_back(x.is_number() ? x.get<double>() : std::nan(""));
  return v;
}

// The parameter a candidate is screened by: its value when the effect is off, a finite step.
// The lateral boundary has no value that gives the rigid walls back: its off value is the bound
// nearest them (the strongest confinement, which the rigid walls approach) and its step goes
// down to the default, so its column is the secant from the rigid walls to a yielding boundary.
struct MainParameter {
  std::string key;
  double off = 0.0, step = 0.0;
  // At `off` the effect gives the base model back bit for bit (the lateral boundary's off is only
  // the closest to rigid walls), so the base is nested in base + effect.
  bool off_is_base = true;
};

MainParameter main_parameter(const std::string& effect, const Scenario& s) {
  if (effect == "rolling_resistance") return {"coefficient", 0.0, 0.15};
  if (effect == "compacted_layer") return {"factor", 1.0, 1.0};
  if (effect == "strength_gradient") return {"per_m", 0.0, 10.0};
  if (effect == "moisture_suction") return {"suction_kpa", 0.0, 30.0};
  if (effect == "lateral_boundary") {
    const double upper = effect_parameter(effect, "lateral_stress_kpa").upper;
    return {"lateral_stress_kpa", upper, LateralBoundaryEffect{}.lateral_stress_kpa - upper, false};
  }
  return {"friction", std::min(1.0, s.penetration.tool_friction), 0.3};  // tool_interface
}

ParameterSpec effect_parameter_spec(const std::string& effect, const std::string& key, double lower, double upper,
                                    double start) {
  ParameterSpec p;
  p.kind = ParameterKind::effect;
  p.effect = effect;
  p.key = key;
  p.id = effect + "." + key;
  p.lower = lower;
  p.upper = upper;
  p.start = std::clamp(start, lower, upper);
  return p;
}

// A bounded linear refit: field - sim = J_base d + j_eff a (a in [a_lo, a_hi]) in the whitened,
// standardised metric. Returns the misfit Q of the best fit and its a.
struct LinearFit {
  double q = 0.0, a = 0.0;
  std::vector<double> fitted;  // the predicted residual after the fit (MPa)
};

LinearFit bounded_fit(const std::vector<size_t>& rows, const Eigen::VectorXd& r, const Eigen::MatrixXd& jb,
                      const Eigen::VectorXd* je, double a_lo, double a_hi, const std::vector<double>& sigma,
                      const Eigen::MatrixXd* corr) {
  const auto m = static_cast<Eigen::Index>(rows.size());
  Eigen::MatrixXd D = Eigen::MatrixXd::Zero(m, m);
  for (Eigen::Index i = 0; i < m; ++i) D(i, i) = 1.0 / sigma[rows[static_cast<size_t>(i)]];
  Eigen::MatrixXd W = D;
  if (corr) {
    // The rows' own block of the correlation: the marginal of the whole profile's noise.
    Eigen::MatrixXd sub(m, m);
    for (Eigen::Index i = 0; i < m; ++i)
      for (Eigen::Index j = 0; j < m; ++j)
        sub(i, j) = (*corr)(static_cast<Eigen::Index>(rows[static_cast<size_t>(i)]),
                            static_cast<Eigen::Index>(rows[static_cast<size_t>(j)]));
    W = whitener(sub) * D;
  }
  Eigen::VectorXd rr(m);
  Eigen::MatrixXd jj(m, jb.cols());
  Eigen::VectorXd ee = Eigen::VectorXd::Zero(m);
  for (Eigen::Index i = 0; i < m; ++i) {
    const auto row = static_cast<Eigen::Index>(rows[static_cast<size_t>(i)]);
    rr(i) = r(row);
    jj.row(i) = jb.row(row);
    if (je) ee(i) = (*je)(row);
  }
  const Eigen::MatrixXd A = W * jj;
  LinearFit best;
  best.q = std::numeric_limits<double>::infinity();
  const int steps = je ? 80 : 0;
  for (int g = 0; g <= steps; ++g) {
    const double a = je ? a_lo + (a_hi - a_lo) * g / steps : 0.0;
    const Eigen::VectorXd b = W * (rr - a * ee);
    Eigen::VectorXd x = Eigen::VectorXd::Zero(jb.cols());
    if (jb.cols() > 0) x = A.completeOrthogonalDecomposition().solve(b);
    const Eigen::VectorXd res = b - A * x;
    const double q = res.squaredNorm();
    if (q < best.q) {
      best.q = q;
      best.a = a;
      const Eigen::VectorXd pred = jj * x + a * ee;
      best.fitted.assign(pred.data(), pred.data() + pred.size());
    }
  }
  return best;
}

// Mean squared standardised error on held-out contiguous depth blocks, each predicted from a
// fit to the others.
double held_out_error(const Eigen::VectorXd& r, const Eigen::MatrixXd& jb, const Eigen::VectorXd* je, double a_lo,
                      double a_hi, const std::vector<double>& sigma, int blocks) {
  const size_t n = static_cast<size_t>(r.size());
  double sum = 0.0;
  size_t count = 0;
  for (int b = 0; b < blocks; ++b) {
    const size_t lo = n * b / blocks, hi = n * (b + 1) / blocks;
    std::vector<size_t> train, test;
    for (size_t k = 0; k < n; ++k) (k >= lo && k < hi ? test : train).push_back(k);
    if (test.empty() || train.size() <= static_cast<size_t>(jb.cols() + (je ? 1 : 0))) continue;
    const LinearFit fit = bounded_fit(train, r, jb, je, a_lo, a_hi, sigma, nullptr);
    // Refit to recover the coefficients, then predict the held-out rows.
    const auto m = static_cast<Eigen::Index>(train.size());
    Eigen::MatrixXd A(m, jb.cols());
    Eigen::VectorXd rhs(m);
    for (Eigen::Index i = 0; i < m; ++i) {
      const auto row = static_cast<Eigen::Index>(train[static_cast<size_t>(i)]);
      const double w = 1.0 / sigma[train[static_cast<size_t>(i)]];
      A.row(i) = w * jb.row(row);
      rhs(i) = w * (r(row) - (je ? fit.a * (*je)(row) : 0.0));
    }
    Eigen::VectorXd x = Eigen::VectorXd::Zero(jb.cols());
    if (jb.cols() > 0) x = A.completeOrthogonalDecomposition().solve(rhs);
    for (size_t k : test) {
      const auto row = static_cast<Eigen::Index>(k);
      const double pred = jb.row(row).dot(x) + (je ? fit.a * (*je)(row) : 0.0);
      const double e = (r(row) - pred) / sigma[k];
      sum += e * e;
      ++count;
    }
  }
  return count ? sum / count : std::nan("");
}

}  // namespace

json run_diagnosis(const Scenario& s, const MeasuredProfile& data, const RunContext& ctx,
                   const DiagnosisCallbacks& callbacks, const std::string& sample_cache_dir) {
  const auto t0 = std::chrono::steady_clock::now();
  const DiagnosisSpec dspec = diagnosis_spec_from_scenario(s);
  const CalibrationSpec base_spec = calibration_spec_from_scenario(s);
  if (base_spec.replicates < 2)
    throw ConfigError("calibration.replicates", "the diagnosis needs at least 2 replicate seeds for the simulated spread");
  auto log = [&](const std::string& m) {
    if (callbacks.log) callbacks.log(m);
    if (ctx.progress) ctx.progress({0.0, "diagnosis", m});
  };
  const std::string cache = sample_cache_dir.empty() && !ctx.out_dir.empty() ? ctx.out_dir + "/sample_cache" : sample_cache_dir;

  // 1. The base calibration, with its replicate seeds.
  RunStore store(":memory:");
  auto calibrate = [&](const Scenario& sc, const std::string& label) {
    const RunRecord run = store.create_run(NewRun{RunType::calibration, std::nullopt, scenario_to_json(sc), "diagnosis"});
    log("calibrating: " + label);
    CalibrationCallbacks cb;
    cb.simulate = callbacks.simulate;
    RunContext sub{"", ctx.progress, ctx.cancel};
    json summary = run_calibration(sc, data, store, run.id, sub, cb, cache);
    if (summary.value("status", std::string()) == "cancelled") throw Cancelled();
    if (!summary["best"].is_object()) throw std::runtime_error("calibration '" + label + "' produced no usable evaluation");
    return summary;
  };
  const json base = calibrate(s, "base model");
  std::vector<double> depth, field, sd, sim0;
  std::vector<int> n_probes;
  for (const auto& row : base["best"]["profile"]) {
    depth.push_back(row["depth_m"].get<double>());
    field.push_back(row["field_mpa"].get<double>());
    sd.push_back(row["field_sd_mpa"].is_number() ? row["field_sd_mpa"].get<double>() : 0.0);
    n_probes.push_back(row["field_n"].is_number() ? std::max(1, row["field_n"].get<int>()) : 1);
    sim0.push_back(row["sim_binned_mpa"].is_number() ? row["sim_binned_mpa"].get<double>() : std::nan(""));
  }
  const size_t n = depth.size();
  for (double v : sim0)
    if (!std::isfinite(v)) throw std::runtime_error("the calibrated model has no CI at some compared depth");
  // 2. Noise per depth: field standard error and the replicate spread of the simulation.
  std::vector<std::vector<double>> reps;
  for (const auto& run : base["replicates"]["runs"]) reps.push_back(doubles_of(run["profile"]["ci_mpa"]));
  // A few replicates estimate each depth's spread poorly: pooled over the depths as well.
  const SimulatedSpread spread = simulated_spread(reps, n);
  // The calibrated model's mean over the replicate packings: the screening's reference on them
  // (screen_on_replicates) and the base's side of the fresh-packing check.
  std::vector<double> replicate_mean_mpa(n, 0.0);
  for (const auto& rep : reps)
    for (size_t k = 0; k < n; ++k) replicate_mean_mpa[k] += rep[k] / static_cast<double>(reps.size());
  // A few probes' sd is a poor estimate where readings are few or clipped at zero (shallow
  // depths): it is floored at the objective's sd_floor_mpa before it becomes a standard error.
  const double sd_floor = base_spec.objective.sd_floor_mpa;
  std::vector<double> field_var(n), field_se(n);  // the field mean's variance and standard error
  for (size_t k = 0; k < n; ++k) {
    const double sd_k = std::max(sd[k], sd_floor);
    field_var[k] = sd_k * sd_k / n_probes[k];
    field_se[k] = sd_k / std::sqrt(static_cast<double>(n_probes[k]));
  }
  // The field's own correlation where the data carry it (probe series), at the compared step.
  double field_rho = dspec.field_rho;
  std::string field_rho_source = "assumed (diagnosis.field_rho)";
  if (data.metadata.is_object() && data.metadata.contains("probe_lag1_correlation") &&
      data.metadata.contains("probe_lag_m") && n > 1) {
    const double r1 = data.metadata["probe_lag1_correlation"].get<double>();
    const double lag = data.metadata["probe_lag_m"].get<double>();
    if (lag > 0.0 && r1 >= 0.0) {
      field_rho = std::clamp(std::pow(r1, (depth[1] - depth[0]) / lag), 0.0, 0.9);
      field_rho_source = "probes";
    }
  }
  const double replicate_rho = pooled_lag1_correlation(reps);
  // The noise of field - model when the model's profile is the mean over `packings` packings: the
  // replicates are single packings, so its simulated part is one packing's spread over
  // sqrt(packings). Field and simulation noise are independent, each AR(1) with its own
  // correlation: their sum's correlation between two depths weighs each by its share there.
  struct ResidualNoise {
    std::vector<double> sim_sd, sigma;
    Eigen::MatrixXd corr, white;
  };
  auto noise_of_mean = [&](size_t packings) {
    ResidualNoise z{std::vector<double>(n), std::vector<double>(n), {}, {}};
    for (size_t k = 0; k < n; ++k) {
      z.sim_sd[k] = spread.sd_mpa[k] / std::sqrt(static_cast<double>(packings));
      z.sigma[k] = std::max(1e-3, std::sqrt(field_var[k] + z.sim_sd[k] * z.sim_sd[k]));
    }
    z.corr = residual_correlation(field_se, field_rho, z.sim_sd, replicate_rho, z.sigma);
    z.white = whitener(z.corr);
    return z;
  };
  // The whitened misfit Q of a simulated profile under that noise.
  auto misfit_q = [&](const std::vector<double>& sim, const ResidualNoise& noise) {
    std::vector<double> z(n);
    for (size_t k = 0; k < n; ++k) z[k] = k < sim.size() ? (field[k] - sim[k]) / noise.sigma[k] : std::nan("");
    return whitened_q(z, noise.white);
  };
  // Every evaluation's profile (the calibrated one and the candidates') is the mean over the
  // calibration's S seeds.
  const size_t packings = std::max<size_t>(1, base_spec.seeds.size());
  const ResidualNoise noise = noise_of_mean(packings);
  const std::vector<double>& sim_sd = noise.sim_sd;
  const std::vector<double>& sigma = noise.sigma;
  const Eigen::MatrixXd& corr = noise.corr;
  const int p_base = static_cast<int>(base_spec.size());
  // sigma's simulated part is estimated from the replicates: the test allows for that.
  const double noise_dof = effective_noise_dof(sim_sd, sigma, spread.dof);
  const GapTest gap = gap_test(depth, field, sim0, sigma, corr, p_base, dspec.alpha, dspec.z_flag, noise_dof);
  log("gap test: Q = " + std::to_string(gap.q_white) + ", dof " + std::to_string(gap.dof) + ", p = " +
      std::to_string(gap.p_value));
  const double bic0 = gap.q_white + p_base * std::log(static_cast<double>(n));

  // 3. Screening: one DEM evaluation per base parameter and per candidate.
  std::vector<double> best_values;
  for (const auto& p : base_spec.parameters) best_values.push_back(base["best"]["parameters"][p.id].get<double>());
  Eigen::VectorXd r(static_cast<Eigen::Index>(n));
  for (size_t k = 0; k < n; ++k) r(static_cast<Eigen::Index>(k)) = field[k] - sim0[k];
  // A compacted layer goes where the field is above the model (the largest such interval);
  // its edges are tried on and half a depth step outside the interval's end depths.
  const double dz = n > 1 ? depth[1] - depth[0] : 0.01;
  double layer_top = depth.front(), layer_bottom = depth.front() + dz;
  {
    double best_size = -1.0;
    for (const auto& f : gap.flagged)
      if (f["sign"] == 1 && f["size_mpa"].get<double>() * f["depths"].get<double>() > best_size) {
        best_size = f["size_mpa"].get<double>() * f["depths"].get<double>();
        layer_top = f["top_m"].get<double>();
        layer_bottom = f["bottom_m"].get<double>();
      }
    if (best_size < 0) {
      size_t kmax = 0;
      for (size_t k = 1; k < n; ++k)
        if (gap.z[k] > gap.z[kmax]) kmax = k;
      layer_top = layer_bottom = depth[kmax];
    }
  }
  auto place = [&](double top, double bottom) {
    Scenario p = s;
    CompactedLayerEffect& c = p.effects.compacted_layer;
    c.top_depth_m = std::clamp(top, 0.0, 0.3);
    c.thickness_m = std::clamp(bottom - top, 0.005, 0.2);
    c.edge_m = std::min(0.5 * dz, c.thickness_m);
    return p;
  };
  Scenario placed = place(layer_top - 0.5 * dz, layer_bottom + 0.5 * dz);
  // The packings of the screening's finite differences (screen_on_replicates: the replicates'
  // too). The calibrated profile on them is the reference: the same parameters on the same
  // packings give the same profile, so it is not simulated again (the calibration packings' mean
  // and the replicates, weighted by their counts).
  std::vector<long long> screen_seeds = base_spec.seeds;
  std::vector<double> sim_best = sim0;
  if (dspec.screen_on_replicates && !reps.empty()) {
    screen_seeds.insert(screen_seeds.end(), base_spec.replicate_seeds.begin(), base_spec.replicate_seeds.end());
    const double S = static_cast<double>(base_spec.seeds.size()), R = static_cast<double>(reps.size());
    for (size_t k = 0; k < n; ++k) sim_best[k] = (S * sim0[k] + R * replicate_mean_mpa[k]) / (S + R);
  }
  CalibrationEvaluator base_eval(s, base_spec, data, cache, callbacks.simulate, nullptr, ctx.cancel);
  base_eval.prepare(screen_seeds);
  Eigen::MatrixXd jb(static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(p_base));
  for (int j = 0; j < p_base; ++j) {
    const ParameterSpec& p = base_spec.parameters[static_cast<size_t>(j)];
    const double u0 = to_unit(p, best_values[static_cast<size_t>(j)]);
    const double du = u0 > 0.9 ? -0.05 : 0.05;
    std::vector<double> v = best_values;
    v[static_cast<size_t>(j)] = to_value(p, u0 + du);
    const EvaluationResult e = base_eval.evaluate(v, screen_seeds);
    for (size_t k = 0; k < n; ++k) jb(static_cast<Eigen::Index>(k), j) = (e.profile.ci_mpa[k] - sim_best[k]) / du;
  }
  const double cv0 = held_out_error(r, jb, nullptr, 0, 0, sigma, dspec.blocks);
  json candidates = json::array();
  struct Screened {
    std::string effect;
    double q_lin, a;
  };
  std::vector<Screened> screened;
  std::vector<size_t> all(n);
  for (size_t k = 0; k < n; ++k) all[k] = k;
  for (const auto& e : dspec.effects) {
    const MainParameter mp = main_parameter(e, s);
    const EffectParameter& range = effect_parameter(e, mp.key);
    CalibrationSpec one = base_spec;
    one.parameters.push_back(effect_parameter_spec(e, mp.key, range.lower, range.upper, mp.off));
    const double step = std::min(mp.step, range.upper - mp.off);
    const double a_lo = range.lower - mp.off, a_hi = range.upper - mp.off;
    // The effect's sensitivity column at one placement (only the layer has several) and step.
    auto column = [&](const Scenario& where, double by) {
      CalibrationEvaluator ev(where, one, data, cache, callbacks.simulate, nullptr, ctx.cancel);
      ev.prepare(screen_seeds);
      std::vector<double> v = best_values;
      v.push_back(mp.off + by);
      const EvaluationResult on = ev.evaluate(v, screen_seeds);
      Eigen::VectorXd je(static_cast<Eigen::Index>(n));
      for (size_t k = 0; k < n; ++k) je(static_cast<Eigen::Index>(k)) = (on.profile.ci_mpa[k] - sim_best[k]) / by;
      return je;
    };
    Eigen::VectorXd je = column(placed, step);
    LinearFit fit = bounded_fit(all, r, jb, &je, a_lo, a_hi, sigma, &corr);
    if (e == "compacted_layer") {
      for (double top : {layer_top - 0.5 * dz, layer_top})
        for (double bottom : {layer_bottom, layer_bottom + 0.5 * dz}) {
          if (top == layer_top - 0.5 * dz && bottom == layer_bottom + 0.5 * dz) continue;  // done above
          if (bottom - top < 0.005) continue;
          const Scenario where = place(top, bottom);
          const Eigen::VectorXd col = column(where, step);
          const LinearFit f = bounded_fit(all, r, jb, &col, a_lo, a_hi, sigma, &corr);
          if (f.q < fit.q) {
            fit = f;
            je = col;
            placed = where;
          }
        }
    }
    if (e == "lateral_boundary") {
      // The relief starts where the rigid walls' stress would pass the held one, so its onset
      // depth moves with the stress: a second column at the middle of the range (the first is
      // at the default, low stress), the better fit kept.
      const double by = 0.5 * (range.lower + range.upper) - mp.off;
      const Eigen::VectorXd col = column(placed, by);
      const LinearFit f = bounded_fit(all, r, jb, &col, a_lo, a_hi, sigma, &corr);
      if (f.q < fit.q) {
        fit = f;
        je = col;
      }
    }
    const double cv = held_out_error(r, jb, &je, a_lo, a_hi, sigma, dspec.blocks);
    // How much of the effect's signature the base parameters can reproduce: R^2 of its
    // standardised sensitivity column regressed on theirs. Near 1, no profile can tell the
    // effect from a change of the base parameters.
    double r2 = 0.0;
    {
      Eigen::VectorXd y(static_cast<Eigen::Index>(n));
      Eigen::MatrixXd X(static_cast<Eigen::Index>(n), jb.cols());
      for (size_t k = 0; k < n; ++k) {
        const auto i = static_cast<Eigen::Index>(k);
        y(i) = je(i) / sigma[k];
        X.row(i) = jb.row(i) / sigma[k];
      }
      if (y.squaredNorm() > 0.0 && X.cols() > 0) {
        const Eigen::VectorXd coef = X.completeOrthogonalDecomposition().solve(y);
        r2 = std::clamp(1.0 - (y - X * coef).squaredNorm() / y.squaredNorm(), 0.0, 1.0);
      }
    }
    screened.push_back({e, fit.q, fit.a});
    candidates.push_back({{"effect", e},
                          {"screen", {{"parameter", mp.key},
                                      {"value", mp.off + fit.a},
                                      {"q_linear", fit.q},
                                      {"held_out_error", cv},
                                      {"base_r2", r2}}},
                          {"absorbed_by_base", r2 > 0.98}});
    log("screened " + e + ": linearised Q " + std::to_string(fit.q));
  }

  // The base's side of the confirmation on fresh packings (step 6): its replicates, scored once as
  // their mean, which has the spread of R packings.
  const ResidualNoise fresh_noise = noise_of_mean(reps.size());
  const double q_base_fresh = misfit_q(replicate_mean_mpa, fresh_noise);

  // 4. Full recalibration of the most promising candidates: base and effect together.
  std::vector<size_t> order(screened.size());
  for (size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return screened[a].q_lin < screened[b].q_lin; });
  const double rms0 = std::sqrt(gap.q_white / n);
  const double mare0 = mean_abs_relative_error_pct(sim0, field);
  for (size_t rank = 0; rank < order.size(); ++rank) {
    const size_t c = order[rank];
    json& cand = candidates[c];
    cand["screen_rank"] = rank + 1;
    const std::string& e = screened[c].effect;
    if (static_cast<int>(rank) >= dspec.confirm) {
      cand["confirmed"] = false;
      continue;
    }
    const MainParameter mp = main_parameter(e, s);
    CalibrationSpec full = base_spec;
    for (size_t j = 0; j < full.parameters.size(); ++j) full.parameters[j].start = best_values[j];
    const EffectParameter& range = effect_parameter(e, mp.key);
    full.parameters.push_back(effect_parameter_spec(e, mp.key, range.lower, range.upper, mp.off + screened[c].a));
    if (e == "tool_interface") full.parameters.push_back(effect_parameter_spec(e, "adhesion_kpa", 0.0, 50.0, 0.0));
    if (e == "compacted_layer") {
      // Top and thickness free within a depth step of the best screened placement.
      const CompactedLayerEffect& cl = placed.effects.compacted_layer;
      full.parameters.push_back(effect_parameter_spec(e, "top_depth_m", std::max(0.0, cl.top_depth_m - dz),
                                                      std::min(0.3, cl.top_depth_m + dz), cl.top_depth_m));
      full.parameters.push_back(effect_parameter_spec(e, "thickness_m", std::max(0.005, cl.thickness_m - dz),
                                                      std::min(0.2, cl.thickness_m + dz), cl.thickness_m));
    }
    // A placed layer's depth parameters give a profile that moves in steps (when an edge crosses
    // a compared depth): a global stage over half the budget finds the right step first.
    const bool stepwise = e == "compacted_layer";
    full.global.enabled = stepwise;
    full.global.algorithm = "GN_CRS2_LM";
    full.global.max_evals = dspec.confirm_max_evals / 2;
    full.local.enabled = true;
    full.local.algorithm = full.size() >= 2 ? "LN_BOBYQA" : "LN_SBPLX";
    full.local.max_evals = stepwise ? dspec.confirm_max_evals - full.global.max_evals : dspec.confirm_max_evals;
    full.max_evals = dspec.confirm_max_evals;
    full.replicates = 0;
    full.replicate_seeds.clear();
    // The refit weighs depths as the diagnosis does (sd floored absolutely, not by a fraction of
    // the field value), so that its optimum is the diagnosis metric's, up to the simulated spread.
    full.objective.kind = ObjectiveKind::weighted;
    full.objective.profile = ProfileSource::binned;
    full.objective.sd_floor_fraction = 0.0;
    Scenario sc = placed;
    sc.extra["calibration"] = calibration_spec_to_json(full);
    const json refit = calibrate(sc, "base + " + e);
    std::vector<double> sim1;
    for (const auto& row : refit["best"]["profile"]) sim1.push_back(row["sim_binned_mpa"].get<double>());
    double q1 = misfit_q(sim1, noise);
    json fitted = refit["best"]["parameters"];
    // With the base nested in it (mp.off_is_base; on the same packings the same profile) the
    // refit can never truly fit worse than the base. A short search on a chaotic DEM objective
    // can end worse, though: the base kept the luckiest of its own evaluations. Then the base
    // point is this candidate's best fit.
    cand["fit_is_base"] = false;
    if (mp.off_is_base && !(q1 <= gap.q_white)) {
      q1 = gap.q_white;
      sim1 = sim0;
      for (size_t j = 0; j < base_spec.parameters.size(); ++j) fitted[base_spec.parameters[j].id] = best_values[j];
      fitted[e + "." + mp.key] = mp.off;
      if (e == "tool_interface") fitted["tool_interface.adhesion_kpa"] = 0.0;
      cand["fit_is_base"] = true;
    }
    const int k_params = static_cast<int>(full.size());
    const double bic = q1 + k_params * std::log(static_cast<double>(n));
    const double rms1 = std::sqrt(q1 / n);
    cand["confirmed"] = true;
    cand["params"] = fitted;
    cand["q"] = q1;
    cand["criterion"] = bic;
    cand["delta_bic"] = bic - bic0;
    cand["gap_before_rms_z"] = rms0;
    cand["gap_after_rms_z"] = rms1;
    cand["mare_before_pct"] = mare0;
    cand["mare_after_pct"] = mean_abs_relative_error_pct(sim1, field);
    cand["shrink_pct"] = 100.0 * (1.0 - rms1 / rms0);
    const double above_noise = gap.q_white - gap.dof;
    cand["explained_fraction"] = above_noise > 0 ? std::clamp((gap.q_white - q1) / above_noise, 0.0, 1.0) : 0.0;
    double cv = cand["screen"]["held_out_error"].get<double>();
    cand["held_out_column"] = "screen";
    if (dspec.held_out_on_refit) {
      // The secant column: the refitted point against itself with the effect off (the off value
      // nests the base; the tool interface's adhesion goes with it), on the refit's packings.
      // Its coefficient is the fraction of the refit's effect, 0 to 2 (the column is one
      // non-linear step: beyond twice it says nothing).
      cand["held_out_column"] = "refit";
      const double fitted_strength = fitted[e + "." + mp.key].get<double>() - mp.off;
      Eigen::VectorXd je = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(n));
      if (!cand["fit_is_base"].get<bool>() && fitted_strength != 0.0) {
        std::vector<double> v_off;
        for (const auto& p : full.parameters) {
          double x = fitted[p.id].get<double>();
          if (p.id == e + "." + mp.key) x = mp.off;
          if (p.id == "tool_interface.adhesion_kpa") x = 0.0;
          v_off.push_back(x);
        }
        CalibrationEvaluator off_eval(sc, full, data, cache, callbacks.simulate, nullptr, ctx.cancel);
        off_eval.prepare(base_spec.seeds);
        log("held-out column: base + " + e + " with the effect off");
        const EvaluationResult off = off_eval.evaluate(v_off, base_spec.seeds);
        for (size_t k = 0; k < n; ++k) je(static_cast<Eigen::Index>(k)) = sim1[k] - off.profile.ci_mpa[k];
      }
      cv = je.squaredNorm() > 0.0 ? held_out_error(r, jb, &je, 0.0, 2.0, sigma, dspec.blocks) : cv0;
    }
    cand["held_out_error"] = cv;
    cand["held_out_error_base"] = cv0;
    cand["counts"] = gap.significant && bic < bic0 - dspec.bic_margin && std::isfinite(cv) && std::isfinite(cv0) &&
                     cv < (1.0 - dspec.cv_margin) * cv0;
    cand["fresh"] = nullptr;
    if (cand["counts"] == true && dspec.confirm_fresh) {
      // The refit's best point and the base's on packings neither was fitted on: the replicate
      // seeds, where the base has already run. Both sides are means over the same R packings,
      // scored like step 3 with the spread of such a mean, so that a win drawn by the refit's
      // luck on its own packings (expected ahead by nothing there, behind by the penalty) drops out.
      const std::vector<long long>& seeds = base_spec.replicate_seeds;
      std::vector<double> v;
      for (const auto& p : full.parameters) v.push_back(fitted[p.id].get<double>());
      CalibrationEvaluator fresh_eval(sc, full, data, cache, callbacks.simulate, nullptr, ctx.cancel);
      fresh_eval.prepare(seeds);
      log("fresh packings: base + " + e);
      const EvaluationResult fresh = fresh_eval.evaluate(v, seeds);
      const double q_cand_f = misfit_q(fresh.profile.ci_mpa, fresh_noise);
      const double delta_f = q_cand_f - q_base_fresh + (k_params - p_base) * std::log(static_cast<double>(n));
      const bool ahead = std::isfinite(delta_f) && delta_f < -dspec.fresh_bic_margin;
      // (nlohmann writes a non-finite number as null)
      cand["fresh"] = {{"seeds", seeds},
                       {"q_base", q_base_fresh},
                       {"q_candidate", q_cand_f},
                       {"delta_bic", delta_f},
                       {"simulated_mpa", fresh.profile.ci_mpa},
                       {"stays_ahead", ahead}};
      cand["counts"] = ahead;
    }
    cand["simulated_mpa"] = sim1;
  }
  for (auto& cand : candidates)
    if (!cand.contains("shrink_pct")) {
      cand["params"] = json::object();
      cand["shrink_pct"] = nullptr;
      cand["criterion"] = nullptr;
      cand["counts"] = false;
    }

  // 5. The verdict.
  json verdict{{"kind", "none"}};
  std::vector<const json*> counting;
  for (const auto& cand : candidates)
    if (cand["counts"] == true) counting.push_back(&cand);
  std::sort(counting.begin(), counting.end(),
            [](const json* a, const json* b) { return (*a)["criterion"].get<double>() < (*b)["criterion"].get<double>(); });
  json absorbed = json::array();
  for (const auto& cand : candidates)
    if (cand["absorbed_by_base"] == true) absorbed.push_back(cand["effect"]);
  if (!gap.significant) {
    verdict["reason"] = "no significant gap: the misfit is within the noise (p = " + std::to_string(gap.p_value) + ")";
    // A noise floor from few packings leaves the test little power: say so, and what helps.
    if (std::isfinite(gap.noise_dof) && gap.noise_dof < kFewNoiseDof)
      verdict["reason"] = verdict["reason"].get<std::string>() + "; the model's spread rests on " +
                          std::to_string(reps.size()) + " replicate packings (noise dof " +
                          std::to_string(static_cast<int>(std::lround(gap.noise_dof))) +
                          "), so a real gap of this size may not show: more replicates sharpen the test";
    // Effects whose signature the base parameters reproduce cannot be ruled out by any fit.
    if (!absorbed.empty()) verdict["indistinguishable_from_base"] = absorbed;
  } else if (counting.empty()) {
    verdict["reason"] = "a significant gap that no candidate explains clearly (BIC and held-out error)";
  } else {
    std::vector<std::string> tied;
    const double best = (*counting[0])["criterion"].get<double>();
    for (const json* c : counting)
      if ((*c)["criterion"].get<double>() <= best + dspec.class_bic_window) tied.push_back((*c)["effect"]);
    if (tied.size() == 1) {
      verdict = {{"kind", "effect"}, {"effect", tied[0]}};
    } else {
      verdict = {{"kind", "class"}, {"effects", tied},
                 {"reason", "these effects fit the data equally well (BIC within " + std::to_string(dspec.class_bic_window) +
                                "): this profile cannot tell them apart"}};
    }
  }
  json profile = json::array();
  for (size_t k = 0; k < n; ++k)
    profile.push_back({{"depth_m", depth[k]},      {"field_mpa", field[k]},      {"field_sd_mpa", sd[k]},
                       {"field_n", n_probes[k]},   {"sim_mpa", sim0[k]},         {"sim_sd_mpa", sim_sd[k]},
                       {"replicate_sd_mpa", spread.replicate_sd_mpa[k]}, {"sigma_mpa", sigma[k]},    {"residual_mpa", gap.residual_mpa[k]}, {"z", gap.z[k]}});
  json report{{"verdict", verdict},
              {"flagged_intervals", gap.flagged},
              {"candidates", candidates},
              {"gap_test", {{"q_whitened", gap.q_white}, {"dof", gap.dof}, {"p_omnibus", gap.p_omnibus},
                            // null where sigma is taken as known (the chi-square)
                            {"noise_dof", std::isfinite(gap.noise_dof) ? json(gap.noise_dof) : json(nullptr)},
                            {"q_smooth", gap.q_smooth}, {"dof_smooth", gap.dof_smooth}, {"p_smooth", gap.p_smooth},
                            {"p_value", gap.p_value},
                            {"alpha", dspec.alpha}, {"significant", gap.significant}, {"rho", gap.rho},
                            {"field_rho", field_rho}, {"field_rho_source", field_rho_source}, {"replicate_rho", replicate_rho},
                            {"spread_c2_mpa", spread.c2_mpa}, {"spread_dof", spread.dof},
                            {"packings_per_evaluation", packings}}},
              {"base", {{"parameters", base["best"]["parameters"]}, {"objective", base["best"]["objective"]},
                        {"rms_z", rms0}, {"mare_pct", mare0}, {"criterion", bic0}, {"held_out_error", cv0}}},
              {"profile", profile},
              {"spec", diagnosis_spec_to_json(dspec)},
              {"wall_s", seconds_since(t0)}};
  if (!ctx.out_dir.empty()) {
    ensure_directory(ctx.out_dir);
    write_text_file(ctx.out_dir + "/report.json", report.dump(2) + "\n");
  }
  return report;
}

}  // namespace conedem
