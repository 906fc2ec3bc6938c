#pragma once
// Numeric CSV files of a run folder as columns (GET /api/jobs/{id}/curves, the penetration
// profile's raw samples).
#include <string>

#include <nlohmann/json.hpp>

namespace conedem {

// A numeric CSV with a header line, as column name -> values. A short last line (a file
// still being written) is dropped; a non-numeric cell becomes null. Throws when unreadable.
nlohmann::json csv_columns(const std::string& path);

}  // namespace conedem
