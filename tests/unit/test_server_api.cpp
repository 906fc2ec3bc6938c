// REST API over loopback, service in-process on an ephemeral port: each endpoint's happy
// path, every kind of bad input (answered 4xx with the error shape, never 500), the token,
// the payload cap, static-file confinement, cancel, concurrency and the queue bound.
#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <atomic>
#include <fstream>
#include <mutex>
#include <regex>
#include <set>

#include "solver/output.hpp"
#include "solver/scenario.hpp"
#include "test_server_util.hpp"

using namespace conedem;
using namespace conedem::test;
using namespace std::chrono_literals;

namespace {

// The error object of a 4xx answer, checked for the documented shape.
json error_of(const httplib::Result& r) {
  const json body = body_of(r);
  REQUIRE(body.contains("error"));
  const json& e = body["error"];
  CHECK(e["code"].is_string());
  CHECK(e["message"].is_string());
  CHECK((e["field"].is_null() || e["field"].is_string()));
  return e;
}

// Sends raw request bytes and returns the raw answer: the library's client would normalise
// some of the paths the traversal test needs to send as they are.
std::string raw_http(int port, const std::string& request) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  REQUIRE(fd >= 0);
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  REQUIRE(::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0);
  REQUIRE(::send(fd, request.data(), request.size(), 0) == static_cast<ssize_t>(request.size()));
  // Read one whole response (headers, then Content-Length bytes), or until the peer closes.
  std::string answer;
  char buf[4096];
  for (ssize_t n; (n = ::recv(fd, buf, sizeof buf, 0)) > 0;) {
    answer.append(buf, static_cast<size_t>(n));
    const size_t end = answer.find("\r\n\r\n");
    if (end == std::string::npos) continue;
    std::smatch m;
    const std::string head = answer.substr(0, end);
    if (std::regex_search(head, m, std::regex("Content-Length: (\\d+)", std::regex::icase)) &&
        answer.size() >= end + 4 + std::stoul(m[1].str()))
      break;
  }
  ::close(fd);
  return answer;
}

long long submit(httplib::Client& c, const json& config) {
  auto r = c.Post("/api/jobs", job_body(config), "application/json");
  REQUIRE(status_of(r) == 202);
  return body_of(r)["id"].get<long long>();
}

}  // namespace

TEST_CASE("health, version, OpenAPI document, job types and defaults", "[server]") {
  TempDir dir("meta");
  RunningService svc(test_options(dir));
  auto c = svc.client();

  const json health = body_of(c.Get("/api/health"));
  CHECK(health["status"] == "ok");
  CHECK(health["workers"] == 1);
  CHECK(health["queued"] == 0);

  const json version = body_of(c.Get("/api/version"));
  CHECK(version["version"] == CONEDEM_VERSION);

  // The OpenAPI document is served and documents every route the server has.
  auto doc_r = c.Get("/api/openapi.json");
  REQUIRE(status_of(doc_r) == 200);
  const json doc = body_of(doc_r);
  CHECK(doc["openapi"].get<std::string>().rfind("3.", 0) == 0);
  for (const char* path :
       {"/api/health", "/api/version", "/api/defaults", "/api/job-types", "/api/datasets", "/api/datasets/{id}",
        "/api/jobs", "/api/jobs/{id}", "/api/jobs/{id}/cancel", "/api/jobs/{id}/profile", "/api/jobs/{id}/iterations",
        "/api/jobs/{id}/curves", "/api/jobs/{id}/artifacts", "/api/jobs/{id}/artifacts/{name}"}) {
    INFO(path);
    CHECK(doc["paths"].contains(path));
  }

  const json types = body_of(c.Get("/api/job-types"));
  std::set<std::string> names;
  for (const auto& t : types["types"]) names.insert(t["type"].get<std::string>());
  CHECK(names == std::set<std::string>{"calibration", "diagnosis", "penetration", "settle", "shear", "sweep"});
  for (const auto& t : types["types"])
    CHECK(t["needs_dataset"] == (t["type"] == "calibration" || t["type"] == "diagnosis"));

  // The defaults are the solver's own resolved defaults, so the form starts from the truth.
  const json defaults = body_of(c.Get("/api/defaults?type=settle"));
  CHECK(defaults["config"] == scenario_to_json(Scenario{}));
  // Every type's defaults are a valid submission of that type (calibration needs a dataset).
  for (const char* type : {"penetration", "shear", "sweep", "calibration", "diagnosis"}) {
    INFO(type);
    auto d = c.Get((std::string("/api/defaults?type=") + type).c_str());
    REQUIRE(status_of(d) == 200);
    CHECK(body_of(d)["config"].is_object());
  }
  CHECK(body_of(c.Get("/api/defaults?type=calibration"))["config"]["calibration"]["parameters"].size() == 2);
  auto bad = c.Get("/api/defaults?type=warp");
  CHECK(status_of(bad) == 400);
  CHECK(error_of(bad)["field"] == "type");
}

TEST_CASE("datasets: raw upload with detection, named format, multipart form, list and get", "[server]") {
  TempDir dir("datasets");
  RunningService svc(test_options(dir));
  auto c = svc.client();
  const std::string export_text = read_text_file(eijkelkamp_path());

  // The real Eijkelkamp export, format detected.
  auto r1 = c.Post("/api/datasets?name=harper", export_text, "text/plain");
  REQUIRE(status_of(r1) == 201);
  const json d1 = body_of(r1);
  CHECK(d1["format"] == "eijkelkamp");
  CHECK(d1["name"] == "harper");
  CHECK(d1["metadata"]["probe_count"] == 16);
  CHECK(d1["n_depths"].get<int>() > 50);
  CHECK(r1->get_header_value("Location") == "/api/datasets/" + std::to_string(d1["id"].get<int>()));

  // CSV, format named in the query.
  auto r2 = c.Post("/api/datasets?format=csv&name=two%20depths", "depth_m,ci_mpa\n0.01,0.5\n0.02,0.7\n", "text/csv");
  REQUIRE(status_of(r2) == 201);
  CHECK(body_of(r2)["format"] == "csv");
  CHECK(body_of(r2)["name"] == "two depths");

  // Multipart form, as the dashboard sends it; the name defaults to the file name.
  httplib::MultipartFormDataItems form = {{"file", export_text, "harper.txt", "text/plain"}};
  auto r3 = c.Post("/api/datasets", form);
  REQUIRE(status_of(r3) == 201);
  CHECK(body_of(r3)["name"] == "harper.txt");
  CHECK(body_of(r3)["format"] == "eijkelkamp");

  const json list = body_of(c.Get("/api/datasets"));
  CHECK(list["total"] == 3);
  CHECK(list["items"].size() == 3);
  CHECK_FALSE(list["items"][0].contains("profile"));  // the list stays small
  CHECK(body_of(c.Get("/api/datasets?limit=1&offset=1"))["items"].size() == 1);

  const json one = body_of(c.Get(("/api/datasets/" + std::to_string(d1["id"].get<int>())).c_str()));
  CHECK(one["profile"]["depth_m"].size() == one["profile"]["ci_mpa"].size());
  CHECK(one["profile"]["depth_m"][0] == 0.0);

  SECTION("bad uploads name what is wrong") {
    auto bad_csv = c.Post("/api/datasets?format=csv", "depth_m,ci_mpa\n0.01,abc\n", "text/csv");
    CHECK(status_of(bad_csv) == 400);
    CHECK(error_of(bad_csv)["code"] == "invalid_dataset");
    CHECK(error_of(bad_csv)["field"] == "file");
    auto bad_format = c.Post("/api/datasets?format=xml", "depth_m,ci_mpa\n0.01,1\n", "text/csv");
    CHECK(status_of(bad_format) == 400);
    CHECK(error_of(bad_format)["field"] == "format");
    auto empty = c.Post("/api/datasets", "", "text/plain");
    CHECK(status_of(empty) == 400);
    auto no_file = c.Post("/api/datasets", httplib::MultipartFormDataItems{{"name", "x", "", ""}});
    CHECK(status_of(no_file) == 400);
    CHECK(error_of(no_file)["field"] == "file");
    auto long_name = c.Post(("/api/datasets?name=" + std::string(300, 'n')).c_str(), "depth_m,ci_mpa\n0.01,1\n", "text/csv");
    CHECK(status_of(long_name) == 400);
    CHECK(error_of(long_name)["field"] == "name");
    CHECK(status_of(c.Get("/api/datasets/999")) == 404);
    CHECK(status_of(c.Get("/api/datasets?limit=0")) == 400);
    CHECK(body_of(c.Get("/api/datasets"))["total"] == 3);  // nothing stored by the failures
  }
}

TEST_CASE("a settle job runs to success, with its result, files and curves", "[server]") {
  TempDir dir("settle");
  RunningService svc(test_options(dir));
  auto c = svc.client();

  const long long id = submit(c, tiny_settle_config());
  const json done = wait_for_status(c, id, {"succeeded", "failed"}, 120s);
  REQUIRE(done["status"] == "succeeded");
  CHECK(done["progress"] == 1.0);
  CHECK(done["result"]["n_particles"].get<int>() > 50);
  CHECK(done["result"]["converged"] == true);
  CHECK(done["elapsed_s"].get<double>() > 0.0);
  CHECK(done["started_at"].is_string());
  CHECK(done["finished_at"].is_string());
  // The stored config is the fully resolved one: defaults filled in for every missing key.
  CHECK(done["config"] == scenario_to_json(scenario_from_json(tiny_settle_config())));

  std::set<std::string> names;
  for (const auto& a : done["artifacts"]) names.insert(a["name"].get<std::string>());
  CHECK(names.count("settle.csv"));
  CHECK(names.count("summary.json"));
  CHECK(names.count("settle.pvd"));
  CHECK(names.count("settle_00000.vtu"));

  const std::string base = "/api/jobs/" + std::to_string(id);
  auto csv = c.Get((base + "/artifacts/settle.csv").c_str());
  REQUIRE(status_of(csv) == 200);
  CHECK(csv->get_header_value("Content-Type") == "text/csv");
  CHECK(csv->body.rfind("step,", 0) == 0);
  auto vtu = c.Get((base + "/artifacts/settle_00000.vtu").c_str());
  REQUIRE(status_of(vtu) == 200);
  CHECK(vtu->body.find("VTKFile") != std::string::npos);
  CHECK(body_of(c.Get((base + "/artifacts").c_str()))["items"].size() == names.size());
  CHECK(status_of(c.Get((base + "/artifacts/nothing.csv").c_str())) == 404);

  const json curves = body_of(c.Get((base + "/curves").c_str()));
  REQUIRE(curves["curves"].size() == 1);
  const json& cols = curves["curves"][0]["columns"];
  CHECK(cols["step"].size() > 5);
  CHECK(cols["step"].size() == cols["unbalanced_ratio"].size());

  // Outputs a settle job does not have: a clear 404, not an empty success.
  auto profile = c.Get((base + "/profile").c_str());
  CHECK(status_of(profile) == 404);
  CHECK(error_of(profile)["code"] == "not_available");
  auto iterations = c.Get((base + "/iterations").c_str());
  CHECK(status_of(iterations) == 404);
  CHECK(error_of(iterations)["code"] == "not_available");

  // Listing with filters and pagination.
  const json ok = body_of(c.Get("/api/jobs?status=succeeded&type=settle"));
  CHECK(ok["total"] == 1);
  CHECK(ok["items"][0]["id"] == id);
  CHECK_FALSE(ok["items"][0].contains("config"));
  CHECK(body_of(c.Get("/api/jobs?status=failed"))["total"] == 0);
  CHECK(body_of(c.Get("/api/jobs?limit=1&offset=0"))["items"].size() == 1);
  CHECK(body_of(c.Get("/api/jobs?limit=1&offset=1"))["items"].size() == 0);

  // A finished job cannot be cancelled; it can be deleted, files and all.
  CHECK(status_of(c.Post((base + "/cancel").c_str(), "", "application/json")) == 409);
  const fs::path work = dir.path() / "runs" / std::to_string(id);
  CHECK(fs::exists(work / "settle.csv"));
  CHECK(status_of(c.Delete(base.c_str())) == 200);
  CHECK(status_of(c.Get(base.c_str())) == 404);
  CHECK_FALSE(fs::exists(work));
}

TEST_CASE("bad job submissions are rejected with the field named and nothing queued", "[server]") {
  TempDir dir("badjobs");
  ServiceOptions options = test_options(dir);
  options.jobs.max_particles = 50000;
  RunningService svc(options);
  auto c = svc.client();

  struct Case {
    std::string body;
    std::string code;
    std::string field;  // empty: the error names no field
  };
  const std::vector<Case> cases = {
      {R"({"type": "settle", "config": {)", "malformed_json", "body"},
      {"", "malformed_json", "body"},
      {"not json at all", "malformed_json", "body"},
      {R"([1, 2, 3])", "invalid_body", ""},
      {R"({"type": "settle", "colour": "red"})", "unknown_field", "colour"},
      {R"({"config": {}})", "missing_field", "type"},
      {R"({"type": 7})", "invalid_type", "type"},
      {R"({"type": "diagnosis"})", "missing_field", "dataset_id"},
      {R"({"type": "teleport"})", "unsupported_type", "type"},
      {R"({"type": "settle", "config": [1]})", "invalid_type", "config"},
      {R"({"type": "settle", "config": {"contianer": {}}})", "invalid_config", "config.contianer"},
      {R"({"type": "settle", "config": {"container": {"side_m": "wide"}}})", "invalid_config", "config.container.side_m"},
      {R"({"type": "settle", "config": {"particles": {"friction": -0.5}}})", "invalid_config", "config.particles.friction"},
      {R"({"type": "settle", "config": {"threads": 1.5}})", "invalid_config", "config.threads"},
      {R"({"type": "settle", "config": {"layers": [{"bottom_depth_m": -1}]}})", "invalid_config",
       "config.layers[0].bottom_depth_m"},
      {R"({"type": "settle", "config": {"container": {"side_m": 0.01}}})", "invalid_config", "config.container.side_m"},
      // About 2.4 million particles in a 0.5 m box: above the cap, refused before queueing.
      {R"({"type": "settle", "config": {"container": {"side_m": 0.5, "height_m": 0.5}}})", "too_many_particles", "config"},
      {R"({"type": "settle", "config": {"particles": {"count": 60000}}})", "too_many_particles",
       "config.particles.count"},
      {R"({"type": "settle", "dataset_id": "one"})", "invalid_type", "dataset_id"},
      {R"({"type": "settle", "dataset_id": -3})", "invalid_type", "dataset_id"},
      {R"({"type": "settle", "dataset_id": 999})", "unknown_dataset", "dataset_id"},
  };
  for (const auto& k : cases) {
    INFO("body: " << k.body);
    auto r = c.Post("/api/jobs", k.body, "application/json");
    CHECK(status_of(r) == 400);
    const json e = error_of(r);
    CHECK(e["code"] == k.code);
    if (k.field.empty()) {
      CHECK(e["field"].is_null());
    } else {
      CHECK(e["field"] == k.field);
    }
  }
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 0);
}

TEST_CASE("bad query parameters, unknown ids and unknown routes", "[server]") {
  TempDir dir("badquery");
  RunningService svc(test_options(dir));
  auto c = svc.client();

  auto status = c.Get("/api/jobs?status=finished");
  CHECK(status_of(status) == 400);
  CHECK(error_of(status)["field"] == "status");
  auto type = c.Get("/api/jobs?type=warp");
  CHECK(status_of(type) == 400);
  CHECK(error_of(type)["field"] == "type");
  for (const char* q : {"/api/jobs?limit=0", "/api/jobs?limit=1001", "/api/jobs?limit=ten", "/api/jobs?limit=5x"}) {
    INFO(q);
    auto r = c.Get(q);
    CHECK(status_of(r) == 400);
    CHECK(error_of(r)["field"] == "limit");
  }
  CHECK(error_of(c.Get("/api/jobs?offset=-1"))["field"] == "offset");

  for (const char* path : {"/api/jobs/999", "/api/jobs/999/profile", "/api/jobs/999/curves", "/api/jobs/999/iterations",
                           "/api/jobs/999/artifacts", "/api/jobs/999/artifacts/settle.csv", "/api/jobs/abc",
                           "/api/jobs/99999999999999999999999", "/api/nothing", "/api"}) {
    INFO(path);
    auto r = c.Get(path);
    CHECK(status_of(r) == 404);
    CHECK(error_of(r)["code"] == "not_found");
  }
  CHECK(status_of(c.Post("/api/jobs/999/cancel", "", "application/json")) == 404);
  CHECK(status_of(c.Delete("/api/jobs/999")) == 404);
  // A method the route does not have is not a server error either.
  CHECK(status_of(c.Put("/api/jobs", "{}", "application/json")) == 404);
}

TEST_CASE("a POST without Content-Length is answered 400, saying what is missing", "[server]") {
  // The library reads such a body until the read timeout and then refuses the request
  // before any route runs; the error handler says why (curl -X POST without -d does this).
  TempDir dir("nolength");
  ServiceOptions options = test_options(dir);
  options.http.read_timeout_s = 1;
  RunningService svc(options);
  const std::string answer =
      raw_http(svc.port(), "POST /api/jobs/1/cancel HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  CHECK(answer.rfind("HTTP/1.1 400", 0) == 0);
  CHECK(answer.find("Content-Length header") != std::string::npos);
}

TEST_CASE("the runs list follows this service's changes at once and another process's within a second", "[server]") {
  TempDir dir("listfresh");
  RunningService svc(test_options(dir));
  auto c = svc.client();
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 0);
  const long long id = submit(c, endless_settle_config());
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 1);  // no stale page after a submission
  REQUIRE(wait_for_status(c, id, {"running"}, 20s)["status"] == "running");
  CHECK(body_of(c.Get("/api/jobs?status=running"))["total"] == 1);
  REQUIRE(status_of(c.Post(("/api/jobs/" + std::to_string(id) + "/cancel").c_str(), "", "application/json")) == 202);
  REQUIRE(wait_for_status(c, id, {"cancelled"}, 10s)["status"] == "cancelled");
  CHECK(body_of(c.Get("/api/jobs?status=cancelled"))["total"] == 1);
  CHECK(body_of(c.Get("/api/jobs?status=running"))["total"] == 0);

  // A second connection to the same file stands for another process (a CLI, a second server).
  RunStore other(dir.file("conedem.db"));
  NewRun run;
  run.type = RunType::penetration;  // not runnable here: a worker that claims it fails it at once
  run.code_version = "other";
  other.create_run(run);
  const auto t0 = std::chrono::steady_clock::now();
  CHECK(wait_until([&] { return body_of(c.Get("/api/jobs"))["total"] == 2; }, 5s));
  CHECK(std::chrono::steady_clock::now() - t0 < 1500ms);
}

TEST_CASE("request bodies above the cap are refused with 413", "[server]") {
  TempDir dir("cap");
  ServiceOptions options = test_options(dir);
  options.http.max_body_bytes = 4096;
  RunningService svc(options);
  auto c = svc.client();

  std::string big = "depth_m,ci_mpa\n";
  while (big.size() < 20000) big += "0.01,1\n";
  auto r = c.Post("/api/datasets?format=csv", big, "text/csv");
  CHECK(status_of(r) == 413);
  CHECK(error_of(r)["code"] == "payload_too_large");
  auto job = c.Post("/api/jobs", std::string(8000, ' ') + job_body(tiny_settle_config()), "application/json");
  CHECK(status_of(job) == 413);
  // Below the cap all is well, on a fresh connection as on the same one.
  CHECK(status_of(c.Post("/api/datasets?format=csv", "depth_m,ci_mpa\n0.01,1\n", "text/csv")) == 201);
  CHECK(body_of(c.Get("/api/datasets"))["total"] == 1);
}

TEST_CASE("with a token configured, every mutating endpoint requires it", "[server]") {
  TempDir dir("token");
  ServiceOptions options = test_options(dir);
  options.http.token = "s3cret-token";
  RunningService svc(options);
  auto c = svc.client();
  const std::string body = job_body(endless_settle_config());

  // Without, or with a wrong token: 401 and nothing happens.
  auto none = c.Post("/api/jobs", body, "application/json");
  CHECK(status_of(none) == 401);
  CHECK(error_of(none)["code"] == "unauthorized");
  CHECK(none->get_header_value("WWW-Authenticate") == "Bearer");
  CHECK(status_of(c.Post("/api/jobs", {{"Authorization", "Bearer wrong"}}, body, "application/json")) == 401);
  CHECK(status_of(c.Post("/api/jobs", {{"Authorization", "Bearer s3cret-token-and-more"}}, body, "application/json")) == 401);
  CHECK(status_of(c.Post("/api/jobs", {{"X-API-Token", "s3cret"}}, body, "application/json")) == 401);
  CHECK(status_of(c.Post("/api/datasets?format=csv", "depth_m,ci_mpa\n0.01,1\n", "text/csv")) == 401);
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 0);

  // Either header form is accepted.
  auto bearer = c.Post("/api/jobs", {{"Authorization", "Bearer s3cret-token"}}, body, "application/json");
  REQUIRE(status_of(bearer) == 202);
  const long long id = body_of(bearer)["id"].get<long long>();
  CHECK(status_of(c.Post("/api/datasets?format=csv", {{"X-API-Token", "s3cret-token"}}, "depth_m,ci_mpa\n0.01,1\n",
                         "text/csv")) == 201);

  // Reads stay open; cancel and delete are guarded too.
  const std::string base = "/api/jobs/" + std::to_string(id);
  CHECK(status_of(c.Get(base.c_str())) == 200);
  CHECK(status_of(c.Get("/api/health")) == 200);
  CHECK(status_of(c.Post((base + "/cancel").c_str(), "", "application/json")) == 401);
  CHECK(status_of(c.Delete(base.c_str())) == 401);
  CHECK(status_of(c.Post((base + "/cancel").c_str(), {{"X-API-Token", "s3cret-token"}}, "", "application/json")) / 100 == 2);
  wait_for_status(c, id, {"cancelled"}, 10s);
  CHECK(status_of(c.Delete(base.c_str(), {{"Authorization", "Bearer s3cret-token"}})) == 200);
}

TEST_CASE("static files are served from web/ and nothing outside it can be read", "[server]") {
  TempDir dir("static");
  const fs::path web = dir.path() / "web";
  fs::create_directories(web / "js");
  write_text_file((web / "index.html").string(), "<html>dashboard index</html>");
  write_text_file((web / "js" / "app.js").string(), "console.log('app');");
  write_text_file((web / ".secret").string(), "hidden file");
  write_text_file((web / "openapi.json").string(), R"({"openapi": "3.0.3", "paths": {}})");
  write_text_file(dir.file("outside.txt"), "TOP-SECRET-OUTSIDE");
  fs::create_symlink(dir.path() / "outside.txt", web / "link.txt");
  fs::create_directory_symlink(dir.path(), web / "up");

  ServiceOptions options = test_options(dir);
  options.http.web_dir = web.string();
  RunningService svc(options);
  auto c = svc.client();

  auto index = c.Get("/");
  REQUIRE(status_of(index) == 200);
  CHECK(index->body.find("dashboard index") != std::string::npos);
  CHECK(index->get_header_value("Content-Type").rfind("text/html", 0) == 0);
  auto js = c.Get("/js/app.js");
  REQUIRE(status_of(js) == 200);
  CHECK(js->get_header_value("Content-Type").rfind("text/javascript", 0) == 0);
  CHECK(status_of(c.Get("/api/openapi.json")) == 200);
  CHECK(status_of(c.Get("/missing.html")) == 404);

  for (const std::string path :
       {"/../outside.txt", "/js/../../outside.txt", "/%2e%2e/outside.txt", "/%2E%2E%2Foutside.txt", "/..%2foutside.txt",
        "/js/%2e%2e/%2e%2e/outside.txt", "/./../outside.txt", "/..\\outside.txt", "/%5c..%5coutside.txt",
        "/link.txt", "/up/outside.txt", "/.secret", "/js/../.secret", "/%00/outside.txt", "//etc/passwd",
        "/../../../../../../etc/passwd", "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd"}) {
    INFO("path: " << path);
    const std::string answer = raw_http(svc.port(), "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    const bool refused = answer.rfind("HTTP/1.1 404", 0) == 0 || answer.rfind("HTTP/1.1 400", 0) == 0;
    CHECK(refused);
    CHECK(answer.find("TOP-SECRET-OUTSIDE") == std::string::npos);
    CHECK(answer.find("hidden file") == std::string::npos);
    CHECK(answer.find("root:") == std::string::npos);
  }
}

TEST_CASE("cancel: a queued job at once, a running one within a second, and no delete while it runs", "[server]") {
  TempDir dir("cancel");
  RunningService svc(test_options(dir));  // one worker
  auto c = svc.client();

  const long long running = submit(c, endless_settle_config());
  const long long queued = submit(c, tiny_settle_config());
  REQUIRE(wait_for_status(c, running, {"running"}, 20s)["status"] == "running");

  // Progress reaches the store while the job runs (throttled, so wait for the first write).
  json during;
  CHECK(wait_until(
      [&] {
        during = body_of(c.Get(("/api/jobs/" + std::to_string(running)).c_str()));
        return during["progress"].get<double>() > 0.0 && !during["message"].get<std::string>().empty();
      },
      10s));
  CHECK(during["elapsed_s"].is_number());
  // Live curves before the job has finished.
  CHECK(body_of(c.Get(("/api/jobs/" + std::to_string(running) + "/curves").c_str()))["curves"].is_array());

  // The queued job is cancelled on the spot (200), and asking twice is harmless.
  auto q = c.Post(("/api/jobs/" + std::to_string(queued) + "/cancel").c_str(), "", "application/json");
  CHECK(status_of(q) == 200);
  CHECK(body_of(q)["status"] == "cancelled");
  CHECK(status_of(c.Post(("/api/jobs/" + std::to_string(queued) + "/cancel").c_str(), "", "application/json")) == 200);

  // A running job cannot be deleted.
  auto del = c.Delete(("/api/jobs/" + std::to_string(running)).c_str());
  CHECK(status_of(del) == 409);
  CHECK(error_of(del)["code"] == "conflict");

  // The running job: 202, then cancelled within a second.
  const auto t0 = std::chrono::steady_clock::now();
  auto r = c.Post(("/api/jobs/" + std::to_string(running) + "/cancel").c_str(), "", "application/json");
  CHECK(status_of(r) == 202);
  CHECK(body_of(r)["cancel_pending"] == true);
  const json after = wait_for_status(c, running, {"cancelled", "failed", "succeeded"}, 10s);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  CHECK(after["status"] == "cancelled");
  CHECK(took < 1.0);
  CHECK(body_of(c.Get("/api/health"))["busy_workers"] == 0);

  // The cancelled queued job never ran.
  const json never = body_of(c.Get(("/api/jobs/" + std::to_string(queued)).c_str()));
  CHECK(never["status"] == "cancelled");
  CHECK(never["started_at"].is_null());
  CHECK(status_of(c.Delete(("/api/jobs/" + std::to_string(running)).c_str())) == 200);
}

TEST_CASE("concurrent submissions from many clients are each stored once and all run", "[server]") {
  TempDir dir("concurrent");
  ServiceOptions options = test_options(dir);
  options.jobs.workers = 2;
  RunningService svc(options);

  // Short settles: a step budget far below convergence keeps each job to a fraction of a second.
  json quick = tiny_settle_config();
  quick["settle"] = {{"max_steps", 3000}};
  quick["output"] = {{"vtu", false}};
  constexpr int kClients = 8, kPerClient = 3;
  std::mutex mutex;
  std::vector<long long> ids;
  std::atomic<int> failures{0};
  std::vector<std::thread> clients;
  for (int k = 0; k < kClients; ++k) {
    clients.emplace_back([&] {
      auto c = svc.client();
      for (int j = 0; j < kPerClient; ++j) {
        auto r = c.Post("/api/jobs", job_body(quick), "application/json");
        if (!r || r->status != 202) {
          ++failures;
          continue;
        }
        std::lock_guard lock(mutex);
        ids.push_back(json::parse(r->body)["id"].get<long long>());
      }
    });
  }
  for (auto& t : clients) t.join();
  CHECK(failures == 0);
  REQUIRE(ids.size() == kClients * kPerClient);
  CHECK(std::set<long long>(ids.begin(), ids.end()).size() == ids.size());

  auto c = svc.client();
  CHECK(wait_until([&] { return body_of(c.Get("/api/jobs?status=succeeded"))["total"] == ids.size(); }, 180s, 200ms));
  CHECK(body_of(c.Get("/api/jobs"))["total"] == ids.size());
  CHECK(body_of(c.Get("/api/jobs?status=failed"))["total"] == 0);
}

TEST_CASE("a full queue answers 429 with Retry-After", "[server]") {
  TempDir dir("queue");
  ServiceOptions options = test_options(dir);
  options.jobs.max_queue = 2;
  RunningService svc(options);
  auto c = svc.client();

  const long long first = submit(c, endless_settle_config());
  REQUIRE(wait_for_status(c, first, {"running"}, 20s)["status"] == "running");
  submit(c, endless_settle_config());  // queued: 1
  submit(c, endless_settle_config());  // queued: 2 = max_queue
  auto full = c.Post("/api/jobs", job_body(tiny_settle_config()), "application/json");
  CHECK(status_of(full) == 429);
  CHECK(error_of(full)["code"] == "queue_full");
  CHECK(std::stoi(full->get_header_value("Retry-After")) > 0);
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 3);
  CHECK(body_of(c.Get("/api/health"))["queued"] == 2);
  // Room again once a queued job goes.
  CHECK(status_of(c.Post("/api/jobs/2/cancel", "", "application/json")) == 200);
  CHECK(status_of(c.Post("/api/jobs", job_body(tiny_settle_config()), "application/json")) == 202);
}

TEST_CASE("a graceful stop marks running jobs interrupted and the next start re-queues them", "[server]") {
  TempDir dir("restart");
  const ServiceOptions options = test_options(dir);
  long long id = 0;
  {
    RunningService svc(options);
    auto c = svc.client();
    id = submit(c, endless_settle_config());
    REQUIRE(wait_for_status(c, id, {"running"}, 20s)["status"] == "running");
    svc.stop();
    const auto run = svc.app().store().get_run(id);
    REQUIRE(run);
    CHECK(run->status == RunStatus::interrupted);
  }
  RunningService again(options);
  REQUIRE(again.app().requeued() == std::vector<std::int64_t>{id});
  auto c = again.client();
  CHECK(wait_for_status(c, id, {"running"}, 20s)["status"] == "running");
  CHECK(status_of(c.Post(("/api/jobs/" + std::to_string(id) + "/cancel").c_str(), "", "application/json")) == 202);
  CHECK(wait_for_status(c, id, {"cancelled"}, 10s)["status"] == "cancelled");
}
