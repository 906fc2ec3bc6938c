#pragma once
// Inputs the CLI commands that write to a run database share (server/cmd_calibrate.cpp).
#include <string>

#include <nlohmann/json.hpp>

#include "db/store.hpp"
#include "optimizer/measured_profile.hpp"

namespace conedem::cli {

// A JSON file; malformed JSON is a ConfigError naming the file.
nlohmann::json read_json_file(const std::string& path);
// Stores the measured profile read from `path` as a dataset: its raw bytes, the parsed
// profile and its metadata, named after the file.
DatasetRecord add_dataset_file(RunStore& store, const std::string& path, const MeasuredProfile& data);

}  // namespace conedem::cli
