#pragma once
// The service assembled: run store, dataset and job services, HTTP server with the API
// routes and the dashboard. `conedem serve` and the in-process API tests both use it.
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "db/store.hpp"
#include "server/api_datasets.hpp"
#include "server/http_server.hpp"
#include "server/job_service.hpp"

namespace conedem {

struct ServiceOptions {
  std::string db_path = "var/conedem.db";  // or ":memory:"
  HttpOptions http;
  JobServiceOptions jobs;
};

class ServiceApp {
 public:
  explicit ServiceApp(ServiceOptions options);
  ~ServiceApp();
  ServiceApp(const ServiceApp&) = delete;
  ServiceApp& operator=(const ServiceApp&) = delete;

  // Binds the port (fails before touching the queue if it is taken), then recovers
  // interrupted runs and starts the workers. Returns the port bound.
  int start();
  // Serves HTTP until stop(); start() first.
  void run();
  // Stops accepting requests, then cancels running jobs (they become interrupted). Idempotent.
  void stop();

  RunStore& store() noexcept { return *store_; }
  DatasetService& datasets() noexcept { return *datasets_; }
  JobService& jobs() noexcept { return *jobs_; }
  HttpServer& http() noexcept { return *http_; }
  int port() const noexcept { return http_->port(); }
  // Runs put back in the queue by start().
  const std::vector<std::int64_t>& requeued() const noexcept { return requeued_; }

 private:
  // Declared in dependency order: destroyed HTTP first, store last.
  std::unique_ptr<RunStore> store_;
  std::unique_ptr<DatasetService> datasets_;
  std::unique_ptr<JobService> jobs_;
  std::unique_ptr<HttpServer> http_;
  std::vector<std::int64_t> requeued_;
};

// Registers every /api route on http (api_routes.cpp).
void register_api_routes(HttpServer& http, JobService& jobs, DatasetService& datasets);

}  // namespace conedem
