#include "db/store.hpp"

#include <sqlite3.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <limits>
#include <utility>

#include "db/migrations.hpp"

namespace conedem {

using nlohmann::json;

// ------------------------------------------------------------------------ enum names

namespace {

constexpr std::array<std::pair<RunType, const char*>, 6> kRunTypeNames{{
    {RunType::settle, "settle"},
    {RunType::penetration, "penetration"},
    {RunType::shear, "shear"},
    {RunType::sweep, "sweep"},
    {RunType::calibration, "calibration"},
    {RunType::diagnosis, "diagnosis"},
}};

constexpr std::array<std::pair<RunStatus, const char*>, 6> kRunStatusNames{{
    {RunStatus::queued, "queued"},
    {RunStatus::running, "running"},
    {RunStatus::succeeded, "succeeded"},
    {RunStatus::failed, "failed"},
    {RunStatus::cancelled, "cancelled"},
    {RunStatus::interrupted, "interrupted"},
}};

template <typename Enum, std::size_t N>
const char* name_of(const std::array<std::pair<Enum, const char*>, N>& names, Enum value) {
  for (const auto& [e, name] : names) {
    if (e == value) return name;
  }
  throw std::invalid_argument("unknown enumeration value " + std::to_string(static_cast<int>(value)));
}

template <typename Enum, std::size_t N>
Enum value_of(const std::array<std::pair<Enum, const char*>, N>& names, std::string_view text,
              const char* what) {
  std::string accepted;
  for (const auto& [e, name] : names) {
    if (text == name) return e;
    accepted += accepted.empty() ? "" : ", ";
    accepted += name;
  }
  throw std::invalid_argument("unknown " + std::string(what) + " '" + std::string(text) +
                              "'; expected one of: " + accepted);
}

}  // namespace

std::string to_string(RunType type) {
  return name_of(kRunTypeNames, type);
}
std::string to_string(RunStatus status) {
  return name_of(kRunStatusNames, status);
}
RunType run_type_from_string(std::string_view name) {
  return value_of(kRunTypeNames, name, "run type");
}
RunStatus run_status_from_string(std::string_view name) {
  return value_of(kRunStatusNames, name, "run status");
}

bool is_terminal(RunStatus status) {
  return status == RunStatus::succeeded || status == RunStatus::failed || status == RunStatus::cancelled;
}

bool is_allowed_transition(RunStatus from, RunStatus to) {
  using S = RunStatus;
  switch (from) {
    case S::queued:  // failed: rejected before it started (bad config, missing dataset)
      return to == S::running || to == S::cancelled || to == S::failed;
    case S::running:
      return to == S::succeeded || to == S::failed || to == S::cancelled || to == S::interrupted;
    case S::interrupted:
      return to == S::queued || to == S::cancelled || to == S::failed;
    case S::failed:
    case S::cancelled:
      return to == S::queued;  // retry
    case S::succeeded:
      return false;  // a result is final; rerunning means a new run
  }
  return false;
}

std::string utc_timestamp_now() {
  using namespace std::chrono;
  const auto now = system_clock::now();
  const auto ms = duration_cast<milliseconds>(now.time_since_epoch()).count() % 1000;
  const std::time_t seconds = system_clock::to_time_t(now);
  std::tm utc{};
  gmtime_r(&seconds, &utc);
  char buffer[32];
  const std::size_t n = std::strftime(buffer, sizeof buffer, "%Y-%m-%dT%H:%M:%S", &utc);
  char full[40];
  std::snprintf(full, sizeof full, "%.*s.%03dZ", static_cast<int>(n), buffer, static_cast<int>(ms));
  return full;
}

// ---------------------------------------------------------------------------- helpers

namespace {

// Serialises a JSON value for a TEXT column. Invalid UTF-8 in a string is the caller's
// bug; say which field rather than surfacing nlohmann's bare type_error.
std::string to_text(const json& value, const char* field) {
  try {
    return value.dump();
  } catch (const json::type_error& e) {
    throw std::invalid_argument(std::string(field) + " cannot be stored: " + e.what());
  }
}

// JSON null is stored as SQL NULL in the nullable columns (result, error).
std::optional<std::string> to_nullable_text(const json& value, const char* field) {
  if (value.is_null()) return std::nullopt;
  return to_text(value, field);
}

json from_text(const std::optional<std::string>& text) {
  return text ? json::parse(*text) : json();
}

bool is_constraint(const DbError& e, int extended) {
  return e.extended_code() == extended;
}

void check_page(std::int64_t limit, std::int64_t offset) {
  if (limit < 1 || limit > 1000) throw std::invalid_argument("limit must be in 1..1000");
  if (offset < 0) throw std::invalid_argument("offset must be >= 0");
}

std::string run_label(std::int64_t id) {
  return "run " + std::to_string(id);
}

// Column list shared by every query that returns full runs, in RunRecord order.
const char* const kRunColumns =
    "id, type, status, dataset_id, config_json, code_version, created_at, started_at, "
    "finished_at, progress, message, result_json, error_json";

RunRecord read_run(const Statement& st) {
  RunRecord r;
  r.id = st.column_int64(0);
  r.type = run_type_from_string(st.column_text(1));
  r.status = run_status_from_string(st.column_text(2));
  r.dataset_id = st.column_optional_int64(3);
  r.config = json::parse(st.column_text(4));
  r.code_version = st.column_text(5);
  r.created_at = st.column_text(6);
  r.started_at = st.column_optional_text(7);
  r.finished_at = st.column_optional_text(8);
  r.progress = st.column_double(9);
  r.message = st.column_text(10);
  r.result = from_text(st.column_optional_text(11));
  r.error = from_text(st.column_optional_text(12));
  return r;
}

const char* const kIterationColumns =
    "id, run_id, eval_index, parameters_json, objective, metrics_json, simulated_profile_json, created_at";

IterationRecord read_iteration(const Statement& st) {
  IterationRecord r;
  r.id = st.column_int64(0);
  r.run_id = st.column_int64(1);
  r.eval_index = st.column_int64(2);
  r.parameters = json::parse(st.column_text(3));
  r.objective = st.column_optional_double(4).value_or(std::numeric_limits<double>::quiet_NaN());
  r.metrics = json::parse(st.column_text(5));
  r.simulated_profile = json::parse(st.column_text(6));
  r.created_at = st.column_text(7);
  return r;
}

// Reads the next artefact row of st, in the column order of the artefact queries below.
std::optional<ArtefactRecord> load_artefact(Statement& st) {
  if (!st.step()) return std::nullopt;
  ArtefactRecord r;
  r.id = st.column_int64(0);
  r.run_id = st.column_int64(1);
  r.name = st.column_text(2);
  r.media_type = st.column_text(3);
  if (!st.column_is_null(4)) r.bytes = st.column_blob(4);
  r.file_path = st.column_optional_text(5);
  r.size_bytes = st.column_int64(6);
  r.created_at = st.column_text(7);
  return r;
}

bool valid_dataset_format(const std::string& format) {
  return format == "csv" || format == "json" || format == "eijkelkamp";
}

}  // namespace

// ------------------------------------------------------------------------------ store

RunStore::RunStore(const std::string& path) : path_(path), db_(path) {
  migrate(db_);
}

int RunStore::schema_version() {
  std::lock_guard lock(mutex_);
  return db_.user_version();
}

// Datasets ------------------------------------------------------------------------------

DatasetRecord RunStore::add_dataset(const NewDataset& dataset) {
  if (dataset.name.empty()) throw std::invalid_argument("dataset name must not be empty");
  if (!valid_dataset_format(dataset.format)) {
    throw std::invalid_argument("unknown dataset format '" + dataset.format +
                                "'; expected one of: csv, json, eijkelkamp");
  }
  DatasetRecord record;
  record.name = dataset.name;
  record.format = dataset.format;
  record.raw = dataset.raw;
  record.raw_size_bytes = static_cast<std::int64_t>(dataset.raw.size());
  record.profile = dataset.profile;
  record.metadata = dataset.metadata.is_null() ? json::object() : dataset.metadata;
  record.created_at = utc_timestamp_now();

  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "INSERT INTO datasets (name, format, raw, profile_json, metadata_json, created_at) "
      "VALUES (?, ?, ?, ?, ?, ?)");
  st.bind_all(record.name, record.format, record.raw, to_text(record.profile, "profile"),
              to_text(record.metadata, "metadata"), record.created_at);
  st.run();
  record.id = db_.last_insert_rowid();
  return record;
}

std::optional<DatasetRecord> RunStore::get_dataset(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "SELECT id, name, format, raw, profile_json, metadata_json, created_at FROM datasets WHERE id = ?");
  st.bind(1, id);
  if (!st.step()) return std::nullopt;
  DatasetRecord r;
  r.id = st.column_int64(0);
  r.name = st.column_text(1);
  r.format = st.column_text(2);
  r.raw = st.column_blob(3);
  r.raw_size_bytes = static_cast<std::int64_t>(r.raw.size());
  r.profile = json::parse(st.column_text(4));
  r.metadata = json::parse(st.column_text(5));
  r.created_at = st.column_text(6);
  return r;
}

Page<DatasetRecord> RunStore::list_datasets(std::int64_t limit, std::int64_t offset) {
  check_page(limit, offset);
  std::lock_guard lock(mutex_);
  Transaction tx(db_, Transaction::Mode::deferred);  // page and total from one snapshot
  Page<DatasetRecord> page;
  page.limit = limit;
  page.offset = offset;
  {
    Statement count = db_.prepare("SELECT count(*) FROM datasets");
    count.step();
    page.total = count.column_int64(0);
  }
  Statement st = db_.prepare(
      "SELECT id, name, format, length(raw), profile_json, metadata_json, created_at "
      "FROM datasets ORDER BY id DESC LIMIT ? OFFSET ?");
  st.bind_all(limit, offset);
  while (st.step()) {
    DatasetRecord r;
    r.id = st.column_int64(0);
    r.name = st.column_text(1);
    r.format = st.column_text(2);
    r.raw_size_bytes = st.column_int64(3);
    r.profile = json::parse(st.column_text(4));
    r.metadata = json::parse(st.column_text(5));
    r.created_at = st.column_text(6);
    page.items.push_back(std::move(r));
  }
  tx.commit();
  return page;
}

bool RunStore::delete_dataset(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  // Checked here for a clear message; ON DELETE RESTRICT in the schema is the backstop
  // for other writers.
  Statement used = db_.prepare("SELECT count(*) FROM runs WHERE dataset_id = ?");
  used.bind(1, id);
  used.step();
  if (const std::int64_t runs = used.column_int64(0); runs > 0) {
    throw ConflictError("dataset " + std::to_string(id) + " is used by " + std::to_string(runs) +
                        " run(s); delete them first");
  }
  Statement st = db_.prepare("DELETE FROM datasets WHERE id = ?");
  st.bind(1, id);
  st.run();
  const bool deleted = db_.changes() > 0;
  tx.commit();
  return deleted;
}

// Runs ----------------------------------------------------------------------------------

std::optional<RunRecord> RunStore::load_run(std::int64_t id) {
  Statement st = db_.prepare(std::string("SELECT ") + kRunColumns + " FROM runs WHERE id = ?");
  st.bind(1, id);
  if (!st.step()) return std::nullopt;
  return read_run(st);
}

RunRecord RunStore::require_run(std::int64_t id) {
  auto run = load_run(id);
  if (!run) throw NotFoundError("no " + run_label(id));
  return std::move(*run);
}

RunRecord RunStore::create_run(const NewRun& run) {
  const std::string config = to_text(run.config, "config");
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  if (run.dataset_id) {
    Statement check = db_.prepare("SELECT 1 FROM datasets WHERE id = ?");
    check.bind(1, *run.dataset_id);
    if (!check.step()) throw NotFoundError("no dataset " + std::to_string(*run.dataset_id));
  }
  Statement st = db_.prepare(
      "INSERT INTO runs (type, status, dataset_id, config_json, code_version, created_at) "
      "VALUES (?, 'queued', ?, ?, ?, ?)");
  st.bind_all(to_string(run.type), run.dataset_id, config, run.code_version, utc_timestamp_now());
  st.run();
  RunRecord record = require_run(db_.last_insert_rowid());
  tx.commit();
  return record;
}

std::optional<RunRecord> RunStore::get_run(std::int64_t id) {
  std::lock_guard lock(mutex_);
  return load_run(id);
}

Page<RunRecord> RunStore::list_runs(const RunFilter& filter) {
  check_page(filter.limit, filter.offset);
  std::optional<std::string> status, type;
  if (filter.status) status = to_string(*filter.status);
  if (filter.type) type = to_string(*filter.type);

  // One fixed statement: a NULL parameter switches its filter off, so no SQL is ever
  // assembled from the request.
  const std::string where =
      " FROM runs WHERE (?1 IS NULL OR status = ?1) AND (?2 IS NULL OR type = ?2)"
      " AND (?3 IS NULL OR dataset_id = ?3)";

  std::lock_guard lock(mutex_);
  Transaction tx(db_, Transaction::Mode::deferred);
  Page<RunRecord> page;
  page.limit = filter.limit;
  page.offset = filter.offset;
  {
    Statement count = db_.prepare("SELECT count(*)" + where);
    count.bind_all(status, type, filter.dataset_id);
    count.step();
    page.total = count.column_int64(0);
  }
  // id is AUTOINCREMENT, so it orders by creation even when timestamps tie.
  Statement st =
      db_.prepare(std::string("SELECT ") + kRunColumns + where + " ORDER BY id DESC LIMIT ?4 OFFSET ?5");
  st.bind_all(status, type, filter.dataset_id, filter.limit, filter.offset);
  while (st.step()) page.items.push_back(read_run(st));
  tx.commit();
  return page;
}

void RunStore::apply_status(const RunRecord& current, RunStatus status,
                            const std::optional<std::string>& message) {
  if (!is_allowed_transition(current.status, status)) {
    throw ConflictError(run_label(current.id) + " cannot go from " + to_string(current.status) + " to " +
                        to_string(status));
  }
  const std::string now = utc_timestamp_now();
  if (status == RunStatus::queued) {
    // Requeue: a clean slate for the next attempt, but config and iterations stay.
    Statement st = db_.prepare(
        "UPDATE runs SET status = 'queued', started_at = NULL, finished_at = NULL, progress = 0, "
        "result_json = NULL, error_json = NULL, message = coalesce(?2, '') WHERE id = ?1");
    st.bind_all(current.id, message);
    st.run();
    return;
  }
  const bool ends = is_terminal(status) || status == RunStatus::interrupted;
  Statement st = db_.prepare(
      "UPDATE runs SET status = ?2, "
      "started_at = CASE WHEN ?3 THEN ?5 ELSE started_at END, "
      "finished_at = CASE WHEN ?4 THEN ?5 ELSE finished_at END, "
      "progress = CASE WHEN ?2 = 'succeeded' THEN 1.0 ELSE progress END, "
      "message = coalesce(?6, message) WHERE id = ?1");
  st.bind_all(current.id, to_string(status), status == RunStatus::running, ends, now, message);
  st.run();
}

RunRecord RunStore::update_status(std::int64_t id, RunStatus status, std::optional<std::string> message) {
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  apply_status(require_run(id), status, message);
  RunRecord record = require_run(id);
  tx.commit();
  return record;
}

RunRecord RunStore::update_progress(std::int64_t id, double progress, std::optional<std::string> message) {
  if (!(progress >= 0.0 && progress <= 1.0)) {  // also rejects NaN
    throw std::invalid_argument("progress must be in [0, 1]");
  }
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  const RunRecord current = require_run(id);
  if (current.status != RunStatus::running) {
    throw ConflictError(run_label(id) + " is " + to_string(current.status) + ", not running");
  }
  Statement st = db_.prepare("UPDATE runs SET progress = ?2, message = coalesce(?3, message) WHERE id = ?1");
  st.bind_all(id, progress, message);
  st.run();
  RunRecord record = require_run(id);
  tx.commit();
  return record;
}

RunRecord RunStore::write_run(std::int64_t id, std::optional<RunStatus> status,
                             const std::optional<std::string>& message, const char* column,
                             const std::optional<std::string>& value) {
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  const RunRecord current = require_run(id);
  if (status) apply_status(current, *status, message);
  Statement st = db_.prepare(std::string("UPDATE runs SET ") + column + " = ?2 WHERE id = ?1");
  st.bind_all(id, value);
  st.run();
  RunRecord record = require_run(id);
  tx.commit();
  return record;
}

RunRecord RunStore::set_message(std::int64_t id, const std::string& message) {
  return write_run(id, std::nullopt, std::nullopt, "message", message);
}

RunRecord RunStore::set_result(std::int64_t id, const json& result) {
  return write_run(id, std::nullopt, std::nullopt, "result_json", to_nullable_text(result, "result"));
}

RunRecord RunStore::set_error(std::int64_t id, const json& error) {
  return write_run(id, std::nullopt, std::nullopt, "error_json", to_nullable_text(error, "error"));
}

RunRecord RunStore::complete_run(std::int64_t id, const json& result, std::optional<std::string> message) {
  return write_run(id, RunStatus::succeeded, message, "result_json", to_nullable_text(result, "result"));
}

RunRecord RunStore::fail_run(std::int64_t id, const json& error, std::optional<std::string> message) {
  return write_run(id, RunStatus::failed, message, "error_json", to_nullable_text(error, "error"));
}

std::optional<RunRecord> RunStore::claim_next_queued() {
  std::lock_guard lock(mutex_);
  // IMMEDIATE: two processes claiming at once serialise here, so a run is claimed once.
  Transaction tx(db_);
  Statement st = db_.prepare("SELECT id FROM runs WHERE status = 'queued' ORDER BY id LIMIT 1");
  if (!st.step()) return std::nullopt;
  const std::int64_t id = st.column_int64(0);
  apply_status(require_run(id), RunStatus::running, std::nullopt);
  RunRecord record = require_run(id);
  tx.commit();
  return record;
}

std::optional<DeletedRun> RunStore::delete_run(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  const auto run = load_run(id);
  if (!run) return std::nullopt;
  if (run->status == RunStatus::running) {
    throw ConflictError(run_label(id) + " is running; cancel it before deleting it");
  }
  DeletedRun deleted;
  {
    Statement files =
        db_.prepare("SELECT file_path FROM artefacts WHERE run_id = ? AND file_path IS NOT NULL ORDER BY id");
    files.bind(1, id);
    while (files.step()) deleted.artefact_files.push_back(files.column_text(0));
  }
  // Iterations and artefacts go with it through ON DELETE CASCADE.
  Statement st = db_.prepare("DELETE FROM runs WHERE id = ?");
  st.bind(1, id);
  st.run();
  tx.commit();
  return deleted;
}

std::vector<std::int64_t> RunStore::mark_running_as_interrupted() {
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  std::vector<std::int64_t> ids;
  {
    Statement st = db_.prepare("SELECT id FROM runs WHERE status = 'running' ORDER BY id");
    while (st.step()) ids.push_back(st.column_int64(0));
  }
  Statement update = db_.prepare(
      "UPDATE runs SET status = 'interrupted', finished_at = ?1, "
      "message = 'interrupted: the service stopped while this run was in progress' "
      "WHERE status = 'running'");
  update.bind(1, utc_timestamp_now());
  update.run();
  tx.commit();
  return ids;
}

RunRecord RunStore::requeue(std::int64_t id) {
  return update_status(id, RunStatus::queued);
}

// Iterations ----------------------------------------------------------------------------

IterationRecord RunStore::add_iteration(const NewIteration& it) {
  if (it.eval_index < 0) throw std::invalid_argument("eval_index must be >= 0");
  const std::string parameters = to_text(it.parameters, "parameters");
  const std::string metrics = to_text(it.metrics, "metrics");
  const std::string profile = to_text(it.simulated_profile, "simulated_profile");
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  require_run(it.run_id);
  Statement st = db_.prepare(
      "INSERT INTO calibration_iterations "
      "(run_id, eval_index, parameters_json, objective, metrics_json, simulated_profile_json, created_at) "
      "VALUES (?, ?, ?, ?, ?, ?, ?)");
  // SQLite would turn NaN into NULL on its own; doing it here makes the intent visible.
  const std::optional<double> objective =
      std::isnan(it.objective) ? std::nullopt : std::optional<double>(it.objective);
  st.bind_all(it.run_id, it.eval_index, parameters, objective, metrics, profile, utc_timestamp_now());
  try {
    st.run();
  } catch (const DbError& e) {
    if (is_constraint(e, SQLITE_CONSTRAINT_UNIQUE)) {
      throw ConflictError(run_label(it.run_id) + " already has evaluation " + std::to_string(it.eval_index));
    }
    throw;
  }
  Statement back =
      db_.prepare(std::string("SELECT ") + kIterationColumns + " FROM calibration_iterations WHERE id = ?");
  back.bind(1, db_.last_insert_rowid());
  back.step();
  IterationRecord record = read_iteration(back);
  tx.commit();
  return record;
}

std::vector<IterationRecord> RunStore::list_iterations(std::int64_t run_id, std::int64_t from_eval_index) {
  std::lock_guard lock(mutex_);
  Statement st =
      db_.prepare(std::string("SELECT ") + kIterationColumns +
                  " FROM calibration_iterations WHERE run_id = ? AND eval_index >= ? ORDER BY eval_index");
  st.bind_all(run_id, from_eval_index);
  std::vector<IterationRecord> out;
  while (st.step()) out.push_back(read_iteration(st));
  return out;
}

std::int64_t RunStore::count_iterations(std::int64_t run_id) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare("SELECT count(*) FROM calibration_iterations WHERE run_id = ?");
  st.bind(1, run_id);
  st.step();
  return st.column_int64(0);
}

std::int64_t RunStore::write_count() {
  std::lock_guard lock(mutex_);
  return db_.total_changes();
}

std::optional<IterationRecord> RunStore::best_iteration(std::int64_t run_id) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(std::string("SELECT ") + kIterationColumns +
                             " FROM calibration_iterations WHERE run_id = ? AND objective IS NOT NULL"
                             " ORDER BY objective, eval_index LIMIT 1");
  st.bind(1, run_id);
  if (!st.step()) return std::nullopt;
  return read_iteration(st);
}

// Artefacts -----------------------------------------------------------------------------

ArtefactRecord RunStore::insert_artefact(std::int64_t run_id, const std::string& name,
                                         const std::string& media_type, const Blob* bytes,
                                         const std::string* file_path, std::int64_t size_bytes) {
  if (name.empty()) throw std::invalid_argument("artefact name must not be empty");
  if (size_bytes < 0) throw std::invalid_argument("artefact size must be >= 0");
  std::lock_guard lock(mutex_);
  Transaction tx(db_);
  require_run(run_id);
  Statement st = db_.prepare(
      "INSERT INTO artefacts (run_id, name, media_type, bytes, file_path, size_bytes, created_at) "
      "VALUES (?, ?, ?, ?, ?, ?, ?)");
  st.bind_all(run_id, name, media_type);
  if (bytes)
    st.bind(4, *bytes);
  else
    st.bind_null(4);
  if (file_path)
    st.bind(5, *file_path);
  else
    st.bind_null(5);
  const std::string now = utc_timestamp_now();
  st.bind(6, size_bytes).bind(7, now);
  try {
    st.run();
  } catch (const DbError& e) {
    if (is_constraint(e, SQLITE_CONSTRAINT_UNIQUE)) {
      throw ConflictError(run_label(run_id) + " already has an artefact named '" + name + "'");
    }
    throw;
  }
  ArtefactRecord record;
  record.id = db_.last_insert_rowid();
  record.run_id = run_id;
  record.name = name;
  record.media_type = media_type;
  if (bytes) record.bytes = *bytes;
  if (file_path) record.file_path = *file_path;
  record.size_bytes = size_bytes;
  record.created_at = now;
  tx.commit();
  return record;
}

ArtefactRecord RunStore::add_artefact_bytes(std::int64_t run_id, const std::string& name,
                                            const std::string& media_type, const Blob& bytes) {
  return insert_artefact(run_id, name, media_type, &bytes, nullptr, static_cast<std::int64_t>(bytes.size()));
}

ArtefactRecord RunStore::add_artefact_file(std::int64_t run_id, const std::string& name,
                                           const std::string& media_type, const std::string& file_path,
                                           std::int64_t size_bytes) {
  if (file_path.empty()) throw std::invalid_argument("artefact file path must not be empty");
  return insert_artefact(run_id, name, media_type, nullptr, &file_path, size_bytes);
}

std::optional<ArtefactRecord> RunStore::get_artefact(std::int64_t id) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "SELECT id, run_id, name, media_type, bytes, file_path, size_bytes, created_at FROM artefacts WHERE id "
      "= ?");
  st.bind(1, id);
  return load_artefact(st);
}

std::optional<ArtefactRecord> RunStore::get_artefact(std::int64_t run_id, const std::string& name) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "SELECT id, run_id, name, media_type, bytes, file_path, size_bytes, created_at FROM artefacts "
      "WHERE run_id = ? AND name = ?");
  st.bind_all(run_id, name);
  return load_artefact(st);
}

std::vector<ArtefactRecord> RunStore::list_artefacts(std::int64_t run_id) {
  std::lock_guard lock(mutex_);
  // NULL in place of the bytes keeps listings cheap however large the artefacts are.
  Statement st = db_.prepare(
      "SELECT id, run_id, name, media_type, NULL, file_path, size_bytes, created_at FROM artefacts "
      "WHERE run_id = ? ORDER BY id");
  st.bind(1, run_id);
  std::vector<ArtefactRecord> out;
  while (auto r = load_artefact(st)) out.push_back(std::move(*r));
  return out;
}

// Sample cache --------------------------------------------------------------------------

void RunStore::put_sample(const SampleCacheEntry& entry) {
  if (entry.key.empty()) throw std::invalid_argument("sample cache key must not be empty");
  if (entry.n_particles < 0) throw std::invalid_argument("n_particles must be >= 0");
  if (!(entry.porosity >= 0.0 && entry.porosity <= 1.0))
    throw std::invalid_argument("porosity must be in [0, 1]");
  const std::string inputs = to_text(entry.inputs, "inputs");
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "INSERT INTO sample_cache (key, path, inputs_json, n_particles, porosity, created_at) "
      "VALUES (?1, ?2, ?3, ?4, ?5, ?6) "
      "ON CONFLICT (key) DO UPDATE SET path = excluded.path, inputs_json = excluded.inputs_json, "
      "n_particles = excluded.n_particles, porosity = excluded.porosity, created_at = excluded.created_at");
  st.bind_all(entry.key, entry.path, inputs, entry.n_particles, entry.porosity, utc_timestamp_now());
  st.run();
}

std::optional<SampleCacheEntry> RunStore::get_sample(const std::string& key) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare(
      "SELECT key, path, inputs_json, n_particles, porosity, created_at FROM sample_cache WHERE key = ?");
  st.bind(1, key);
  if (!st.step()) return std::nullopt;
  SampleCacheEntry e;
  e.key = st.column_text(0);
  e.path = st.column_text(1);
  e.inputs = json::parse(st.column_text(2));
  e.n_particles = st.column_int64(3);
  e.porosity = st.column_double(4);
  e.created_at = st.column_text(5);
  return e;
}

bool RunStore::remove_sample(const std::string& key) {
  std::lock_guard lock(mutex_);
  Statement st = db_.prepare("DELETE FROM sample_cache WHERE key = ?");
  st.bind(1, key);
  st.run();
  return db_.changes() > 0;
}

}  // namespace conedem
