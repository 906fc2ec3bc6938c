#include "server/cli_util.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace conedem::cli {

Args::Args(int argc, char** argv, int first, const std::vector<std::string>& options,
           const std::vector<std::string>& flags) {
  for (int k = first; k < argc; ++k) {
    std::string a = argv[k];
    if (a == "--help" || a == "-h") {
      help_ = true;
      continue;
    }
    if (a.rfind("--", 0) != 0) {
      positional_.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value;
    const auto eq = name.find('=');
    if (eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    }
    if (std::find(flags.begin(), flags.end(), name) != flags.end()) {
      values_.emplace(name, "1");
      continue;
    }
    if (std::find(options.begin(), options.end(), name) == options.end())
      throw UsageError("unknown option --" + name);
    if (eq == std::string::npos) {
      if (k + 1 >= argc) throw UsageError("option --" + name + " needs a value");
      value = argv[++k];
    }
    values_.emplace(name, value);
  }
}

std::string Args::get(const std::string& name, const std::string& fallback) const {
  auto it = values_.find(name);
  return it == values_.end() ? fallback : it->second;
}

std::string Args::require(const std::string& name) const {
  auto it = values_.find(name);
  if (it == values_.end()) throw UsageError("missing required option --" + name);
  return it->second;
}

long long Args::get_int(const std::string& name, long long fallback) const {
  if (!has(name)) return fallback;
  const std::string v = get(name);
  char* end = nullptr;
  const long long x = std::strtoll(v.c_str(), &end, 10);
  if (end == v.c_str() || *end) throw UsageError("--" + name + " must be an integer (got '" + v + "')");
  return x;
}

double Args::get_double(const std::string& name, double fallback) const {
  if (!has(name)) return fallback;
  const std::string v = get(name);
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (end == v.c_str() || *end || !std::isfinite(x)) throw UsageError("--" + name + " must be a number (got '" + v + "')");
  return x;
}

std::vector<std::string> Args::all(const std::string& name) const {
  std::vector<std::string> out;
  auto range = values_.equal_range(name);
  for (auto it = range.first; it != range.second; ++it) out.push_back(it->second);
  return out;
}

ProgressPrinter::ProgressPrinter(bool quiet)
    : quiet_(quiet), tty_(isatty(STDERR_FILENO)), start_(std::chrono::steady_clock::now()), last_(start_) {}

void ProgressPrinter::operator()(const Progress& p) {
  if (quiet_) return;
  const auto now = std::chrono::steady_clock::now();
  const double since_last = std::chrono::duration<double>(now - last_).count();
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  if (tty_) {
    if (since_last < 0.1 && p.fraction < 1.0) return;
    const int width = 30;
    const int filled = static_cast<int>(std::round(std::clamp(p.fraction, 0.0, 1.0) * width));
    const double rate = elapsed > 0 ? p.fraction / elapsed : 0.0;
    const double eta = rate > 0 ? (1.0 - p.fraction) / rate : 0.0;
    std::fprintf(stderr, "\r%-8s [%s%s] %5.1f%%  %.0fs elapsed, ETA %.0fs  %-40.40s", p.stage.c_str(),
                 std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), 100 * p.fraction,
                 elapsed, eta, p.message.c_str());
    printed_ = true;
  } else {
    if (since_last < 5.0 && p.fraction < 1.0) return;
    std::fprintf(stderr, "[%7.1fs] %s %5.1f%% %s\n", elapsed, p.stage.c_str(), 100 * p.fraction, p.message.c_str());
  }
  last_ = now;
}

void ProgressPrinter::finish() {
  if (printed_ && tty_) std::fprintf(stderr, "\n");
  printed_ = false;
}

}  // namespace conedem::cli
