// Run store: SQLite wrappers, migrations, and every RunStore table.

#include <catch2/catch.hpp>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <limits>
#include <random>
#include <regex>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "db/migrations.hpp"
#include "db/sqlite.hpp"
#include "db/store.hpp"

using namespace conedem;
using Catch::Matchers::Contains;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

// A fresh directory per test, removed with everything in it (database, -wal, -shm).
class TempDir {
 public:
  TempDir() {
    std::random_device rd;
    const auto tag = std::to_string(rd()) + "-" + std::to_string(rd());
    path_ = fs::temp_directory_path() / ("conedem-db-test-" + tag);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  fs::path path_;
};

std::int64_t count_rows(Database& db, const std::string& table) {
  // Table names come from the test itself, never from data.
  Statement st = db.prepare("SELECT count(*) FROM " + table);
  st.step();
  return st.column_int64(0);
}

std::vector<std::string> schema_of(Database& db) {
  Statement st = db.prepare(
      "SELECT type || ' ' || name || ': ' || coalesce(sql, '') FROM sqlite_master "
      "WHERE name NOT LIKE 'sqlite_%' ORDER BY type, name");
  std::vector<std::string> out;
  while (st.step()) out.push_back(st.column_text(0));
  return out;
}

NewRun make_run(RunType type, std::optional<std::int64_t> dataset = std::nullopt) {
  NewRun run;
  run.type = type;
  run.dataset_id = dataset;
  run.config = {{"velocity_m_per_s", 0.01}, {"seed", 7}};
  run.code_version = "0.1.0-test";
  return run;
}

NewDataset make_dataset(const std::string& name) {
  NewDataset d;
  d.name = name;
  d.format = "csv";
  const std::string raw = "depth_m,ci_mpa\n0.05,1.2\n";
  d.raw.assign(raw.begin(), raw.end());
  d.profile = {{"depth_m", {0.05}}, {"ci_mpa", {1.2}}};
  d.metadata = {{"site", "test"}};
  return d;
}

NewIteration make_iteration(std::int64_t run_id, std::int64_t eval_index, double objective) {
  NewIteration it;
  it.run_id = run_id;
  it.eval_index = eval_index;
  it.parameters = {{"kn_n_per_m", 1e5 * static_cast<double>(eval_index + 1)}};
  it.objective = objective;
  it.metrics = {{"eq9_percent", 12.5}};
  it.simulated_profile = {{"depth_m", {0.05}}, {"ci_mpa", {1.1}}};
  return it;
}

bool is_iso8601_utc(const std::string& s) {
  static const std::regex pattern(R"(\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}\.\d{3}Z)");
  return std::regex_match(s, pattern);
}

}  // namespace

// ------------------------------------------------------------------ SQLite wrappers

TEST_CASE("db: a file database runs in WAL mode with foreign keys on", "[db]") {
  TempDir dir;
  Database db(dir.file("wal.db"));
  CHECK(db.journal_mode() == "wal");
  CHECK(db.foreign_keys_enabled());
  CHECK_FALSE(db.in_memory());

  Database memory(":memory:");
  CHECK(memory.in_memory());
  CHECK(memory.foreign_keys_enabled());

  // Foreign keys are actually enforced, not just reported as on.
  db.exec(
      "CREATE TABLE parent (id INTEGER PRIMARY KEY); "
      "CREATE TABLE child (parent_id INTEGER NOT NULL REFERENCES parent (id))");
  Statement orphan = db.prepare("INSERT INTO child (parent_id) VALUES (?)");
  orphan.bind(1, 42);
  try {
    orphan.run();
    FAIL("insert of an orphan row succeeded");
  } catch (const DbError& e) {
    CHECK(e.primary_code() == 19);  // SQLITE_CONSTRAINT
    CHECK_THAT(e.what(), Contains("FOREIGN KEY"));
  }
}

TEST_CASE("db: Statement binds and reads every value type", "[db]") {
  Database db(":memory:");
  db.exec("CREATE TABLE t (i INTEGER, d REAL, s TEXT, b BLOB, o INTEGER)");
  const Blob bytes{0x00, 0xff, 0x10, 0x00};
  {
    Statement st = db.prepare("INSERT INTO t VALUES (?, ?, ?, ?, ?)");
    st.bind_all(std::int64_t{1} << 40, 2.5, std::string("h\xC3\xA9llo"), bytes, std::optional<int>{});
    st.run();
    st.reset();
    st.bind(1, 7).bind(2, -0.125).bind(3, "literal").bind(4, Blob{}).bind(5, std::optional<int>{3});
    st.run();
  }
  Statement read = db.prepare("SELECT i, d, s, b, o FROM t ORDER BY rowid");
  REQUIRE(read.step());
  CHECK(read.column_int64(0) == (std::int64_t{1} << 40));
  CHECK(read.column_double(1) == 2.5);
  CHECK(read.column_text(2) == "h\xC3\xA9llo");
  CHECK(read.column_blob(3) == bytes);  // embedded zero bytes survive
  CHECK(read.column_is_null(4));
  CHECK_FALSE(read.column_optional_int64(4).has_value());
  REQUIRE(read.step());
  CHECK(read.column_int64(0) == 7);
  CHECK(read.column_text(2) == "literal");
  CHECK_FALSE(read.column_is_null(3));  // an empty blob is not NULL
  CHECK(read.column_blob(3).empty());
  CHECK(read.column_optional_int64(4) == std::optional<std::int64_t>{3});
  CHECK_FALSE(read.step());
}

TEST_CASE("db: errors carry the SQLite message and the SQL", "[db]") {
  Database db(":memory:");
  try {
    db.prepare("SELEKT 1");
    FAIL("bad SQL was prepared");
  } catch (const DbError& e) {
    CHECK(e.sql() == "SELEKT 1");
    CHECK_THAT(e.what(), Contains("syntax error") && Contains("SELEKT 1"));
  }
  Statement st = db.prepare("SELECT ?");
  CHECK_THROWS_WITH(st.bind(2, 1), Contains("out of range"));
  // One statement per prepare(): a second one would be silently dropped by SQLite.
  CHECK_THROWS_AS(db.prepare("SELECT 1; SELECT 2"), DbError);
}

TEST_CASE("db: a transaction rolls back on exception and keeps what commit() wrote", "[db]") {
  TempDir dir;
  Database db(dir.file("tx.db"));
  db.exec("CREATE TABLE t (v INTEGER)");
  const auto insert = [&](int v) {
    Statement st = db.prepare("INSERT INTO t (v) VALUES (?)");
    st.bind(1, v);
    st.run();
  };

  try {
    Transaction tx(db);
    insert(1);
    insert(2);
    throw std::runtime_error("simulated failure half-way");
  } catch (const std::runtime_error&) {
  }
  CHECK(count_rows(db, "t") == 0);
  CHECK(db.autocommit());  // nothing left open

  {
    Transaction tx(db);
    insert(3);
    tx.commit();
  }
  {
    Transaction tx(db);
    insert(4);
    // no commit: leaving the scope is a rollback
  }
  Database other(dir.file("tx.db"));
  Statement st = other.prepare("SELECT v FROM t");
  REQUIRE(st.step());
  CHECK(st.column_int64(0) == 3);
  CHECK_FALSE(st.step());
}

// ------------------------------------------------------------------------ migrations

TEST_CASE("db: migrating an empty file reaches the latest version", "[db][migrations]") {
  TempDir dir;
  Database db(dir.file("empty.db"));
  CHECK(db.user_version() == 0);
  CHECK(migrate(db) == 0);
  CHECK(db.user_version() == latest_schema_version());
  CHECK(latest_schema_version() == static_cast<int>(schema_migrations().size()));
  for (const char* table : {"datasets", "runs", "calibration_iterations", "artefacts", "sample_cache"}) {
    INFO(table);
    CHECK(count_rows(db, table) == 0);  // throws "no such table" if missing
  }
  // Migrating again is a no-op.
  CHECK(migrate(db) == latest_schema_version());
  CHECK(db.user_version() == latest_schema_version());
}

TEST_CASE("db: migrating from every earlier version keeps the data and ends at the same schema",
          "[db][migrations]") {
  TempDir dir;
  std::vector<std::string> fresh_schema;
  {
    Database fresh(dir.file("fresh.db"));
    migrate(fresh);
    fresh_schema = schema_of(fresh);
  }

  for (int k = 0; k < latest_schema_version(); ++k) {
    DYNAMIC_SECTION("from version " << k) {
      const std::string path = dir.file("from-" + std::to_string(k) + ".db");
      {
        // A database as the release with only the first k migrations left it, with
        // data in every table that existed then.
        Database old(path);
        migrate_to(old, k);
        REQUIRE(old.user_version() == k);
        if (k >= 1) {
          old.exec(
              "INSERT INTO datasets (name, format, raw, profile_json, metadata_json, created_at) "
              "VALUES ('old field data', 'csv', x'6162', '{\"depth_m\":[0.05]}', '{}', "
              "'2025-01-01T00:00:00.000Z')");
          old.exec(
              "INSERT INTO runs (type, status, dataset_id, config_json, code_version, created_at, "
              "progress) VALUES ('calibration', 'running', 1, '{\"budget\":40}', '0.0.9', "
              "'2025-01-01T00:00:01.000Z', 0.25)");
        }
        if (k >= 2) {
          old.exec(
              "INSERT INTO calibration_iterations (run_id, eval_index, parameters_json, objective, "
              "created_at) VALUES (1, 0, '{\"kn\":1}', 3.5, '2025-01-01T00:00:02.000Z')");
        }
        if (k >= 3) {
          old.exec(
              "INSERT INTO artefacts (run_id, name, media_type, bytes, size_bytes, created_at) "
              "VALUES (1, 'profile.csv', 'text/csv', x'31', 1, '2025-01-01T00:00:03.000Z')");
        }
      }

      RunStore store(path);  // migrates on open
      CHECK(store.schema_version() == latest_schema_version());
      {
        Database check(path);
        CHECK(schema_of(check) == fresh_schema);
      }
      if (k >= 1) {
        const auto dataset = store.get_dataset(1);
        REQUIRE(dataset);
        CHECK(dataset->name == "old field data");
        CHECK(dataset->raw == Blob{'a', 'b'});
        const auto run = store.get_run(1);
        REQUIRE(run);
        CHECK(run->type == RunType::calibration);
        CHECK(run->status == RunStatus::running);
        CHECK(run->config.at("budget") == 40);
        CHECK(run->progress == Approx(0.25));
      }
      if (k >= 2) {
        const auto its = store.list_iterations(1);
        REQUIRE(its.size() == 1);
        CHECK(its[0].objective == 3.5);
      }
      if (k >= 3) CHECK(store.list_artefacts(1).size() == 1);
      // The tables added by later migrations work on the upgraded file.
      if (k >= 1) {
        CHECK_NOTHROW(store.add_iteration(make_iteration(1, 5, 1.0)));
        CHECK_NOTHROW(store.add_artefact_bytes(1, "log.txt", "text/plain", Blob{'x'}));
      }
      store.put_sample({"key-" + std::to_string(k), "/tmp/s.bin", json::object(), 100, 0.4, ""});
      CHECK(store.get_sample("key-" + std::to_string(k)));
    }
  }
}

TEST_CASE("db: a database newer than the code is refused", "[db][migrations]") {
  TempDir dir;
  const std::string path = dir.file("future.db");
  const int future = latest_schema_version() + 1;
  {
    Database db(path);
    migrate(db);
    db.exec("PRAGMA user_version = " + std::to_string(future));
  }
  try {
    RunStore store(path);
    FAIL("a newer database was opened");
  } catch (const SchemaTooNewError& e) {
    CHECK(e.found_version() == future);
    CHECK(e.supported_version() == latest_schema_version());
    CHECK_THAT(e.what(), Contains("newer") && Contains(std::to_string(future)));
  }
  Database db(path);
  CHECK(db.user_version() == future);  // left untouched
}

TEST_CASE("db: a failing migration leaves the database at the previous version", "[db][migrations]") {
  TempDir dir;
  Database db(dir.file("broken.db"));
  const std::vector<Migration> list = {
      {1, "first", "CREATE TABLE a (x INTEGER);"},
      // The first statement succeeds, the second fails: both must be undone.
      {2, "second", "CREATE TABLE b (y INTEGER); INSERT INTO no_such_table VALUES (1);"},
  };
  CHECK_THROWS_WITH(migrate_to(db, 2, list), Contains("migration 2") && Contains("no_such_table"));
  CHECK(db.user_version() == 1);
  CHECK(count_rows(db, "a") == 0);
  CHECK_THROWS_AS(count_rows(db, "b"), DbError);

  const std::vector<Migration> misnumbered = {{1, "one", "SELECT 1;"}, {3, "three", "SELECT 1;"}};
  CHECK_THROWS_AS(migrate_to(db, 2, misnumbered), std::invalid_argument);
}

// ---------------------------------------------------------------------------- datasets

TEST_CASE("db: datasets are stored with their raw upload and parsed profile", "[db]") {
  RunStore store(":memory:");
  const DatasetRecord a = store.add_dataset(make_dataset("plot A"));
  NewDataset second = make_dataset("plot B");
  second.format = "eijkelkamp";
  second.raw = Blob{0x00, 0x0d, 0x0a, 0xff};
  const DatasetRecord b = store.add_dataset(second);
  CHECK(b.id > a.id);
  CHECK(is_iso8601_utc(a.created_at));

  const auto got = store.get_dataset(b.id);
  REQUIRE(got);
  CHECK(got->name == "plot B");
  CHECK(got->format == "eijkelkamp");
  CHECK(got->raw == second.raw);
  CHECK(got->raw_size_bytes == 4);
  CHECK(got->profile == second.profile);
  CHECK(got->metadata.at("site") == "test");
  CHECK_FALSE(store.get_dataset(999));

  const auto page = store.list_datasets();
  CHECK(page.total == 2);
  REQUIRE(page.items.size() == 2);
  CHECK(page.items[0].id == b.id);   // newest first
  CHECK(page.items[0].raw.empty());  // listings leave the bytes out
  CHECK(page.items[0].raw_size_bytes == 4);

  NewDataset bad = make_dataset("x");
  bad.format = "xlsx";
  CHECK_THROWS_AS(store.add_dataset(bad), std::invalid_argument);
  bad = make_dataset("");
  CHECK_THROWS_AS(store.add_dataset(bad), std::invalid_argument);
}

TEST_CASE("db: a dataset used by runs cannot be deleted", "[db]") {
  RunStore store(":memory:");
  const auto dataset = store.add_dataset(make_dataset("plot A"));
  const auto run = store.create_run(make_run(RunType::calibration, dataset.id));
  CHECK(run.dataset_id == dataset.id);
  CHECK_THROWS_AS(store.create_run(make_run(RunType::calibration, 12345)), NotFoundError);

  CHECK_THROWS_AS(store.delete_dataset(dataset.id), ConflictError);
  REQUIRE(store.delete_run(run.id));
  CHECK(store.delete_dataset(dataset.id));
  CHECK_FALSE(store.delete_dataset(dataset.id));
}

// -------------------------------------------------------------------------------- runs

TEST_CASE("db: a run goes through its lifecycle", "[db][runs]") {
  RunStore store(":memory:");
  const RunRecord created = store.create_run(make_run(RunType::penetration));
  CHECK(created.status == RunStatus::queued);
  CHECK(created.progress == 0.0);
  CHECK(created.config.at("seed") == 7);
  CHECK(created.code_version == "0.1.0-test");
  CHECK(is_iso8601_utc(created.created_at));
  CHECK_FALSE(created.started_at);
  CHECK(created.result.is_null());

  CHECK_THROWS_AS(store.update_progress(created.id, 0.5), ConflictError);  // not running yet

  const auto claimed = store.claim_next_queued();
  REQUIRE(claimed);
  CHECK(claimed->id == created.id);
  CHECK(claimed->status == RunStatus::running);
  REQUIRE(claimed->started_at);
  CHECK(is_iso8601_utc(*claimed->started_at));
  CHECK_FALSE(store.claim_next_queued());  // queue now empty

  const RunRecord halfway = store.update_progress(created.id, 0.5, std::string("depth 0.075 m"));
  CHECK(halfway.progress == 0.5);
  CHECK(halfway.message == "depth 0.075 m");
  CHECK_THROWS_AS(store.update_progress(created.id, 1.5), std::invalid_argument);
  CHECK_THROWS_AS(store.update_progress(created.id, std::nan("")), std::invalid_argument);

  const RunRecord done = store.complete_run(created.id, {{"eq9_percent", 14.74}}, std::string("done"));
  CHECK(done.status == RunStatus::succeeded);
  CHECK(done.progress == 1.0);
  CHECK(done.result.at("eq9_percent") == 14.74);
  CHECK(done.message == "done");
  REQUIRE(done.finished_at);
  CHECK(*done.finished_at >= *claimed->started_at);

  // A result is final.
  CHECK_THROWS_AS(store.update_status(created.id, RunStatus::running), ConflictError);
  CHECK_THROWS_AS(store.requeue(created.id), ConflictError);
  CHECK_THROWS_AS(store.update_status(9999, RunStatus::running), NotFoundError);
  CHECK_FALSE(store.get_run(9999));

  const RunRecord failing = store.create_run(make_run(RunType::shear));
  store.update_status(failing.id, RunStatus::running);
  const RunRecord failed = store.fail_run(failing.id, {{"what", "solver diverged"}});
  CHECK(failed.status == RunStatus::failed);
  CHECK(failed.error.at("what") == "solver diverged");
  const RunRecord retried = store.requeue(failing.id);
  CHECK(retried.status == RunStatus::queued);
  CHECK(retried.error.is_null());
  CHECK_FALSE(retried.finished_at);
}

TEST_CASE("db: the write count grows with every write and not with reads", "[db][runs]") {
  // The service's list snapshots are valid only while this count stands still.
  RunStore store(":memory:");
  const std::int64_t w0 = store.write_count();
  const RunRecord run = store.create_run(make_run(RunType::penetration));
  const std::int64_t w1 = store.write_count();
  CHECK(w1 > w0);
  store.get_run(run.id);
  store.list_runs(RunFilter{});
  CHECK(store.write_count() == w1);  // reads leave it
  store.claim_next_queued();
  const std::int64_t w2 = store.write_count();
  CHECK(w2 > w1);
  store.update_status(run.id, RunStatus::cancelled);
  CHECK(store.write_count() > w2);  // the final status write of a worker
  // A refused write changes nothing.
  const std::int64_t w3 = store.write_count();
  CHECK_THROWS_AS(store.update_status(run.id, RunStatus::running), ConflictError);
  CHECK(store.write_count() == w3);
}

TEST_CASE("db: status transitions follow the job state machine", "[db][runs]") {
  using S = RunStatus;
  CHECK(is_allowed_transition(S::queued, S::running));
  CHECK(is_allowed_transition(S::queued, S::cancelled));
  CHECK(is_allowed_transition(S::running, S::interrupted));
  CHECK(is_allowed_transition(S::interrupted, S::queued));
  CHECK(is_allowed_transition(S::cancelled, S::queued));
  CHECK_FALSE(is_allowed_transition(S::queued, S::succeeded));
  CHECK_FALSE(is_allowed_transition(S::cancelled, S::succeeded));  // late worker after a cancel
  CHECK_FALSE(is_allowed_transition(S::succeeded, S::queued));
  CHECK_FALSE(is_allowed_transition(S::running, S::running));

  for (const S s : {S::queued, S::running, S::succeeded, S::failed, S::cancelled, S::interrupted}) {
    CHECK(run_status_from_string(to_string(s)) == s);
  }
  for (const RunType t : {RunType::settle, RunType::penetration, RunType::shear, RunType::sweep,
                          RunType::calibration, RunType::diagnosis}) {
    CHECK(run_type_from_string(to_string(t)) == t);
  }
  CHECK_THROWS_WITH(run_status_from_string("done"), Contains("queued"));
  CHECK_THROWS_AS(run_type_from_string("Calibration"), std::invalid_argument);
}

TEST_CASE("db: runs are listed newest first with filters, pages and a total", "[db][runs]") {
  RunStore store(":memory:");
  // ids 1..8: alternating types; 1, 2, 5 end up succeeded; 3 failed; the rest queued.
  std::vector<std::int64_t> ids;
  for (int i = 0; i < 8; ++i) {
    ids.push_back(store.create_run(make_run(i % 2 == 0 ? RunType::calibration : RunType::penetration)).id);
  }
  for (const std::int64_t id : {ids[0], ids[1], ids[4]}) {
    store.update_status(id, RunStatus::running);
    store.complete_run(id, json::object());
  }
  store.update_status(ids[2], RunStatus::running);
  store.fail_run(ids[2], {{"what", "x"}});

  const auto all = store.list_runs();
  CHECK(all.total == 8);
  REQUIRE(all.items.size() == 8);
  for (std::size_t i = 0; i + 1 < all.items.size(); ++i) CHECK(all.items[i].id > all.items[i + 1].id);

  RunFilter f;
  f.status = RunStatus::succeeded;
  auto page = store.list_runs(f);
  CHECK(page.total == 3);
  REQUIRE(page.items.size() == 3);
  CHECK(page.items[0].id == ids[4]);
  CHECK(page.items[2].id == ids[0]);

  f.type = RunType::calibration;  // succeeded and calibration: ids[0], ids[4]
  page = store.list_runs(f);
  CHECK(page.total == 2);
  REQUIRE(page.items.size() == 2);
  CHECK(page.items[0].id == ids[4]);
  CHECK(page.items[1].id == ids[0]);

  RunFilter by_type;
  by_type.type = RunType::penetration;  // ids 2, 4, 6, 8 (1-based)
  by_type.limit = 3;
  page = store.list_runs(by_type);
  CHECK(page.total == 4);
  REQUIRE(page.items.size() == 3);
  CHECK(page.items[0].id == ids[7]);
  CHECK(page.items[2].id == ids[3]);
  by_type.offset = 3;
  page = store.list_runs(by_type);
  CHECK(page.total == 4);
  REQUIRE(page.items.size() == 1);
  CHECK(page.items[0].id == ids[1]);
  by_type.offset = 10;
  page = store.list_runs(by_type);
  CHECK(page.total == 4);
  CHECK(page.items.empty());

  RunFilter bad;
  bad.limit = 0;
  CHECK_THROWS_AS(store.list_runs(bad), std::invalid_argument);
  bad.limit = 10;
  bad.offset = -1;
  CHECK_THROWS_AS(store.list_runs(bad), std::invalid_argument);
}

TEST_CASE("db: runs left running at start-up are marked interrupted and can be requeued", "[db][runs]") {
  RunStore store(":memory:");
  const auto a = store.create_run(make_run(RunType::calibration));
  const auto b = store.create_run(make_run(RunType::sweep));
  const auto c = store.create_run(make_run(RunType::settle));
  const auto d = store.create_run(make_run(RunType::shear));
  store.update_status(a.id, RunStatus::running);
  store.update_status(c.id, RunStatus::running);
  store.update_status(d.id, RunStatus::running);
  store.complete_run(d.id, json::object());
  store.add_iteration(make_iteration(a.id, 0, 2.0));
  store.update_progress(a.id, 0.4);

  const auto interrupted = store.mark_running_as_interrupted();
  CHECK(interrupted == std::vector<std::int64_t>{a.id, c.id});
  const auto ra = store.get_run(a.id);
  CHECK(ra->status == RunStatus::interrupted);
  CHECK(ra->finished_at);
  CHECK_THAT(ra->message, Contains("interrupted"));
  CHECK(store.get_run(b.id)->status == RunStatus::queued);
  CHECK(store.get_run(d.id)->status == RunStatus::succeeded);
  CHECK(store.mark_running_as_interrupted().empty());

  const RunRecord again = store.requeue(a.id);
  CHECK(again.status == RunStatus::queued);
  CHECK(again.progress == 0.0);
  CHECK_FALSE(again.started_at);
  CHECK_FALSE(again.finished_at);
  CHECK(again.config == a.config);
  CHECK(store.count_iterations(a.id) == 1);             // a resumed calibration keeps its evaluations
  CHECK_THROWS_AS(store.requeue(b.id), ConflictError);  // already queued

  // FIFO: b was queued before a was requeued, but a has the lower id.
  CHECK(store.claim_next_queued()->id == a.id);
  CHECK(store.claim_next_queued()->id == b.id);
}

TEST_CASE("db: deleting a run cascades to its iterations and artefacts", "[db][runs]") {
  TempDir dir;
  const std::string path = dir.file("cascade.db");
  RunStore store(path);
  const auto keep = store.create_run(make_run(RunType::calibration));
  const auto doomed = store.create_run(make_run(RunType::calibration));
  for (int i = 0; i < 3; ++i) {
    store.add_iteration(make_iteration(doomed.id, i, 1.0 + i));
    store.add_iteration(make_iteration(keep.id, i, 1.0 + i));
  }
  store.add_artefact_bytes(doomed.id, "profile.csv", "text/csv", Blob{'1', '\n'});
  store.add_artefact_file(doomed.id, "particles.vtu", "application/xml", dir.file("particles.vtu"), 1234);
  store.add_artefact_bytes(keep.id, "profile.csv", "text/csv", Blob{'2'});

  store.update_status(doomed.id, RunStatus::running);
  CHECK_THROWS_AS(store.delete_run(doomed.id), ConflictError);
  store.update_status(doomed.id, RunStatus::cancelled);

  const auto deleted = store.delete_run(doomed.id);
  REQUIRE(deleted);
  CHECK(deleted->artefact_files == std::vector<std::string>{dir.file("particles.vtu")});
  CHECK_FALSE(store.get_run(doomed.id));
  CHECK(store.list_iterations(doomed.id).empty());
  CHECK(store.list_artefacts(doomed.id).empty());
  CHECK_FALSE(store.delete_run(doomed.id));

  // Checked in the tables themselves, through a second connection.
  Database db(path);
  CHECK(count_rows(db, "calibration_iterations") == 3);
  CHECK(count_rows(db, "artefacts") == 1);
  CHECK(store.list_iterations(keep.id).size() == 3);
}

// -------------------------------------------------------------------------- iterations

TEST_CASE("db: calibration iterations are unique per run and evaluation", "[db][iterations]") {
  RunStore store(":memory:");
  const auto run = store.create_run(make_run(RunType::calibration));
  const auto other = store.create_run(make_run(RunType::calibration));

  const IterationRecord first = store.add_iteration(make_iteration(run.id, 0, 4.0));
  CHECK(first.parameters.at("kn_n_per_m") == 1e5);
  CHECK(is_iso8601_utc(first.created_at));
  store.add_iteration(make_iteration(run.id, 1, std::numeric_limits<double>::quiet_NaN()));
  store.add_iteration(make_iteration(run.id, 2, 1.5));
  store.add_iteration(make_iteration(run.id, 3, 1.5));

  CHECK_THROWS_AS(store.add_iteration(make_iteration(run.id, 2, 9.0)), ConflictError);
  CHECK_NOTHROW(store.add_iteration(make_iteration(other.id, 2, 9.0)));  // same index, other run
  CHECK_THROWS_AS(store.add_iteration(make_iteration(12345, 0, 1.0)), NotFoundError);
  CHECK_THROWS_AS(store.add_iteration(make_iteration(run.id, -1, 1.0)), std::invalid_argument);

  const auto list = store.list_iterations(run.id);
  REQUIRE(list.size() == 4);
  CHECK(list[0].eval_index == 0);
  CHECK(std::isnan(list[1].objective));  // a failed evaluation stays recognisable
  CHECK(list[2].simulated_profile.at("ci_mpa").at(0) == 1.1);
  CHECK(store.list_iterations(run.id, 2).size() == 2);
  CHECK(store.count_iterations(run.id) == 4);

  const auto best = store.best_iteration(run.id);
  REQUIRE(best);
  CHECK(best->eval_index == 2);  // lowest objective, first on ties, NaN ignored
  CHECK_FALSE(store.best_iteration(store.create_run(make_run(RunType::calibration)).id));
}

// --------------------------------------------------------------------------- artefacts

TEST_CASE("db: artefacts are kept as bytes or as file references", "[db][artefacts]") {
  RunStore store(":memory:");
  const auto run = store.create_run(make_run(RunType::penetration));
  const Blob csv{'d', ',', 'c', '\n'};
  const auto in_db = store.add_artefact_bytes(run.id, "profile.csv", "text/csv", csv);
  const auto on_disk = store.add_artefact_file(run.id, "particles.vtk", "application/octet-stream",
                                               "/var/conedem/run-1/particles.vtk", 1 << 20);
  CHECK(in_db.in_database());
  CHECK_FALSE(on_disk.in_database());

  const auto got = store.get_artefact(in_db.id);
  REQUIRE(got);
  REQUIRE(got->bytes);
  CHECK(*got->bytes == csv);
  CHECK(got->size_bytes == 4);
  CHECK(got->media_type == "text/csv");

  const auto by_name = store.get_artefact(run.id, "particles.vtk");
  REQUIRE(by_name);
  CHECK(by_name->file_path == std::optional<std::string>("/var/conedem/run-1/particles.vtk"));
  CHECK(by_name->size_bytes == (1 << 20));
  CHECK_FALSE(by_name->bytes);
  CHECK_FALSE(store.get_artefact(run.id, "missing"));

  const auto list = store.list_artefacts(run.id);
  REQUIRE(list.size() == 2);
  CHECK(list[0].name == "profile.csv");
  CHECK_FALSE(list[0].bytes);  // listings leave the bytes out
  CHECK(list[0].size_bytes == 4);

  CHECK_THROWS_AS(store.add_artefact_bytes(run.id, "profile.csv", "text/csv", csv), ConflictError);
  CHECK_THROWS_AS(store.add_artefact_bytes(999, "x", "text/plain", csv), NotFoundError);
}

// ------------------------------------------------------------------------ sample cache

TEST_CASE("db: the sample cache index is keyed by the inputs hash", "[db][cache]") {
  RunStore store(":memory:");
  CHECK_FALSE(store.get_sample("abc"));
  SampleCacheEntry e{"abc", "/cache/abc.bin", {{"seed", 1}, {"radius_m", {0.001, 0.002}}}, 5000, 0.41, ""};
  store.put_sample(e);
  auto got = store.get_sample("abc");
  REQUIRE(got);
  CHECK(got->path == "/cache/abc.bin");
  CHECK(got->inputs == e.inputs);
  CHECK(got->n_particles == 5000);
  CHECK(got->porosity == 0.41);
  CHECK(is_iso8601_utc(got->created_at));

  e.path = "/cache/abc-v2.bin";
  e.porosity = 0.38;
  store.put_sample(e);  // replaces
  got = store.get_sample("abc");
  CHECK(got->path == "/cache/abc-v2.bin");
  CHECK(got->porosity == 0.38);

  e.porosity = 1.5;
  CHECK_THROWS_AS(store.put_sample(e), std::invalid_argument);
  CHECK(store.remove_sample("abc"));
  CHECK_FALSE(store.remove_sample("abc"));
}

// ---------------------------------------------------------------- durability, threads

TEST_CASE("db: everything survives closing and reopening the file", "[db]") {
  TempDir dir;
  const std::string path = dir.file("reopen.db");
  std::int64_t dataset_id = 0, run_id = 0;
  {
    RunStore store(path);
    dataset_id = store.add_dataset(make_dataset("plot A")).id;
    run_id = store.create_run(make_run(RunType::calibration, dataset_id)).id;
    store.update_status(run_id, RunStatus::running);
    store.add_iteration(make_iteration(run_id, 0, 2.5));
    store.add_artefact_bytes(run_id, "best.json", "application/json", Blob{'{', '}'});
    store.put_sample({"k1", "/cache/k1.bin", json::object(), 3378, 0.36, ""});
  }
  RunStore store(path);
  const auto run = store.get_run(run_id);
  REQUIRE(run);
  CHECK(run->status == RunStatus::running);
  CHECK(run->dataset_id == dataset_id);
  CHECK(store.get_dataset(dataset_id)->name == "plot A");
  CHECK(store.list_iterations(run_id).at(0).objective == 2.5);
  CHECK(store.get_artefact(run_id, "best.json")->bytes == std::optional<Blob>(Blob{'{', '}'}));
  CHECK(store.get_sample("k1")->n_particles == 3378);
  CHECK(store.mark_running_as_interrupted() == std::vector<std::int64_t>{run_id});
}

TEST_CASE("db: one store is safe to share between threads", "[db][threads]") {
  TempDir dir;
  RunStore store(dir.file("threads.db"));
  constexpr int kThreads = 4, kRunsEach = 25;
  std::vector<std::thread> threads;
  std::vector<std::vector<std::int64_t>> created(kThreads);
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kRunsEach; ++i) {
        const auto run = store.create_run(make_run(RunType::penetration));
        store.update_status(run.id, RunStatus::running);
        store.update_progress(run.id, 0.5);
        store.add_iteration(make_iteration(run.id, 0, 1.0));
        created[static_cast<std::size_t>(t)].push_back(run.id);
      }
    });
  }
  for (auto& th : threads) th.join();

  std::set<std::int64_t> ids;
  for (const auto& v : created) ids.insert(v.begin(), v.end());
  CHECK(ids.size() == kThreads * kRunsEach);
  RunFilter f;
  f.status = RunStatus::running;
  CHECK(store.list_runs(f).total == kThreads * kRunsEach);
}

TEST_CASE("db: two stores on one file claim each queued run once", "[db][threads]") {
  TempDir dir;
  const std::string path = dir.file("shared.db");
  RunStore a(path), b(path);
  constexpr int kRuns = 40;
  for (int i = 0; i < kRuns; ++i) a.create_run(make_run(RunType::settle));

  std::vector<std::int64_t> claimed_a, claimed_b;
  std::thread ta([&] {
    while (auto r = a.claim_next_queued()) claimed_a.push_back(r->id);
  });
  std::thread tb([&] {
    while (auto r = b.claim_next_queued()) claimed_b.push_back(r->id);
  });
  ta.join();
  tb.join();

  std::set<std::int64_t> all(claimed_a.begin(), claimed_a.end());
  all.insert(claimed_b.begin(), claimed_b.end());
  CHECK(claimed_a.size() + claimed_b.size() == kRuns);
  CHECK(all.size() == kRuns);  // no run handed out twice
}
