#include "server/job_service.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "server/api_errors.hpp"
#include "server/csv_columns.hpp"
#include "server/job_runners.hpp"
#include "solver/types.hpp"

namespace conedem {

using nlohmann::json;
namespace fs = std::filesystem;

namespace {

// Registered names, for messages: "settle, penetration".
std::string registered_types() {
  std::string list;
  for (const auto& [name, spec] : job_runners()) list += (list.empty() ? "" : ", ") + name;
  return list;
}

// A ConfigError's field is relative to the config; the API names fields relative to the
// request body, so the dashboard can put the message next to the input it belongs to.
std::string config_field(const std::string& field) {
  if (field.empty() || field == "(root)") return "config";
  return "config." + field;
}

std::string media_type_of(const fs::path& file) {
  const std::string ext = file.extension().string();
  if (ext == ".csv") return "text/csv";
  if (ext == ".json") return "application/json";
  if (ext == ".vtu" || ext == ".pvd" || ext == ".vtk") return "application/xml";
  if (ext == ".txt" || ext == ".log") return "text/plain";
  return "application/octet-stream";
}

std::string read_file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

void log_line(const char* format, std::int64_t id, const std::string& text) {
  std::fprintf(stderr, format, static_cast<long long>(id), text.c_str());
  std::fflush(stderr);
}

}  // namespace

JobService::JobService(RunStore& store, JobServiceOptions options) : store_(store), options_(std::move(options)) {
  if (options_.workers < 1) throw std::invalid_argument("the job service needs at least one worker");
  if (options_.max_queue < 1) throw std::invalid_argument("max_queue must be >= 1");
}

JobService::~JobService() { stop(); }

std::vector<std::int64_t> JobService::start() {
  std::lock_guard lock(mutex_);
  if (started_) return {};
  started_ = true;
  // Runs still marked running belong to a process that died; interrupted ones (from a
  // crash or a graceful stop) get another attempt.
  store_.mark_running_as_interrupted();
  std::vector<std::int64_t> requeued;
  RunFilter filter;
  filter.status = RunStatus::interrupted;
  filter.limit = 1000;
  for (int guard = 0; guard < 1000; ++guard) {  // each pass empties up to 1000 of them
    const auto page = store_.list_runs(filter);
    if (page.items.empty()) break;
    for (const auto& run : page.items) {
      store_.requeue(run.id);
      requeued.push_back(run.id);
    }
  }
  std::sort(requeued.begin(), requeued.end());
  fs::create_directories(options_.data_dir);
  for (int k = 0; k < options_.workers; ++k) threads_.emplace_back([this] { worker_loop(); });
  return requeued;
}

void JobService::stop() {
  {
    std::lock_guard lock(mutex_);
    if (stopping_) return;
    stopping_ = true;
    for (auto& [id, job] : active_) job->cancel = true;  // not by_user: they become interrupted
  }
  wake_.notify_all();
  for (auto& t : threads_) t.join();
  threads_.clear();
}

// ------------------------------------------------------------------------- submission

RunRecord JobService::submit(const json& request) {
  if (!request.is_object()) throw bad_request("invalid_body", "the body must be a JSON object");
  for (auto it = request.begin(); it != request.end(); ++it) {
    if (it.key() != "type" && it.key() != "config" && it.key() != "dataset_id")
      throw bad_request("unknown_field", "unknown key (expected type, config, dataset_id)", it.key());
  }

  const auto type_it = request.find("type");
  if (type_it == request.end() || type_it->is_null()) throw bad_request("missing_field", "type is required", "type");
  if (!type_it->is_string()) throw bad_request("invalid_type", "type must be a string", "type");
  const std::string type = type_it->get<std::string>();
  const JobRunnerSpec* spec = find_job_runner(type);
  if (!spec) {
    bool planned = true;
    try {
      run_type_from_string(type);
    } catch (const std::invalid_argument&) {
      planned = false;
    }
    throw bad_request("unsupported_type",
                      (planned ? "job type '" + type + "' is not available in this version yet"
                               : "unknown job type '" + type + "'") +
                          "; available: " + registered_types(),
                      "type");
  }

  json config = json::object();
  if (const auto it = request.find("config"); it != request.end() && !it->is_null()) {
    if (!it->is_object()) throw bad_request("invalid_type", "config must be a JSON object", "config");
    config = *it;
  }

  std::optional<std::int64_t> dataset_id;
  if (const auto it = request.find("dataset_id"); it != request.end() && !it->is_null()) {
    if (!it->is_number_integer() || it->get<std::int64_t>() < 1)
      throw bad_request("invalid_type", "dataset_id must be a positive integer", "dataset_id");
    dataset_id = it->get<std::int64_t>();
  }
  if (spec->needs_dataset && !dataset_id)
    throw bad_request("missing_field", type + " jobs need a dataset_id", "dataset_id");

  json resolved;
  double particles = 0.0;
  try {
    spec->validate(config, dataset_id.has_value());
    resolved = spec->resolve ? spec->resolve(config) : config;
    if (spec->estimate_particles) particles = spec->estimate_particles(config);
  } catch (const ConfigError& e) {
    throw bad_request("invalid_config", e.detail(), config_field(e.field()));
  }
  if (particles > options_.max_particles) {
    const bool explicit_count = config.contains("particles") && config["particles"].is_object() &&
                                config["particles"].contains("count");
    char message[200];
    std::snprintf(message, sizeof message,
                  "about %.0f particles, above this server's cap of %.0f: use a smaller container or "
                  "larger particles",
                  particles, options_.max_particles);
    throw bad_request("too_many_particles", message, explicit_count ? "config.particles.count" : "config");
  }
  if (dataset_id && !store_.get_dataset(*dataset_id))
    throw bad_request("unknown_dataset", "no dataset " + std::to_string(*dataset_id), "dataset_id");

  RunRecord run;
  {
    // Count and insert under one lock: concurrent posts cannot overshoot the bound.
    std::lock_guard lock(submit_mutex_);
    if (queued_count() >= options_.max_queue) {
      throw ApiError(429, "queue_full",
                     "the queue holds " + std::to_string(options_.max_queue) + " jobs already; retry later")
          .with_retry_after(10);
    }
    NewRun fresh;
    fresh.type = run_type_from_string(type);
    fresh.dataset_id = dataset_id;
    fresh.config = resolved;
    fresh.code_version = options_.code_version;
    try {
      run = store_.create_run(fresh);
    } catch (const NotFoundError& e) {  // the dataset went away since the check above
      throw bad_request("unknown_dataset", e.what(), "dataset_id");
    }
  }
  // Taking the lock orders this notify after a worker that found the queue empty has
  // started waiting, so the wake-up is not lost.
  { std::lock_guard lock(mutex_); }
  wake_.notify_one();
  return run;
}

json JobService::defaults(const std::string& type) const {
  const JobRunnerSpec* spec = find_job_runner(type);
  if (!spec) throw bad_request("unsupported_type", "no job type '" + type + "'; available: " + registered_types(), "type");
  if (spec->defaults) return spec->defaults();
  return spec->resolve ? spec->resolve(json::object()) : json::object();
}

json JobService::job_types() const {
  json types = json::array();
  for (const auto& [name, spec] : job_runners()) {
    types.push_back({{"type", name},
                     {"needs_dataset", spec.needs_dataset},
                     {"uses_dataset", spec.uses_dataset},
                     {"has_curves", !spec.curve_files.empty()},
                     {"records_iterations", spec.records_iterations}});
  }
  return {{"types", types}};
}

// ---------------------------------------------------------------------------- queries

RunRecord JobService::require(std::int64_t id) {
  auto run = store_.get_run(id);
  if (!run) throw not_found("no job " + std::to_string(id));
  return std::move(*run);
}

RunRecord JobService::get(std::int64_t id) { return require(id); }

Page<RunRecord> JobService::list(const RunFilter& filter) {
  // Reading a page costs a JSON parse of every run's config and result in the store; a
  // dashboard (or many) polling the same page would pay it on every poll. So identical
  // queries share a snapshot while nothing has changed: a snapshot is valid while the store's
  // write count stands still (every write this service makes, the workers' status writes among
  // them, is visible to a read of the run at once and so must be to the list), and it is also
  // dropped after list_snapshot_max_age, so writes by another process sharing the database show
  // up within that age.
  const std::string key = std::to_string(filter.status ? static_cast<int>(*filter.status) : -1) + "/" +
                          std::to_string(filter.type ? static_cast<int>(*filter.type) : -1) + "/" +
                          std::to_string(filter.dataset_id.value_or(-1)) + "/" + std::to_string(filter.limit) + "/" +
                          std::to_string(filter.offset);
  const std::int64_t store_writes = store_.write_count();
  const auto now = std::chrono::steady_clock::now();
  {
    std::lock_guard lock(list_mutex_);
    const auto it = list_snapshots_.find(key);
    if (it != list_snapshots_.end() && it->second.store_writes == store_writes &&
        now - it->second.taken < options_.list_snapshot_max_age)
      return it->second.page;
  }
  Page<RunRecord> page = store_.list_runs(filter);
  for (auto& run : page.items) {  // the list view shows neither; no need to keep them
    run.config = nullptr;
    run.result = nullptr;
  }
  std::lock_guard lock(list_mutex_);
  if (list_snapshots_.size() >= 64) list_snapshots_.clear();  // many distinct queries: start over
  // Stamped with the count read before the query: a write during it makes this stale at once.
  list_snapshots_[key] = ListSnapshot{page, store_writes, now};
  return page;
}

std::int64_t JobService::queued_count() {
  RunFilter filter;
  filter.status = RunStatus::queued;
  filter.limit = 1;
  return store_.list_runs(filter).total;
}

int JobService::busy_workers() const {
  std::lock_guard lock(mutex_);
  return static_cast<int>(active_.size());
}

CancelOutcome JobService::cancel(std::int64_t id) {
  std::lock_guard lock(mutex_);
  if (const auto it = active_.find(id); it != active_.end()) {
    it->second->by_user = true;
    it->second->cancel = true;
    return {require(id), true};
  }
  // Not running here; claims happen under mutex_, so its status cannot change to running now.
  const RunRecord run = require(id);
  switch (run.status) {
    case RunStatus::queued:
    case RunStatus::interrupted:
    {
      RunRecord cancelled = store_.update_status(id, RunStatus::cancelled, "cancelled on request");
      return {cancelled, false};
    }
    case RunStatus::cancelled:
      return {run, false};  // asking twice is harmless
    case RunStatus::running:
      throw conflict("job " + std::to_string(id) + " is running in another process");
    default:
      throw conflict("job " + std::to_string(id) + " has already finished (" + to_string(run.status) + ")");
  }
}

void JobService::remove(std::int64_t id) {
  {
    // The store's status decides, not active_: a worker leaves active_ a moment after it has
    // written the final status, and from that write on the run is no longer its to touch.
    std::lock_guard lock(mutex_);
    const RunRecord run = require(id);
    if (run.status == RunStatus::running) throw conflict("job " + std::to_string(id) + " is running; cancel it first");
    const auto deleted = store_.delete_run(id);  // ConflictError if it started meanwhile elsewhere
    if (!deleted) throw not_found("no job " + std::to_string(id));
  }
  std::error_code ignored;
  fs::remove_all(work_dir_of(id), ignored);
}

json JobService::profile(std::int64_t id) {
  const RunRecord run = require(id);
  if (run.result.is_object() && run.result.contains("profile_view")) return run.result["profile_view"];
  if (run.result.is_object() && run.result.contains("profile")) return run.result["profile"];
  throw ApiError(404, "not_available",
                 to_string(run.type) + " jobs have no cone-index profile" +
                     (run.status == RunStatus::succeeded ? "" : " (or this one has not finished)"));
}

json JobService::curves(std::int64_t id) {
  const RunRecord run = require(id);
  const JobRunnerSpec* spec = find_job_runner(to_string(run.type));
  if (!spec || spec->curve_files.empty())
    throw ApiError(404, "not_available", to_string(run.type) + " jobs have no curves");
  json curves = json::array();
  for (const auto& file : spec->curve_files) {
    const std::string path = work_dir_of(id) + "/" + file;
    if (!fs::is_regular_file(path)) continue;  // not written yet
    curves.push_back({{"name", fs::path(file).stem().string()}, {"file", file}, {"columns", csv_columns(path)}});
  }
  // An empty list (not 404) while the job has not written them yet: pollers need no special case.
  return {{"job_id", id}, {"status", to_string(run.status)}, {"curves", curves}};
}

json JobService::iterations(std::int64_t id, std::int64_t from_eval_index) {
  const RunRecord run = require(id);
  const JobRunnerSpec* spec = find_job_runner(to_string(run.type));
  if (!spec || !spec->records_iterations)
    throw ApiError(404, "not_available", to_string(run.type) + " jobs record no calibration iterations");
  json items = json::array();
  for (const auto& it : store_.list_iterations(id, from_eval_index)) {
    items.push_back({{"eval_index", it.eval_index},
                     {"parameters", it.parameters},
                     {"objective", std::isnan(it.objective) ? json() : json(it.objective)},
                     {"metrics", it.metrics},
                     {"simulated_profile", it.simulated_profile},
                     {"created_at", it.created_at}});
  }
  return {{"job_id", id}, {"items", items}};
}

std::vector<ArtefactRecord> JobService::artefacts(std::int64_t id) {
  require(id);
  return store_.list_artefacts(id);
}

ArtefactContent JobService::artefact(std::int64_t id, const std::string& name) {
  require(id);
  const auto record = store_.get_artefact(id, name);
  if (!record) throw not_found("job " + std::to_string(id) + " has no artifact '" + name + "'", "name");
  ArtefactContent content{record->name, record->media_type, {}};
  if (record->in_database()) {
    if (record->bytes) content.bytes.assign(record->bytes->begin(), record->bytes->end());
  } else {
    if (!fs::is_regular_file(*record->file_path))
      throw ApiError(410, "gone", "the file of artifact '" + name + "' no longer exists");
    content.bytes = read_file_bytes(*record->file_path);
  }
  return content;
}

// ---------------------------------------------------------------------------- workers

std::string JobService::work_dir_of(std::int64_t id) const {
  return (fs::path(options_.data_dir) / std::to_string(id)).string();
}

void JobService::worker_loop() {
  std::unique_lock lock(mutex_);
  while (!stopping_) {
    std::optional<RunRecord> run;
    try {
      run = store_.claim_next_queued();
    } catch (const std::exception& e) {
      std::fprintf(stderr, "conedem serve: claiming a job failed: %s\n", e.what());
    }
    if (!run) {
      // Also wakes periodically: another process may have queued runs in the same store.
      wake_.wait_for(lock, options_.poll_interval);
      continue;
    }
    auto job = std::make_shared<ActiveJob>();
    active_[run->id] = job;
    lock.unlock();
    execute(*run, *job);
    lock.lock();
    active_.erase(run->id);
  }
}

void JobService::execute(const RunRecord& run, ActiveJob& job) {
  const std::int64_t id = run.id;
  const std::string type = to_string(run.type);
  if (options_.log) log_line("conedem serve: job %lld (%s) started\n", id, type);
  try {
    const JobRunnerSpec* spec = find_job_runner(type);
    if (!spec) {
      store_.fail_run(id, {{"code", "unsupported_type"}, {"message", "this version cannot run " + type + " jobs"}},
                      "failed: unsupported type");
      return;
    }
    JobInput input;
    input.type = type;
    input.config = run.config;
    if (run.dataset_id) {
      const auto dataset = store_.get_dataset(*run.dataset_id);
      if (!dataset) throw std::runtime_error("dataset " + std::to_string(*run.dataset_id) + " no longer exists");
      input.dataset = profile_from_json(dataset->profile);
    }
    // A re-queued run starts over in a clean folder, unless its type continues from a file it
    // left there (the runner checks that the file belongs to this run's config).
    input.work_dir = work_dir_of(id);
    std::error_code ignored;
    if (spec->resume_file.empty() || !fs::exists(fs::path(input.work_dir) / spec->resume_file, ignored))
      fs::remove_all(input.work_dir);
    fs::create_directories(input.work_dir);
    input.cancel = &job.cancel;
    input.store = &store_;
    input.run_id = id;
    input.sample_cache_dir = options_.sample_cache_dir.empty()
                                 ? (fs::path(options_.data_dir) / "sample_cache").string()
                                 : options_.sample_cache_dir;

    // Progress arrives every few hundred solver steps; writing each to SQLite would cost
    // more than the step itself, so at most one write per progress_interval reaches the store.
    auto last_write = std::chrono::steady_clock::now() - options_.progress_interval;
    double shown = 0.0;  // the bar never moves backwards, even when a stage's estimate does
    input.progress = [&, id](const Progress& p) {
      const auto now = std::chrono::steady_clock::now();
      if (now - last_write < options_.progress_interval) return;
      last_write = now;
      shown = std::max(shown, std::clamp(std::isfinite(p.fraction) ? p.fraction : 0.0, 0.0, 1.0));
      try {
        store_.update_progress(id, shown, p.stage.empty() ? p.message : p.stage + ": " + p.message);
      } catch (const ConflictError&) {
        // The run left running meanwhile (cancelled); the solver stops at its next check.
      }
    };

    const json result = spec->run(input);
    register_artefacts(id, input.work_dir);
    store_.complete_run(id, result, "done");
    if (options_.log) log_line("conedem serve: job %lld (%s) succeeded\n", id, type);
  } catch (const Cancelled&) {
    try {
      if (job.by_user) {
        store_.update_status(id, RunStatus::cancelled, "cancelled on request");
      } else {
        store_.update_status(id, RunStatus::interrupted, "interrupted: the service stopped; re-queued at the next start");
      }
    } catch (const std::exception& e) {
      log_line("conedem serve: job %lld: recording the cancellation failed: %s\n", id, e.what());
    }
    if (options_.log) log_line("conedem serve: job %lld %s\n", id, job.by_user ? "cancelled" : "interrupted");
  } catch (const std::exception& e) {
    json error{{"code", "run_failed"}, {"message", e.what()}};
    if (const auto* ce = dynamic_cast<const ConfigError*>(&e)) {
      error = {{"code", "invalid_config"}, {"message", ce->detail()}, {"field", config_field(ce->field())}};
    }
    try {
      store_.fail_run(id, error, std::string("failed: ") + e.what());
    } catch (const std::exception& again) {
      log_line("conedem serve: job %lld: recording the failure failed: %s\n", id, again.what());
    }
    log_line("conedem serve: job %lld failed: %s\n", id, e.what());
  }
}

void JobService::register_artefacts(std::int64_t run_id, const std::string& work_dir) {
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(work_dir)) {
    if (entry.is_regular_file()) files.push_back(entry.path());
  }
  std::sort(files.begin(), files.end());
  for (const auto& file : files) {
    try {
      store_.add_artefact_file(run_id, file.filename().string(), media_type_of(file), fs::absolute(file).string(),
                               static_cast<std::int64_t>(fs::file_size(file)));
    } catch (const ConflictError&) {
      // Registered by an earlier attempt of the same run.
    }
  }
}

}  // namespace conedem
