#pragma once
// RunStore: everything ConeDEM keeps between runs of the process - uploaded datasets,
// runs (the job queue), calibration iterations, artefacts and the settled-sample cache
// index. Callers get plain structs; no SQL or SQLite type leaks out of db/.
//
// Threading: one connection guarded by one mutex. Every public method locks it for its
// whole duration, so methods are atomic with respect to each other within the process,
// and each multi-statement method runs in one BEGIN IMMEDIATE transaction, so they are
// atomic with respect to other processes sharing the file as well. SQLite serialises
// writers anyway, so a pool of connections would buy little, and ":memory:" stores (one
// database per connection) would not work with one.
//
// Errors: NotFoundError for a run/dataset/artefact id that does not exist (maps to 404),
// ConflictError for a request that contradicts the current state - an invalid status
// transition, a duplicate evaluation index, deleting a dataset still in use (409),
// std::invalid_argument for values outside their domain, DbError for anything else.

#include <cstdint>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "db/sqlite.hpp"

namespace conedem {

class NotFoundError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class ConflictError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// ----------------------------------------------------------------------------- enums

enum class RunType { settle, penetration, shear, sweep, calibration, diagnosis };
enum class RunStatus { queued, running, succeeded, failed, cancelled, interrupted };

// Lower-case names as stored and as used in the API ("calibration", "interrupted").
std::string to_string(RunType type);
std::string to_string(RunStatus status);
// Throw std::invalid_argument naming the accepted values.
RunType run_type_from_string(std::string_view name);
RunStatus run_status_from_string(std::string_view name);

// succeeded, failed, cancelled: the run will not change any more unless requeued.
// (interrupted is not terminal: it waits for a requeue or a cancel.)
bool is_terminal(RunStatus status);
// Whether update_status accepts moving a run from `from` to `to`.
bool is_allowed_transition(RunStatus from, RunStatus to);

// Current time as ISO-8601 UTC with milliseconds, "2026-01-22T10:15:30.123Z". Text of
// this fixed width sorts chronologically.
std::string utc_timestamp_now();

// --------------------------------------------------------------------------- records

template <typename T>
struct Page {
  std::vector<T> items;
  std::int64_t total = 0;  // rows matching the filter, ignoring limit/offset
  std::int64_t limit = 0;
  std::int64_t offset = 0;
};

struct NewDataset {
  std::string name;
  std::string format;  // "csv", "json" or "eijkelkamp"
  Blob raw;            // the upload exactly as received
  nlohmann::json profile = nlohmann::json::object();
  nlohmann::json metadata = nlohmann::json::object();
};

struct DatasetRecord {
  std::int64_t id = 0;
  std::string name;
  std::string format;
  Blob raw;  // empty in list_datasets results; see raw_size_bytes
  std::int64_t raw_size_bytes = 0;
  nlohmann::json profile;
  nlohmann::json metadata;
  std::string created_at;
};

struct NewRun {
  RunType type = RunType::penetration;
  std::optional<std::int64_t> dataset_id;
  nlohmann::json config = nlohmann::json::object();  // fully resolved, defaults filled in
  std::string code_version;
};

struct RunRecord {
  std::int64_t id = 0;
  RunType type = RunType::penetration;
  RunStatus status = RunStatus::queued;
  std::optional<std::int64_t> dataset_id;
  nlohmann::json config;
  std::string code_version;
  std::string created_at;
  std::optional<std::string> started_at;
  std::optional<std::string> finished_at;
  double progress = 0.0;  // 0..1
  std::string message;
  nlohmann::json result;  // null until set
  nlohmann::json error;   // null unless the run failed
};

struct RunFilter {
  std::optional<RunStatus> status;
  std::optional<RunType> type;
  std::optional<std::int64_t> dataset_id;
  std::int64_t limit = 50;  // 1..1000
  std::int64_t offset = 0;
};

struct NewIteration {
  std::int64_t run_id = 0;
  std::int64_t eval_index = 0;  // 0-based evaluation counter of the calibration
  nlohmann::json parameters = nlohmann::json::object();
  double objective = 0.0;  // NaN allowed: a failed evaluation; read back as NaN
  nlohmann::json metrics = nlohmann::json::object();
  nlohmann::json simulated_profile;  // binned on the measured depths
};

struct IterationRecord {
  std::int64_t id = 0;
  std::int64_t run_id = 0;
  std::int64_t eval_index = 0;
  nlohmann::json parameters;
  double objective = 0.0;
  nlohmann::json metrics;
  nlohmann::json simulated_profile;
  std::string created_at;
};

struct ArtefactRecord {
  std::int64_t id = 0;
  std::int64_t run_id = 0;
  std::string name;
  std::string media_type;
  std::optional<Blob> bytes;             // stored in the database (absent in list_artefacts)
  std::optional<std::string> file_path;  // or stored in a file
  std::int64_t size_bytes = 0;
  std::string created_at;
  bool in_database() const noexcept { return !file_path.has_value(); }
};

struct SampleCacheEntry {
  std::string key;   // hash of the inputs that determine the packing
  std::string path;  // where the settled sample is saved
  nlohmann::json inputs = nlohmann::json::object();
  std::int64_t n_particles = 0;
  double porosity = 0.0;
  std::string created_at;  // set by put_sample
};

// Returned by delete_run: files of file-backed artefacts, which the caller may remove
// (the store never touches files itself).
struct DeletedRun {
  std::vector<std::string> artefact_files;
};

// ------------------------------------------------------------------------------ store

class RunStore {
 public:
  // Opens (creating if needed) and migrates the database at path, or ":memory:".
  // Throws SchemaTooNewError for a file written by a newer release.
  explicit RunStore(const std::string& path);

  RunStore(const RunStore&) = delete;
  RunStore& operator=(const RunStore&) = delete;

  const std::string& path() const noexcept { return path_; }
  int schema_version();

  // Datasets -----------------------------------------------------------------------
  DatasetRecord add_dataset(const NewDataset& dataset);
  std::optional<DatasetRecord> get_dataset(std::int64_t id);
  // Newest first, without the raw bytes.
  Page<DatasetRecord> list_datasets(std::int64_t limit = 50, std::int64_t offset = 0);
  // False when there is no such dataset; ConflictError while runs refer to it.
  bool delete_dataset(std::int64_t id);

  // Runs ---------------------------------------------------------------------------
  // A new run is queued with progress 0. NotFoundError for an unknown dataset_id.
  RunRecord create_run(const NewRun& run);
  std::optional<RunRecord> get_run(std::int64_t id);
  // Newest first (highest id first), with the total count of matching runs.
  Page<RunRecord> list_runs(const RunFilter& filter = {});

  // Moves a run to a new status if is_allowed_transition permits it (ConflictError
  // otherwise). Entering running sets started_at; entering a terminal status or
  // interrupted sets finished_at; succeeded also sets progress to 1. A message, when
  // given, replaces the current one.
  RunRecord update_status(std::int64_t id, RunStatus status,
                          std::optional<std::string> message = std::nullopt);
  // progress in [0, 1]; only for a running run (ConflictError otherwise), since a late
  // report from a worker must not touch a run that was cancelled meanwhile.
  RunRecord update_progress(std::int64_t id, double progress,
                            std::optional<std::string> message = std::nullopt);
  RunRecord set_message(std::int64_t id, const std::string& message);
  RunRecord set_result(std::int64_t id, const nlohmann::json& result);
  RunRecord set_error(std::int64_t id, const nlohmann::json& error);
  // Convenience for a worker: result and status succeeded in one transaction.
  RunRecord complete_run(std::int64_t id, const nlohmann::json& result,
                         std::optional<std::string> message = std::nullopt);
  // Convenience for a worker: error and status failed in one transaction.
  RunRecord fail_run(std::int64_t id, const nlohmann::json& error,
                     std::optional<std::string> message = std::nullopt);

  // The oldest queued run, moved to running (FIFO work queue); nullopt when none.
  std::optional<RunRecord> claim_next_queued();

  // Deletes a run with its iterations and artefacts. nullopt when there is no such
  // run; ConflictError for a running run (cancel it first).
  std::optional<DeletedRun> delete_run(std::int64_t id);

  // At service start: every run still marked running belonged to a process that
  // stopped; they become interrupted. Returns their ids, ascending.
  std::vector<std::int64_t> mark_running_as_interrupted();

  // Puts an interrupted, failed or cancelled run back in the queue: clears started_at,
  // finished_at, progress, result and error, keeps config and iterations (so a
  // calibration resumes from its recorded evaluations). ConflictError otherwise.
  RunRecord requeue(std::int64_t id);

  // Calibration iterations ---------------------------------------------------------
  // ConflictError if the run already has this eval_index; NotFoundError for no run.
  IterationRecord add_iteration(const NewIteration& iteration);
  // Ordered by eval_index; from_eval_index lets a poller fetch only new ones.
  std::vector<IterationRecord> list_iterations(std::int64_t run_id, std::int64_t from_eval_index = 0);
  std::int64_t count_iterations(std::int64_t run_id);

  // Rows this store has written since it opened (every table): changes with each write it makes.
  std::int64_t write_count();
  // Lowest objective, ignoring NaN (first such evaluation on ties); nullopt when none.
  std::optional<IterationRecord> best_iteration(std::int64_t run_id);

  // Artefacts ----------------------------------------------------------------------
  // Names are unique per run (ConflictError); NotFoundError for no run.
  ArtefactRecord add_artefact_bytes(std::int64_t run_id, const std::string& name,
                                    const std::string& media_type, const Blob& bytes);
  ArtefactRecord add_artefact_file(std::int64_t run_id, const std::string& name,
                                   const std::string& media_type, const std::string& file_path,
                                   std::int64_t size_bytes);
  std::optional<ArtefactRecord> get_artefact(std::int64_t id);
  std::optional<ArtefactRecord> get_artefact(std::int64_t run_id, const std::string& name);
  // Ordered by id, without the bytes.
  std::vector<ArtefactRecord> list_artefacts(std::int64_t run_id);

  // Sample cache index -------------------------------------------------------------
  // Inserts or replaces the entry for entry.key.
  void put_sample(const SampleCacheEntry& entry);
  std::optional<SampleCacheEntry> get_sample(const std::string& key);
  bool remove_sample(const std::string& key);

 private:
  // Helpers expect mutex_ to be held.
  std::optional<RunRecord> load_run(std::int64_t id);
  RunRecord require_run(std::int64_t id);
  void apply_status(const RunRecord& current, RunStatus status, const std::optional<std::string>& message);
  // One transaction: the status change (when given) and one column of the run set to value
  // (column is one of this file's literals, never user input); returns the run as stored.
  RunRecord write_run(std::int64_t id, std::optional<RunStatus> status, const std::optional<std::string>& message,
                      const char* column, const std::optional<std::string>& value);
  ArtefactRecord insert_artefact(std::int64_t run_id, const std::string& name, const std::string& media_type,
                                 const Blob* bytes, const std::string* file_path, std::int64_t size_bytes);

  std::string path_;
  std::mutex mutex_;
  Database db_;
};

}  // namespace conedem
