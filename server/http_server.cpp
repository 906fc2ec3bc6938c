#include "server/http_server.hpp"

#include <sys/socket.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <thread>

#include "db/store.hpp"
#include "optimizer/measured_profile.hpp"
#include "server/api_errors.hpp"
#include "solver/types.hpp"

namespace conedem {

namespace fs = std::filesystem;
using nlohmann::json;

// httplib::Server listens with the backlog compiled into the library (5), so a burst of
// connections (a dashboard plus a load test) overflows the accept queue and clients wait
// a full SYN retransmission. Linux lets listen() be called again on a listening socket to
// change the backlog; the socket is only reachable from a subclass.
class HttpServer::Server : public httplib::Server {
 public:
  void raise_backlog(int backlog) { ::listen(svr_sock_, backlog); }

  // stop() of the library does nothing until its accept loop has started; these flags make
  // a stop that races with run() still end it.
  std::atomic<bool> stop_requested{false};
  std::atomic<bool> run_active{false};
};

namespace {

const char* status_code_name(int status) {
  switch (status) {
    case 400: return "bad_request";
    case 401: return "unauthorized";
    case 404: return "not_found";
    case 405: return "method_not_allowed";
    case 413: return "payload_too_large";
    case 414: return "uri_too_long";
    case 429: return "queue_full";
    default: return status >= 500 ? "internal_error" : "error";
  }
}

// Compares in time independent of where the strings differ, so response timing does not
// reveal how much of a guessed token was right.
bool equal_constant_time(const std::string& presented, const std::string& secret) {
  unsigned char diff = presented.size() == secret.size() ? 0 : 1;
  for (size_t k = 0; k < presented.size(); ++k)
    diff |= static_cast<unsigned char>(presented[k] ^ secret[k % secret.size()]);
  return diff == 0;
}

std::string content_type_of(const fs::path& path) {
  const std::string ext = path.extension().string();
  if (ext == ".html") return "text/html; charset=utf-8";
  if (ext == ".js" || ext == ".mjs") return "text/javascript; charset=utf-8";
  if (ext == ".css") return "text/css; charset=utf-8";
  if (ext == ".json") return "application/json";
  if (ext == ".svg") return "image/svg+xml";
  if (ext == ".png") return "image/png";
  if (ext == ".ico") return "image/x-icon";
  if (ext == ".txt" || ext == ".md") return "text/plain; charset=utf-8";
  return "application/octet-stream";
}

// A request path that may name a file below the web root: no "..", no hidden files
// (".git"), no backslashes or NUL bytes (the library has already percent-decoded it).
bool is_safe_web_path(const std::string& path) {
  if (path.empty() || path[0] != '/') return false;
  if (path.find('\0') != std::string::npos || path.find('\\') != std::string::npos) return false;
  std::stringstream segments(path.substr(1));
  std::string segment;
  while (std::getline(segments, segment, '/')) {
    if (segment.empty()) continue;
    if (segment[0] == '.') return false;  // ".", "..", dot files
  }
  return true;
}

bool is_within(const fs::path& root, const fs::path& path) {
  auto r = root.begin(), p = path.begin();
  for (; r != root.end(); ++r, ++p) {
    if (p == path.end() || *p != *r) return false;
  }
  return true;
}

void send_error(httplib::Response& res, int status, const std::string& code, const std::string& message,
                const std::string& field = {}) {
  send_json(res, status, error_body(code, message, field));
}

}  // namespace

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  // Replacement instead of throwing on invalid UTF-8 (a file name, a user's message).
  res.set_content(body.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
  res.set_header("Cache-Control", "no-store");
}

HttpServer::HttpServer(HttpOptions options) : options_(std::move(options)), server_(std::make_unique<Server>()) {
  if (!options_.web_dir.empty()) {
    std::error_code ec;
    web_root_ = fs::canonical(options_.web_dir, ec);
    if (ec) throw std::runtime_error("web folder " + options_.web_dir + " does not exist");
  }
  const size_t threads = static_cast<size_t>(std::max(1, options_.threads));
  server_->new_task_queue = [threads] { return new httplib::ThreadPool(threads); };
  server_->set_payload_max_length(options_.max_body_bytes);
  server_->set_read_timeout(options_.read_timeout_s, 0);
  server_->set_write_timeout(options_.write_timeout_s, 0);
  // The library closes a connection after 5 requests by default; pollers and load tests
  // would pay a reconnect every 5 requests.
  server_->set_keep_alive_max_count(10000);
  server_->set_keep_alive_timeout(5);
  // The library sends headers and body in separate writes; with Nagle's algorithm on, the
  // body then waits for the client's delayed ACK (40 ms on Linux) on every keep-alive request.
  server_->set_tcp_nodelay(true);
  server_->set_default_headers({{"X-Content-Type-Options", "nosniff"}});

  // Responses the library produces itself (no route, body over the cap) have no body: give
  // them the API's error shape. Responses that already carry one are left alone.
  server_->set_error_handler(httplib::Server::HandlerWithResponse([](const httplib::Request& req,
                                                                     httplib::Response& res) {
    if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
    std::string message = "request failed";
    if (res.status == 404) message = "no such resource: " + req.method + " " + req.path;
    if (res.status == 413) message = "the request body is larger than this server accepts";
    if (res.status == 400) {
      // The library refuses a POST that has neither Content-Length nor chunked encoding
      // before any route runs (curl -X POST without -d sends such requests).
      const bool no_length = !req.has_header("Content-Length") && !req.has_header("Transfer-Encoding");
      message = (req.method == "POST" || req.method == "PUT") && no_length
                    ? "a " + req.method + " request needs a Content-Length header (0 for an empty body)"
                    : "malformed request";
    }
    send_error(res, res.status, status_code_name(res.status), message);
    return httplib::Server::HandlerResponse::Handled;
  }));
  // Backstop only: wrap() already catches everything a handler throws.
  server_->set_exception_handler([](const httplib::Request&, httplib::Response& res, std::exception_ptr) {
    send_error(res, 500, "internal_error", "internal error");
  });
}

HttpServer::~HttpServer() { stop(); }

void HttpServer::check_token(const httplib::Request& req) const {
  if (options_.token.empty()) return;
  std::string presented;
  const std::string auth = req.get_header_value("Authorization");
  if (auth.rfind("Bearer ", 0) == 0) presented = auth.substr(7);
  if (presented.empty()) presented = req.get_header_value("X-API-Token");
  if (presented.empty() || !equal_constant_time(presented, options_.token))
    throw ApiError(401, "unauthorized", "this endpoint needs the API token (Authorization: Bearer TOKEN)");
}

HttpServer::Handler HttpServer::wrap(Access access, Handler handler) const {
  return [this, access, handler = std::move(handler)](const httplib::Request& req, httplib::Response& res) {
    try {
      if (access == Access::write) check_token(req);
      handler(req, res);
    } catch (const ApiError& e) {
      send_error(res, e.status(), e.code(), e.what(), e.field());
      if (e.retry_after_s() > 0) res.set_header("Retry-After", std::to_string(e.retry_after_s()));
      if (e.status() == 401) res.set_header("WWW-Authenticate", "Bearer");
    } catch (const json::parse_error& e) {
      send_error(res, 400, "malformed_json", std::string("the body is not valid JSON: ") + e.what(), "body");
    } catch (const ConfigError& e) {
      send_error(res, 400, "invalid_config", e.detail(), e.field());
    } catch (const ProfileError& e) {
      send_error(res, 400, "invalid_dataset", e.what(), "file");
    } catch (const NotFoundError& e) {
      send_error(res, 404, "not_found", e.what());
    } catch (const ConflictError& e) {
      send_error(res, 409, "conflict", e.what());
    } catch (const std::invalid_argument& e) {
      send_error(res, 400, "invalid_value", e.what());
    } catch (const json::exception& e) {
      send_error(res, 400, "invalid_value", e.what());
    } catch (const std::exception& e) {
      std::fprintf(stderr, "conedem serve: %s %s failed: %s\n", req.method.c_str(), req.path.c_str(), e.what());
      send_error(res, 500, "internal_error", "internal error; see the server log");
    }
  };
}

void HttpServer::get(const std::string& pattern, Handler handler) {
  server_->Get(pattern, wrap(Access::read, std::move(handler)));
}
void HttpServer::post(const std::string& pattern, Handler handler) {
  server_->Post(pattern, wrap(Access::write, std::move(handler)));
}
void HttpServer::del(const std::string& pattern, Handler handler) {
  server_->Delete(pattern, wrap(Access::write, std::move(handler)));
}

void HttpServer::serve_static_files() {
  server_->Get(R"(/.*)", wrap(Access::read, [this](const httplib::Request& req, httplib::Response& res) {
                 serve_static(req, res);
               }));
}

void HttpServer::send_web_file(const std::string& relative, httplib::Response& res) const {
  if (web_root_.empty()) throw not_found("this server serves no web folder");
  const fs::path file = web_root_ / relative;
  std::ifstream in(file, std::ios::binary);
  if (!in || !fs::is_regular_file(file)) throw not_found("no such file: /" + relative);
  std::ostringstream bytes;
  bytes << in.rdbuf();
  res.status = 200;
  res.set_content(bytes.str(), content_type_of(file).c_str());
  // The dashboard changes with the server; stale cached scripts would talk to a new API.
  res.set_header("Cache-Control", "no-cache");
}

void HttpServer::serve_static(const httplib::Request& req, httplib::Response& res) const {
  if (req.path == "/api" || req.path.rfind("/api/", 0) == 0) throw not_found("no such endpoint: " + req.path);
  std::string path = req.path == "/" ? "/index.html" : req.path;
  if (!is_safe_web_path(path)) throw not_found("no such file: " + req.path);
  if (web_root_.empty()) throw not_found("this server serves no web folder");
  // Canonical form resolves symbolic links too, so a link inside web/ cannot lead out of it.
  // Relative to the root: "//etc/passwd" must not become the absolute path /etc/passwd.
  const size_t start = path.find_first_not_of('/');
  const std::string relative = start == std::string::npos ? "index.html" : path.substr(start);
  std::error_code ec;
  const fs::path file = fs::weakly_canonical(web_root_ / relative, ec);
  if (ec || !is_within(web_root_, file) || !fs::is_regular_file(file)) throw not_found("no such file: " + req.path);
  send_web_file(fs::relative(file, web_root_).string(), res);
  res.set_header("X-Frame-Options", "DENY");
  res.set_header("Content-Security-Policy",
                 "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; object-src 'none'");
}

int HttpServer::bind() {
  if (options_.port < 0 || options_.port > 65535) throw std::runtime_error("port must be in 0..65535");
  if (options_.port == 0) {
    port_ = server_->bind_to_any_port(options_.host);
    if (port_ <= 0) throw std::runtime_error("cannot bind " + options_.host + " to a free port");
  } else {
    if (!server_->bind_to_port(options_.host, options_.port))
      throw std::runtime_error("cannot bind " + options_.host + ":" + std::to_string(options_.port) +
                               " (in use, or not an address of this machine)");
    port_ = options_.port;
  }
  server_->raise_backlog(options_.listen_backlog);
  return port_;
}

void HttpServer::run() {
  server_->run_active = true;
  if (!server_->stop_requested) server_->listen_after_bind();
  server_->run_active = false;
}

void HttpServer::stop() {
  server_->stop_requested = true;
  // Wait (briefly) for run() to reach the accept loop, the only state the library's stop() acts on.
  for (int k = 0; k < 5000 && server_->run_active && !server_->is_running(); ++k)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  server_->stop();
}

}  // namespace conedem
