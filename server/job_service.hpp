#pragma once
// The job service: validates submissions, keeps the queue (whose state lives in the run
// store, so nothing is lost when the process stops), runs jobs on worker threads, persists
// their progress, and answers queries about them. It speaks in store records and ApiError,
// never in HTTP.
//
// Queue semantics:
// - a submission is validated completely (shape, config via the runner's validate, the
//   particle cap, the dataset) before it is stored as queued; it is refused with 429 while
//   max_queue runs are already queued;
// - W workers claim queued runs oldest first (RunStore::claim_next_queued);
// - cancel: a queued or interrupted run becomes cancelled at once; a running one gets its
//   cancel flag raised, which the solver polls every few hundred steps;
// - start(): runs left running by a process that died become interrupted, and every
//   interrupted run is put back in the queue;
// - stop(): running jobs are cancelled and marked interrupted, so the next start re-queues them.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/store.hpp"

namespace conedem {

struct JobServiceOptions {
  int workers = 1;
  std::int64_t max_queue = 64;       // queued runs accepted before 429
  double max_particles = 200000;     // cap on a job's estimated particle count
  std::string data_dir = "var/runs"; // run work folders: data_dir/<run id>/
  // Settled samples reused across jobs (keyed by the inputs that shape them). Empty:
  // data_dir/sample_cache.
  std::string sample_cache_dir;
  std::chrono::milliseconds progress_interval{500};  // at most one progress write per interval
  std::chrono::milliseconds poll_interval{1000};     // idle workers also look for work this often
  std::string code_version;
  bool log = true;  // one line on stderr per job start and end
  // A list page is reused for identical queries until this service changes a run, or this old.
  std::chrono::milliseconds list_snapshot_max_age{1000};
};

// What a caller gets back for a cancel request.
struct CancelOutcome {
  RunRecord run;
  bool pending = false;  // the run is still running; it stops within about a second
};

// A named file of a run, ready to send.
struct ArtefactContent {
  std::string name;
  std::string media_type;
  std::string bytes;
};

class JobService {
 public:
  JobService(RunStore& store, JobServiceOptions options);
  ~JobService();  // stop()
  JobService(const JobService&) = delete;
  JobService& operator=(const JobService&) = delete;

  // Recovers interrupted runs and starts the workers. Returns the ids re-queued.
  std::vector<std::int64_t> start();
  // Cancels running jobs (they become interrupted), joins the workers. Idempotent.
  void stop();

  // The request body of POST /api/jobs: {"type", "config", "dataset_id"}. Throws ApiError.
  RunRecord submit(const nlohmann::json& request);
  // The default config of a type, fully resolved (GET /api/defaults).
  nlohmann::json defaults(const std::string& type) const;
  // Registered types with their properties (GET /api/job-types).
  nlohmann::json job_types() const;

  RunRecord get(std::int64_t id);
  // The runs table: records without config and result (see list_snapshot_max_age).
  Page<RunRecord> list(const RunFilter& filter);
  CancelOutcome cancel(std::int64_t id);
  // Removes the run, its artefacts and its work folder. 409 while it runs.
  void remove(std::int64_t id);

  // Results. Each throws ApiError 404 for an unknown run or a type that has no such output.
  nlohmann::json profile(std::int64_t id);
  nlohmann::json curves(std::int64_t id);
  nlohmann::json iterations(std::int64_t id, std::int64_t from_eval_index);
  std::vector<ArtefactRecord> artefacts(std::int64_t id);
  ArtefactContent artefact(std::int64_t id, const std::string& name);

  // Counters for GET /api/health.
  int workers() const noexcept { return options_.workers; }
  int busy_workers() const;
  std::int64_t queued_count();
  const JobServiceOptions& options() const noexcept { return options_; }

 private:
  struct ActiveJob {
    std::atomic<bool> cancel{false};
    std::atomic<bool> by_user{false};  // cancelled on request (cancelled), not by stop() (interrupted)
  };

  void worker_loop();
  void execute(const RunRecord& run, ActiveJob& job);
  void register_artefacts(std::int64_t run_id, const std::string& work_dir);
  std::string work_dir_of(std::int64_t id) const;
  RunRecord require(std::int64_t id);

  struct ListSnapshot {
    Page<RunRecord> page;
    std::int64_t store_writes = 0;  // the store's write count when it was taken
    std::chrono::steady_clock::time_point taken;
  };

  RunStore& store_;
  JobServiceOptions options_;

  // mutex_ guards active_ and makes "claim a run and register its cancel flag" atomic with
  // respect to cancel and remove, so a run is never cancelled between the two.
  mutable std::mutex mutex_;
  std::map<std::int64_t, std::shared_ptr<ActiveJob>> active_;
  std::condition_variable wake_;
  bool stopping_ = false;
  bool started_ = false;
  // Serialises submissions so the queue bound holds under concurrent posts.
  std::mutex submit_mutex_;
  std::vector<std::thread> threads_;

  std::mutex list_mutex_;
  std::map<std::string, ListSnapshot> list_snapshots_;
};

}  // namespace conedem
