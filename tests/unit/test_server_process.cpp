// The real `conedem serve` process: killed with SIGKILL during a job, restarted on the same
// database, it has lost no stored run and re-queues the job; SIGTERM stops it gracefully.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <regex>
#include <sstream>

#include "db/store.hpp"
#include "solver/output.hpp"
#include "test_server_util.hpp"

using namespace conedem;
using namespace conedem::test;
using namespace std::chrono_literals;

namespace {

// A `conedem serve` child on an ephemeral port, its output in a log file. The destructor
// kills it if a test left it running.
class ServerProcess {
 public:
  ServerProcess(const TempDir& dir, const std::string& log_name, std::vector<std::string> extra = {})
      : log_(dir.file(log_name)) {
    std::vector<std::string> args = {CONEDEM_BINARY, "serve", "--port", "0", "--db", dir.file("conedem.db"),
                                     "--data-dir", dir.file("runs")};
    args.insert(args.end(), extra.begin(), extra.end());
    pid_ = ::fork();
    REQUIRE(pid_ >= 0);
    if (pid_ == 0) {
      const int fd = ::open(log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      ::dup2(fd, STDOUT_FILENO);
      ::dup2(fd, STDERR_FILENO);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execv(argv[0], argv.data());
      ::_exit(127);
    }
    // The server prints its port once it is bound.
    const std::regex listening(R"(listening on http://127\.0\.0\.1:(\d+)/)");
    bool exited = false;
    const bool up = wait_until(
        [&] {
          int status = 0;
          if (::waitpid(pid_, &status, WNOHANG) == pid_) {  // died before listening: fail now
            exited = true;
            pid_ = -1;
            return true;
          }
          std::smatch m;
          const std::string text = log();
          if (!std::regex_search(text, m, listening)) return false;
          port_ = std::stoi(m[1].str());
          return true;
        },
        30s);
    INFO("server output:\n" << log());
    REQUIRE(up);
    REQUIRE_FALSE(exited);
  }
  ~ServerProcess() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  int port() const { return port_; }
  httplib::Client client() const { return RunningService::make_client(port_); }
  std::string log() const {
    std::ifstream in(log_);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }
  // Sends a signal and waits (bounded) for the exit; returns the exit status or -1.
  int signal_and_wait(int sig, std::chrono::seconds timeout) {
    ::kill(pid_, sig);
    int status = 0;
    const bool exited = wait_until([&] { return ::waitpid(pid_, &status, WNOHANG) == pid_; }, timeout);
    if (!exited) return -1;
    pid_ = -1;
    return status;
  }

 private:
  std::string log_;
  pid_t pid_ = -1;
  int port_ = 0;
};

long long submit(httplib::Client& c, const json& config) {
  auto r = c.Post("/api/jobs", job_body(config), "application/json");
  REQUIRE(status_of(r) == 202);
  return body_of(r)["id"].get<long long>();
}

}  // namespace

TEST_CASE("a server killed with SIGKILL during a job loses no run and re-queues the job", "[server]") {
  TempDir dir("sigkill");
  long long done_id = 0, killed_id = 0, waiting_id = 0, dataset_id = 0;
  json done_before;
  {
    ServerProcess server(dir, "first.log", {"--quiet"});
    auto c = server.client();
    auto up = c.Post("/api/datasets", read_text_file(eijkelkamp_path()), "text/plain");
    REQUIRE(status_of(up) == 201);
    dataset_id = body_of(up)["id"].get<long long>();
    done_id = submit(c, tiny_settle_config());
    done_before = wait_for_status(c, done_id, {"succeeded", "failed"}, 120s);
    REQUIRE(done_before["status"] == "succeeded");
    killed_id = submit(c, endless_settle_config());
    REQUIRE(wait_for_status(c, killed_id, {"running"}, 20s)["status"] == "running");
    waiting_id = submit(c, tiny_settle_config());  // queued behind it
    const int status = server.signal_and_wait(SIGKILL, 10s);
    REQUIRE(WIFSIGNALED(status));
  }
  {
    // What the dead process left on disk: the run still says running.
    RunStore store(dir.file("conedem.db"));
    REQUIRE(store.get_run(killed_id));
    CHECK(store.get_run(killed_id)->status == RunStatus::running);
    CHECK(store.get_run(waiting_id)->status == RunStatus::queued);
  }

  ServerProcess again(dir, "second.log");
  CHECK(again.log().find("re-queued interrupted job " + std::to_string(killed_id)) != std::string::npos);
  auto c = again.client();
  // Nothing stored was lost: the finished run with its result and files, the dataset, the queue.
  const json all = body_of(c.Get("/api/jobs"));
  CHECK(all["total"] == 3);
  const json done_after = body_of(c.Get(("/api/jobs/" + std::to_string(done_id)).c_str()));
  CHECK(done_after["status"] == "succeeded");
  CHECK(done_after["result"] == done_before["result"]);
  CHECK(done_after["artifacts"].size() == done_before["artifacts"].size());
  CHECK(status_of(c.Get(("/api/jobs/" + std::to_string(done_id) + "/artifacts/settle.csv").c_str())) == 200);
  CHECK(status_of(c.Get(("/api/datasets/" + std::to_string(dataset_id)).c_str())) == 200);

  // The killed job runs again (it was first in the queue), and the one behind it waits.
  CHECK(wait_for_status(c, killed_id, {"running"}, 20s)["status"] == "running");
  CHECK(body_of(c.Get(("/api/jobs/" + std::to_string(waiting_id)).c_str()))["status"] == "queued");
  CHECK(status_of(c.Post(("/api/jobs/" + std::to_string(killed_id) + "/cancel").c_str(), "", "application/json")) == 202);
  CHECK(wait_for_status(c, waiting_id, {"succeeded", "failed"}, 120s)["status"] == "succeeded");
}

TEST_CASE("SIGTERM stops the server gracefully and the running job is re-queued at the next start", "[server]") {
  TempDir dir("sigterm");
  long long id = 0;
  {
    ServerProcess server(dir, "first.log");
    auto c = server.client();
    id = submit(c, endless_settle_config());
    REQUIRE(wait_for_status(c, id, {"running"}, 20s)["status"] == "running");
    const int status = server.signal_and_wait(SIGTERM, 10s);
    REQUIRE(status != -1);
    CHECK(WIFEXITED(status));
    CHECK(WEXITSTATUS(status) == 0);
    CHECK(server.log().find("SIGTERM received") != std::string::npos);
  }
  {
    RunStore store(dir.file("conedem.db"));
    CHECK(store.get_run(id)->status == RunStatus::interrupted);
  }
  ServerProcess again(dir, "second.log");
  auto c = again.client();
  CHECK(wait_for_status(c, id, {"running"}, 20s)["status"] == "running");
  CHECK(status_of(c.Post(("/api/jobs/" + std::to_string(id) + "/cancel").c_str(), "", "application/json")) == 202);
  CHECK(wait_for_status(c, id, {"cancelled"}, 10s)["status"] == "cancelled");
  CHECK(again.signal_and_wait(SIGINT, 10s) != -1);
}

TEST_CASE("serve seeds an empty database once and refuses bad options", "[server]") {
  TempDir dir("seed");
  write_text_file(dir.file("job.json"), json{{"type", "settle"}, {"config", tiny_settle_config()}}.dump());
  const std::vector<std::string> seed = {"--seed-dataset", eijkelkamp_path(), "--seed-job", dir.file("job.json")};
  {
    ServerProcess server(dir, "first.log", seed);
    auto c = server.client();
    CHECK(body_of(c.Get("/api/datasets"))["total"] == 1);
    CHECK(wait_for_status(c, 1, {"succeeded", "failed"}, 120s)["status"] == "succeeded");
    CHECK(server.signal_and_wait(SIGTERM, 10s) != -1);
  }
  {
    ServerProcess server(dir, "second.log", seed);
    auto c = server.client();
    CHECK(body_of(c.Get("/api/datasets"))["total"] == 1);  // not seeded twice
    CHECK(body_of(c.Get("/api/jobs"))["total"] == 1);
  }
  const std::string bin = CONEDEM_BINARY;
  const std::string log = dir.file("bad.log");
  CHECK(WEXITSTATUS(std::system((bin + " serve --workers 0 >" + log + " 2>&1").c_str())) == 2);
  CHECK(WEXITSTATUS(std::system((bin + " serve --bogus 1 >" + log + " 2>&1").c_str())) == 2);
  CHECK(WEXITSTATUS(std::system((bin + " serve --port 0 --db " + dir.file("x.db") + " --web-dir " + dir.file("none") + " >" + log + " 2>&1").c_str())) == 2);
  CHECK(WEXITSTATUS(std::system((bin + " serve --help >" + log + " 2>&1").c_str())) == 0);
}
