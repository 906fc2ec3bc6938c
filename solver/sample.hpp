#pragma once
// Sample preparation: a container, particles generated without overlap, gravity deposition to
// equilibrium, trimming to the model height, and a second settling.
#include <functional>

#include "solver/scenario.hpp"
#include "solver/world.hpp"

namespace conedem {

enum MaterialIndex : uint16_t { kSoilMaterial = 0, kContainerMaterial = 1, kToolMaterial = 2 };

// Materials, walls and solver parameters of the scenario, without particles.
World make_world(const Scenario& s);

// Particles on a jittered cubic lattice inside the container, starting just above the floor
// and filled upwards, radii drawn from the scenario's distribution with the world's RNG.
// Lattice cells are wider than the largest diameter, so no two particles overlap.
void generate_particles(World& w, const Scenario& s, size_t count);

struct SettleReport {
  long long steps = 0;
  double final_ratio = 1.0;
  bool converged = false;
};
// Run until the mean unbalanced-force ratio drops below the target (or max_steps).
// `on_check` is called at every check with the current ratio (progress, VTU frames).
SettleReport settle(World& w, const SettleConfig& cfg, long long max_steps,
                    const std::function<void(const SettleReport&)>& on_check = {});

// Porosity of the region from the floor to `height_m` (spheres cut by the top plane count
// only with their part below it).
double porosity(const World& w, const Scenario& s, double height_m);
// Height of the highest particle top (m).
double surface_height(const World& w);

struct SampleInfo {
  size_t n_generated = 0;
  size_t n_particles = 0;
  double porosity = 0.0;
  PackingStats stats;
  long long deposit_steps = 0, final_steps = 0;
  double deposit_ratio = 0.0, final_ratio = 0.0;
  bool converged = false;
  double wall_s = 0.0;
  double surface_m = 0.0;
};

// Full preparation: generate, deposit (with the deposition friction), trim to the height,
// restore the ball friction, settle again. `frame` is called at each settle check.
World prepare_sample(const Scenario& s, SampleInfo& info, const ProgressFn& progress = {},
                     const std::function<void(const World&)>& frame = {});

// Install parallel bonds in a settled sample with the properties of the scenario's layers;
// depths are measured down from `surface_m`. Also stores each particle's layer index.
size_t install_layered_bonds(World& w, const Scenario& s, double surface_m);
BondLayerProps bond_props(const Scenario& s, const LayerConfig& layer);

}  // namespace conedem
