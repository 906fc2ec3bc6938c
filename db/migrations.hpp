#pragma once
// Schema migrations. The schema version is the database's `PRAGMA user_version`; each
// migration k moves it from k-1 to k inside one transaction, so a failure leaves the
// file at the last good version and the next start simply tries again.
//
// Rules for adding a migration: append to the list in migrations.cpp with the next
// number, never edit a migration that has shipped (files in the field are already past
// it), and keep it runnable on data written by every earlier version.

#include <stdexcept>
#include <string>
#include <vector>

#include "db/sqlite.hpp"

namespace conedem {

struct Migration {
  int version;              // the user_version after this migration
  std::string description;  // one line, for logs and error messages
  std::string sql;          // a script of constant statements, no parameters
};

// The database was written by a newer ConeDEM; opening it could corrupt what the newer
// code expects, so it is refused instead.
class SchemaTooNewError : public DbError {
 public:
  SchemaTooNewError(int found, int supported);
  int found_version() const noexcept { return found_; }
  int supported_version() const noexcept { return supported_; }

 private:
  int found_;
  int supported_;
};

// ConeDEM's migrations, versions 1..n in order.
const std::vector<Migration>& schema_migrations();

// The version a fully migrated database has (n).
int latest_schema_version();

// Brings db up to the latest version. Returns the version it found before migrating.
// Throws SchemaTooNewError when the file is newer than this code.
int migrate(Database& db);

// Applies only the migrations with version <= target_version (tests use this to build a
// database as an older release left it). Returns the version found before migrating.
// Throws SchemaTooNewError when the file is already past target_version's list, and
// std::invalid_argument for a target outside 0..list size or a list not numbered 1..n.
int migrate_to(Database& db, int target_version,
               const std::vector<Migration>& migrations = schema_migrations());

}  // namespace conedem
