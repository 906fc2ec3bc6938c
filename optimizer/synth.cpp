#include "optimizer/synth.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace conedem {

namespace {

// Standard normal deviates by Box-Muller on the solver's generator (reproducible by seed).
class Gaussian {
 public:
  explicit Gaussian(std::uint64_t seed) : rng_(seed) {}
  double next() {
    if (has_spare_) {
      has_spare_ = false;
      return spare_;
    }
    double u1 = rng_.uniform();
    while (u1 <= 0.0) u1 = rng_.uniform();
    const double u2 = rng_.uniform();
    const double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(2.0 * M_PI * u2);
    has_spare_ = true;
    return r * std::cos(2.0 * M_PI * u2);
  }

 private:
  Rng rng_;
  double spare_ = 0.0;
  bool has_spare_ = false;
};

}  // namespace

MeasuredProfile synthesize_probes(const std::vector<double>& depth_m, const std::vector<double>& sim_mpa,
                                  const ProbeNoise& noise) {
  if (depth_m.size() != sim_mpa.size()) throw std::invalid_argument("depths and simulated values differ in length");
  if (noise.probes < 2) throw std::invalid_argument("probes must be at least 2 (a standard deviation needs two)");
  if (!(noise.sd_mpa >= 0.0)) throw std::invalid_argument("the probe standard deviation must be >= 0");
  if (!(noise.correlation_m > 0.0)) throw std::invalid_argument("the correlation length must be > 0");
  if (!(noise.cv >= 0.0)) throw std::invalid_argument("the coefficient of variation must be >= 0");
  const size_t nd = depth_m.size();
  std::vector<std::vector<double>> reading(static_cast<size_t>(noise.probes), std::vector<double>(nd));
  Gaussian g(noise.seed);
  // The AR(1) sequence is drawn at sd s and rescaled per depth to its sd there (a factor of
  // exactly 1 without cv, so such fields are unchanged by the option).
  const double s = noise.sd_mpa > 0.0 ? noise.sd_mpa : 1.0;
  for (auto& probe : reading) {
    double e = 0.0;
    for (size_t k = 0; k < nd; ++k) {
      if (k == 0) {
        e = s * g.next();
      } else {
        const double rho = std::exp(-std::abs(depth_m[k] - depth_m[k - 1]) / noise.correlation_m);
        e = rho * e + s * std::sqrt(1.0 - rho * rho) * g.next();
      }
      const double cv_sd = noise.cv * std::max(0.0, sim_mpa[k]);
      const double sd_k = noise.cv > 0.0 ? std::sqrt(noise.sd_mpa * noise.sd_mpa + cv_sd * cv_sd) : noise.sd_mpa;
      probe[k] = std::max(0.0, sim_mpa[k] + e * (sd_k / s));
    }
  }
  MeasuredProfile out;
  out.format = "csv";
  for (size_t k = 0; k < nd; ++k) {
    double mean = 0.0;
    for (const auto& probe : reading) mean += probe[k];
    mean /= noise.probes;
    double ss = 0.0;
    for (const auto& probe : reading) ss += (probe[k] - mean) * (probe[k] - mean);
    out.depth_m.push_back(depth_m[k]);
    out.ci_mpa.push_back(mean);
    out.sd_mpa.push_back(std::sqrt(ss / (noise.probes - 1)));
    out.n.push_back(noise.probes);
  }
  out.metadata = {{"synthetic", true},
                  {"probes", noise.probes},
                  {"probe_sd_mpa", noise.sd_mpa},
                  {"correlation_m", noise.correlation_m},
                  {"probe_cv", noise.cv},
                  {"noise_seed", noise.seed}};
  // What the diagnosis would read from a real export: the probes' correlation as measured.
  if (nd >= 3) {
    out.metadata["probe_lag1_correlation"] = pooled_lag1_correlation(reading);
    out.metadata["probe_lag_m"] = depth_m[1] - depth_m[0];
  }
  return out;
}

Scenario with_effect(const Scenario& s, const std::string& name,
                     const std::vector<std::pair<std::string, double>>& settings) {
  json j = scenario_to_json(s);
  for (auto it = s.extra.begin(); it != s.extra.end(); ++it) j.erase(it.key());  // kept verbatim below
  auto parse = [&s](const json& config) {
    Scenario out = scenario_from_json(config, {});
    out.extra = s.extra;
    return out;
  };
  if (name == "none") {
    if (!settings.empty()) throw ConfigError("set", "the 'none' effect takes no settings");
    for (auto& [key, section] : j["effects"].items()) section["enabled"] = false;
    return parse(j);
  }
  if (!find_effect(name)) {
    std::string names;
    for (const auto& e : effect_catalogue()) names += std::string(names.empty() ? "" : ", ") + e.name;
    throw ConfigError("effect", "unknown effect '" + name + "' (known: " + names + ", none)");
  }
  j["effects"][name]["enabled"] = true;
  for (const auto& [key, value] : settings) j["effects"][name][key] = value;
  // Unknown keys and out-of-range values are caught by the scenario's own validation.
  return parse(j);
}

json effect_catalogue_json() {
  const json defaults = scenario_to_json(Scenario{})["effects"];
  json list = json::array();
  for (const auto& e : effect_catalogue()) {
    json params = json::array();
    for (const auto& p : e.parameters)
      params.push_back({{"key", p.key},
                        {"lower", p.lower},
                        {"upper", p.upper},
                        {"unit", p.unit},
                        {"meaning", p.meaning},
                        {"default", defaults[e.name][p.key]}});
    list.push_back({{"name", e.name}, {"meaning", e.meaning}, {"signature", e.signature}, {"parameters", params}});
  }
  return list;
}

}  // namespace conedem
