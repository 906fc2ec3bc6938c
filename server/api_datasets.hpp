#pragma once
// Uploaded measured profiles: parsed and validated once on upload (format detected or
// named), stored raw next to the parsed profile, listed and read back.
#include <cstdint>
#include <optional>
#include <string>

#include "db/store.hpp"

namespace conedem {

struct DatasetUpload {
  std::string content;                // the file exactly as received
  std::optional<std::string> format;  // "csv", "json", "eijkelkamp"; absent: detected
  std::string name;                   // empty: derived from the format and the time
};

class DatasetService {
 public:
  explicit DatasetService(RunStore& store) : store_(store) {}

  // Throws ApiError 400 naming the field (format, name, or the line and column of the file).
  DatasetRecord upload(const DatasetUpload& upload);
  DatasetRecord get(std::int64_t id);  // ApiError 404
  Page<DatasetRecord> list(std::int64_t limit, std::int64_t offset);

  static constexpr std::size_t kMaxNameLength = 200;

 private:
  RunStore& store_;
};

}  // namespace conedem
