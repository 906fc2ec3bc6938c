#pragma once
// The job-runner registry: one entry per job type the service can execute. The job
// service knows nothing about what a type computes; it validates a submission with the
// entry's `validate`, stores `resolve`'s fully resolved config, and later calls `run` on
// a worker thread. Adding a job type is one entry in job_runners() (job_runners.cpp).
#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "optimizer/measured_profile.hpp"
#include "solver/types.hpp"

namespace conedem {

class RunStore;

// Everything a runner gets for one execution.
struct JobInput {
  std::string type;
  nlohmann::json config;                   // the stored, fully resolved config
  std::optional<MeasuredProfile> dataset;  // present when the job names a dataset
  std::string work_dir;                    // created and empty; files written here become artefacts
  ProgressFn progress;                     // throttled and persisted by the service
  std::atomic<bool>* cancel = nullptr;     // raised by a cancel request or a shutdown
  // The run being executed and its store: calibrations write their evaluations there as they
  // finish and, when the run is re-queued after an interruption, resume from them.
  RunStore* store = nullptr;
  std::int64_t run_id = 0;
  std::string sample_cache_dir;  // settled samples shared by every job of the service
};

struct JobRunnerSpec {
  // Rejects a config before the job is queued: throws ConfigError whose field() is the
  // dotted path inside the config ("container.side_m").
  std::function<void(const nlohmann::json& config, bool has_dataset)> validate;
  // Executes the job and returns its result summary (stored with the run, shown by the API).
  // Throws Cancelled when input.cancel was raised.
  std::function<nlohmann::json(const JobInput&)> run;
  bool needs_dataset = false;
  // Whether a dataset, when given, is compared against (penetration, sweep, calibration).
  bool uses_dataset = false;

  // Optional: the fully resolved config stored with the run (every default filled in).
  // Empty: the config is stored as submitted.
  std::function<nlohmann::json(const nlohmann::json& config)> resolve;
  // Optional: the config the job form starts from (GET /api/defaults), for types whose
  // empty config is not valid. Empty: resolve({}).
  std::function<nlohmann::json()> defaults;
  // Optional: an upper estimate of the particles the job simulates, compared against the
  // service's cap before queueing. Empty: the type is not capped.
  std::function<double(const nlohmann::json& config)> estimate_particles;
  // CSV files of the work dir that GET /api/jobs/{id}/curves returns as columns.
  std::vector<std::string> curve_files;
  // A run re-queued after an interruption whose work dir holds this file keeps the folder and
  // continues from the file (a penetration's push checkpoint); otherwise it starts over.
  std::string resume_file;
  // Whether the type records calibration iterations (GET /api/jobs/{id}/iterations).
  bool records_iterations = false;
};

// Registered types by name ("settle", ...).
const std::map<std::string, JobRunnerSpec>& job_runners();
// Nullptr for a type that is not registered.
const JobRunnerSpec* find_job_runner(const std::string& type);

}  // namespace conedem
