#pragma once
// Calibration of a penetration model against a measured cone-index profile: NLopt stages (a
// global one, then a local one, optionally multi-start in parallel) on the objective of
// optimizer/calibration_objective.hpp, every evaluation written to the run store as it
// completes, resumable from the store, and the best point re-run with replicate seeds.
// docs/calibration.md describes the equations, the defaults and the resume semantics.
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "optimizer/calibration_objective.hpp"
#include "optimizer/calibration_spec.hpp"
#include "optimizer/measured_profile.hpp"
#include "solver/runs.hpp"

namespace conedem {

class RunStore;

// Reported after every new evaluation (already stored when the callback runs).
struct EvaluationRecord {
  std::int64_t run_id = 0;
  std::int64_t eval_index = 0;  // store index (0-based, in completion order)
  std::string stage;            // "global", "local" or "local#k" (multi-start)
  std::vector<double> values;   // physical values, in spec order
  json parameters;              // {"id": value}
  double objective = 0.0;       // NaN: the evaluation failed (metrics["error"])
  json metrics;
  double best_objective = 0.0;  // best so far, stored history included
  json best_parameters;
  std::int64_t evaluations = 0;     // optimiser calls so far (this session, replayed ones included)
  std::int64_t max_evaluations = 0; // spec.max_evals
};

struct CalibrationCallbacks {
  std::function<void(const EvaluationRecord&)> on_evaluation;  // serialised; may be empty
  // Replaces the DEM simulation (a surrogate model; the tests use a closed form). Empty: DEM.
  SimulateFn simulate;
};

// Runs (or resumes: the run's stored iterations are reused) the calibration of the scenario's
// `calibration` section against `data`. Evaluations go to store.add_iteration(run_id, ...)
// as they complete; run status is left to the caller. Honours ctx.cancel: the optimiser is
// stopped (NLopt forced stop), the simulation in flight is abandoned, and the summary comes
// back with "status": "cancelled" (no replicates). With ctx.out_dir set, writes
// calibration.json, iterations.csv and best_profile.csv there. `sample_cache_dir` empty:
// ctx.out_dir/sample_cache, or packings in memory only when out_dir is empty too.
// Throws ConfigError for a bad spec, ConflictError when the stored iterations do not belong
// to this spec (other parameter ids).
json run_calibration(const Scenario& s, const MeasuredProfile& data, RunStore& store, std::int64_t run_id,
                     const RunContext& ctx, const CalibrationCallbacks& callbacks = {},
                     const std::string& sample_cache_dir = "");

// iterations.csv of a run from the store: eval_index, stage, objective, best_so_far, one
// column per parameter id, the metrics (eq. 9 and MARE of both profiles, weighted misfit,
// wall_s) and created_at. `ids` orders the parameter columns (default: the stored keys).
std::string iterations_csv(RunStore& store, std::int64_t run_id, const std::vector<std::string>& ids = {});

}  // namespace conedem
