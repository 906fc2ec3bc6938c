#pragma once
// One description of every scenario field serves two visitors: a reader that validates JSON
// into the structs (rejecting unknown keys, wrong types and out-of-range values by their dotted
// path) and a writer that emits the fully resolved config. Adding a field is one line.
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "solver/types.hpp"

namespace conedem {

using json = nlohmann::json;

struct Bounds {
  double lo = -std::numeric_limits<double>::infinity();
  double hi = std::numeric_limits<double>::infinity();
  bool lo_open = false;
  bool hi_open = false;
  std::vector<std::string> choices;  // for strings
};
inline Bounds positive() { return Bounds{0.0, std::numeric_limits<double>::infinity(), true, false, {}}; }
inline Bounds non_negative() { return Bounds{0.0, std::numeric_limits<double>::infinity(), false, false, {}}; }
inline Bounds in_range(double lo, double hi) { return Bounds{lo, hi, false, false, {}}; }
inline Bounds open_range(double lo, double hi) { return Bounds{lo, hi, true, true, {}}; }
inline Bounds one_of(std::vector<std::string> c) {
  Bounds b;
  b.choices = std::move(c);
  return b;
}
inline Bounds any_value() { return Bounds{}; }

inline std::string join_path(const std::string& base, const std::string& key) {
  return base.empty() ? key : base + "." + key;
}

class SchemaReader {
 public:
  SchemaReader(const json& node, std::string path) : node_(node), path_(std::move(path)) {
    if (!node_.is_object()) throw ConfigError(path_.empty() ? "(root)" : path_, "must be a JSON object");
  }
  static constexpr bool reading = true;

  void field(const char* key, double& value, const Bounds& b) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_number()) throw ConfigError(p, "must be a number");
    const double x = v->get<double>();
    check_number(p, x, b);
    value = x;
  }
  void field(const char* key, int& value, const Bounds& b) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_number_integer()) throw ConfigError(p, "must be an integer");
    const auto x = v->get<long long>();
    check_number(p, static_cast<double>(x), b);
    value = static_cast<int>(x);
  }
  void field(const char* key, long long& value, const Bounds& b) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_number_integer()) throw ConfigError(p, "must be an integer");
    const auto x = v->get<long long>();
    check_number(p, static_cast<double>(x), b);
    value = x;
  }
  void field(const char* key, bool& value, const Bounds& = {}) {
    const json* v = take(key);
    if (!v) return;
    if (!v->is_boolean()) throw ConfigError(join_path(path_, key), "must be true or false");
    value = v->get<bool>();
  }
  void field(const char* key, std::string& value, const Bounds& b) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_string()) throw ConfigError(p, "must be a string");
    std::string s = v->get<std::string>();
    if (!b.choices.empty()) {
      bool ok = false;
      for (const auto& c : b.choices) ok = ok || c == s;
      if (!ok) {
        std::string list;
        for (const auto& c : b.choices) list += (list.empty() ? "" : ", ") + c;
        throw ConfigError(p, "must be one of: " + list + " (got \"" + s + "\")");
      }
    }
    value = std::move(s);
  }
  void field(const char* key, std::vector<double>& value, const Bounds& b) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_array()) throw ConfigError(p, "must be an array of numbers");
    std::vector<double> out;
    for (size_t k = 0; k < v->size(); ++k) {
      const json& e = (*v)[k];
      const std::string pk = p + "[" + std::to_string(k) + "]";
      if (!e.is_number()) throw ConfigError(pk, "must be a number");
      check_number(pk, e.get<double>(), b);
      out.push_back(e.get<double>());
    }
    value = std::move(out);
  }
  // A free-form JSON value (validated by its consumer).
  void raw(const char* key, json& value) {
    const json* v = take(key);
    if (v) value = *v;
  }
  void raw_strings(const char* key, std::vector<std::string>& value, const std::vector<std::string>& allowed) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_array()) throw ConfigError(p, "must be an array of strings");
    std::vector<std::string> out;
    for (size_t k = 0; k < v->size(); ++k) {
      const json& e = (*v)[k];
      const std::string pk = p + "[" + std::to_string(k) + "]";
      if (!e.is_string()) throw ConfigError(pk, "must be a string");
      bool ok = allowed.empty();
      for (const auto& a : allowed) ok = ok || a == e.get<std::string>();
      if (!ok) throw ConfigError(pk, "unknown value \"" + e.get<std::string>() + "\"");
      out.push_back(e.get<std::string>());
    }
    value = std::move(out);
  }
  template <class F>
  void section(const char* key, F&& describe) {
    const json* v = take(key);
    if (!v) {
      // Absent section: every field keeps its default, but nested checks still run.
      static const json empty = json::object();
      SchemaReader sub(empty, join_path(path_, key));
      describe(sub);
      return;
    }
    SchemaReader sub(*v, join_path(path_, key));
    describe(sub);
    sub.finish();
  }
  // A list of objects, each described by `describe(reader, element)`.
  template <class T, class F>
  void list(const char* key, std::vector<T>& items, F&& describe) {
    const json* v = take(key);
    if (!v) return;
    const std::string p = join_path(path_, key);
    if (!v->is_array()) throw ConfigError(p, "must be an array");
    std::vector<T> out;
    for (size_t k = 0; k < v->size(); ++k) {
      T item{};
      SchemaReader sub((*v)[k], p + "[" + std::to_string(k) + "]");
      describe(sub, item);
      sub.finish();
      out.push_back(std::move(item));
    }
    items = std::move(out);
  }
  // Cross-field check with a message naming the field.
  void require(bool ok, const char* key, const std::string& message) const {
    if (!ok) throw ConfigError(join_path(path_, key), message);
  }
  void finish() const {
    for (auto it = node_.begin(); it != node_.end(); ++it) {
      if (!used_.count(it.key())) throw ConfigError(join_path(path_, it.key()), "unknown key");
    }
  }
  const std::string& path() const { return path_; }

 private:
  const json* take(const char* key) {
    used_.insert(key);
    auto it = node_.find(key);
    if (it == node_.end() || it->is_null()) return nullptr;
    return &*it;
  }
  static void check_number(const std::string& p, double x, const Bounds& b) {
    if (!std::isfinite(x)) throw ConfigError(p, "must be a finite number");
    const bool lo_bad = b.lo_open ? !(x > b.lo) : !(x >= b.lo);
    const bool hi_bad = b.hi_open ? !(x < b.hi) : !(x <= b.hi);
    if (lo_bad || hi_bad) {
      std::string range = std::string(b.lo_open ? "(" : "[") + fmt(b.lo) + ", " + fmt(b.hi) + (b.hi_open ? ")" : "]");
      throw ConfigError(p, "must be in " + range + " (got " + fmt(x) + ")");
    }
  }
  static std::string fmt(double x) {
    if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
    char buf[64];
    std::snprintf(buf, sizeof buf, "%g", x);
    return buf;
  }
  const json& node_;
  std::string path_;
  std::set<std::string> used_;
};

class SchemaWriter {
 public:
  explicit SchemaWriter(json& out) : out_(out) { out_ = json::object(); }
  static constexpr bool reading = false;
  template <class T>
  void field(const char* key, T& value, const Bounds& = {}) {
    out_[key] = value;
  }
  void raw(const char* key, json& value) {
    if (!value.is_null()) out_[key] = value;
  }
  void raw_strings(const char* key, std::vector<std::string>& value, const std::vector<std::string>&) {
    out_[key] = value;
  }
  template <class F>
  void section(const char* key, F&& describe) {
    json sub;
    SchemaWriter w(sub);
    describe(w);
    out_[key] = sub;
  }
  template <class T, class F>
  void list(const char* key, std::vector<T>& items, F&& describe) {
    json arr = json::array();
    for (auto& item : items) {
      json sub;
      SchemaWriter w(sub);
      describe(w, item);
      arr.push_back(sub);
    }
    out_[key] = arr;
  }
  void require(bool, const char*, const std::string&) const {}
  void finish() const {}

 private:
  json& out_;
};

}  // namespace conedem
