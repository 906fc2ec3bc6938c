#pragma once
// How store records look in the API. One place, so every endpoint shows a run or a
// dataset the same way and docs/service.md describes one shape.
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "db/store.hpp"

namespace conedem {

// detail: also config, result, error (GET /api/jobs/{id}); the list leaves them out so a
// poll of the runs table stays small.
nlohmann::json run_json(const RunRecord& run, bool detail);
// detail: also the profile (GET /api/datasets/{id}).
nlohmann::json dataset_json(const DatasetRecord& dataset, bool detail);
nlohmann::json artefact_json(const ArtefactRecord& artefact);

template <typename T, typename F>
nlohmann::json page_json(const Page<T>& page, F&& item_json) {
  nlohmann::json items = nlohmann::json::array();
  for (const auto& item : page.items) items.push_back(item_json(item));
  return {{"items", std::move(items)}, {"total", page.total}, {"limit", page.limit}, {"offset", page.offset}};
}

// Seconds between two store timestamps ("2026-01-22T10:15:30.123Z"); nullopt when either
// does not parse.
std::optional<double> seconds_between(const std::string& from, const std::string& to);

}  // namespace conedem
