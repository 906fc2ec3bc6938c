#include "db/sqlite.hpp"

#include <sqlite3.h>

#include <algorithm>
#include <limits>
#include <utility>

namespace conedem {

namespace {

std::string describe(const std::string& message, const std::string& sql, int code) {
  std::string text = message;
  if (code != 0) text += " [sqlite code " + std::to_string(code) + "]";
  if (!sql.empty()) text += " in SQL: " + sql;
  return text;
}

[[noreturn]] void throw_from(sqlite3* db, int code, const std::string& sql) {
  // sqlite3_errmsg describes the most recent failure on the connection; fall back to
  // the generic text for the code when there is no connection (failed open).
  const int extended = db ? sqlite3_extended_errcode(db) : code;
  const char* message = db ? sqlite3_errmsg(db) : sqlite3_errstr(code);
  throw DbError(message ? message : sqlite3_errstr(code), sql, extended);
}

}  // namespace

DbError::DbError(const std::string& message, std::string sql, int extended_code)
    : std::runtime_error(describe(message, sql, extended_code)),
      message_(message),
      sql_(std::move(sql)),
      extended_code_(extended_code) {}

// ---------------------------------------------------------------------------------------
// Database

Database::Database(const std::string& path, std::chrono::milliseconds busy_timeout) : path_(path) {
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE;
  const int rc = sqlite3_open_v2(path.c_str(), &db_, flags, nullptr);
  if (rc != SQLITE_OK) {
    // sqlite3_open_v2 hands back a handle even on failure; it must still be closed.
    std::string message = db_ ? sqlite3_errmsg(db_) : sqlite3_errstr(rc);
    close();
    throw DbError("cannot open '" + path + "': " + message, {}, rc);
  }
  sqlite3_extended_result_codes(db_, 1);
  try {
    const auto timeout_ms =
        std::min<std::chrono::milliseconds::rep>(busy_timeout.count(), std::numeric_limits<int>::max());
    sqlite3_busy_timeout(db_, static_cast<int>(timeout_ms));
    exec("PRAGMA foreign_keys = ON");
    if (!foreign_keys_enabled()) {
      // Only happens with a library built with SQLITE_OMIT_FOREIGN_KEY; cascades and
      // the referential checks would silently do nothing.
      throw DbError("foreign key support is not available in this SQLite build");
    }
    if (!in_memory()) {
      const std::string mode = [&] {
        Statement st = prepare("PRAGMA journal_mode = WAL");
        st.step();
        return st.column_text(0);
      }();
      if (mode != "wal") {
        throw DbError("cannot switch '" + path + "' to WAL journal mode (got '" + mode + "')");
      }
      // NORMAL is the documented safe choice with WAL: the database cannot be
      // corrupted; only the last commits may be lost on power failure.
      exec("PRAGMA synchronous = NORMAL");
    }
  } catch (...) {
    close();
    throw;
  }
}

Database::~Database() {
  close();
}

Database::Database(Database&& other) noexcept
    : db_(std::exchange(other.db_, nullptr)), path_(std::move(other.path_)) {}

Database& Database::operator=(Database&& other) noexcept {
  if (this != &other) {
    close();
    db_ = std::exchange(other.db_, nullptr);
    path_ = std::move(other.path_);
  }
  return *this;
}

void Database::close() noexcept {
  if (db_) {
    // close_v2 defers the close until outstanding statements are finalised, so a
    // statement outliving its database cannot crash.
    sqlite3_close_v2(db_);
    db_ = nullptr;
  }
}

void Database::exec(const std::string& sql) {
  char* error = nullptr;
  const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error);
  if (rc != SQLITE_OK) {
    std::string message = error ? error : sqlite3_errstr(rc);
    sqlite3_free(error);
    throw DbError(message, sql, sqlite3_extended_errcode(db_));
  }
}

Statement Database::prepare(const std::string& sql) {
  return Statement(db_, sql);
}

std::int64_t Database::last_insert_rowid() const {
  return sqlite3_last_insert_rowid(db_);
}

int Database::changes() const {
  return sqlite3_changes(db_);
}

std::int64_t Database::total_changes() const {
  return sqlite3_total_changes64(db_);
}

bool Database::autocommit() const {
  return sqlite3_get_autocommit(db_) != 0;
}

bool Database::in_memory() const noexcept {
  // An empty name is a private temporary database, like ":memory:".
  return path_.empty() || path_ == ":memory:";
}

std::string Database::journal_mode() {
  Statement st = prepare("PRAGMA journal_mode");
  st.step();
  return st.column_text(0);
}

bool Database::foreign_keys_enabled() {
  Statement st = prepare("PRAGMA foreign_keys");
  return st.step() && st.column_int64(0) == 1;
}

int Database::user_version() {
  Statement st = prepare("PRAGMA user_version");
  st.step();
  return static_cast<int>(st.column_int64(0));
}

// ---------------------------------------------------------------------------------------
// Statement

Statement::Statement(sqlite3* db, const std::string& sql) {
  const char* tail = nullptr;
  const int rc = sqlite3_prepare_v2(db, sql.c_str(), static_cast<int>(sql.size() + 1), &stmt_, &tail);
  if (rc != SQLITE_OK) throw_from(db, rc, sql);
  if (!stmt_) throw DbError("statement is empty", sql);
  // A second statement in the text would be silently ignored by SQLite.
  for (; tail && *tail; ++tail) {
    if (*tail != ' ' && *tail != '\n' && *tail != '\t' && *tail != '\r' && *tail != ';') {
      sqlite3_finalize(stmt_);
      stmt_ = nullptr;
      throw DbError("prepare() takes exactly one statement; use exec() for scripts", sql);
    }
  }
}

Statement::~Statement() {
  sqlite3_finalize(stmt_);
}

Statement::Statement(Statement&& other) noexcept : stmt_(std::exchange(other.stmt_, nullptr)) {}

Statement& Statement::operator=(Statement&& other) noexcept {
  if (this != &other) {
    sqlite3_finalize(stmt_);
    stmt_ = std::exchange(other.stmt_, nullptr);
  }
  return *this;
}

void Statement::fail(int code) const {
  throw_from(sqlite3_db_handle(stmt_), code, sql());
}

void Statement::check_bind(int code, int index) const {
  if (code == SQLITE_OK) return;
  if (code == SQLITE_RANGE) {
    throw DbError("parameter index " + std::to_string(index) + " out of range", sql(), code);
  }
  fail(code);
}

Statement& Statement::bind_int64(int index, std::int64_t value) {
  check_bind(sqlite3_bind_int64(stmt_, index, value), index);
  return *this;
}

Statement& Statement::bind(int index, double value) {
  check_bind(sqlite3_bind_double(stmt_, index, value), index);
  return *this;
}

Statement& Statement::bind(int index, std::string_view text) {
  // SQLITE_TRANSIENT: SQLite copies the text, so the caller's buffer may go away.
  check_bind(sqlite3_bind_text64(stmt_, index, text.data(), text.size(), SQLITE_TRANSIENT, SQLITE_UTF8),
             index);
  return *this;
}

Statement& Statement::bind(int index, const char* text) {
  return text ? bind(index, std::string_view(text)) : bind_null(index);
}

Statement& Statement::bind(int index, const Blob& bytes) {
  return bind_blob(index, bytes.data(), bytes.size());
}

Statement& Statement::bind_blob(int index, const void* data, std::size_t size) {
  // An empty vector may have a null data(); SQLite would then store NULL, not an empty
  // blob. Point at a static byte instead so empty stays empty.
  static const std::uint8_t empty = 0;
  const void* p = (size == 0 || data == nullptr) ? &empty : data;
  check_bind(sqlite3_bind_blob64(stmt_, index, p, size, SQLITE_TRANSIENT), index);
  return *this;
}

Statement& Statement::bind_null(int index) {
  check_bind(sqlite3_bind_null(stmt_, index), index);
  return *this;
}

bool Statement::step() {
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  fail(rc);
}

void Statement::run() {
  while (step()) {
  }
}

void Statement::reset() {
  // The return value of reset repeats the last step's error, which was already thrown.
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
}

int Statement::column_count() const {
  return sqlite3_column_count(stmt_);
}

std::string Statement::column_name(int index) const {
  const char* name = sqlite3_column_name(stmt_, index);
  return name ? name : std::string();
}

bool Statement::column_is_null(int index) const {
  return sqlite3_column_type(stmt_, index) == SQLITE_NULL;
}

std::int64_t Statement::column_int64(int index) const {
  return sqlite3_column_int64(stmt_, index);
}

double Statement::column_double(int index) const {
  return sqlite3_column_double(stmt_, index);
}

std::string Statement::column_text(int index) const {
  const auto* text = sqlite3_column_text(stmt_, index);
  const int size = sqlite3_column_bytes(stmt_, index);  // after column_text, per SQLite docs
  return text ? std::string(reinterpret_cast<const char*>(text), static_cast<std::size_t>(size))
              : std::string();
}

Blob Statement::column_blob(int index) const {
  const auto* data = static_cast<const std::uint8_t*>(sqlite3_column_blob(stmt_, index));
  const int size = sqlite3_column_bytes(stmt_, index);
  return data ? Blob(data, data + size) : Blob();
}

std::optional<std::int64_t> Statement::column_optional_int64(int index) const {
  if (column_is_null(index)) return std::nullopt;
  return column_int64(index);
}

std::optional<double> Statement::column_optional_double(int index) const {
  if (column_is_null(index)) return std::nullopt;
  return column_double(index);
}

std::optional<std::string> Statement::column_optional_text(int index) const {
  if (column_is_null(index)) return std::nullopt;
  return column_text(index);
}

std::string Statement::sql() const {
  const char* text = stmt_ ? sqlite3_sql(stmt_) : nullptr;
  return text ? text : std::string();
}

// ---------------------------------------------------------------------------------------
// Transaction

Transaction::Transaction(Database& db, Mode mode) : db_(db) {
  db_.exec(mode == Mode::immediate ? "BEGIN IMMEDIATE" : "BEGIN DEFERRED");
}

Transaction::~Transaction() {
  if (done_) return;
  // Some errors (SQLITE_FULL, SQLITE_IOERR, ...) already rolled back on their own;
  // a ROLLBACK then would only fail with "no transaction is active".
  if (db_.autocommit()) return;
  try {
    db_.exec("ROLLBACK");
  } catch (...) {
    // A destructor must not throw, and it may run during unwinding from the very error
    // that broke the connection; the next statement on it will report that error.
  }
}

void Transaction::commit() {
  if (done_) throw DbError("transaction already finished");
  // If COMMIT fails (SQLITE_BUSY) the transaction is still open, and the destructor
  // will roll it back; only mark it done on success.
  db_.exec("COMMIT");
  done_ = true;
}

}  // namespace conedem
