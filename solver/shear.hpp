#pragma once
// The virtual direct shear test: a bonded specimen in a split box, a servo-controlled normal
// load on the top plate, the upper half moved horizontally; peak shear per load and the
// Mohr-Coulomb fit T = c A + N tan(phi).
#include <vector>

#include "solver/runs.hpp"

namespace conedem {

struct ShearCurve {
  double normal_target_n = 0.0;
  std::vector<double> displacement_m, shear_force_n, normal_force_n, plate_dz_m;
  std::vector<double> bonds_broken;
  BondCounts bonds_end;
  double peak_shear_n = 0.0;       // the paper's rule: mean within the window around the maximum
  double max_shear_n = 0.0;
  double displacement_at_max_m = 0.0;
  double normal_error_max = 0.0;   // largest instantaneous |N - target| / target while shearing
  double normal_mean_n = 0.0;      // mean normal force while shearing
  long long steps = 0;
  double wall_s = 0.0;
};

// Throws ConfigError for a box too small for the particles, a load <= 0, a shear distance that
// does not fit the box, or a layer index outside the layers.
void validate_shear(const Scenario& s);

// One load on a prepared (bonded) specimen in the split box.
// `done` receives the specimen at the end of the test (ParaView output of the failed bonds).
ShearCurve shear_one_load(World specimen, const Scenario& s, double normal_n, std::atomic<bool>* cancel,
                          const std::function<void(double)>& progress = {},
                          const std::function<void(const World&)>& done = {});

// Prepares the specimen once, shears it under every load (in parallel), fits Mohr-Coulomb and
// writes curves.csv and summary.json (cohesion_kpa, friction_deg, r2, peaks) into the folder.
json run_shear(const Scenario& s, const RunContext& ctx);

}  // namespace conedem
