#pragma once
// Candidate effects the base model lacks, each a physical extension of the DEM with one to
// three bounded parameters, off by default and usable in any run (scenario key `effects`):
//
//   rolling_resistance  particle shape: a rolling torque mu_r R* |Fn| opposing the relative
//                       rolling of two touching particles (constant-torque model), capped so it
//                       can stop but never reverse the relative rotation within a step;
//   compacted_layer     a plough pan or wheel track: bond strengths multiplied by `factor`
//                       between top_depth_m and top_depth_m + thickness_m, with raised-cosine
//                       edges of width edge_m;
//   strength_gradient   consolidation with depth: bond strengths times max(0.05, 1 + per_m z),
//                       z the depth below the surface;
//   moisture_suction    matric suction: a cohesive pull s pi R*^2 between touching particles,
//                       bonded or not, so it survives bond breakage (a liquid bridge);
//   tool_interface      soil-metal friction and adhesion on the cone and the shaft: friction
//                       coefficient mu_t and adhesion c_a (interface shear strength
//                       tau = c_a + sigma tan(delta): a contact's slip limit mu_t Fn + c_a 2 pi R delta);
//   lateral_boundary    the soil beyond the sample instead of rigid container walls: during the
//                       push the side walls are servo-controlled to hold a lateral confining
//                       stress (solver/lateral_boundary.hpp), so the soil can yield sideways.
//
// docs/diagnosis.md gives each one's expected signature on a cone-index profile. The
// parameter bounds below are the plausible ranges the scenario validation, the diagnosis and
// `conedem synth --list-effects` share.
#include <string>
#include <vector>

namespace conedem {

struct EffectParameter {
  const char* key;
  double lower, upper;
  const char* unit;
  const char* meaning;
};

struct EffectInfo {
  const char* name;
  const char* meaning;
  const char* signature;  // the expected change of a CI profile
  std::vector<EffectParameter> parameters;
};

// Every effect with its parameters, in a fixed order.
const std::vector<EffectInfo>& effect_catalogue();
// Nullptr for an unknown name.
const EffectInfo* find_effect(const std::string& name);
const EffectParameter& effect_parameter(const std::string& effect, const std::string& key);

struct RollingResistanceEffect {
  bool enabled = false;
  double coefficient = 0.1;  // mu_r, dimensionless
};

struct CompactedLayerEffect {
  bool enabled = false;
  double top_depth_m = 0.05;
  double thickness_m = 0.03;
  double factor = 2.5;   // bond strength multiplier inside the layer
  double edge_m = 0.005; // width of each smooth edge
};

struct StrengthGradientEffect {
  bool enabled = false;
  double per_m = 10.0;  // 1/m: +10 % per centimetre of depth
};

struct MoistureSuctionEffect {
  bool enabled = false;
  double suction_kpa = 20.0;  // matric suction s
};

struct ToolInterfaceEffect {
  bool enabled = false;
  double friction = 0.5;     // mu_t, replaces penetration.tool_friction
  double adhesion_kpa = 5.0; // c_a
};

struct LateralBoundaryEffect {
  bool enabled = false;
  double lateral_stress_kpa = 5.0;  // normal stress the side walls hold
};

struct EffectsConfig {
  RollingResistanceEffect rolling_resistance;
  CompactedLayerEffect compacted_layer;
  StrengthGradientEffect strength_gradient;
  ToolInterfaceEffect tool_interface;
  MoistureSuctionEffect moisture_suction;
  LateralBoundaryEffect lateral_boundary;

  // Names of the enabled effects, in catalogue order.
  std::vector<std::string> enabled() const;
};

// Switches effect `name` on and sets its parameter `key` (std::invalid_argument for a name or
// key the catalogue lacks; the value is not range-checked here: the callers check it).
void set_effect_parameter(EffectsConfig& e, const std::string& name, const std::string& key, double value);
double get_effect_parameter(const EffectsConfig& e, const std::string& name, const std::string& key);

// The factor on a bond's tensile and shear strength at `depth_m` below the surface (1 when
// neither depth effect is on).
double bond_strength_factor(const EffectsConfig& e, double depth_m);

}  // namespace conedem
