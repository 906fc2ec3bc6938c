#pragma once
// Helpers for the API tests: a temporary folder, the service running in-process on an
// ephemeral loopback port, small job configs, and bounded waits. Every wait has a deadline,
// so a broken server fails a test instead of hanging the suite.
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <functional>
#include <set>
#include <string>
#include <thread>

#include <httplib.h>
#include <nlohmann/json.hpp>

#include "server/http_app.hpp"

namespace conedem::test {

namespace fs = std::filesystem;
using nlohmann::json;

class TempDir {
 public:
  explicit TempDir(const std::string& name) {
    static int counter = 0;
    path_ = fs::temp_directory_path() /
            ("conedem_srv_" + name + "_" + std::to_string(::getpid()) + "_" + std::to_string(++counter));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ignored;
    fs::remove_all(path_, ignored);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const fs::path& path() const { return path_; }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  fs::path path_;
};

// Options for a test service: its own database and run folder, an ephemeral port, quiet.
inline ServiceOptions test_options(const TempDir& dir) {
  ServiceOptions o;
  o.db_path = dir.file("conedem.db");
  o.http.port = 0;
  o.http.web_dir = std::string(CONEDEM_SOURCE_DIR) + "/web";
  o.http.threads = 16;
  o.jobs.data_dir = dir.file("runs");
  o.jobs.log = false;
  o.jobs.progress_interval = std::chrono::milliseconds(200);
  o.jobs.poll_interval = std::chrono::milliseconds(200);
  o.jobs.code_version = "test";
  return o;
}

// The service in this process, serving on a background thread until destroyed.
class RunningService {
 public:
  explicit RunningService(ServiceOptions options) : app_(std::move(options)) {
    port_ = app_.start();
    thread_ = std::thread([this] { app_.run(); });
  }
  ~RunningService() { stop(); }
  RunningService(const RunningService&) = delete;
  RunningService& operator=(const RunningService&) = delete;

  void stop() {
    if (!thread_.joinable()) return;
    app_.stop();
    thread_.join();
  }
  ServiceApp& app() { return app_; }
  int port() const { return port_; }
  httplib::Client client() const { return make_client(port_); }

  static httplib::Client make_client(int port) {
    httplib::Client c("127.0.0.1", port);
    c.set_connection_timeout(5, 0);
    c.set_read_timeout(30, 0);
    c.set_write_timeout(30, 0);
    return c;
  }

 private:
  ServiceApp app_;
  int port_ = 0;
  std::thread thread_;
};

// The body of a response as JSON; a failed request (no response at all) fails the test.
inline json body_of(const httplib::Result& r) {
  if (!r) throw std::runtime_error("no response: " + httplib::to_string(r.error()));
  return r->body.empty() ? json() : json::parse(r->body);
}

inline int status_of(const httplib::Result& r) { return r ? r->status : -1; }

// A settle job of ~170 particles that finishes in a few seconds.
inline json tiny_settle_config() {
  return json{{"container", {{"side_m", 0.03}, {"height_m", 0.03}}},
              {"particles", {{"radius_min_m", 0.0025}, {"radius_max_m", 0.003}}}};
}

// The same sample with a convergence target it never reaches: it runs until cancelled
// (or for hours), checking its cancel flag every 500 steps (milliseconds).
inline json endless_settle_config() {
  json c = tiny_settle_config();
  c["settle"] = {{"ratio_target", 1e-12}, {"max_steps", 1000000000000LL}};
  return c;
}

inline std::string job_body(const json& config, const std::string& type = "settle") {
  return json{{"type", type}, {"config", config}}.dump();
}

// Polls until pred() holds or the deadline passes; returns whether it held.
inline bool wait_until(const std::function<bool()>& pred, std::chrono::milliseconds timeout,
                       std::chrono::milliseconds every = std::chrono::milliseconds(50)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (pred()) return true;
    std::this_thread::sleep_for(every);
  }
  return pred();
}

// Polls GET /api/jobs/{id} until its status is one of `statuses`; returns the last body.
inline json wait_for_status(httplib::Client& c, long long id, const std::set<std::string>& statuses,
                            std::chrono::milliseconds timeout) {
  json last;
  wait_until(
      [&] {
        auto r = c.Get(("/api/jobs/" + std::to_string(id)).c_str());
        if (!r || r->status != 200) return false;
        last = json::parse(r->body);
        return statuses.count(last["status"].get<std::string>()) > 0;
      },
      timeout, std::chrono::milliseconds(50));
  return last;
}

inline std::string eijkelkamp_path() {
  return std::string(CONEDEM_REPO_DIR) + "/data/eijkelkamp/harper_adams_2026-01-22.txt";
}

}  // namespace conedem::test
