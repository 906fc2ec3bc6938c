#include "server/http_serve.hpp"

#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <thread>

#include "server/api_errors.hpp"
#include "server/cli_util.hpp"
#include "server/http_app.hpp"
#include "server/job_runners.hpp"
#include "solver/output.hpp"

namespace conedem::cli {

namespace fs = std::filesystem;

namespace {

const char* kServeHelp =
    "usage: conedem serve [--port P] [--host H] [--db FILE] [--workers W] [options]\n\n"
    "Runs the REST API (/api/...) and the dashboard (/) until SIGINT or SIGTERM. Jobs run on W\n"
    "worker threads; their queue lives in the database, so runs interrupted by a stop or a crash\n"
    "are re-queued at the next start.\n"
    "  --port P            TCP port (default 8080; 0 picks a free one, printed at start)\n"
    "  --host H            address to bind (default 127.0.0.1: this machine only)\n"
    "  --db FILE           SQLite database (default var/conedem.db; created if absent)\n"
    "  --workers W         jobs run at once (default 1)\n"
    "  --token T           API token required by every POST and DELETE (default: the\n"
    "                      CONEDEM_API_TOKEN environment variable; none if unset)\n"
    "  --max-queue N       queued jobs accepted before 429 (default 64)\n"
    "  --max-particles N   cap on a job's estimated particle count (default 200000)\n"
    "  --max-body-mb N     largest request body, MiB (default 16)\n"
    "  --data-dir DIR      run work folders and their files (default: runs/ beside the database)\n"
    "  --web-dir DIR       dashboard files (default: the source tree's web/)\n"
    "  --http-threads N    connection threads; one per open keep-alive connection (default 96)\n"
    "  --seed-dataset FILE on an empty database: upload FILE as the first dataset\n"
    "  --seed-job FILE     on an empty database: submit FILE (a POST /api/jobs body) as the first\n"
    "                      job; a type that needs a dataset gets the seeded one\n"
    "  --quiet             no per-job log lines\n";

// Seeds a database that has neither datasets nor runs; a database that has either is left
// alone, so restarting with the same options adds nothing.
void seed_if_empty(ServiceApp& app, const std::string& dataset_file, const std::string& job_file) {
  if (dataset_file.empty() && job_file.empty()) return;
  if (app.store().list_datasets(1, 0).total > 0 || app.store().list_runs({}).total > 0) return;
  std::optional<std::int64_t> dataset_id;
  if (!dataset_file.empty()) {
    DatasetUpload upload{read_text_file(dataset_file), std::nullopt, fs::path(dataset_file).filename().string()};
    dataset_id = app.datasets().upload(upload).id;
    std::printf("seeded dataset %lld from %s\n", static_cast<long long>(*dataset_id), dataset_file.c_str());
  }
  if (!job_file.empty()) {
    nlohmann::json request = nlohmann::json::parse(read_text_file(job_file));
    const JobRunnerSpec* spec =
        request.is_object() && request.value("type", nlohmann::json()).is_string()
            ? find_job_runner(request["type"].get<std::string>())
            : nullptr;
    if (spec && spec->uses_dataset && !request.contains("dataset_id") && dataset_id) request["dataset_id"] = *dataset_id;
    const RunRecord run = app.jobs().submit(request);
    std::printf("seeded job %lld (%s) from %s\n", static_cast<long long>(run.id), to_string(run.type).c_str(),
                job_file.c_str());
  }
}

}  // namespace

int cmd_serve(int argc, char** argv) {
  Args args(argc, argv, 2,
            {"port", "host", "db", "workers", "token", "max-queue", "max-particles", "max-body-mb", "data-dir",
             "web-dir", "http-threads", "seed-dataset", "seed-job"},
            {"quiet"});
  if (args.help()) {
    std::printf("%s", kServeHelp);
    return 0;
  }
  ServiceOptions options;
  options.db_path = args.get("db", "var/conedem.db");
  options.http.host = args.get("host", "127.0.0.1");
  options.http.port = static_cast<int>(args.get_int("port", 8080));
  const char* env_token = std::getenv("CONEDEM_API_TOKEN");
  options.http.token = args.get("token", env_token ? env_token : "");
  options.http.web_dir = args.get("web-dir", std::string(CONEDEM_SOURCE_DIR) + "/web");
  const long long body_mb = args.get_int("max-body-mb", 16);
  const long long http_threads = args.get_int("http-threads", 96);
  options.jobs.workers = static_cast<int>(args.get_int("workers", 1));
  options.jobs.max_queue = args.get_int("max-queue", 64);
  options.jobs.max_particles = args.get_double("max-particles", 200000);
  options.jobs.code_version = CONEDEM_VERSION;
  options.jobs.log = !args.has("quiet");
  if (options.http.port < 0 || options.http.port > 65535) throw UsageError("--port must be in [0, 65535]");
  if (options.jobs.workers < 1 || options.jobs.workers > 256) throw UsageError("--workers must be in [1, 256]");
  if (options.jobs.max_queue < 1) throw UsageError("--max-queue must be >= 1");
  if (!(options.jobs.max_particles >= 1)) throw UsageError("--max-particles must be >= 1");
  if (body_mb < 1 || body_mb > 1024) throw UsageError("--max-body-mb must be in [1, 1024]");
  if (http_threads < 4 || http_threads > 4096) throw UsageError("--http-threads must be in [4, 4096]");
  if (!fs::is_directory(options.http.web_dir)) throw UsageError("--web-dir " + options.http.web_dir + " is not a folder");
  options.http.max_body_bytes = static_cast<size_t>(body_mb) << 20;
  options.http.threads = static_cast<int>(http_threads);

  const bool in_memory = options.db_path == ":memory:";
  if (!in_memory) {
    const fs::path parent = fs::path(options.db_path).parent_path();
    if (!parent.empty()) fs::create_directories(parent);
  }
  const fs::path default_data =
      in_memory ? fs::temp_directory_path() / ("conedem-runs-" + std::to_string(::getpid()))
                : fs::path(options.db_path).parent_path() / "runs";
  options.jobs.data_dir = args.get("data-dir", default_data.string());

  // Block the stop signals in every thread (the mask is inherited), and take them on one
  // thread with sigwait: the shutdown then runs as ordinary code, not in a signal handler.
  // SIGUSR1 only wakes that thread when the server ends for another reason.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGUSR1);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  ServiceApp app(options);
  const int port = app.start();
  for (const auto id : app.requeued()) std::printf("re-queued interrupted job %lld\n", static_cast<long long>(id));
  seed_if_empty(app, args.get("seed-dataset"), args.get("seed-job"));

  std::atomic<bool> signalled{false}, finished{false};
  std::thread signal_thread([&] {
    for (;;) {
      int sig = 0;
      sigwait(&stop_signals, &sig);
      if (sig == SIGINT || sig == SIGTERM) {
        signalled = true;
        std::printf("conedem serve: %s received, stopping\n", sig == SIGINT ? "SIGINT" : "SIGTERM");
        std::fflush(stdout);
        app.http().stop();
        return;
      }
      if (finished) return;  // our own wake-up; a stray SIGUSR1 from outside is ignored
    }
  });

  const std::string& host = options.http.host;
  const std::string url_host = host.find(':') != std::string::npos ? "[" + host + "]" : host;  // IPv6
  std::printf("conedem serve: listening on http://%s:%d/ (database %s, %d worker%s)\n", url_host.c_str(), port,
              options.db_path.c_str(), options.jobs.workers, options.jobs.workers == 1 ? "" : "s");
  std::fflush(stdout);
  app.run();

  // The accept loop ended; if not by a signal, wake the signal thread so it can be joined.
  finished = true;
  if (!signalled) pthread_kill(signal_thread.native_handle(), SIGUSR1);
  signal_thread.join();
  app.stop();  // running jobs -> interrupted, re-queued at the next start
  std::printf("conedem serve: stopped\n");
  return 0;
}

}  // namespace conedem::cli
