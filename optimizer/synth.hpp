#pragma once
// Synthetic field data with a withheld effect (docs/diagnosis.md): the solver with one
// candidate effect switched on, then field-like probe-to-probe variation around its profile,
// written as a measured profile (mean, sd and n per depth) in the CSV format the parsers read.
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "optimizer/measured_profile.hpp"
#include "solver/scenario.hpp"

namespace conedem {

struct ProbeNoise {
  int probes = 16;              // the Eijkelkamp series has 16
  double sd_mpa = 0.5;          // probe-to-probe standard deviation at a depth (the paper's ~0.5 MPa)
  double correlation_m = 0.03;  // correlation length of one probe's deviation along depth
  // Coefficient of variation of the probes: a spread that grows with the cone index, as a
  // field's does. The sd at a depth is sqrt(sd_mpa^2 + (cv sim)^2).
  double cv = 0.0;
  std::uint64_t seed = 1;
};

// Probe k reads sim(z) + e_k(z), e_k a Gaussian AR(1) sequence along the depths (standard
// deviation sqrt(sd_mpa^2 + (cv sim(z))^2), correlation exp(-dz / correlation_m) between
// neighbouring depths), clipped at zero since a penetrologger reads no negative resistance.
// Returns the mean, the sample standard deviation and the count per depth. Throws
// std::invalid_argument for fewer than two probes, a negative sd or cv or a non-positive
// correlation length.
MeasuredProfile synthesize_probes(const std::vector<double>& depth_m, const std::vector<double>& sim_mpa,
                                  const ProbeNoise& noise);

// The scenario with effect `name` switched on and each (key, value) of `settings` set on it,
// validated like any scenario: a key the effect lacks or a value outside its bounds throws
// ConfigError naming "effects.<name>.<key>". "none" leaves the scenario without effects and
// takes no settings. An unknown name throws ConfigError("effect", ...).
Scenario with_effect(const Scenario& s, const std::string& name,
                     const std::vector<std::pair<std::string, double>>& settings);

// The catalogue as JSON: [{name, meaning, signature, parameters: [{key, lower, upper, unit,
// meaning, default}]}] (conedem synth --list-effects).
nlohmann::json effect_catalogue_json();

}  // namespace conedem
