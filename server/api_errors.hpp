#pragma once
// The one error type the service layer throws towards HTTP. The HTTP layer turns it into
// `{"error": {"code", "message", "field"}}` with its status; every other exception is
// mapped there too (see http_server.cpp), so a handler never builds an error by hand.
#include <stdexcept>
#include <string>
#include <utility>

#include <nlohmann/json.hpp>

namespace conedem {

class ApiError : public std::runtime_error {
 public:
  ApiError(int status, std::string code, const std::string& message, std::string field = {})
      : std::runtime_error(message), status_(status), code_(std::move(code)), field_(std::move(field)) {}

  int status() const noexcept { return status_; }
  // Stable machine-readable code ("invalid_config", "not_found", ...), listed in docs/service.md.
  const std::string& code() const noexcept { return code_; }
  // Dotted path of the offending input ("config.container.side_m", "type"); empty when the
  // error is not about one field.
  const std::string& field() const noexcept { return field_; }
  // Seconds the client should wait before retrying (429); 0 when not set.
  int retry_after_s() const noexcept { return retry_after_s_; }
  ApiError& with_retry_after(int seconds) {
    retry_after_s_ = seconds;
    return *this;
  }

 private:
  int status_;
  std::string code_;
  std::string field_;
  int retry_after_s_ = 0;
};

inline ApiError bad_request(const std::string& code, const std::string& message, const std::string& field = {}) {
  return ApiError(400, code, message, field);
}
inline ApiError not_found(const std::string& message, const std::string& field = {}) {
  return ApiError(404, "not_found", message, field);
}
inline ApiError conflict(const std::string& message) { return ApiError(409, "conflict", message); }

// The error body the API returns; `field` is null when the error names none.
inline nlohmann::json error_body(const std::string& code, const std::string& message, const std::string& field = {}) {
  return nlohmann::json{
      {"error",
       {{"code", code}, {"message", message}, {"field", field.empty() ? nlohmann::json() : nlohmann::json(field)}}}};
}

}  // namespace conedem
