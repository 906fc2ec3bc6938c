#pragma once
// Measured cone-index profiles: the field data a calibration fits. Three source formats
// are read - CSV, JSON and the native Eijkelkamp Penetro Viewer text export - into one
// in-memory form, validated once here so the objective functions can trust it.

#include <cstddef>
#include <iosfwd>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace conedem {

// A file that cannot be read as a profile. line() is the 1-based line of the offending
// text (0 when the problem is not tied to one line, e.g. "no usable depth", or for JSON,
// whose semantic errors are located by field path instead); field() names the column or
// JSON path ("ci_mpa", "rows[3].depth_m") where that helps. Both are also in what().
class ProfileError : public std::runtime_error {
 public:
  explicit ProfileError(const std::string& message, std::size_t line = 0, std::string field = {});

  std::size_t line() const noexcept { return line_; }
  const std::string& field() const noexcept { return field_; }

 private:
  std::size_t line_;
  std::string field_;
};

enum class ProfileFormat { csv, json, eijkelkamp };

std::string to_string(ProfileFormat format);                      // "csv", "json", "eijkelkamp"
ProfileFormat profile_format_from_string(std::string_view name);  // ProfileError if unknown

// Cone index against depth, one entry per depth, depths strictly increasing.
//
// sd_mpa and n are always filled: where the source had no spread or count, sd_mpa is 0
// and n is 1, and metadata says so: metadata["sd_mpa_source"] and metadata["n_source"]
// are "file" (read from the source), "absent" (filled with 0 / 1) or "probes" (computed
// from individual penetrations, Eijkelkamp exports).
struct MeasuredProfile {
  std::vector<double> depth_m;  // below the surface, >= 0
  std::vector<double> ci_mpa;   // mean cone index, >= 0
  std::vector<double> sd_mpa;   // standard deviation of the cone index, >= 0
  std::vector<int> n;           // readings behind each mean, >= 1
  nlohmann::json metadata = nlohmann::json::object();
  std::string format;  // source format the data was read from: "csv", "json", "eijkelkamp"

  std::size_t size() const noexcept { return depth_m.size(); }
};

// Lag-1 correlation of series about their per-depth mean (probes of one plot, replicate
// simulations), pooled over depths and series: each deviation is scaled by its depth's sample
// sd (depths where every series agrees carry no weight), and the sum of products of
// neighbours is divided by the mean of their squares, so that a series of n depths gives
// n - 1 pairs to both. Clamped to [0, 0.9]; 0 for fewer than two series or two depths.
double pooled_lag1_correlation(const std::vector<std::vector<double>>& series);

// Guesses the format from content: an Eijkelkamp export by its title line or its
// "PENETRATION DATA" marker, JSON by a leading '{' or '[', CSV otherwise.
ProfileFormat detect_profile_format(std::string_view content);

// Parses content in the given format, or the detected one when none is given.
MeasuredProfile parse_profile(std::string_view content, std::optional<ProfileFormat> format = std::nullopt);

// Header `depth_m,ci_mpa[,sd_mpa,n]`, columns in any order; blank lines and lines
// starting with '#' are skipped; CRLF accepted.
MeasuredProfile parse_profile_csv(std::string_view content);

// {"depth_m":[...], "ci_mpa":[...], "sd_mpa":[...], "n":[...]} (optionally with
// "metadata" and "format", as profile_to_json writes) or [{"depth_m":..,"ci_mpa":..}, ...].
MeasuredProfile parse_profile_json(std::string_view content);

// Eijkelkamp Penetro Viewer export: `Key : value` header lines, a "PENETRATION DATA"
// line, then one tab-separated row per probe (name, position, one value per depth step
// starting at depth 0, -1 where the probe stopped). The probes are combined per depth
// into the mean, the sample standard deviation (n - 1; 0 where only one probe reached
// that depth) and the count; depths no probe reached are dropped. metadata gets the
// probes' pooled lag-1 correlation over the depths every probe reached
// ("probe_lag1_correlation", at the lag "probe_lag_m" = the file's depth step).
MeasuredProfile parse_eijkelkamp(std::string_view content);

// Reads a file and parses it (format detected unless given). ProfileError also covers
// a file that cannot be opened.
MeasuredProfile load_profile_file(const std::string& path,
                                  std::optional<ProfileFormat> format = std::nullopt);

// Throws ProfileError unless the profile is usable: non-empty, equal lengths, finite
// values, depths >= 0 and strictly increasing, ci and sd >= 0, n >= 1. Parsers call it;
// call it on profiles built in code.
void validate_profile(const MeasuredProfile& profile);

// {"format", "depth_m", "ci_mpa", "sd_mpa", "n", "metadata"}; profile_from_json reads it
// back unchanged (and accepts everything parse_profile_json accepts).
nlohmann::json profile_to_json(const MeasuredProfile& profile);
MeasuredProfile profile_from_json(const nlohmann::json& value);

// CSV with header depth_m,ci_mpa,sd_mpa,n and numbers written so they read back exactly.
// Metadata, when wanted, goes in a leading '#' comment line, which parsers skip.
void write_profile_csv(std::ostream& out, const MeasuredProfile& profile, bool include_metadata = true);
std::string profile_to_csv(const MeasuredProfile& profile, bool include_metadata = true);

}  // namespace conedem
