#pragma once
// The calibration spec: the `calibration` section of a scenario JSON. It names the parameters
// to tune (bounds, optional log scale, start value), the compared depth range, the objective,
// the NLopt stages (a global one, then a local one), the budgets, the packing seeds (common
// random numbers) and the replicate seeds. Parsed and validated here; every error is a
// ConfigError naming the dotted key ("calibration.parameters[2].upper").
// See docs/calibration.md for the meaning of every field, its unit and its default.
#include <optional>
#include <string>
#include <vector>

#include "solver/scenario.hpp"

namespace conedem {

// What a tunable parameter sets in the scenario. Per-layer kinds act on `layers` (all layers
// when the spec names none), with one value shared by the listed layers.
enum class ParameterKind {
  ball_stiffness,         // particles.kn_n_m = particles.ks_n_m (N/m); changes the packing
  ball_friction,          // particles.friction (-); changes the packing
  local_damping,          // solver.local_damping (-); in the packing key
  tool_friction,          // penetration.tool_friction (-), soil-metal on cone and shaft
  bond_stiffness,         // layers[L].bond_kn_pa_m = bond_ks_pa_m (Pa/m)
  bond_kn,                // layers[L].bond_kn_pa_m (Pa/m)
  bond_ks,                // layers[L].bond_ks_pa_m (Pa/m)
  bond_strength,          // layers[L].bond_tensile_strength_pa = bond_shear_strength_pa (Pa)
  bond_tensile_strength,  // layers[L].bond_tensile_strength_pa (Pa)
  bond_shear_strength,    // layers[L].bond_shear_strength_pa (Pa)
  effect,                 // effects.<effect>.<key> of a candidate effect (switched on), bounded by its catalogue range
};

std::string to_string(ParameterKind kind);
std::optional<ParameterKind> parameter_kind_from_string(const std::string& name);
bool is_layer_kind(ParameterKind kind);
// Whether the parameter acts on the settled packing (ball stiffness, ball friction, damping).
bool changes_packing(ParameterKind kind);

struct ParameterSpec {
  std::string id;            // unique label, default "<name>" or "<name>[0,1]"
  ParameterKind kind = ParameterKind::bond_strength;
  std::vector<int> layers;   // per-layer kinds: resolved list (never empty after parsing)
  std::string effect, key;   // kind effect: the effect's name and parameter key
  double lower = 0.0, upper = 0.0;
  bool log = false;          // optimise log(value) (lower must be > 0)
  double start = 0.0;        // start of the first stage (default: (geometric) mid-point)
};

struct StageSpec {
  bool enabled = true;
  std::string algorithm;     // NLopt name: GN_* (global) or LN_* (local, derivative-free)
  int max_evals = 20;        // this stage's evaluations (NLopt maxeval)
  double xtol_rel = 0.0;     // on the normalised coordinates in [0, 1]
  double ftol_rel = 0.0;
  double ftol_abs = 0.0;
  int population = 0;        // global only: CRS2/ISRES/ESCH population (0: NLopt's default)
  double initial_step = 0.1; // local only: initial step in normalised coordinates
  int starts = 1;            // local only: starts from the best distinct points, run in parallel
};

enum class ObjectiveKind { weighted, eq9, mare };
enum class ProfileSource { binned, trend };

struct ObjectiveSpec {
  ObjectiveKind kind = ObjectiveKind::weighted;
  ProfileSource profile = ProfileSource::binned;
  // weighted: sigma_k = max(sd_k, sd_floor_mpa, sd_floor_fraction * |field_k|).
  double sd_floor_mpa = 0.05;
  double sd_floor_fraction = 0.10;
};

struct CalibrationSpec {
  std::vector<ParameterSpec> parameters;
  double depth_min_m = 0.0;  // compare measured depths in (depth_min_m, depth_max_m]
  double depth_max_m = 0.0;  // 0: penetration.depth_m
  ObjectiveSpec objective;
  StageSpec global;          // default GN_CRS2_LM, 20 evaluations
  StageSpec local;           // default LN_BOBYQA, 20 evaluations
  int max_evals = 40;        // all stages together (optimiser calls, replayed ones included)
  double max_wall_s = 0.0;   // 0: no wall-time budget; else no new evaluation starts after it
  std::optional<double> stopval;  // stop once an objective <= stopval is found
  std::vector<long long> seeds;   // packing seeds of every evaluation (default: scenario seed)
  int replicates = 3;             // re-runs of the best point with fresh packing seeds
  std::vector<long long> replicate_seeds;  // resolved: replicates seeds (default seed + 1000 + k)
  int parallel = 0;               // simulations at once (0: one per core)
  std::string packing_mode = "resettle";  // "resettle" or "repack" (docs/calibration.md)
  long long resettle_max_steps = 200000;
  std::string resume = "replay";  // "replay" or "best" (docs/calibration.md)
  unsigned long rng_seed = 1;     // NLopt's generator for the stochastic global algorithms

  size_t size() const { return parameters.size(); }
  bool tunes_packing() const;
};

// Parses scenario.extra["calibration"] against the scenario (layer indices, depths).
// Throws ConfigError("calibration...", ...).
CalibrationSpec calibration_spec_from_json(const json& j, const Scenario& s);
CalibrationSpec calibration_spec_from_scenario(const Scenario& s);
// The fully resolved spec (every default filled in); parses back to the same spec.
json calibration_spec_to_json(const CalibrationSpec& spec);
// A calibration scenario from JSON: the scenario with its `calibration` section validated and
// replaced by the resolved spec in Scenario::extra.
Scenario calibration_scenario_from_json(const json& j);

// Normalised optimiser coordinate u in [0, 1] <-> physical value.
double to_value(const ParameterSpec& p, double u);
double to_unit(const ParameterSpec& p, double value);
std::vector<double> to_values(const CalibrationSpec& spec, const std::vector<double>& u);
std::vector<double> to_units(const CalibrationSpec& spec, const std::vector<double>& values);
std::vector<double> start_values(const CalibrationSpec& spec);

// The scenario with the parameter values applied (and ks tied to kn where the kind says so).
Scenario apply_parameters(const Scenario& base, const CalibrationSpec& spec, const std::vector<double>& values);
// {"id": value, ...}
json parameters_json(const CalibrationSpec& spec, const std::vector<double>& values);

}  // namespace conedem
