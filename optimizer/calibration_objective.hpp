#pragma once
// The calibration objective: one evaluation turns a parameter vector into a scenario, runs the
// penetration test on the settled packings of the calibration seeds (common random numbers:
// the same packings for every parameter vector, so the objective is a deterministic function
// of the parameters), bins the simulated cone index on the measured depths and scores the
// misfit. Settled packings are prepared once per geometry and seed, kept in memory as
// checkpoint bytes, cached on disk (the solver's sample cache) and registered in the store.
#include <atomic>
#include <condition_variable>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "optimizer/calibration_spec.hpp"
#include "optimizer/measured_profile.hpp"

namespace conedem {

class RunStore;

// A simulated profile on the compared depths: binned means of the raw CI samples and the OLS
// trend of the scenario's penetration.trend_degree, both in MPa.
struct SimulatedProfile {
  std::vector<double> depth_m, ci_mpa, trend_mpa;
  json info = json::object();  // bonds broken, steps, wall_s, resettle steps, ...
};

// One simulation: the scenario (parameter values applied, `seed` set to the packing seed) on
// the given depths. Replaceable (CalibrationCallbacks::simulate) by a surrogate model.
using SimulateFn =
    std::function<SimulatedProfile(const Scenario& s, const std::vector<double>& depths_m, std::atomic<bool>* cancel)>;

// The measured points the objective compares: depths in (depth_min_m, depth_max_m] and
// within the penetration depth, with sigma_k = max(sd_k, sd_floor_mpa, sd_floor_fraction |ci_k|).
struct ComparisonSet {
  std::vector<double> depth_m, field_mpa, sd_mpa, sigma_mpa;
  std::vector<int> n;
  size_t size() const { return depth_m.size(); }
};
// Throws ConfigError("calibration.depth_max_m", ...) when no measured depth is in range.
ComparisonSet comparison_set(const CalibrationSpec& spec, const Scenario& s, const MeasuredProfile& data);

struct Score {
  double objective = 0.0;  // NaN when the simulated profile is unusable
  json metrics = json::object();
};
// weighted: (1/n) sum ((sim_k - field_k) / sigma_k)^2; eq9: |(1/n) sum (sim_k - field_k) / field_k| x 100;
// mare: (1/n) sum |sim_k - field_k| / field_k x 100; sim from the binned means or the trend
// (spec.objective.profile). The metrics carry all of them for both profiles.
Score score_profile(const CalibrationSpec& spec, const ComparisonSet& cmp, const SimulatedProfile& sim);

// Simple counting semaphore: caps the simulations that run at once.
class Semaphore {
 public:
  explicit Semaphore(int n) : n_(n) {}
  void acquire() {
    std::unique_lock lock(m_);
    cv_.wait(lock, [&] { return n_ > 0; });
    --n_;
  }
  void release() {
    {
      std::lock_guard lock(m_);
      ++n_;
    }
    cv_.notify_one();
  }

 private:
  std::mutex m_;
  std::condition_variable cv_;
  int n_;
};

struct EvaluationResult {
  std::vector<double> values;
  double objective = 0.0;  // NaN: failed (metrics["error"] says why)
  json metrics = json::object();
  SimulatedProfile profile;  // mean over the seeds
  std::vector<SimulatedProfile> per_seed;
  double wall_s = 0.0;
};

class CalibrationEvaluator {
 public:
  // `cache_dir` empty: packings are prepared in memory only. `store` may be null.
  CalibrationEvaluator(Scenario base, CalibrationSpec spec, const MeasuredProfile& data, std::string cache_dir,
                       SimulateFn simulate = {}, RunStore* store = nullptr, std::atomic<bool>* cancel = nullptr);

  // Prepares (or loads) the packings of these seeds, in parallel. Throws Cancelled.
  void prepare(const std::vector<long long>& seeds, const ProgressFn& progress = {});
  // Runs the seeds in parallel and scores the seed-mean profile. Throws Cancelled; any other
  // failure of a simulation gives objective NaN with metrics["error"].
  EvaluationResult evaluate(const std::vector<double>& values, const std::vector<long long>& seeds);

  const ComparisonSet& comparison() const { return cmp_; }
  const CalibrationSpec& spec() const { return spec_; }
  const Scenario& base() const { return base_; }
  int parallel() const { return parallel_; }
  // Simulations run so far (not counting packings).
  long long simulations() const { return simulations_.load(); }
  // Packing metadata per sample key: n_particles, porosity, from_cache.
  json packings() const;

 private:
  // The scenario whose packing an evaluation starts from, for this seed.
  Scenario packing_scenario(const Scenario& evaluated, long long seed) const;
  std::shared_ptr<const std::string> sample_bytes(const Scenario& packing);
  SimulatedProfile simulate_dem(const Scenario& s, const std::vector<double>& depths);

  Scenario base_;
  CalibrationSpec spec_;
  ComparisonSet cmp_;
  std::string cache_dir_;
  SimulateFn simulate_;
  RunStore* store_;
  std::atomic<bool>* cancel_;
  int parallel_;
  Semaphore slots_;
  std::atomic<long long> simulations_{0};
  mutable std::mutex samples_mutex_;
  std::map<std::string, std::shared_future<std::shared_ptr<const std::string>>> samples_;
  json packings_ = json::object();
};

}  // namespace conedem
