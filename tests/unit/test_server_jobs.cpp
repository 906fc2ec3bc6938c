// The solver job types through the REST service, over loopback: a penetration job against an
// uploaded profile (its binned profile, raw samples, field comparison and curves), a sweep, a
// shear and calibration validation, and a calibration stopped mid-way by a service shutdown
// that resumes from its stored evaluations after the restart without repeating any.
#include <catch2/catch.hpp>

#include <cmath>
#include <set>

#include "optimizer/metrics.hpp"
#include "solver/penetration.hpp"
#include "solver/scenario.hpp"
#include "test_server_util.hpp"

using namespace conedem;
using namespace conedem::test;
using namespace std::chrono_literals;

namespace {

// A ~150-particle bonded box pushed 15 mm at 0.3 m/s: seconds, not minutes.
json tiny_penetration_config() {
  return json::parse(R"({
    "seed": 3,
    "container": {"shape": "box", "side_m": 0.05, "height_m": 0.045},
    "particles": {"radius_min_m": 0.0025, "radius_max_m": 0.003},
    "settle": {"ratio_target": 0.01},
    "penetration": {"velocity_m_s": 0.3, "comparison_step_m": 0.005, "depth_m": 0.015},
    "output": {"vtu": false}
  })");
}

long long post_job(httplib::Client& c, const json& body) {
  auto r = c.Post("/api/jobs", body.dump(), "application/json");
  const std::string answer = r ? r->body : std::string("no response");
  INFO(answer);
  REQUIRE(status_of(r) == 202);
  return body_of(r)["id"].get<long long>();
}

long long upload_csv(httplib::Client& c, const std::string& csv) {
  auto r = c.Post("/api/datasets?format=csv&name=field", csv, "text/csv");
  REQUIRE(status_of(r) == 201);
  return body_of(r)["id"].get<long long>();
}

json error_field_of(httplib::Client& c, const json& body) {
  auto r = c.Post("/api/jobs", body.dump(), "application/json");
  REQUIRE(status_of(r) == 400);
  return body_of(r)["error"];
}

std::vector<double> doubles(const json& a) {
  std::vector<double> v;
  for (const auto& x : a) v.push_back(x.is_number() ? x.get<double>() : NAN);
  return v;
}

// After a restart: the service re-queued run `id` alone, and the run then succeeds.
json finish_requeued(RunningService& svc, httplib::Client& c, long long id) {
  REQUIRE(svc.app().requeued() == std::vector<std::int64_t>{id});
  const json done = wait_for_status(c, id, {"succeeded", "failed"}, 300s);
  INFO(done.dump());
  REQUIRE(done["status"] == "succeeded");
  return done;
}

}  // namespace

TEST_CASE("a penetration job against an uploaded profile: binned profile, samples, field comparison", "[server][jobs]") {
  TempDir dir("penetration");
  RunningService svc(test_options(dir));
  auto c = svc.client();
  const long long dataset = upload_csv(c, "depth_m,ci_mpa,sd_mpa,n\n0.005,0.10,0.02,4\n0.010,0.25,0.05,4\n"
                                          "0.015,0.40,0.08,4\n0.200,2.0,0.3,4\n");
  const long long id = post_job(c, {{"type", "penetration"}, {"config", tiny_penetration_config()},
                                    {"dataset_id", dataset}});
  const json done = wait_for_status(c, id, {"succeeded", "failed"}, 300s);
  INFO(done.dump());
  REQUIRE(done["status"] == "succeeded");
  const json& result = done["result"];
  CHECK(result["n_particles"].get<int>() > 50);

  const std::string base = "/api/jobs/" + std::to_string(id);
  const json profile = body_of(c.Get((base + "/profile").c_str()));
  // The measured depths within the push (0.2 m lies below it), in order.
  REQUIRE(doubles(profile["depth_m"]) == std::vector<double>{0.005, 0.010, 0.015});
  CHECK(doubles(profile["field_mpa"]) == std::vector<double>{0.10, 0.25, 0.40});
  CHECK(doubles(profile["field_sd_mpa"]) == std::vector<double>{0.02, 0.05, 0.08});
  // The stored errors are those of the trend against the field mean (recomputed here).
  const auto trend = doubles(profile["trend_mpa"]);
  CHECK(result["mare_pct"].get<double>() ==
        Approx(mean_abs_relative_error_pct(trend, {0.10, 0.25, 0.40})).epsilon(1e-9));
  CHECK(result["mean_error_pct"].get<double>() ==
        Approx(mean_relative_error_pct(trend, {0.10, 0.25, 0.40})).epsilon(1e-9));
  // Raw samples from the surface to the target depth, CI non-negative.
  const auto depth = doubles(profile["samples"]["depth_m"]);
  const auto ci = doubles(profile["samples"]["ci_mpa"]);
  REQUIRE(depth.size() > 10);
  CHECK(depth.size() == ci.size());
  CHECK(depth.back() == Approx(0.015).margin(0.002));
  for (double x : ci) CHECK(x >= 0.0);

  // profile.csv as curve columns, and the downloads.
  const json curves = body_of(c.Get((base + "/curves").c_str()));
  REQUIRE(curves["curves"].size() == 1);
  const json& cols = curves["curves"][0]["columns"];
  REQUIRE(cols.contains("cone_force_n"));
  // CI is the cone's axial force over the 2 cm^2 projected area, row by row.
  for (size_t k = 0; k < cols["ci_mpa"].size(); k += 7)
    CHECK(cols["ci_mpa"][k].get<double>() == Approx(cols["cone_force_n"][k].get<double>() / 2e-4 / 1e6).margin(1e-9));
  auto binned = c.Get((base + "/artifacts/profile_binned.csv").c_str());
  REQUIRE(status_of(binned) == 200);
  CHECK(binned->body.rfind("depth_m,ci_mpa,trend_mpa,field_mpa,field_sd_mpa,rel_err_pct", 0) == 0);
  CHECK(status_of(c.Get((base + "/iterations").c_str())) == 404);

  // A second job on the same packing reuses the settled sample from the service's cache.
  const long long again = post_job(c, {{"type", "penetration"}, {"config", tiny_penetration_config()}});
  const json second = wait_for_status(c, again, {"succeeded", "failed"}, 300s);
  REQUIRE(second["status"] == "succeeded");
  CHECK(second["result"]["sample_from_cache"] == true);
  CHECK(second["result"]["n_particles"] == result["n_particles"]);
  CHECK_FALSE(second["result"].contains("mare_pct"));
}

TEST_CASE("a sweep job writes one row per model and serves sweep.csv as curves", "[server][jobs]") {
  TempDir dir("sweep");
  RunningService svc(test_options(dir));
  auto c = svc.client();
  json config = tiny_penetration_config();
  config["sweep"] = {{"shapes", {"box", "cylinder"}}, {"area_ratios", {12.5}}, {"heights_m", {0.045}}, {"parallel", 2}};
  const long long id = post_job(c, {{"type", "sweep"}, {"config", config}});
  const json done = wait_for_status(c, id, {"succeeded", "failed"}, 300s);
  INFO(done.dump());
  REQUIRE(done["status"] == "succeeded");
  REQUIRE(done["result"]["models"].size() == 2);
  const json curves = body_of(c.Get(("/api/jobs/" + std::to_string(id) + "/curves").c_str()));
  REQUIRE(curves["curves"].size() == 1);
  const json& cols = curves["curves"][0]["columns"];
  CHECK(cols["area_ratio"].size() == 2);
  CHECK(cols["area_ratio"][0].get<double>() == Approx(12.5));
  CHECK(cols["n_particles"][1].get<double>() > 50);
}

TEST_CASE("solver job types reject bad configs before queueing, naming the field", "[server][jobs]") {
  TempDir dir("jobs_bad");
  RunningService svc(test_options(dir));
  auto c = svc.client();
  // A cone wider than the container.
  CHECK(error_field_of(c, {{"type", "penetration"}, {"config", {{"container", {{"side_m", 0.012}, {"height_m", 0.2}}}}}})
            ["field"] == "config.container.side_m");
  CHECK(error_field_of(c, {{"type", "penetration"}, {"config", {{"penetration", {{"velocity_m_s", 0}}}}}})["field"] ==
        "config.penetration.velocity_m_s");
  // A target depth the sample cannot hold.
  CHECK(error_field_of(c, {{"type", "penetration"}, {"config", {{"penetration", {{"depth_m", 0.5}}}}}})["field"] ==
        "config.penetration.depth_m");
  CHECK(error_field_of(c, {{"type", "sweep"}, {"config", {{"sweep", {{"area_ratios", {2.0}}}}}}})["field"] ==
        "config.sweep.area_ratios[0]");
  CHECK(error_field_of(c, {{"type", "shear"}, {"config", {{"shear", {{"normal_loads_n", {-5.0}}}}}}})["field"]
            .get<std::string>()
            .rfind("config.shear.normal_loads_n", 0) == 0);
  // A calibration needs a dataset, and a valid spec.
  CHECK(error_field_of(c, {{"type", "calibration"}, {"config", json::object()}})["field"] == "dataset_id");
  const long long dataset = upload_csv(c, "depth_m,ci_mpa\n0.01,0.5\n0.02,0.7\n");
  const json bad_param = error_field_of(
      c, {{"type", "calibration"},
          {"dataset_id", dataset},
          {"config", {{"calibration", {{"parameters", {{{"name", "warp_factor"}, {"lower", 1}, {"upper", 2}}}}}}}}});
  CHECK(bad_param["field"].get<std::string>().rfind("config.calibration.parameters[0]", 0) == 0);
  // Nothing was queued by any of them.
  CHECK(body_of(c.Get("/api/jobs"))["total"] == 0);
}

TEST_CASE("a penetration job stopped by a shutdown continues from its push checkpoint, bit for bit", "[server][jobs][checkpoint]") {
  TempDir dir("pushresume");
  const ServiceOptions options = test_options(dir);
  json config = tiny_penetration_config();
  config["container"]["height_m"] = 0.06;
  config["penetration"]["depth_m"] = 0.03;
  // The straight push, for comparison (same packing: the service's sample cache is its own).
  long long straight_id = 0;
  std::string straight_csv;
  {
    RunningService svc(options);
    auto c = svc.client();
    straight_id = post_job(c, {{"type", "penetration"}, {"config", config}});
    const json done = wait_for_status(c, straight_id, {"succeeded", "failed"}, 300s);
    REQUIRE(done["status"] == "succeeded");
    CHECK(done["result"]["push_segments"] == 1);
    straight_csv = c.Get(("/api/jobs/" + std::to_string(straight_id) + "/artifacts/profile.csv").c_str())->body;
  }
  REQUIRE(straight_csv.size() > 100);
  long long id = 0;
  {
    RunningService svc(options);
    auto c = svc.client();
    id = post_job(c, {{"type", "penetration"}, {"config", config}});
    const std::string file = options.jobs.data_dir + "/" + std::to_string(id) + "/push.ckpt";
    // Stopped once the push is past its third checkpoint (5 % of the depth each).
    REQUIRE(wait_until(
        [&] {
          try {
            return push_state_from_json(read_push_checkpoint_header(file)["state"]).next_checkpoint_m > 0.0035;
          } catch (const std::exception&) {
            return false;
          }
        },
        300s, 20ms));
    svc.stop();
    const auto run = svc.app().store().get_run(id);
    REQUIRE(run);
    if (run->status == RunStatus::succeeded) WARN("the push finished before the stop; nothing to resume");
    REQUIRE(run->status == RunStatus::interrupted);
  }
  RunningService again(options);
  auto c = again.client();
  const json done = finish_requeued(again, c, id);
  CHECK(done["result"]["push_segments"] == 2);
  const std::string csv = c.Get(("/api/jobs/" + std::to_string(id) + "/artifacts/profile.csv").c_str())->body;
  CHECK(csv == straight_csv);
}

TEST_CASE("a calibration job stopped by a shutdown resumes from its stored evaluations after the restart",
          "[server][jobs][calibration]") {
  TempDir dir("calibration");
  const ServiceOptions options = test_options(dir);
  json config = tiny_penetration_config();
  config["container"]["height_m"] = 0.05;
  config["penetration"]["depth_m"] = 0.02;
  config["calibration"] = json::parse(R"({
    "parameters": [{"name": "bond_strength", "layer": 1, "lower": 3e5, "upper": 2e6, "log": true, "start": 5e5}],
    "global": null, "local": {"algorithm": "LN_SBPLX", "max_evals": 5, "initial_step": 0.2},
    "max_evals": 5, "replicates": 0
  })");
  long long id = 0;
  std::set<std::string> before;
  {
    RunningService svc(options);
    auto c = svc.client();
    const long long dataset = upload_csv(c, "depth_m,ci_mpa,sd_mpa,n\n0.005,0.05,0.02,3\n0.01,0.3,0.05,3\n"
                                            "0.015,0.5,0.1,3\n0.02,0.9,0.1,3\n");
    id = post_job(c, {{"type", "calibration"}, {"config", config}, {"dataset_id", dataset}});
    const std::string path = "/api/jobs/" + std::to_string(id) + "/iterations";
    REQUIRE(wait_until([&] { return body_of(c.Get(path.c_str()))["items"].size() >= 2; }, 300s, 100ms));
    svc.stop();
    REQUIRE(svc.app().store().get_run(id)->status == RunStatus::interrupted);
    for (const auto& it : svc.app().store().list_iterations(id)) before.insert(it.parameters.dump());
  }
  REQUIRE(before.size() >= 2);
  RunningService again(options);
  auto c = again.client();
  const json done = finish_requeued(again, c, id);
  CHECK(done["result"]["evaluations"]["replayed"].get<int>() >= static_cast<int>(before.size()));
  const json items = body_of(c.Get(("/api/jobs/" + std::to_string(id) + "/iterations").c_str()))["items"];
  // The history survived, and no parameter point was simulated twice.
  std::set<long long> indices;
  std::set<std::string> points;
  for (const auto& it : items) {
    indices.insert(it["eval_index"].get<long long>());
    points.insert(it["parameters"].dump());
  }
  CHECK(indices.size() == items.size());
  CHECK(points.size() == items.size());
  for (const auto& p : before) CHECK(points.count(p) == 1);
  CHECK(items.size() <= 5);
  // The best point's profile on the measured depths.
  const json profile = body_of(c.Get(("/api/jobs/" + std::to_string(id) + "/profile").c_str()));
  CHECK(doubles(profile["depth_m"]) == std::vector<double>{0.005, 0.01, 0.015, 0.02});
  CHECK(doubles(profile["field_mpa"]) == std::vector<double>{0.05, 0.3, 0.5, 0.9});
  const json best = done["result"]["best"];
  double lowest = INFINITY;
  for (const auto& it : items)
    if (it["objective"].is_number()) lowest = std::min(lowest, it["objective"].get<double>());
  CHECK(best["objective"].get<double>() == lowest);
}
