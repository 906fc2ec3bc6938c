// The REST routes. Each handler only reads the request (path ids, query parameters,
// body), calls the dataset or job service, and writes the JSON answer: validation of
// content and all computation live in the services. docs/service.md and
// web/openapi.json describe these routes; keep the three in step.
#include <limits>

#include "server/api_errors.hpp"
#include "server/api_json.hpp"
#include "server/http_app.hpp"
#include "server/job_runners.hpp"

namespace conedem {

using nlohmann::json;
using httplib::Request;
using httplib::Response;

namespace {

// The numeric id captured by a route's (\d+); one too large to be an id is not found.
std::int64_t path_id(const Request& req, size_t index = 1) {
  try {
    return std::stoll(req.matches[index].str());
  } catch (const std::exception&) {
    throw not_found("no such id: " + req.matches[index].str());
  }
}

std::int64_t query_int(const Request& req, const char* name, std::int64_t fallback, std::int64_t lo,
                       std::int64_t hi) {
  if (!req.has_param(name)) return fallback;
  const std::string text = req.get_param_value(name);
  std::size_t used = 0;
  std::int64_t value = 0;
  try {
    value = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size() || value < lo || value > hi) {
    throw bad_request("invalid_parameter",
                      std::string(name) + " must be an integer in [" + std::to_string(lo) + ", " +
                          std::to_string(hi) + "] (got '" + text + "')",
                      name);
  }
  return value;
}

// A query parameter parsed by a store enum parser (which names the accepted values).
template <typename Parse>
auto query_enum(const Request& req, const char* name, Parse parse) -> std::optional<decltype(parse(""))> {
  if (!req.has_param(name) || req.get_param_value(name).empty()) return std::nullopt;
  try {
    return parse(req.get_param_value(name));
  } catch (const std::invalid_argument& e) {
    throw bad_request("invalid_parameter", e.what(), name);
  }
}

json parse_body(const Request& req) {
  if (req.body.empty()) throw bad_request("malformed_json", "the body is empty; expected a JSON object", "body");
  return json::parse(req.body);  // parse_error becomes 400 malformed_json in the HTTP layer
}

// Text fields of a multipart form arrive as parts without a file name.
std::optional<std::string> form_field(const Request& req, const char* name) {
  if (!req.has_file(name)) return std::nullopt;
  return req.get_file_value(name).content;
}

void register_meta_routes(HttpServer& http, JobService& jobs) {
  http.get("/api/health", [&jobs](const Request&, Response& res) {
    send_json(res, 200,
              {{"status", "ok"},
               {"workers", jobs.workers()},
               {"busy_workers", jobs.busy_workers()},
               {"queued", jobs.queued_count()},
               {"max_queue", jobs.options().max_queue}});
  });
  http.get("/api/version", [](const Request&, Response& res) {
    send_json(res, 200, {{"name", "ConeDEM"}, {"version", CONEDEM_VERSION}, {"api_version", 1}});
  });
  http.get("/api/openapi.json", [&http](const Request&, Response& res) { http.send_web_file("openapi.json", res); });
  http.get("/api/job-types", [&jobs](const Request&, Response& res) { send_json(res, 200, jobs.job_types()); });
  http.get("/api/defaults", [&jobs](const Request& req, Response& res) {
    const std::string type = req.has_param("type") ? req.get_param_value("type") : "settle";
    send_json(res, 200, {{"type", type}, {"config", jobs.defaults(type)}});
  });
}

void register_dataset_routes(HttpServer& http, DatasetService& datasets) {
  http.post("/api/datasets", [&datasets](const Request& req, Response& res) {
    DatasetUpload upload;
    if (req.is_multipart_form_data()) {
      if (!req.has_file("file")) throw bad_request("missing_field", "the form needs a 'file' part", "file");
      const auto file = req.get_file_value("file");
      upload.content = file.content;
      upload.name = form_field(req, "name").value_or(file.filename);
      upload.format = form_field(req, "format");
    } else {
      upload.content = req.body;
    }
    if (req.has_param("name")) upload.name = req.get_param_value("name");
    if (req.has_param("format")) upload.format = req.get_param_value("format");
    const DatasetRecord record = datasets.upload(upload);
    res.set_header("Location", "/api/datasets/" + std::to_string(record.id));
    send_json(res, 201, dataset_json(record, true));
  });
  http.get("/api/datasets", [&datasets](const Request& req, Response& res) {
    const auto page =
        datasets.list(query_int(req, "limit", 50, 1, 1000), query_int(req, "offset", 0, 0, std::numeric_limits<int>::max()));
    send_json(res, 200, page_json(page, [](const DatasetRecord& d) { return dataset_json(d, false); }));
  });
  http.get(R"(/api/datasets/(\d+))", [&datasets](const Request& req, Response& res) {
    send_json(res, 200, dataset_json(datasets.get(path_id(req)), true));
  });
}

void register_job_routes(HttpServer& http, JobService& jobs) {
  http.post("/api/jobs", [&jobs](const Request& req, Response& res) {
    const RunRecord run = jobs.submit(parse_body(req));
    const std::string url = "/api/jobs/" + std::to_string(run.id);
    res.set_header("Location", url);
    send_json(res, 202, {{"id", run.id}, {"status", to_string(run.status)}, {"url", url}});
  });
  http.get("/api/jobs", [&jobs](const Request& req, Response& res) {
    RunFilter filter;
    filter.status = query_enum(req, "status", run_status_from_string);
    filter.type = query_enum(req, "type", run_type_from_string);
    if (req.has_param("dataset_id"))
      filter.dataset_id = query_int(req, "dataset_id", 0, 1, std::numeric_limits<std::int64_t>::max());
    filter.limit = query_int(req, "limit", 50, 1, 1000);
    filter.offset = query_int(req, "offset", 0, 0, std::numeric_limits<int>::max());
    send_json(res, 200, page_json(jobs.list(filter), [](const RunRecord& r) { return run_json(r, false); }));
  });
  http.get(R"(/api/jobs/(\d+))", [&jobs](const Request& req, Response& res) {
    const std::int64_t id = path_id(req);
    json body = run_json(jobs.get(id), true);
    body["artifacts"] = json::array();
    for (const auto& a : jobs.artefacts(id)) body["artifacts"].push_back(artefact_json(a));
    send_json(res, 200, body);
  });
  http.post(R"(/api/jobs/(\d+)/cancel)", [&jobs](const Request& req, Response& res) {
    const CancelOutcome outcome = jobs.cancel(path_id(req));
    json body = run_json(outcome.run, false);
    body["cancel_pending"] = outcome.pending;
    send_json(res, outcome.pending ? 202 : 200, body);
  });
  http.del(R"(/api/jobs/(\d+))", [&jobs](const Request& req, Response& res) {
    const std::int64_t id = path_id(req);
    jobs.remove(id);
    send_json(res, 200, {{"id", id}, {"deleted", true}});
  });
  http.get(R"(/api/jobs/(\d+)/profile)", [&jobs](const Request& req, Response& res) {
    send_json(res, 200, jobs.profile(path_id(req)));
  });
  http.get(R"(/api/jobs/(\d+)/curves)", [&jobs](const Request& req, Response& res) {
    send_json(res, 200, jobs.curves(path_id(req)));
  });
  http.get(R"(/api/jobs/(\d+)/iterations)", [&jobs](const Request& req, Response& res) {
    send_json(res, 200,
              jobs.iterations(path_id(req), query_int(req, "from", 0, 0, std::numeric_limits<std::int64_t>::max())));
  });
  http.get(R"(/api/jobs/(\d+)/artifacts)", [&jobs](const Request& req, Response& res) {
    json items = json::array();
    for (const auto& a : jobs.artefacts(path_id(req))) items.push_back(artefact_json(a));
    send_json(res, 200, {{"items", items}});
  });
  http.get(R"(/api/jobs/(\d+)/artifacts/([^/]+))", [&jobs](const Request& req, Response& res) {
    const ArtefactContent file = jobs.artefact(path_id(req), req.matches[2].str());
    std::string quoted;  // file names come from the solver, but a quote must not end the header value
    for (const char c : file.name) quoted += (c == '"' || c == '\\' || c < 0x20) ? '_' : c;
    res.set_header("Content-Disposition", "attachment; filename=\"" + quoted + "\"");
    res.status = 200;
    res.set_content(file.bytes, file.media_type.c_str());
  });
}

}  // namespace

void register_api_routes(HttpServer& http, JobService& jobs, DatasetService& datasets) {
  register_meta_routes(http, jobs);
  register_dataset_routes(http, datasets);
  register_job_routes(http, jobs);
}

}  // namespace conedem
