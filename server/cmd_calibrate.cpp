// `conedem calibrate` (NLopt calibration of a penetration model against a measured profile,
// resumable from the run database) and `conedem runs` (list and show the database's runs).
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>

#include "db/store.hpp"
#include "optimizer/calibration.hpp"
#include "optimizer/measured_profile.hpp"
#include "server/cli_data.hpp"
#include "server/cli_util.hpp"
#include "server/commands.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

namespace conedem::cli {

namespace {

std::atomic<bool> g_interrupt{false};
extern "C" void on_interrupt(int) { g_interrupt.store(true); }

std::string host_name() {
  char buf[256] = {0};
  if (gethostname(buf, sizeof buf - 1) != 0) return "";
  return buf;
}

bool process_alive(long long pid) {
  if (pid <= 0) return false;
  return kill(static_cast<pid_t>(pid), 0) == 0 || errno == EPERM;
}

std::int64_t parse_id(const std::string& text, const char* what) {
  char* end = nullptr;
  const long long v = std::strtoll(text.c_str(), &end, 10);
  if (text.empty() || *end || v <= 0) throw UsageError(std::string(what) + " must be a positive run id (got '" + text + "')");
  return v;
}

std::string fmt_g(double x) {
  if (!std::isfinite(x)) return "nan";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.5g", x);
  return buf;
}

// The run to resume, moved to running: a run left "running" by a process that is gone
// (killed) is first marked interrupted.
RunRecord take_over(RunStore& store, std::int64_t id, bool force) {
  const std::optional<RunRecord> found = store.get_run(id);
  if (!found) throw UsageError("no run " + std::to_string(id) + " in the database");
  RunRecord run = *found;
  if (run.type != RunType::calibration)
    throw UsageError("run " + std::to_string(id) + " is a " + to_string(run.type) + " run, not a calibration");
  if (run.status == RunStatus::succeeded)
    throw UsageError("run " + std::to_string(id) + " has already finished (succeeded); start a new calibration");
  if (run.status == RunStatus::running) {
    const json owner = run.result.is_object() ? run.result.value("owner", json()) : json();
    const bool same_host = owner.is_object() && owner.value("host", std::string()) == host_name();
    const long long pid = owner.is_object() ? owner.value("pid", 0LL) : 0LL;
    if (!force && (!same_host || process_alive(pid)))
      throw UsageError("run " + std::to_string(id) + " is marked running" +
                       (same_host ? " by process " + std::to_string(pid) + ", which is still alive"
                                  : std::string(" by another process (service or host)")) +
                       "; pass --force if it is really gone");
    run = store.update_status(id, RunStatus::interrupted, "its process stopped; resumed by the CLI");
  }
  if (run.status == RunStatus::interrupted || run.status == RunStatus::failed || run.status == RunStatus::cancelled)
    run = store.requeue(id);
  return store.update_status(id, RunStatus::running, "calibrating");
}

void print_evaluation(const EvaluationRecord& r) {
  std::string params;
  for (auto it = r.parameters.begin(); it != r.parameters.end(); ++it)
    params += (params.empty() ? "" : ", ") + it.key() + "=" + fmt_g(it.value().get<double>());
  std::fprintf(stderr, "[eval %3lld %-8s] objective %-10s best %-10s MARE %s%%  %s\n",
               static_cast<long long>(r.eval_index), r.stage.c_str(), fmt_g(r.objective).c_str(),
               fmt_g(r.best_objective).c_str(),
               r.metrics.contains("mare_binned_pct") && r.metrics["mare_binned_pct"].is_number()
                   ? fmt_g(r.metrics["mare_binned_pct"].get<double>()).c_str()
                   : "-",
               params.c_str());
  if (r.metrics.contains("error")) std::fprintf(stderr, "           failed: %s\n", r.metrics["error"].dump().c_str());
  std::fflush(stderr);
}

}  // namespace

json read_json_file(const std::string& path) {
  try {
    return json::parse(read_text_file(path));
  } catch (const json::parse_error& e) {
    throw ConfigError("(file " + path + ")", std::string("malformed JSON: ") + e.what());
  }
}

DatasetRecord add_dataset_file(RunStore& store, const std::string& path, const MeasuredProfile& data) {
  NewDataset ds;
  ds.name = std::filesystem::path(path).filename().string();
  ds.format = data.format.empty() ? "csv" : data.format;
  const std::string raw = read_text_file(path);
  ds.raw = Blob(raw.begin(), raw.end());
  ds.profile = profile_to_json(data);
  ds.metadata = data.metadata;
  return store.add_dataset(ds);
}

int cmd_calibrate(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "data", "data-format", "db", "out", "cache", "resume"}, {"quiet", "force"});
  if (args.help()) {
    std::printf(
        "usage: conedem calibrate --config FILE --data PROFILE --db FILE --out DIR [--cache DIR] [--quiet]\n"
        "       conedem calibrate --resume ID --db FILE --out DIR [--cache DIR] [--force] [--quiet]\n\n"
        "Tunes the parameters named in the scenario's 'calibration' section (bounds, log scale,\n"
        "start; NLopt global then local stage; budgets) until the simulated cone-index profile\n"
        "matches the measured one (see docs/calibration.md). Every evaluation is stored in the run\n"
        "database as it completes; Ctrl-C stops after the evaluation in flight is abandoned and\n"
        "leaves the run interrupted, and --resume continues it without repeating any stored\n"
        "evaluation. Writes DIR/calibration.json (best parameters, objective, metrics, evaluations,\n"
        "wall time, replicate spread), DIR/iterations.csv and DIR/best_profile.csv.\n"
        "  --config FILE     scenario JSON with a 'calibration' section\n"
        "  --data PROFILE    measured profile (CSV depth_m,ci_mpa[,sd_mpa,n], JSON or Eijkelkamp export)\n"
        "  --data-format F   csv|json|eijkelkamp (default: detected)\n"
        "  --db FILE         run database (SQLite; created if missing)\n"
        "  --out DIR         output folder\n"
        "  --cache DIR       settled-sample cache (default: sample_cache next to the database)\n"
        "  --resume ID       continue calibration run ID of the database (config and data from it)\n"
        "  --force           take over a run marked running whose owner cannot be checked\n"
        "  --quiet           no per-evaluation lines\n");
    return 0;
  }
  const std::string db_path = args.require("db");
  const std::string out = args.require("out");
  const bool resume = args.has("resume");
  if (resume && (args.has("config") || args.has("data")))
    throw UsageError("--resume takes the config and the data from the database; drop --config and --data");

  Scenario s;
  MeasuredProfile data;
  if (!resume) {
    s = calibration_scenario_from_json(read_json_file(args.require("config")));
    validate_penetration(s);
    const std::string data_path = args.require("data");
    std::optional<ProfileFormat> fmt;
    if (args.has("data-format")) fmt = profile_format_from_string(args.get("data-format"));
    try {
      data = load_profile_file(data_path, fmt);
    } catch (const ProfileError& e) {
      throw UsageError(data_path + ": " + e.what());
    }
    comparison_set(calibration_spec_from_scenario(s), s, data);  // no depth in range: ConfigError now
  }
  if (std::filesystem::exists(out + "/calibration.json") && !resume)
    throw UsageError("output folder " + out + " already holds a calibration (calibration.json); choose another --out");

  RunStore store(db_path);
  RunRecord run;
  if (resume) {
    run = take_over(store, parse_id(args.get("resume"), "--resume"), args.has("force"));
    try {
      s = calibration_scenario_from_json(run.config);
      if (!run.dataset_id) throw UsageError("run " + std::to_string(run.id) + " has no dataset");
      const std::optional<DatasetRecord> ds = store.get_dataset(*run.dataset_id);
      if (!ds) throw UsageError("the dataset of run " + std::to_string(run.id) + " is gone");
      data = profile_from_json(ds->profile);
    } catch (...) {
      store.fail_run(run.id, json{{"message", "cannot resume: bad stored config or dataset"}});
      throw;
    }
  } else {
    const DatasetRecord rec = add_dataset_file(store, args.get("data"), data);
    NewRun nr;
    nr.type = RunType::calibration;
    nr.dataset_id = rec.id;
    nr.config = scenario_to_json(s);
    nr.code_version = CONEDEM_VERSION;
    run = store.create_run(nr);
    run = store.update_status(run.id, RunStatus::running, "calibrating");
  }
  store.set_result(run.id, json{{"owner", {{"pid", static_cast<long long>(getpid())}, {"host", host_name()}}}});

  std::string cache = args.get("cache");
  if (cache.empty()) {
    const std::filesystem::path p(db_path);
    cache = db_path == ":memory:" ? out + "/sample_cache"
                                  : (p.has_parent_path() ? p.parent_path().string() + "/sample_cache" : "sample_cache");
  }
  const bool quiet = args.has("quiet");
  if (!quiet)
    std::fprintf(stderr, "calibration run %lld (database %s)%s\n", static_cast<long long>(run.id), db_path.c_str(),
                 resume ? ", resumed" : "");

  g_interrupt.store(false);
  auto old_int = std::signal(SIGINT, on_interrupt);
  auto old_term = std::signal(SIGTERM, on_interrupt);
  RunContext ctx;
  ctx.out_dir = out;
  ctx.cancel = &g_interrupt;
  ctx.progress = [&](const Progress& p) {
    if (!quiet && p.stage == "prepare") std::fprintf(stderr, "[prepare] %s\n", p.message.c_str());
  };
  CalibrationCallbacks cb;
  cb.on_evaluation = [&](const EvaluationRecord& r) {
    if (!quiet) print_evaluation(r);
    try {
      store.update_progress(run.id, std::min(1.0, static_cast<double>(r.evaluations) / std::max<std::int64_t>(1, r.max_evaluations)),
                            "evaluation " + std::to_string(r.eval_index) + ", best " + fmt_g(r.best_objective));
    } catch (const std::exception&) {
    }
  };
  json summary;
  try {
    summary = run_calibration(s, data, store, run.id, ctx, cb, cache);
  } catch (const std::exception& e) {
    std::signal(SIGINT, old_int);
    std::signal(SIGTERM, old_term);
    store.fail_run(run.id, json{{"message", e.what()}}, std::string("failed: ") + e.what());
    throw;
  }
  std::signal(SIGINT, old_int);
  std::signal(SIGTERM, old_term);

  const std::string resume_hint = "conedem calibrate --resume " + std::to_string(run.id) + " --db " + db_path + " --out " + out;
  json brief{{"run_id", run.id},
             {"status", summary["status"]},
             {"stop_reason", summary["stop_reason"]},
             {"evaluations", summary["evaluations"]},
             {"wall_s", summary["wall_s"]},
             {"out", out}};
  if (summary["best"].is_object()) {
    brief["best_parameters"] = summary["best"]["parameters"];
    brief["best_objective"] = summary["best"]["objective"];
    const json& m = summary["best"]["metrics"];
    for (const char* k : {"eq9_trend_pct", "mare_trend_pct", "eq9_binned_pct", "mare_binned_pct", "weighted_binned"})
      if (m.contains(k)) brief[k] = m[k];
  }
  if (summary["replicates"].is_object())
    brief["replicates"] = {{"seeds", summary["replicates"]["seeds"]},
                           {"objective_mean", summary["replicates"]["objective_mean"]},
                           {"objective_sd", summary["replicates"]["objective_sd"]}};
  if (summary["status"] == "cancelled") {
    store.update_status(run.id, RunStatus::interrupted, "interrupted; resume with: " + resume_hint);
    brief["resume"] = resume_hint;
    std::printf("%s\n", brief.dump(2).c_str());
    std::fprintf(stderr, "interrupted; resume with: %s\n", resume_hint.c_str());
    return 1;
  }
  store.complete_run(run.id, summary, "best objective " + fmt_g(summary["best"].is_object()
                                                                    ? summary["best"]["objective"].get<double>()
                                                                    : NAN));
  std::printf("%s\n", brief.dump(2).c_str());
  return 0;
}

int cmd_runs(int argc, char** argv) {
  Args args(argc, argv, 2, {"db", "type", "status", "limit", "offset"}, {"iterations", "config"});
  const auto& pos = args.positional();
  if (args.help() || pos.empty()) {
    std::printf(
        "usage: conedem runs list --db FILE [--type T] [--status S] [--limit N] [--offset K]\n"
        "       conedem runs show ID --db FILE [--iterations] [--config]\n\n"
        "Reads the run database. 'list' prints one line per run, newest first: id, type, status,\n"
        "created, progress, stored evaluations and best objective (calibrations), message. 'show'\n"
        "prints the run as JSON (status, times, result, best iteration; the config with --config);\n"
        "with --iterations it prints the run's evaluations as CSV instead.\n");
    return args.help() ? 0 : 2;
  }
  const std::string db_path = args.require("db");
  if (db_path != ":memory:" && !std::filesystem::exists(db_path)) throw UsageError("no database " + db_path);
  RunStore store(db_path);
  if (pos[0] == "list") {
    if (pos.size() > 1) throw UsageError("'runs list' takes no positional argument");
    RunFilter f;
    try {
      if (args.has("type")) f.type = run_type_from_string(args.get("type"));
      if (args.has("status")) f.status = run_status_from_string(args.get("status"));
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
    f.limit = args.get_int("limit", 50);
    f.offset = args.get_int("offset", 0);
    if (f.limit < 1 || f.limit > 1000) throw UsageError("--limit must be in [1, 1000]");
    if (f.offset < 0) throw UsageError("--offset must be >= 0");
    const Page<RunRecord> page = store.list_runs(f);
    std::printf("%-6s %-12s %-11s %-24s %8s %6s %-12s %s\n", "id", "type", "status", "created", "progress", "evals",
                "best", "message");
    for (const auto& r : page.items) {
      std::string evals = "-", best = "-";
      if (r.type == RunType::calibration) {
        evals = std::to_string(store.count_iterations(r.id));
        if (const auto b = store.best_iteration(r.id)) best = fmt_g(b->objective);
      }
      std::printf("%-6lld %-12s %-11s %-24s %7.1f%% %6s %-12s %s\n", static_cast<long long>(r.id),
                  to_string(r.type).c_str(), to_string(r.status).c_str(), r.created_at.c_str(), 100.0 * r.progress,
                  evals.c_str(), best.c_str(), r.message.c_str());
    }
    std::printf("(%zu of %lld runs)\n", page.items.size(), static_cast<long long>(page.total));
    return 0;
  }
  if (pos[0] == "show") {
    if (pos.size() != 2) throw UsageError("usage: conedem runs show ID --db FILE");
    const std::int64_t id = parse_id(pos[1], "ID");
    const std::optional<RunRecord> r = store.get_run(id);
    if (!r) throw UsageError("no run " + std::to_string(id) + " in the database");
    if (args.has("iterations")) {
      std::printf("%s", iterations_csv(store, id).c_str());
      return 0;
    }
    json j{{"id", r->id},
           {"type", to_string(r->type)},
           {"status", to_string(r->status)},
           {"dataset_id", r->dataset_id ? json(*r->dataset_id) : json(nullptr)},
           {"code_version", r->code_version},
           {"created_at", r->created_at},
           {"started_at", r->started_at ? json(*r->started_at) : json(nullptr)},
           {"finished_at", r->finished_at ? json(*r->finished_at) : json(nullptr)},
           {"progress", r->progress},
           {"message", r->message},
           {"result", r->result},
           {"error", r->error}};
    if (args.has("config")) j["config"] = r->config;
    if (r->type == RunType::calibration) {
      j["iterations"] = store.count_iterations(id);
      if (const auto b = store.best_iteration(id))
        j["best_iteration"] = json{{"eval_index", b->eval_index}, {"objective", b->objective},
                                   {"parameters", b->parameters}, {"metrics", b->metrics}};
    }
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  throw UsageError("unknown runs action '" + pos[0] + "' (list or show)");
}

}  // namespace conedem::cli
