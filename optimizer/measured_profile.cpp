#include "optimizer/measured_profile.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <iterator>
#include <limits>
#include <map>
#include <ostream>
#include <sstream>
#include <utility>

namespace conedem {

using nlohmann::json;

namespace {

std::string describe(const std::string& message, std::size_t line, const std::string& field) {
  std::string text;
  if (line > 0) text += "line " + std::to_string(line) + ": ";
  if (!field.empty()) text += field + ": ";
  return text + message;
}

// ------------------------------------------------------------------------ text helpers

std::string_view trim(std::string_view s) {
  const auto is_space = [](char c) {
    return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v';
  };
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

std::string lower(std::string_view s) {
  std::string out(s);
  std::transform(out.begin(), out.end(), out.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return out;
}

// Only letters and digits, lower-cased: "Nr. of pen/plot" -> "nrofpenplot". Header keys
// are matched this way because their spacing and punctuation vary between versions.
std::string squash(std::string_view s) {
  std::string out;
  for (unsigned char c : s) {
    if (std::isalnum(c)) out.push_back(static_cast<char>(std::tolower(c)));
  }
  return out;
}

// Collapses runs of blanks and tabs into single spaces: "2.0cm2\t60deg" -> "2.0cm2 60deg".
std::string collapse_spaces(std::string_view s) {
  std::string out;
  bool pending = false;
  for (char c : trim(s)) {
    if (c == ' ' || c == '\t') {
      pending = true;
      continue;
    }
    if (pending && !out.empty()) out.push_back(' ');
    pending = false;
    out.push_back(c);
  }
  return out;
}

std::string_view strip_bom(std::string_view s) {
  if (s.size() >= 3 && s.substr(0, 3) == "\xEF\xBB\xBF") s.remove_prefix(3);
  return s;
}

// Physical lines with their end-of-line characters removed (LF or CRLF).
std::vector<std::string_view> split_lines(std::string_view content) {
  std::vector<std::string_view> lines;
  content = strip_bom(content);
  std::size_t start = 0;
  while (start < content.size()) {
    std::size_t end = content.find('\n', start);
    if (end == std::string_view::npos) end = content.size();
    std::string_view line = content.substr(start, end - start);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    lines.push_back(line);
    start = end + 1;
  }
  return lines;
}

std::vector<std::string_view> split(std::string_view s, char separator) {
  std::vector<std::string_view> parts;
  std::size_t start = 0;
  while (true) {
    const std::size_t end = s.find(separator, start);
    if (end == std::string_view::npos) {
      parts.push_back(s.substr(start));
      return parts;
    }
    parts.push_back(s.substr(start, end - start));
    start = end + 1;
  }
}

// Locale-independent: std::strtod would read "0,5" as 0.5 under a German locale.
std::optional<double> to_double(std::string_view text) {
  text = trim(text);
  if (!text.empty() && text.front() == '+') text.remove_prefix(1);
  if (text.empty()) return std::nullopt;
  double value = 0.0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || end != text.data() + text.size()) return std::nullopt;
  return value;
}

std::optional<long long> to_integer(std::string_view text) {
  text = trim(text);
  if (!text.empty() && text.front() == '+') text.remove_prefix(1);
  if (text.empty()) return std::nullopt;
  long long value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || end != text.data() + text.size()) return std::nullopt;
  return value;
}

// Parses a finite number or throws a ProfileError that quotes the offending text.
double number_or_throw(std::string_view text, std::size_t line, const std::string& field) {
  const auto value = to_double(text);
  if (!value) {
    if (trim(text).empty()) throw ProfileError("empty value, expected a number", line, field);
    throw ProfileError("'" + std::string(trim(text)) + "' is not a number", line, field);
  }
  if (!std::isfinite(*value)) {
    throw ProfileError("'" + std::string(trim(text)) + "' is not a finite number", line, field);
  }
  return *value;
}

std::string format_number(double value) {
  char buffer[64];
  const auto [end, ec] = std::to_chars(buffer, buffer + sizeof buffer, value);
  return ec == std::errc() ? std::string(buffer, end) : std::to_string(value);
}

// ------------------------------------------------------------------- row accumulation

using LineMap = std::map<std::string, std::size_t>;

// Collects rows one at a time with the checks every format shares, so that the first bad
// value is reported where it occurs (its line, or its JSON path and line) rather than
// later by validate_profile without a location.
class ProfileBuilder {
 public:
  // lines, when given, maps a JSON path to its line for errors reported without one.
  explicit ProfileBuilder(const LineMap* lines = nullptr) : lines_(lines) {}

  void add(double depth_m, double ci_mpa, double sd_mpa, long long n, std::size_t line,
           const std::string& depth_field, const std::string& ci_field, const std::string& sd_field,
           const std::string& n_field) {
    if (!std::isfinite(depth_m)) fail("depth is not a finite number", line, depth_field);
    if (depth_m < 0) fail("depth " + format_number(depth_m) + " m is negative", line, depth_field);
    if (!profile.depth_m.empty()) {
      const double previous = profile.depth_m.back();
      if (depth_m == previous) fail("duplicate depth " + format_number(depth_m) + " m", line, depth_field);
      if (depth_m < previous) {
        fail("depth " + format_number(depth_m) + " m follows " + format_number(previous) +
                 " m; depths must increase strictly",
             line, depth_field);
      }
    }
    if (!std::isfinite(ci_mpa)) fail("cone index is not a finite number", line, ci_field);
    if (ci_mpa < 0) fail("cone index " + format_number(ci_mpa) + " MPa is negative", line, ci_field);
    if (!std::isfinite(sd_mpa)) fail("standard deviation is not a finite number", line, sd_field);
    if (sd_mpa < 0) fail("standard deviation " + format_number(sd_mpa) + " MPa is negative", line, sd_field);
    if (n < 1) fail("count " + std::to_string(n) + " must be at least 1", line, n_field);
    if (n > std::numeric_limits<int>::max()) fail("count is too large", line, n_field);
    profile.depth_m.push_back(depth_m);
    profile.ci_mpa.push_back(ci_mpa);
    profile.sd_mpa.push_back(sd_mpa);
    profile.n.push_back(static_cast<int>(n));
  }

  MeasuredProfile profile;

 private:
  [[noreturn]] void fail(const std::string& message, std::size_t line, const std::string& field) const {
    if (line == 0 && lines_) {
      if (const auto it = lines_->find(field); it != lines_->end()) line = it->second;
    }
    throw ProfileError(message, line, field);
  }

  const LineMap* lines_;
};

void set_sources(json& metadata, bool has_sd, bool has_n) {
  // Keep what a round-tripped profile already says about its origin.
  if (!metadata.contains("sd_mpa_source")) metadata["sd_mpa_source"] = has_sd ? "file" : "absent";
  if (!metadata.contains("n_source")) metadata["n_source"] = has_n ? "file" : "absent";
}

// -------------------------------------------------------------------------------- CSV

enum class CsvColumn { depth, ci, sd, n };

bool is_comment_or_blank(std::string_view line) {
  const std::string_view t = trim(line);
  return t.empty() || t.front() == '#';
}

std::string_view unquote(std::string_view field) {
  field = trim(field);
  if (field.size() >= 2 && field.front() == '"' && field.back() == '"')
    field = field.substr(1, field.size() - 2);
  return trim(field);
}

// ------------------------------------------------------------------------------- JSON

// Line numbers for JSON values. nlohmann's DOM keeps no positions, so the text is parsed
// through an iterator that remembers the last character the lexer read, and a parser
// callback records the line of every key and scalar under its path ("ci_mpa[3]").
// The lexer reads one character past a number, so the line is that of the characters
// before the last one read, which is the token's own line.
struct LineTracker {
  const char* begin = nullptr;
  const char* last = nullptr;     // last character handed to the lexer
  const char* counted = nullptr;  // newlines in [begin, counted) are in newlines
  std::size_t newlines = 0;

  std::size_t line() {
    const char* upto = last ? last : begin;
    for (; counted < upto; ++counted) {
      if (*counted == '\n') ++newlines;
    }
    return newlines + 1;
  }
};

class TrackingIterator {
 public:
  using iterator_category = std::input_iterator_tag;
  using value_type = char;
  using difference_type = std::ptrdiff_t;
  using pointer = const char*;
  using reference = const char&;

  TrackingIterator(const char* p, LineTracker* tracker) : p_(p), tracker_(tracker) {}
  reference operator*() const {
    tracker_->last = p_;
    return *p_;
  }
  TrackingIterator& operator++() {
    ++p_;
    return *this;
  }
  TrackingIterator operator++(int) {
    TrackingIterator old = *this;
    ++p_;
    return old;
  }
  bool operator==(const TrackingIterator& other) const { return p_ == other.p_; }
  bool operator!=(const TrackingIterator& other) const { return p_ != other.p_; }

 private:
  const char* p_;
  LineTracker* tracker_;
};

json parse_json_with_lines(std::string_view text, LineMap& lines) {
  LineTracker tracker;
  tracker.begin = tracker.counted = text.data();

  struct Frame {
    bool is_array;
    std::size_t index = 0;
    std::string key;
  };
  std::vector<Frame> stack;
  const auto path_of_child = [&stack]() {
    std::string path;
    for (const Frame& f : stack) {
      if (f.is_array) {
        path += "[" + std::to_string(f.index) + "]";
      } else {
        if (!path.empty()) path += ".";
        path += f.key;
      }
    }
    return path;
  };
  const auto finish_child = [&stack]() {
    if (!stack.empty() && stack.back().is_array) ++stack.back().index;
  };

  using Event = json::parse_event_t;
  json::parser_callback_t callback = [&](int /*depth*/, Event event, json& parsed) {
    switch (event) {
      case Event::object_start:
      case Event::array_start:
        if (!stack.empty()) lines.emplace(path_of_child(), tracker.line());
        stack.push_back(Frame{event == Event::array_start, 0, {}});
        break;
      case Event::object_end:
      case Event::array_end:
        if (!stack.empty()) stack.pop_back();
        finish_child();
        break;
      case Event::key:
        stack.back().key = parsed.get<std::string>();
        lines.emplace(path_of_child(), tracker.line());
        break;
      case Event::value:
        lines[path_of_child()] = tracker.line();
        finish_child();
        break;
    }
    return true;
  };
  const TrackingIterator first(text.data(), &tracker);
  const TrackingIterator last(text.data() + text.size(), &tracker);
  try {
    return json::parse(first, last, callback);
  } catch (const json::parse_error& e) {
    // e.byte is the 1-based offset of the character the parser stopped at.
    const std::size_t stop = std::min<std::size_t>(e.byte > 0 ? e.byte - 1 : 0, text.size());
    const std::size_t line = 1 + static_cast<std::size_t>(std::count(
                                     text.begin(), text.begin() + static_cast<std::ptrdiff_t>(stop), '\n'));
    throw ProfileError(std::string("invalid JSON: ") + e.what(), line);
  }
}

// Converts the JSON forms into a profile. lines (may be null) locates errors by path.
class JsonReader {
 public:
  explicit JsonReader(const LineMap* lines) : lines_(lines) {}

  MeasuredProfile read(const json& value) {
    if (value.is_array()) return read_rows(value);
    if (value.is_object()) return read_columns(value);
    fail("", "a profile must be a JSON object of columns or an array of rows");
  }

 private:
  [[noreturn]] void fail(const std::string& path, const std::string& message) const {
    std::size_t line = 0;
    if (lines_) {
      const auto it = lines_->find(path);
      if (it != lines_->end()) line = it->second;
    }
    throw ProfileError(message, line, path);
  }

  double number(const json& v, const std::string& path) const {
    if (v.is_null()) fail(path, "null, expected a number");
    if (!v.is_number()) fail(path, std::string(v.type_name()) + ", expected a number");
    return v.get<double>();
  }

  long long count(const json& v, const std::string& path) const {
    if (v.is_number_integer()) return v.get<long long>();
    const double d = number(v, path);
    // 10.0 from a tool that writes every number as a float is still a count.
    if (std::floor(d) != d || std::abs(d) > 1e15) fail(path, "expected a whole number");
    return static_cast<long long>(d);
  }

  void copy_extras(const json& object, MeasuredProfile& profile, const std::string& prefix) const {
    if (const auto it = object.find("metadata"); it != object.end()) {
      if (!it->is_object()) fail(prefix + "metadata", "metadata must be an object");
      profile.metadata = *it;
    }
    profile.format = "json";
    if (const auto it = object.find("format"); it != object.end()) {
      if (!it->is_string()) fail(prefix + "format", "format must be a string");
      try {
        profile.format = to_string(profile_format_from_string(it->get<std::string>()));
      } catch (const ProfileError& e) {
        fail(prefix + "format", e.what());
      }
    }
  }

  MeasuredProfile read_columns(const json& object) const {
    static const char* const known[] = {"depth_m", "ci_mpa", "sd_mpa", "n", "metadata", "format"};
    for (const auto& item : object.items()) {
      if (std::find(std::begin(known), std::end(known), item.key()) == std::end(known)) {
        fail(item.key(), "unknown key; expected depth_m, ci_mpa, sd_mpa, n, metadata, format");
      }
    }
    const auto column = [&](const char* name, bool required) -> const json* {
      const auto it = object.find(name);
      if (it == object.end()) {
        if (required) fail("", std::string("missing required array '") + name + "'");
        return nullptr;
      }
      if (!it->is_array()) fail(name, "expected an array");
      return &*it;
    };
    const json* depth = column("depth_m", true);
    const json* ci = column("ci_mpa", true);
    const json* sd = column("sd_mpa", false);
    const json* n = column("n", false);
    const std::size_t size = depth->size();
    for (const auto& [name, array] : {std::pair{"ci_mpa", ci}, std::pair{"sd_mpa", sd}, std::pair{"n", n}}) {
      if (array && array->size() != size) {
        fail(name, "has " + std::to_string(array->size()) + " values, depth_m has " + std::to_string(size));
      }
    }
    if (size == 0) fail("depth_m", "no usable depth: the profile is empty");

    ProfileBuilder b(lines_);
    for (std::size_t i = 0; i < size; ++i) {
      const std::string at = "[" + std::to_string(i) + "]";
      const double d = number((*depth)[i], "depth_m" + at);
      const double c = number((*ci)[i], "ci_mpa" + at);
      const double s = sd ? number((*sd)[i], "sd_mpa" + at) : 0.0;
      const long long k = n ? count((*n)[i], "n" + at) : 1;
      b.add(d, c, s, k, 0, "depth_m" + at, "ci_mpa" + at, "sd_mpa" + at, "n" + at);
    }
    copy_extras(object, b.profile, "");
    set_sources(b.profile.metadata, sd != nullptr, n != nullptr);
    return std::move(b.profile);
  }

  MeasuredProfile read_rows(const json& rows) const {
    if (rows.empty()) fail("", "no usable depth: the profile is empty");
    ProfileBuilder b(lines_);
    bool has_sd = false, has_n = false;
    for (std::size_t i = 0; i < rows.size(); ++i) {
      const std::string at = "[" + std::to_string(i) + "]";
      const json& row = rows[i];
      if (!row.is_object()) fail(at, "each row must be an object with depth_m and ci_mpa");
      for (const auto& item : row.items()) {
        const std::string& k = item.key();
        if (k != "depth_m" && k != "ci_mpa" && k != "sd_mpa" && k != "n") {
          fail(at + "." + k, "unknown key; expected depth_m, ci_mpa, sd_mpa, n");
        }
      }
      for (const char* required : {"depth_m", "ci_mpa"}) {
        if (!row.contains(required)) fail(at, std::string("missing '") + required + "'");
      }
      // Either every row carries sd_mpa (or n) or none: a partial column would
      // otherwise mix real spreads with zeros that mean "unknown".
      if (i == 0) {
        has_sd = row.contains("sd_mpa");
        has_n = row.contains("n");
      } else if (row.contains("sd_mpa") != has_sd || row.contains("n") != has_n) {
        fail(at, "sd_mpa / n must be given in every row or in none (row 0 sets the pattern)");
      }
      const double d = number(row["depth_m"], at + ".depth_m");
      const double c = number(row["ci_mpa"], at + ".ci_mpa");
      const double s = has_sd ? number(row["sd_mpa"], at + ".sd_mpa") : 0.0;
      const long long k = has_n ? count(row["n"], at + ".n") : 1;
      b.add(d, c, s, k, 0, at + ".depth_m", at + ".ci_mpa", at + ".sd_mpa", at + ".n");
    }
    b.profile.format = "json";
    set_sources(b.profile.metadata, has_sd, has_n);
    return std::move(b.profile);
  }

  const LineMap* lines_;
};

// ------------------------------------------------------------------------- Eijkelkamp

// Header keys (squashed) and the metadata names they are kept under.
const std::pair<const char*, const char*> kEijkelkampKeys[] = {
    {"serialnumber", "serial_number"},
    {"projectname", "project"},
    {"username", "username"},
    {"plotdate", "plot_date"},
    {"nrofpenplot", "penetrations_per_plot"},
    {"nrofpendone", "penetrations_done"},
    {"conetype", "cone_type"},
    {"penetrationspeed", "penetration_speed"},
    {"depthmeasunit", "depth_unit"},
    {"pressuremeasunit", "pressure_unit"},
};

// The export writes "-1" for every depth a probe did not reach.
constexpr double kNoReading = -1.0;

// "2.0cm2 60deg" -> area 2.0 cm², apex angle 60°.
void describe_cone(const std::string& cone_type, json& metadata) {
  std::istringstream tokens(cone_type);
  std::string token;
  while (tokens >> token) {
    const std::string t = lower(token);
    for (const auto& [suffix, key] :
         {std::pair{"cm2", "cone_area_cm2"}, std::pair{"deg", "cone_angle_deg"}}) {
      const std::string_view sv(t);
      const std::size_t len = std::char_traits<char>::length(suffix);
      if (sv.size() > len && sv.substr(sv.size() - len) == suffix) {
        if (const auto v = to_double(sv.substr(0, sv.size() - len))) metadata[key] = *v;
      }
    }
  }
}

// "2 cm/s" -> 0.02 m/s.
void describe_speed(const std::string& speed, json& metadata) {
  std::istringstream tokens(speed);
  std::string value, unit;
  if (!(tokens >> value >> unit)) return;
  const auto v = to_double(value);
  if (!v) return;
  const std::string u = lower(unit);
  const double scale = u == "cm/s" ? 0.01 : u == "mm/s" ? 0.001 : u == "m/s" ? 1.0 : 0.0;
  if (scale > 0) metadata["penetration_speed_m_per_s"] = *v * scale;
}

}  // namespace

// ================================================================== public interface

ProfileError::ProfileError(const std::string& message, std::size_t line, std::string field)
    : std::runtime_error(describe(message, line, field)), line_(line), field_(std::move(field)) {}

std::string to_string(ProfileFormat format) {
  switch (format) {
    case ProfileFormat::csv:
      return "csv";
    case ProfileFormat::json:
      return "json";
    case ProfileFormat::eijkelkamp:
      return "eijkelkamp";
  }
  return "unknown";
}

ProfileFormat profile_format_from_string(std::string_view name) {
  const std::string n = lower(trim(name));
  if (n == "csv") return ProfileFormat::csv;
  if (n == "json") return ProfileFormat::json;
  if (n == "eijkelkamp") return ProfileFormat::eijkelkamp;
  throw ProfileError("unknown profile format '" + std::string(name) + "'; expected csv, json or eijkelkamp");
}

ProfileFormat detect_profile_format(std::string_view content) {
  const std::string_view body = trim(strip_bom(content));
  if (lower(body.substr(0, 10)) == "eijkelkamp") return ProfileFormat::eijkelkamp;
  if (!body.empty() && (body.front() == '{' || body.front() == '[')) return ProfileFormat::json;
  for (const std::string_view line : split_lines(content)) {
    if (trim(line) == "PENETRATION DATA") return ProfileFormat::eijkelkamp;
  }
  return ProfileFormat::csv;
}

MeasuredProfile parse_profile(std::string_view content, std::optional<ProfileFormat> format) {
  switch (format.value_or(detect_profile_format(content))) {
    case ProfileFormat::csv:
      return parse_profile_csv(content);
    case ProfileFormat::json:
      return parse_profile_json(content);
    case ProfileFormat::eijkelkamp:
      return parse_eijkelkamp(content);
  }
  throw ProfileError("unknown profile format");
}

MeasuredProfile parse_profile_csv(std::string_view content) {
  const auto lines = split_lines(content);
  std::size_t i = 0;
  // A leading "# metadata: {...}" comment (write_profile_csv writes one) is read back, so that
  // what a profile says of itself (its probes' correlation, a synthetic field's truth)
  // survives the CSV; any other comment, or one that is not a JSON object, is skipped.
  json metadata = json::object();
  for (; i < lines.size() && is_comment_or_blank(lines[i]); ++i) {
    const std::string_view t = trim(lines[i]);
    constexpr std::string_view kTag = "# metadata:";
    if (t.substr(0, kTag.size()) != kTag) continue;
    json parsed = json::parse(t.substr(kTag.size()), nullptr, false);
    if (parsed.is_object()) metadata = std::move(parsed);
  }
  if (i == lines.size()) {
    throw ProfileError("no header line; expected a CSV header such as depth_m,ci_mpa,sd_mpa,n");
  }

  // Header: map each position to a known column.
  const std::size_t header_line = i + 1;
  std::vector<CsvColumn> columns;
  std::vector<std::string> names;
  for (const std::string_view raw : split(lines[i], ',')) {
    const std::string name = lower(unquote(raw));
    CsvColumn column;
    if (name == "depth_m")
      column = CsvColumn::depth;
    else if (name == "ci_mpa")
      column = CsvColumn::ci;
    else if (name == "sd_mpa")
      column = CsvColumn::sd;
    else if (name == "n")
      column = CsvColumn::n;
    else {
      throw ProfileError("unknown column '" + std::string(unquote(raw)) +
                             "'; expected depth_m, ci_mpa and optionally sd_mpa, n",
                         header_line, std::string(unquote(raw)));
    }
    if (std::find(names.begin(), names.end(), name) != names.end()) {
      throw ProfileError("column appears twice in the header", header_line, name);
    }
    columns.push_back(column);
    names.push_back(name);
  }
  const auto has = [&](CsvColumn c) { return std::find(columns.begin(), columns.end(), c) != columns.end(); };
  for (const auto& [column, name] :
       {std::pair{CsvColumn::depth, "depth_m"}, std::pair{CsvColumn::ci, "ci_mpa"}}) {
    if (!has(column)) {
      throw ProfileError(std::string("header lacks the required column '") + name + "'", header_line, name);
    }
  }

  ProfileBuilder b;
  for (++i; i < lines.size(); ++i) {
    if (is_comment_or_blank(lines[i])) continue;
    const std::size_t line = i + 1;
    const auto fields = split(lines[i], ',');
    if (fields.size() != columns.size()) {
      throw ProfileError("expected " + std::to_string(columns.size()) + " fields (as in the header on line " +
                             std::to_string(header_line) + "), found " + std::to_string(fields.size()),
                         line);
    }
    double depth = 0, ci = 0, sd = 0;
    long long n = 1;
    for (std::size_t c = 0; c < fields.size(); ++c) {
      const std::string_view text = unquote(fields[c]);
      if (columns[c] == CsvColumn::n) {
        const auto k = to_integer(text);
        if (!k) {
          throw ProfileError("'" + std::string(text) + "' is not a whole number", line, names[c]);
        }
        n = *k;
        continue;
      }
      const double v = number_or_throw(text, line, names[c]);
      switch (columns[c]) {
        case CsvColumn::depth:
          depth = v;
          break;
        case CsvColumn::ci:
          ci = v;
          break;
        case CsvColumn::sd:
          sd = v;
          break;
        case CsvColumn::n:
          break;  // handled above
      }
    }
    b.add(depth, ci, sd, n, line, "depth_m", "ci_mpa", "sd_mpa", "n");
  }
  if (b.profile.depth_m.empty()) throw ProfileError("no usable depth: the CSV has a header but no data rows");

  b.profile.format = "csv";
  b.profile.metadata = std::move(metadata);
  // The columns decide what is absent, whatever a read-back metadata line says of its source.
  if (!has(CsvColumn::sd)) b.profile.metadata.erase("sd_mpa_source");
  if (!has(CsvColumn::n)) b.profile.metadata.erase("n_source");
  set_sources(b.profile.metadata, has(CsvColumn::sd), has(CsvColumn::n));
  validate_profile(b.profile);
  return std::move(b.profile);
}

MeasuredProfile parse_profile_json(std::string_view content) {
  LineMap lines;
  const json value = parse_json_with_lines(content, lines);
  MeasuredProfile profile = JsonReader(&lines).read(value);
  validate_profile(profile);
  return profile;
}

MeasuredProfile profile_from_json(const json& value) {
  MeasuredProfile profile = JsonReader(nullptr).read(value);
  validate_profile(profile);
  return profile;
}

double pooled_lag1_correlation(const std::vector<std::vector<double>>& series) {
  if (series.size() < 2) return 0.0;
  const size_t n = series[0].size();
  if (n < 2) return 0.0;
  const double r = static_cast<double>(series.size());
  std::vector<double> mean(n, 0.0), var(n, 0.0);
  for (const auto& x : series)
    for (size_t k = 0; k < n; ++k) mean[k] += x.at(k) / r;
  for (const auto& x : series)
    for (size_t k = 0; k < n; ++k) var[k] += (x[k] - mean[k]) * (x[k] - mean[k]) / (r - 1.0);
  double num = 0.0, den = 0.0;
  std::vector<double> d(n);
  for (const auto& x : series) {
    for (size_t k = 0; k < n; ++k) d[k] = var[k] > 0.0 ? (x[k] - mean[k]) / std::sqrt(var[k]) : 0.0;
    for (size_t k = 0; k + 1 < n; ++k) {
      num += d[k] * d[k + 1];
      den += 0.5 * (d[k] * d[k] + d[k + 1] * d[k + 1]);
    }
  }
  return den > 0.0 ? std::clamp(num / den, 0.0, 0.9) : 0.0;
}

MeasuredProfile parse_eijkelkamp(std::string_view content) {
  const auto lines = split_lines(content);
  json metadata = json::object();
  json header = json::object();
  std::map<std::string, std::size_t> header_lines;  // metadata key -> line, for unit errors

  // Header block up to the PENETRATION DATA marker.
  std::size_t i = 0;
  bool seen_text = false, found_marker = false;
  for (; i < lines.size(); ++i) {
    const std::string_view line = trim(lines[i]);
    if (line.empty()) continue;
    if (line == "PENETRATION DATA") {
      found_marker = true;
      ++i;
      break;
    }
    const std::size_t colon = line.find(':');
    if (colon == std::string_view::npos) {
      // The first line is the program's title, "Eijkelkamp Penetro Viewer Vs. 6.08".
      if (!seen_text) {
        metadata["software"] = collapse_spaces(line);
        seen_text = true;
        continue;
      }
      throw ProfileError(
          "expected a 'key : value' header line or PENETRATION DATA, found '" + std::string(line) + "'",
          i + 1);
    }
    seen_text = true;
    const std::string key = collapse_spaces(line.substr(0, colon));
    const std::string value = collapse_spaces(line.substr(colon + 1));
    header[key] = value;
    for (const auto& [squashed, name] : kEijkelkampKeys) {
      if (squash(key) == squashed) {
        metadata[name] = value;
        header_lines[name] = i + 1;
      }
    }
  }
  if (!found_marker) throw ProfileError("no 'PENETRATION DATA' line: not a complete Eijkelkamp export");

  // Units. The export writes one value per centimetre; the pressure unit is a setting.
  const std::string depth_unit = lower(metadata.value("depth_unit", std::string("cm")));
  if (depth_unit != "cm") {
    throw ProfileError("unsupported depth unit '" + depth_unit + "'; expected cm", header_lines["depth_unit"],
                       "Depth meas unit");
  }
  constexpr double kCentimetresPerMetre = 100.0;
  constexpr double kDepthStep_m = 1.0 / kCentimetresPerMetre;
  const std::string pressure_unit = lower(metadata.value("pressure_unit", std::string("MPascal")));
  double to_mpa = 0.0;
  if (pressure_unit == "mpascal" || pressure_unit == "mpa")
    to_mpa = 1.0;
  else if (pressure_unit == "kpascal" || pressure_unit == "kpa")
    to_mpa = 1e-3;
  else {
    throw ProfileError("unsupported pressure unit '" + pressure_unit + "'; expected MPascal or kPascal",
                       header_lines["pressure_unit"], "Pressure meas unit");
  }

  // Probe rows.
  struct Probe {
    std::string name, position;
    std::vector<double> ci_mpa;  // NaN where the probe has no reading
    std::size_t line;
  };
  std::vector<Probe> probes;
  for (; i < lines.size(); ++i) {
    if (trim(lines[i]).empty()) continue;
    const std::size_t line = i + 1;
    const auto fields = split(lines[i], '\t');
    if (fields.size() < 3) {
      throw ProfileError("expected tab-separated probe name, position and readings, found " +
                             std::to_string(fields.size()) + " field(s)",
                         line);
    }
    Probe probe{std::string(trim(fields[0])), collapse_spaces(fields[1]), {}, line};
    if (probe.name.empty()) throw ProfileError("probe row without a name", line, "name");
    const std::size_t readings = fields.size() - 2;
    if (!probes.empty() && readings != probes.front().ci_mpa.size()) {
      throw ProfileError("probe " + probe.name + " has " + std::to_string(readings) + " readings, probe " +
                             probes.front().name + " (line " + std::to_string(probes.front().line) +
                             ") has " + std::to_string(probes.front().ci_mpa.size()),
                         line);
    }
    for (std::size_t k = 0; k < readings; ++k) {
      const std::string field = "reading " + std::to_string(k + 1) + " (depth " + std::to_string(k) + " cm)";
      const double v = number_or_throw(fields[k + 2], line, field);
      if (v == kNoReading) {
        probe.ci_mpa.push_back(std::numeric_limits<double>::quiet_NaN());
        continue;
      }
      if (v < 0) {
        throw ProfileError(
            "negative cone index " + format_number(v) + " (only -1, for no reading, may be negative)", line,
            field);
      }
      probe.ci_mpa.push_back(v * to_mpa);
    }
    probes.push_back(std::move(probe));
  }
  if (probes.empty()) throw ProfileError("no probe rows after PENETRATION DATA");

  // A mismatch means a truncated or hand-edited file; better refused than half used.
  if (metadata.contains("penetrations_done")) {
    if (const auto done = to_integer(metadata["penetrations_done"].get<std::string>())) {
      metadata["penetrations_done"] = *done;
      if (*done != static_cast<long long>(probes.size())) {
        throw ProfileError("header says " + std::to_string(*done) + " penetrations were done, found " +
                               std::to_string(probes.size()) + " probe rows",
                           header_lines["penetrations_done"], "Nr of pen done");
      }
    }
  }
  if (metadata.contains("penetrations_per_plot")) {
    if (const auto per_plot = to_integer(metadata["penetrations_per_plot"].get<std::string>())) {
      metadata["penetrations_per_plot"] = *per_plot;
    }
  }

  // Combine probes per depth: mean, sample standard deviation, count.
  ProfileBuilder b;
  const std::size_t n_depths = probes.front().ci_mpa.size();
  for (std::size_t k = 0; k < n_depths; ++k) {
    double sum = 0.0;
    long long count = 0;
    for (const Probe& p : probes) {
      if (!std::isnan(p.ci_mpa[k])) {
        sum += p.ci_mpa[k];
        ++count;
      }
    }
    if (count == 0) continue;  // no probe reached this depth
    const double mean = sum / static_cast<double>(count);
    double squares = 0.0;  // two-pass: no cancellation for tightly clustered readings
    for (const Probe& p : probes) {
      if (!std::isnan(p.ci_mpa[k])) squares += (p.ci_mpa[k] - mean) * (p.ci_mpa[k] - mean);
    }
    const double sd = count > 1 ? std::sqrt(squares / static_cast<double>(count - 1)) : 0.0;
    // k / 100 rather than k * 0.01: the division is correctly rounded, so depth k cm
    // always equals the literal (35 * 0.01 != 0.35, for one).
    const double depth_m = static_cast<double>(k) / kCentimetresPerMetre;
    b.add(depth_m, mean, sd, count, 0, "depth_m", "ci_mpa", "sd_mpa", "n");
  }
  if (b.profile.depth_m.empty())
    throw ProfileError("no usable depth: every reading is -1 (no probe went in)");

  json probe_list = json::array();
  json names = json::array();
  for (const Probe& p : probes) {
    const auto readings =
        std::count_if(p.ci_mpa.begin(), p.ci_mpa.end(), [](double v) { return !std::isnan(v); });
    probe_list.push_back({{"name", p.name}, {"position", p.position}, {"readings", readings}});
    names.push_back(p.name);
  }
  if (metadata.contains("cone_type")) describe_cone(metadata["cone_type"].get<std::string>(), metadata);
  if (metadata.contains("penetration_speed")) {
    describe_speed(metadata["penetration_speed"].get<std::string>(), metadata);
  }
  metadata["depth_step_m"] = kDepthStep_m;
  // The probes' own correlation along depth, over the depths every probe reached (the
  // diagnosis' noise model of the field).
  {
    std::size_t common = n_depths;
    for (const Probe& p : probes) {
      std::size_t k = 0;
      while (k < p.ci_mpa.size() && !std::isnan(p.ci_mpa[k])) ++k;
      common = std::min(common, k);
    }
    std::vector<std::vector<double>> series;
    for (const Probe& p : probes) series.emplace_back(p.ci_mpa.begin(), p.ci_mpa.begin() + static_cast<std::ptrdiff_t>(common));
    if (probes.size() >= 2 && common >= 3) {
      metadata["probe_lag1_correlation"] = pooled_lag1_correlation(series);
      metadata["probe_lag_m"] = kDepthStep_m;
    }
  }
  metadata["probe_count"] = probes.size();
  metadata["probe_names"] = std::move(names);
  metadata["probes"] = std::move(probe_list);
  metadata["header"] = std::move(header);
  metadata["sd_mpa_source"] = "probes";
  metadata["n_source"] = "probes";
  metadata["sd_definition"] = "sample standard deviation (n - 1) over probes; 0 where n = 1";

  b.profile.metadata = std::move(metadata);
  b.profile.format = "eijkelkamp";
  validate_profile(b.profile);
  return std::move(b.profile);
}

MeasuredProfile load_profile_file(const std::string& path, std::optional<ProfileFormat> format) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ProfileError("cannot open profile file '" + path + "'");
  std::ostringstream buffer;
  buffer << in.rdbuf();
  try {
    return parse_profile(buffer.str(), format);
  } catch (const ProfileError& e) {
    throw ProfileError(path + ": " + e.what());
  }
}

void validate_profile(const MeasuredProfile& p) {
  const std::size_t size = p.depth_m.size();
  if (size == 0) throw ProfileError("no usable depth: the profile is empty");
  if (p.ci_mpa.size() != size || p.sd_mpa.size() != size || p.n.size() != size) {
    throw ProfileError("depth_m, ci_mpa, sd_mpa and n must have the same length (" + std::to_string(size) +
                       ", " + std::to_string(p.ci_mpa.size()) + ", " + std::to_string(p.sd_mpa.size()) +
                       ", " + std::to_string(p.n.size()) + ")");
  }
  ProfileBuilder check;  // the same rules the parsers apply, located by index
  for (std::size_t i = 0; i < size; ++i) {
    const std::string at = "[" + std::to_string(i) + "]";
    check.add(p.depth_m[i], p.ci_mpa[i], p.sd_mpa[i], p.n[i], 0, "depth_m" + at, "ci_mpa" + at, "sd_mpa" + at,
              "n" + at);
  }
  // What the diagnosis reads from the metadata (a CSV's or JSON's metadata may be hand-written).
  if (p.metadata.is_object()) {
    const json& m = p.metadata;
    if (m.contains("probe_lag1_correlation") &&
        !(m["probe_lag1_correlation"].is_number() && std::abs(m["probe_lag1_correlation"].get<double>()) <= 1.0))
      throw ProfileError("must be a correlation, a number in [-1, 1]", 0, "metadata.probe_lag1_correlation");
    if (m.contains("probe_lag_m") && !(m["probe_lag_m"].is_number() && m["probe_lag_m"].get<double>() > 0.0))
      throw ProfileError("must be a depth step in m, a number > 0", 0, "metadata.probe_lag_m");
  }
}

json profile_to_json(const MeasuredProfile& p) {
  return {{"format", p.format}, {"depth_m", p.depth_m},
          {"ci_mpa", p.ci_mpa}, {"sd_mpa", p.sd_mpa},
          {"n", p.n},           {"metadata", p.metadata.is_null() ? json::object() : p.metadata}};
}

void write_profile_csv(std::ostream& out, const MeasuredProfile& p, bool include_metadata) {
  if (include_metadata) {
    out << "# format: " << p.format << '\n';
    // dump() without indentation never emits a raw newline, so this stays one line.
    out << "# metadata: " << (p.metadata.is_null() ? json::object() : p.metadata).dump() << '\n';
  }
  out << "depth_m,ci_mpa,sd_mpa,n\n";
  for (std::size_t i = 0; i < p.depth_m.size(); ++i) {
    out << format_number(p.depth_m[i]) << ',' << format_number(p.ci_mpa[i]) << ','
        << format_number(p.sd_mpa[i]) << ',' << p.n[i] << '\n';
  }
}

std::string profile_to_csv(const MeasuredProfile& profile, bool include_metadata) {
  std::ostringstream out;
  write_profile_csv(out, profile, include_metadata);
  return out.str();
}

}  // namespace conedem
