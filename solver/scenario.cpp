#include "solver/scenario.hpp"

#include <cmath>

namespace conedem {

double ContainerConfig::section_area_m2() const {
  return shape == "box" ? side_m * side_m : M_PI * 0.25 * diameter_m * diameter_m;
}

double Scenario::mean_particle_volume_m3() const {
  const double a = particles.radius_min_m, b = particles.radius_max_m;
  // E[r^3] for r uniform in [a, b] is (b^4 - a^4) / (4 (b - a)); the limit a -> b is a^3.
  const double mean_r3 = (b - a) < 1e-15 * b ? a * a * a : (b * b * b * b - a * a * a * a) / (4.0 * (b - a));
  return 4.0 / 3.0 * M_PI * mean_r3;
}

double Scenario::expected_particle_count() const {
  const double volume = container.section_area_m2() * container.height_m;
  return volume * (1.0 - settle.expected_porosity) / mean_particle_volume_m3();
}

Scenario scenario_from_json(const json& j, const std::vector<std::string>& extra_sections) {
  Scenario s;
  if (!j.is_object()) throw ConfigError("(root)", "the scenario must be a JSON object");
  json core = j;
  for (const auto& name : extra_sections) {
    auto it = core.find(name);
    if (it != core.end()) {
      s.extra[name] = *it;
      core.erase(it);
    }
  }
  SchemaReader reader(core, "");
  describe(reader, s);
  reader.finish();
  validate_scenario(s);
  return s;
}

json scenario_to_json(const Scenario& s) {
  json out;
  SchemaWriter writer(out);
  Scenario copy = s;
  describe(writer, copy);
  for (auto it = s.extra.begin(); it != s.extra.end(); ++it) out[it.key()] = it.value();
  return out;
}

void validate_scenario(const Scenario& s) {
  const double d_max = 2.0 * s.particles.radius_max_m;
  // A container narrower than a few particle diameters is not a granular sample.
  const double min_width = 4.0 * d_max;
  if (s.container.shape == "box" && s.container.side_m < min_width)
    throw ConfigError("container.side_m", "must be at least 4 particle diameters (" + std::to_string(min_width) + " m)");
  if (s.container.shape == "cylinder" && s.container.diameter_m < min_width)
    throw ConfigError("container.diameter_m", "must be at least 4 particle diameters (" + std::to_string(min_width) + " m)");
  if (s.container.height_m < min_width)
    throw ConfigError("container.height_m", "must be at least 4 particle diameters (" + std::to_string(min_width) + " m)");
  if (s.solver.dt_mode == "fixed" && !(s.solver.dt_s > 0.0)) throw ConfigError("solver.dt_s", "must be > 0");
  if (s.layers.empty()) throw ConfigError("layers", "needs at least one layer");
  if (s.layers.size() > 200) throw ConfigError("layers", "at most 200 layers");
  for (size_t k = 1; k < s.layers.size(); ++k)
    if (!(s.layers[k].bottom_depth_m > s.layers[k - 1].bottom_depth_m))
      throw ConfigError("layers[" + std::to_string(k) + "].bottom_depth_m", "must be deeper than the layer above");
}

size_t layer_index(const std::vector<LayerConfig>& layers, double depth_m) {
  for (size_t k = 0; k < layers.size(); ++k)
    if (depth_m < layers[k].bottom_depth_m) return k;
  return layers.size() - 1;  // below the deepest bottom: the deepest layer continues
}

}  // namespace conedem
