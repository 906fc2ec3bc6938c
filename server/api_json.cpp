#include "server/api_json.hpp"

#include <cstdio>
#include <ctime>

namespace conedem {

using nlohmann::json;

namespace {

// Milliseconds since the epoch of a store timestamp.
std::optional<long long> epoch_ms(const std::string& text) {
  std::tm tm{};
  int ms = 0;
  if (std::sscanf(text.c_str(), "%d-%d-%dT%d:%d:%d.%dZ", &tm.tm_year, &tm.tm_mon, &tm.tm_mday, &tm.tm_hour,
                  &tm.tm_min, &tm.tm_sec, &ms) != 7)
    return std::nullopt;
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  return static_cast<long long>(timegm(&tm)) * 1000 + ms;
}

json optional_text(const std::optional<std::string>& text) { return text ? json(*text) : json(); }

}  // namespace

std::optional<double> seconds_between(const std::string& from, const std::string& to) {
  const auto a = epoch_ms(from), b = epoch_ms(to);
  if (!a || !b) return std::nullopt;
  return static_cast<double>(*b - *a) / 1000.0;
}

json run_json(const RunRecord& run, bool detail) {
  json j{{"id", run.id},
         {"type", to_string(run.type)},
         {"status", to_string(run.status)},
         {"dataset_id", run.dataset_id ? json(*run.dataset_id) : json()},
         {"progress", run.progress},
         {"message", run.message},
         {"created_at", run.created_at},
         {"started_at", optional_text(run.started_at)},
         {"finished_at", optional_text(run.finished_at)},
         {"code_version", run.code_version}};
  // Elapsed: start to finish, or start to now while the run is in progress.
  json elapsed;
  if (run.started_at) {
    const std::string end = run.finished_at.value_or(utc_timestamp_now());
    if (const auto s = seconds_between(*run.started_at, end)) elapsed = *s;
  }
  j["elapsed_s"] = elapsed;
  if (detail) {
    j["config"] = run.config;
    j["result"] = run.result;
    j["error"] = run.error;
  }
  return j;
}

json dataset_json(const DatasetRecord& d, bool detail) {
  json j{{"id", d.id},
         {"name", d.name},
         {"format", d.format},
         {"size_bytes", d.raw_size_bytes},
         {"created_at", d.created_at},
         {"metadata", d.metadata}};
  const json& depths = d.profile.value("depth_m", json::array());
  j["n_depths"] = depths.size();
  j["depth_min_m"] = depths.empty() ? json() : depths.front();
  j["depth_max_m"] = depths.empty() ? json() : depths.back();
  if (detail) j["profile"] = d.profile;
  return j;
}

json artefact_json(const ArtefactRecord& a) {
  return json{{"name", a.name},
              {"media_type", a.media_type},
              {"size_bytes", a.size_bytes},
              {"created_at", a.created_at},
              {"url", "/api/jobs/" + std::to_string(a.run_id) + "/artifacts/" + a.name}};
}

}  // namespace conedem
