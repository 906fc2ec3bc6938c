#pragma once
// Thin RAII layer over the SQLite C API. Only db/ includes this header: it is the one
// place that speaks SQL. Values always travel through bound parameters, never through
// SQL text, so no user input can change a statement's meaning.

#include <chrono>
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

struct sqlite3;
struct sqlite3_stmt;

namespace conedem {

using Blob = std::vector<std::uint8_t>;

// Any failure reported by SQLite. what() carries SQLite's message and the SQL text, so a
// log line alone says which statement failed and why.
class DbError : public std::runtime_error {
 public:
  DbError(const std::string& message, std::string sql = {}, int extended_code = 0);

  // The message without the SQL text and code that what() appends.
  const std::string& message() const noexcept { return message_; }
  const std::string& sql() const noexcept { return sql_; }
  // SQLite's extended result code (SQLITE_CONSTRAINT_UNIQUE, ...); 0 when the error
  // did not come from SQLite itself.
  int extended_code() const noexcept { return extended_code_; }
  // Primary result code (extended code with the sub-code bits stripped).
  int primary_code() const noexcept { return extended_code_ & 0xff; }

 private:
  std::string message_;
  std::string sql_;
  int extended_code_;
};

class Statement;

// One connection. Opening a file switches it to WAL (readers never block the writer,
// which matters when the server and a CLI share one store), turns foreign keys on (SQLite
// leaves them off by default, per connection) and sets a busy timeout so concurrent
// writers wait instead of failing at once.
//
// A Database is not safe to use from two threads at once; callers serialise (RunStore
// holds a mutex).
class Database {
 public:
  static constexpr std::chrono::milliseconds kDefaultBusyTimeout{5000};

  // path: a file name (created if absent) or ":memory:" for a private in-memory database.
  explicit Database(const std::string& path, std::chrono::milliseconds busy_timeout = kDefaultBusyTimeout);
  ~Database();

  Database(Database&& other) noexcept;
  Database& operator=(Database&& other) noexcept;
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  // Runs one or more statements that take no parameters (schema scripts, pragmas).
  // Never pass text that contains values from outside the program.
  void exec(const std::string& sql);

  Statement prepare(const std::string& sql);

  std::int64_t last_insert_rowid() const;
  // Rows changed by the most recent INSERT, UPDATE or DELETE.
  int changes() const;
  // Rows changed by every INSERT, UPDATE and DELETE on this connection since it opened: grows
  // with each write, so a reader can tell whether anything was written since it last looked.
  std::int64_t total_changes() const;
  // True while no explicit transaction is open.
  bool autocommit() const;

  const std::string& path() const noexcept { return path_; }
  bool in_memory() const noexcept;

  // Pragmas the rest of db/ and the tests need to read.
  std::string journal_mode();
  bool foreign_keys_enabled();
  int user_version();

  sqlite3* handle() const noexcept { return db_; }

 private:
  void close() noexcept;

  sqlite3* db_ = nullptr;
  std::string path_;
};

// A prepared statement. Bind parameters by 1-based index, step() through rows, read
// columns by 0-based index (SQLite's own conventions, kept so the SQL docs apply).
class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql);
  ~Statement();

  Statement(Statement&& other) noexcept;
  Statement& operator=(Statement&& other) noexcept;
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  // Every integral type (int, std::size_t, bool, ...) binds as a 64-bit integer; a
  // template avoids ambiguous overloads between int, long and double.
  template <typename Int, std::enable_if_t<std::is_integral_v<Int>, int> = 0>
  Statement& bind(int index, Int value) {
    return bind_int64(index, static_cast<std::int64_t>(value));
  }
  // NaN is stored as NULL by SQLite; callers that care map it themselves.
  Statement& bind(int index, double value);
  Statement& bind(int index, std::string_view text);
  Statement& bind(int index, const char* text);  // else a literal would bind as bool
  Statement& bind(int index, const std::string& text) { return bind(index, std::string_view(text)); }
  Statement& bind(int index, const Blob& bytes);
  Statement& bind(int index, std::nullptr_t) { return bind_null(index); }
  template <typename T>
  Statement& bind(int index, const std::optional<T>& value) {
    return value ? bind(index, *value) : bind_null(index);
  }

  Statement& bind_int64(int index, std::int64_t value);
  Statement& bind_blob(int index, const void* data, std::size_t size);
  Statement& bind_null(int index);

  // Binds the arguments to parameters 1, 2, ... in order.
  template <typename... Args>
  Statement& bind_all(const Args&... args) {
    int index = 0;
    (bind(++index, args), ...);
    return *this;
  }

  // Advances one row: true when a row is available, false when the statement is done.
  bool step();
  // Steps to completion, for statements that return no rows.
  void run();
  // Makes the statement ready to run again and clears its bindings.
  void reset();

  int column_count() const;
  std::string column_name(int index) const;
  bool column_is_null(int index) const;
  std::int64_t column_int64(int index) const;
  double column_double(int index) const;
  std::string column_text(int index) const;
  Blob column_blob(int index) const;
  std::optional<std::int64_t> column_optional_int64(int index) const;
  std::optional<double> column_optional_double(int index) const;
  std::optional<std::string> column_optional_text(int index) const;

  std::string sql() const;

 private:
  [[noreturn]] void fail(int code) const;
  void check_bind(int code, int index) const;

  sqlite3_stmt* stmt_ = nullptr;
};

// A transaction, committed by commit() and rolled back by the destructor otherwise, so
// every early return or exception leaves the database untouched.
//
// Immediate (the default) takes the write lock at BEGIN, so a read-then-write sequence
// cannot fail half-way with SQLITE_BUSY when another connection writes in between.
// Deferred suits read-only work that needs one consistent snapshot (a page and its
// total count) without blocking writers.
class Transaction {
 public:
  enum class Mode { immediate, deferred };

  explicit Transaction(Database& db, Mode mode = Mode::immediate);
  ~Transaction();

  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;

  void commit();

 private:
  Database& db_;
  bool done_ = false;
};

}  // namespace conedem
