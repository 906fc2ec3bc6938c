#include "db/migrations.hpp"

namespace conedem {

namespace {

// Enumerations are spelled out in CHECK constraints so that a bad value from any
// writer (including the sqlite3 shell) is rejected by the database itself. JSON columns
// are TEXT checked with json_valid for the same reason.
const char* const kV1Core = R"sql(
CREATE TABLE datasets (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    name          TEXT    NOT NULL CHECK (length(name) > 0),
    format        TEXT    NOT NULL CHECK (format IN ('csv', 'json', 'eijkelkamp')),
    raw           BLOB    NOT NULL,
    profile_json  TEXT    NOT NULL CHECK (json_valid(profile_json)),
    metadata_json TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(metadata_json)),
    created_at    TEXT    NOT NULL
);

CREATE TABLE runs (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    type         TEXT    NOT NULL
                 CHECK (type IN ('settle', 'penetration', 'shear', 'sweep', 'calibration', 'diagnosis')),
    status       TEXT    NOT NULL DEFAULT 'queued'
                 CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled', 'interrupted')),
    -- RESTRICT: a dataset that produced runs is their provenance and must not vanish.
    dataset_id   INTEGER REFERENCES datasets (id) ON DELETE RESTRICT,
    config_json  TEXT    NOT NULL CHECK (json_valid(config_json)),
    code_version TEXT    NOT NULL,
    created_at   TEXT    NOT NULL,
    started_at   TEXT,
    finished_at  TEXT,
    progress     REAL    NOT NULL DEFAULT 0 CHECK (progress >= 0 AND progress <= 1),
    message      TEXT    NOT NULL DEFAULT '',
    result_json  TEXT    CHECK (result_json IS NULL OR json_valid(result_json)),
    error_json   TEXT    CHECK (error_json IS NULL OR json_valid(error_json))
);

-- Listing filters by status and/or type and pages newest first (id DESC).
CREATE INDEX runs_status_id ON runs (status, id);
CREATE INDEX runs_type_id ON runs (type, id);
CREATE INDEX runs_dataset ON runs (dataset_id);
)sql";

const char* const kV2Iterations = R"sql(
CREATE TABLE calibration_iterations (
    id                     INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id                 INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    eval_index             INTEGER NOT NULL CHECK (eval_index >= 0),
    parameters_json        TEXT    NOT NULL CHECK (json_valid(parameters_json)),
    -- NULL when the evaluation produced no finite objective (SQLite stores NaN as NULL).
    objective              REAL,
    metrics_json           TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(metrics_json)),
    simulated_profile_json TEXT    NOT NULL DEFAULT 'null' CHECK (json_valid(simulated_profile_json)),
    created_at             TEXT    NOT NULL,
    -- A resumed calibration must never record the same evaluation twice.
    UNIQUE (run_id, eval_index)
);
)sql";

const char* const kV3Artefacts = R"sql(
CREATE TABLE artefacts (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id     INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    name       TEXT    NOT NULL CHECK (length(name) > 0),
    media_type TEXT    NOT NULL,
    -- Small artefacts live in the database, large ones (VTK dumps) in files next to it.
    bytes      BLOB,
    file_path  TEXT,
    size_bytes INTEGER NOT NULL CHECK (size_bytes >= 0),
    created_at TEXT    NOT NULL,
    CHECK ((bytes IS NULL) <> (file_path IS NULL)),
    UNIQUE (run_id, name)
);
)sql";

const char* const kV4SampleCache = R"sql(
CREATE TABLE sample_cache (
    key         TEXT    PRIMARY KEY,
    path        TEXT    NOT NULL,
    inputs_json TEXT    NOT NULL CHECK (json_valid(inputs_json)),
    n_particles INTEGER NOT NULL CHECK (n_particles >= 0),
    porosity    REAL    NOT NULL CHECK (porosity >= 0 AND porosity <= 1),
    created_at  TEXT    NOT NULL
) WITHOUT ROWID;
)sql";

void check_numbering(const std::vector<Migration>& migrations) {
  for (std::size_t i = 0; i < migrations.size(); ++i) {
    if (migrations[i].version != static_cast<int>(i + 1)) {
      throw std::invalid_argument("migration list must be numbered 1..n in order; entry " +
                                  std::to_string(i) + " has version " +
                                  std::to_string(migrations[i].version));
    }
  }
}

}  // namespace

SchemaTooNewError::SchemaTooNewError(int found, int supported)
    : DbError("database schema version " + std::to_string(found) +
              " is newer than this ConeDEM supports (version " + std::to_string(supported) +
              "); it was written by a newer release - upgrade ConeDEM or use another database file"),
      found_(found),
      supported_(supported) {}

const std::vector<Migration>& schema_migrations() {
  static const std::vector<Migration> list = {
      {1, "datasets and runs", kV1Core},
      {2, "calibration iterations", kV2Iterations},
      {3, "run artefacts", kV3Artefacts},
      {4, "settled-sample cache index", kV4SampleCache},
  };
  return list;
}

int latest_schema_version() {
  return static_cast<int>(schema_migrations().size());
}

int migrate(Database& db) {
  return migrate_to(db, latest_schema_version());
}

int migrate_to(Database& db, int target_version, const std::vector<Migration>& migrations) {
  check_numbering(migrations);
  const int known = static_cast<int>(migrations.size());
  if (target_version < 0 || target_version > known) {
    throw std::invalid_argument("target schema version " + std::to_string(target_version) + " outside 0.." +
                                std::to_string(known));
  }
  const int found = db.user_version();
  if (found > known) throw SchemaTooNewError(found, known);
  if (found > target_version) {
    throw std::invalid_argument("database is at schema version " + std::to_string(found) +
                                ", past the requested " + std::to_string(target_version) +
                                "; migrations only go forward");
  }

  for (int version = found + 1; version <= target_version; ++version) {
    const Migration& migration = migrations[static_cast<std::size_t>(version - 1)];
    Transaction tx(db);
    // Another process may have migrated while we waited for the write lock.
    if (db.user_version() >= version) continue;
    try {
      db.exec(migration.sql);
    } catch (const DbError& e) {
      throw DbError(
          "migration " + std::to_string(version) + " (" + migration.description + ") failed: " + e.message(),
          e.sql(), e.extended_code());
    }
    // PRAGMA takes no bound parameters; the value is a small integer from this
    // program, never outside input. user_version lives in the file header, which is
    // part of the transaction, so it commits or rolls back with the schema change.
    db.exec("PRAGMA user_version = " + std::to_string(version));
    tx.commit();
  }
  return found;
}

}  // namespace conedem
