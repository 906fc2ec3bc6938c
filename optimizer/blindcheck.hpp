#pragma once
// The blind check of the gap diagnosis (docs/diagnosis.md): K cases, each a random effect
// (or none) with random parameters inside a plausible range, made into synthetic field data
// on a packing seed the diagnosis does not use, diagnosed without the answer, and scored:
// top-1 identification, overlap of flagged and truly affected depths, recovered parameter
// error, shrink, and the false-positive rate on no-effect cases.
#include <cstdint>
#include <string>

#include "optimizer/diagnosis.hpp"
#include "optimizer/synth.hpp"

namespace conedem {

struct BlindCheckOptions {
  int cases = 10;
  std::uint64_t seed = 1;
  ProbeNoise noise;            // probes and their spread (seed drawn per case)
  long long field_seed_offset = 500;  // packing seeds of the synthetic fields: scenario seed + offset + case
};

// A closed-form stand-in for the penetration test with the effects' documented signatures,
// for checking the statistics of the diagnosis quickly (`blindcheck --model surrogate`):
// CI(z) = (tensile strength of the layer at z / 1e5 Pa) z MPa; rolling resistance scales it by
// 1 + 2 mu_r, a compacted layer adds 0.4 (f(z) - 1) MPa with f the bond-strength factor, a
// strength gradient adds 20 per_m z^2 MPa, the tool interface scales by 1 + mu_t - 0.3 +
// c_a / 100 kPa, suction adds 0.002 s sqrt(z / 0.1 m) MPa (s in kPa), a lateral boundary holding
// sigma_h scales it by 1 - 0.6 max(0, 1 - sigma_h / sigma_rigid(z)) with the rigid walls' stress
// sigma_rigid = 100 kPa z / L, L the container's half-width; a seed-dependent ripple of 0.004 MPa
// makes packings differ.
SimulateFn surrogate_penetration();

// Runs the cases; with out_dir writes blindcheck.json (and each case's field.csv and
// report.json under cases/<k>/).
json run_blindcheck(const Scenario& s, const BlindCheckOptions& options, const RunContext& ctx,
                    const SimulateFn& simulate = {}, const std::string& sample_cache_dir = "");

}  // namespace conedem
