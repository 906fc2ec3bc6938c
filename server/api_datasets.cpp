#include "server/api_datasets.hpp"

#include "optimizer/measured_profile.hpp"
#include "server/api_errors.hpp"

namespace conedem {

DatasetRecord DatasetService::upload(const DatasetUpload& upload) {
  if (upload.content.empty()) throw bad_request("invalid_dataset", "the upload is empty", "file");
  if (upload.name.size() > kMaxNameLength)
    throw bad_request("invalid_value", "name is longer than " + std::to_string(kMaxNameLength) + " characters", "name");

  std::optional<ProfileFormat> format;
  if (upload.format && !upload.format->empty()) {
    try {
      format = profile_format_from_string(*upload.format);
    } catch (const ProfileError& e) {
      throw bad_request("invalid_value", e.what(), "format");
    }
  }
  MeasuredProfile profile;
  try {
    profile = parse_profile(upload.content, format);
  } catch (const ProfileError& e) {
    // The parser locates the problem by line and column; the API field stays "file" so a
    // form can show the message next to its file input.
    throw bad_request("invalid_dataset", e.what(), "file");
  }

  NewDataset fresh;
  fresh.format = profile.format;
  fresh.name = upload.name.empty() ? profile.format + " upload " + utc_timestamp_now() : upload.name;
  fresh.raw.assign(upload.content.begin(), upload.content.end());
  fresh.profile = profile_to_json(profile);
  fresh.metadata = profile.metadata;
  return store_.add_dataset(fresh);
}

DatasetRecord DatasetService::get(std::int64_t id) {
  auto dataset = store_.get_dataset(id);
  if (!dataset) throw not_found("no dataset " + std::to_string(id));
  return std::move(*dataset);
}

Page<DatasetRecord> DatasetService::list(std::int64_t limit, std::int64_t offset) {
  return store_.list_datasets(limit, offset);
}

}  // namespace conedem
