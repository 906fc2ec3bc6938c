#pragma once
// The HTTP layer over cpp-httplib: binding, connection threads, payload cap, the API token,
// error rendering and the static files of the dashboard. Routes are registered by
// api_routes.cpp; everything a handler throws is turned into the API's error body here.
//
// Debian's cpp-httplib is a compiled library, so its CPPHTTPLIB_* build macros cannot be
// changed from here: every limit below goes through a runtime setter instead.
#include <cstddef>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>

#include <httplib.h>
#include <nlohmann/json.hpp>

// httplib.h includes <resolv.h>, whose `_res` macro breaks Eigen (it names a parameter
// `_res`) in any file that includes Eigen after this header. Nothing here uses the resolver.
#ifdef _res
#undef _res
#endif

namespace conedem {

struct HttpOptions {
  std::string host = "127.0.0.1";  // loopback unless asked otherwise
  int port = 8080;                 // 0: an ephemeral port (see HttpServer::port())
  std::string token;               // empty: mutating endpoints need no token
  std::string web_dir;             // the dashboard's files; empty: none served
  std::size_t max_body_bytes = 16u << 20;
  // Each keep-alive connection holds one thread while it is open, so this bounds the
  // connections served at once (the library's default is 8).
  int threads = 96;
  int read_timeout_s = 10;
  int write_timeout_s = 10;
  int listen_backlog = 256;
};

class HttpServer {
 public:
  using Handler = std::function<void(const httplib::Request&, httplib::Response&)>;
  enum class Access { read, write };  // write: needs the token when one is configured

  explicit HttpServer(HttpOptions options);
  ~HttpServer();
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  void get(const std::string& pattern, Handler handler);
  void post(const std::string& pattern, Handler handler);
  void del(const std::string& pattern, Handler handler);
  // Serves web_dir for every other GET; call after the API routes (first match wins).
  void serve_static_files();

  // Binds host:port (throws std::runtime_error on failure); returns the port bound.
  int bind();
  // Serves until stop(); bind() first.
  void run();
  void stop();
  int port() const noexcept { return port_; }
  const HttpOptions& options() const noexcept { return options_; }

  // Sends a file of web_dir (relative path, already checked by the caller or a literal).
  void send_web_file(const std::string& relative, httplib::Response& res) const;

 private:
  class Server;  // httplib::Server with access to its listening socket
  Handler wrap(Access access, Handler handler) const;
  void check_token(const httplib::Request& req) const;
  void serve_static(const httplib::Request& req, httplib::Response& res) const;

  HttpOptions options_;
  std::filesystem::path web_root_;  // canonical; empty when no web_dir
  std::unique_ptr<Server> server_;
  int port_ = 0;
};

// Writes a JSON body with the given status.
void send_json(httplib::Response& res, int status, const nlohmann::json& body);

}  // namespace conedem
