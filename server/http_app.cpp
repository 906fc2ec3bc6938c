#include "server/http_app.hpp"

namespace conedem {

ServiceApp::ServiceApp(ServiceOptions options)
    : store_(std::make_unique<RunStore>(options.db_path)),
      datasets_(std::make_unique<DatasetService>(*store_)),
      jobs_(std::make_unique<JobService>(*store_, options.jobs)),
      http_(std::make_unique<HttpServer>(options.http)) {
  register_api_routes(*http_, *jobs_, *datasets_);
  http_->serve_static_files();
}

ServiceApp::~ServiceApp() { stop(); }

int ServiceApp::start() {
  const int port = http_->bind();
  requeued_ = jobs_->start();
  return port;
}

void ServiceApp::run() { http_->run(); }

void ServiceApp::stop() {
  http_->stop();
  jobs_->stop();
}

}  // namespace conedem
