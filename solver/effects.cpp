#include "solver/effects.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace conedem {

const std::vector<EffectInfo>& effect_catalogue() {
  static const std::vector<EffectInfo> catalogue = {
      {"rolling_resistance",
       "particle shape: angular grains resist rolling over each other",
       "CI higher at every depth, growing with depth with the confining stress (a scale factor on the "
       "whole profile, hard to tell from stronger bonds)",
       {{"coefficient", 0.0, 0.5, "1", "rolling resistance coefficient mu_r (torque mu_r R* |Fn|)"}}},
      {"compacted_layer",
       "a plough pan or wheel track: denser, stronger soil within a depth interval",
       "a bulge of CI starting a little above top_depth_m (the cone feels the layer ahead of its tip) and "
       "fading below the layer's bottom",
       {{"top_depth_m", 0.0, 0.3, "m", "depth of the layer's top below the surface"},
        {"thickness_m", 0.005, 0.2, "m", "thickness of the layer"},
        {"factor", 1.0, 5.0, "1", "bond strength multiplier inside the layer"},
        {"edge_m", 0.0, 0.05, "m", "width of each raised-cosine edge"}}},
      {"strength_gradient",
       "overburden and consolidation: bond strength rising with depth",
       "CI slope steeper than the base model's, the misfit growing linearly with depth",
       {{"per_m", -5.0, 30.0, "1/m", "relative strength increase per metre of depth"}}},
      {"moisture_suction",
       "moisture: capillary suction holds grains together, also after their cement has broken",
       "CI higher where bonds have broken around the cone, growing with depth as more of the "
       "profile is failed soil; the cohesion of a moist soil without its cementation",
       {{"suction_kpa", 0.0, 200.0, "kPa", "matric suction s (pull s pi R*^2 per contact)"}}},
      {"tool_interface",
       "soil-metal friction and adhesion on the cone and the shaft",
       "CI higher by a near-constant fraction from the depth where the cone is embedded (13.8 mm) on",
       {{"friction", 0.0, 1.0, "1", "soil-metal friction coefficient mu_t"},
        {"adhesion_kpa", 0.0, 50.0, "kPa", "soil-metal adhesion c_a"}}},
      {"lateral_boundary",
       "the soil beyond the sample instead of rigid container walls: the side walls hold a lateral "
       "confining stress during the push and yield to it",
       "CI lower than with rigid walls, the more so the lower the stress and increasingly with depth as "
       "the cone's stress bulb reaches the walls (the rigid walls' passive confinement is capped)",
       {{"lateral_stress_kpa", 0.5, 100.0, "kPa",
         "normal stress the servo-controlled side walls hold (rigid walls: at rest about the overburden, "
         "tens of kPa under the push)"}}},
  };
  return catalogue;
}

const EffectInfo* find_effect(const std::string& name) {
  for (const auto& e : effect_catalogue())
    if (name == e.name) return &e;
  return nullptr;
}

const EffectParameter& effect_parameter(const std::string& effect, const std::string& key) {
  const EffectInfo* e = find_effect(effect);
  if (!e) throw std::invalid_argument("unknown effect '" + effect + "'");
  for (const auto& p : e->parameters)
    if (key == p.key) return p;
  throw std::invalid_argument("effect '" + effect + "' has no parameter '" + key + "'");
}

std::vector<std::string> EffectsConfig::enabled() const {
  std::vector<std::string> names;
  if (rolling_resistance.enabled) names.push_back("rolling_resistance");
  if (compacted_layer.enabled) names.push_back("compacted_layer");
  if (strength_gradient.enabled) names.push_back("strength_gradient");
  if (tool_interface.enabled) names.push_back("tool_interface");
  if (moisture_suction.enabled) names.push_back("moisture_suction");
  if (lateral_boundary.enabled) names.push_back("lateral_boundary");
  return names;
}

namespace {

// The field of `key` in effect `name`, and the effect's enabled flag.
double* effect_field(EffectsConfig& e, const std::string& name, const std::string& key, bool** enabled) {
  effect_parameter(name, key);  // throws for an unknown name or key
  if (name == "rolling_resistance") {
    *enabled = &e.rolling_resistance.enabled;
    return &e.rolling_resistance.coefficient;
  }
  if (name == "compacted_layer") {
    *enabled = &e.compacted_layer.enabled;
    CompactedLayerEffect& c = e.compacted_layer;
    return key == "top_depth_m" ? &c.top_depth_m : key == "thickness_m" ? &c.thickness_m : key == "factor" ? &c.factor : &c.edge_m;
  }
  if (name == "strength_gradient") {
    *enabled = &e.strength_gradient.enabled;
    return &e.strength_gradient.per_m;
  }
  if (name == "moisture_suction") {
    *enabled = &e.moisture_suction.enabled;
    return &e.moisture_suction.suction_kpa;
  }
  if (name == "lateral_boundary") {
    *enabled = &e.lateral_boundary.enabled;
    return &e.lateral_boundary.lateral_stress_kpa;
  }
  *enabled = &e.tool_interface.enabled;
  return key == "friction" ? &e.tool_interface.friction : &e.tool_interface.adhesion_kpa;
}

}  // namespace

void set_effect_parameter(EffectsConfig& e, const std::string& name, const std::string& key, double value) {
  bool* enabled = nullptr;
  double* field = effect_field(e, name, key, &enabled);
  *field = value;
  *enabled = true;
}

double get_effect_parameter(const EffectsConfig& e, const std::string& name, const std::string& key) {
  bool* enabled = nullptr;
  return *effect_field(const_cast<EffectsConfig&>(e), name, key, &enabled);
}

namespace {

// 0 below -1/2, 1 above +1/2, a raised cosine between.
double smooth_step(double u) {
  if (u <= -0.5) return 0.0;
  if (u >= 0.5) return 1.0;
  return 0.5 + 0.5 * std::sin(M_PI * u);
}

}  // namespace

double bond_strength_factor(const EffectsConfig& e, double depth_m) {
  double f = 1.0;
  if (e.strength_gradient.enabled) f *= std::max(0.05, 1.0 + e.strength_gradient.per_m * depth_m);
  if (e.compacted_layer.enabled) {
    const CompactedLayerEffect& c = e.compacted_layer;
    const double top = c.top_depth_m, bottom = c.top_depth_m + c.thickness_m;
    double inside;
    if (c.edge_m > 0.0) {
      inside = smooth_step((depth_m - top) / c.edge_m) * smooth_step((bottom - depth_m) / c.edge_m);
    } else {
      inside = depth_m >= top && depth_m <= bottom ? 1.0 : 0.0;
    }
    f *= 1.0 + (c.factor - 1.0) * inside;
  }
  return f;
}

}  // namespace conedem
