#pragma once
// The paper's geometry study: penetration runs over container shape x area ratio x height,
// models in parallel, one row per model in sweep.csv.
#include <optional>

#include "optimizer/measured_profile.hpp"
#include "solver/scenario.hpp"
#include "solver/runs.hpp"

namespace conedem {

struct SweepModel {
  std::string shape;
  double area_ratio = 0.0, height_m = 0.0;
  Scenario scenario;  // the base scenario with this container
  std::string name;   // folder name
};

// The models of the sweep section; the container of each follows from the area ratio
// (section = ratio x cone projected area; a cylinder of equal area). Validates every model.
std::vector<SweepModel> sweep_models(const Scenario& base);

json sweep_job(const Scenario& base, const std::optional<MeasuredProfile>& data, const RunContext& ctx,
               const std::string& sample_cache_dir = "");

}  // namespace conedem
