#include "optimizer/calibration_objective.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <sstream>
#include <thread>

#include "db/store.hpp"
#include "optimizer/metrics.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"
#include "solver/sample.hpp"

namespace conedem {

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

struct SlotGuard {
  explicit SlotGuard(Semaphore& s) : s_(s) { s_.acquire(); }
  ~SlotGuard() { s_.release(); }
  SlotGuard(const SlotGuard&) = delete;
  SlotGuard& operator=(const SlotGuard&) = delete;
  Semaphore& s_;
};

json finite_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }

struct ProfileScores {
  double weighted = NAN, eq9 = NAN, mare = NAN, rmse = NAN, max_abs_z = NAN;
  bool finite = true;
};

ProfileScores score_one(const ComparisonSet& cmp, const std::vector<double>& sim) {
  ProfileScores r;
  const size_t n = cmp.size();
  if (sim.size() != n || n == 0) {
    r.finite = false;
    return r;
  }
  double sum_z2 = 0.0, sum_e2 = 0.0, max_z = 0.0;
  for (size_t k = 0; k < n; ++k) {
    if (!std::isfinite(sim[k])) r.finite = false;
    const double e = sim[k] - cmp.field_mpa[k];
    const double z = e / cmp.sigma_mpa[k];
    sum_z2 += z * z;
    sum_e2 += e * e;
    max_z = std::max(max_z, std::abs(z));
  }
  if (!r.finite) return r;
  r.weighted = sum_z2 / n;
  r.rmse = std::sqrt(sum_e2 / n);
  r.max_abs_z = max_z;
  r.eq9 = mean_relative_error_pct(sim, cmp.field_mpa);
  r.mare = mean_abs_relative_error_pct(sim, cmp.field_mpa);
  return r;
}

}  // namespace

ComparisonSet comparison_set(const CalibrationSpec& spec, const Scenario& s, const MeasuredProfile& data) {
  ComparisonSet c;
  const double hi = std::min(spec.depth_max_m, s.penetration.depth_m) + 1e-9;
  for (size_t k = 0; k < data.size(); ++k) {
    const double z = data.depth_m[k];
    if (!(z > 0.0) || !(z > spec.depth_min_m + 1e-12) || z > hi) continue;
    const double sd = data.sd_mpa.empty() ? 0.0 : data.sd_mpa[k];
    c.depth_m.push_back(z);
    c.field_mpa.push_back(data.ci_mpa[k]);
    c.sd_mpa.push_back(sd);
    c.n.push_back(data.n.empty() ? 1 : data.n[k]);
    c.sigma_mpa.push_back(std::max({sd, spec.objective.sd_floor_mpa, spec.objective.sd_floor_fraction * std::abs(data.ci_mpa[k])}));
  }
  if (c.depth_m.empty())
    throw ConfigError("calibration.depth_max_m", "no measured depth lies in (depth_min_m, depth_max_m] and within penetration.depth_m");
  // The weighted objective divides by sigma: with both floors 0 a depth with sd 0 has none.
  for (size_t k = 0; k < c.size(); ++k)
    if (!(c.sigma_mpa[k] > 0.0))
      throw ConfigError("calibration.objective.sd_floor_mpa", "the measured sd is 0 at depth " +
                                                                  std::to_string(c.depth_m[k]) + " m: a floor > 0 is needed");
  return c;
}

Score score_profile(const CalibrationSpec& spec, const ComparisonSet& cmp, const SimulatedProfile& sim) {
  const ProfileScores b = score_one(cmp, sim.ci_mpa);
  const ProfileScores t = score_one(cmp, sim.trend_mpa);
  Score out;
  out.metrics = json{{"weighted_binned", finite_or_null(b.weighted)}, {"weighted_trend", finite_or_null(t.weighted)},
                     {"eq9_binned_pct", finite_or_null(b.eq9)},       {"eq9_trend_pct", finite_or_null(t.eq9)},
                     {"mare_binned_pct", finite_or_null(b.mare)},     {"mare_trend_pct", finite_or_null(t.mare)},
                     {"rmse_binned_mpa", finite_or_null(b.rmse)},     {"rmse_trend_mpa", finite_or_null(t.rmse)},
                     {"max_abs_z_binned", finite_or_null(b.max_abs_z)}, {"n_depths", cmp.size()}};
  const ProfileScores& used = spec.objective.profile == ProfileSource::binned ? b : t;
  if (!used.finite) {
    out.objective = NAN;
    out.metrics["error"] = std::string("the simulated ") +
                           (spec.objective.profile == ProfileSource::binned ? "binned profile" : "trend") +
                           " has no value at some compared depth (no CI sample within half a comparison step)";
    return out;
  }
  switch (spec.objective.kind) {
    case ObjectiveKind::weighted: out.objective = used.weighted; break;
    case ObjectiveKind::eq9: out.objective = std::abs(used.eq9); break;
    case ObjectiveKind::mare: out.objective = used.mare; break;
  }
  return out;
}

CalibrationEvaluator::CalibrationEvaluator(Scenario base, CalibrationSpec spec, const MeasuredProfile& data,
                                           std::string cache_dir, SimulateFn simulate, RunStore* store,
                                           std::atomic<bool>* cancel)
    : base_(std::move(base)),
      spec_(std::move(spec)),
      cmp_(comparison_set(spec_, base_, data)),
      cache_dir_(std::move(cache_dir)),
      simulate_(std::move(simulate)),
      store_(store),
      cancel_(cancel),
      parallel_(spec_.parallel > 0 ? spec_.parallel : std::max(1u, std::thread::hardware_concurrency())),
      slots_(parallel_) {}

Scenario CalibrationEvaluator::packing_scenario(const Scenario& evaluated, long long seed) const {
  // resettle: every evaluation starts from the packing of the reference (scenario) values;
  // repack: the evaluated ball stiffness / friction / damping are part of the packing key.
  Scenario p = spec_.packing_mode == "repack" ? evaluated : base_;
  p.seed = seed;
  return p;
}

std::shared_ptr<const std::string> CalibrationEvaluator::sample_bytes(const Scenario& packing) {
  const std::string key = sample_key(packing);
  std::promise<std::shared_ptr<const std::string>> promise;
  std::shared_future<std::shared_ptr<const std::string>> future;
  bool owner = false;
  {
    std::lock_guard lock(samples_mutex_);
    auto it = samples_.find(key);
    if (it != samples_.end()) {
      future = it->second;
    } else {
      future = promise.get_future().share();
      samples_.emplace(key, future);
      owner = true;
    }
  }
  if (owner) {
    try {
      SampleInfo info;
      bool from_cache = false;
      std::string bytes;
      {
        SlotGuard slot(slots_);
        World w = load_or_prepare_sample(packing, cache_dir_, info, {}, cancel_, &from_cache);
        std::ostringstream os;
        w.save(os);
        bytes = os.str();
      }
      json meta{{"seed", packing.seed},           {"n_particles", info.n_particles}, {"porosity", info.porosity},
                {"from_cache", from_cache},       {"converged", info.converged},     {"surface_m", info.surface_m}};
      if (store_ && !cache_dir_.empty()) {
        SampleCacheEntry e;
        e.key = key;
        e.path = cache_dir_ + "/" + key + ".ckpt";
        try {
          e.inputs = json::parse(read_text_file(cache_dir_ + "/" + key + ".json")).value("inputs", json::object());
        } catch (const std::exception&) {
          e.inputs = json::object();
        }
        e.n_particles = static_cast<std::int64_t>(info.n_particles);
        e.porosity = std::clamp(info.porosity, 0.0, 1.0);
        store_->put_sample(e);
      }
      {
        std::lock_guard lock(samples_mutex_);
        packings_[key] = meta;
      }
      promise.set_value(std::make_shared<const std::string>(std::move(bytes)));
    } catch (...) {
      promise.set_exception(std::current_exception());
      std::lock_guard lock(samples_mutex_);
      samples_.erase(key);  // a later request (after a cancel) may try again
    }
  }
  return future.get();
}

void CalibrationEvaluator::prepare(const std::vector<long long>& seeds, const ProgressFn& progress) {
  if (simulate_) return;  // a surrogate needs no packing
  std::vector<std::future<void>> jobs;
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  for (long long seed : seeds) {
    jobs.push_back(std::async(std::launch::async, [&, seed] {
      sample_bytes(packing_scenario(base_, seed));
      const int d = ++done;
      if (progress) {
        std::lock_guard lock(progress_mutex);
        progress({0.0, "prepare", "packing " + std::to_string(d) + "/" + std::to_string(seeds.size()) + " ready"});
      }
    }));
  }
  std::exception_ptr first;
  for (auto& j : jobs) {
    try {
      j.get();
    } catch (...) {
      if (!first) first = std::current_exception();
    }
  }
  if (first) std::rethrow_exception(first);
}

json CalibrationEvaluator::packings() const {
  std::lock_guard lock(samples_mutex_);
  return packings_;
}

SimulatedProfile CalibrationEvaluator::simulate_dem(const Scenario& s, const std::vector<double>& depths) {
  const auto t0 = std::chrono::steady_clock::now();
  const Scenario pack = packing_scenario(s, s.seed);
  const std::shared_ptr<const std::string> bytes = sample_bytes(pack);
  SlotGuard slot(slots_);
  World w;
  {
    std::istringstream in(*bytes);
    w.load(in);
  }
  w.params.threads = s.threads;
  w.cancel = cancel_;
  SimulatedProfile out;
  if (spec_.packing_mode == "resettle" && spec_.tunes_packing()) {
    // The packing was settled with the reference ball properties; switch to the evaluated
    // ones and settle again before bonding (short: the fabric is already dense).
    w.materials[kSoilMaterial].kn_n_m = s.particles.kn_n_m;
    w.materials[kSoilMaterial].ks_n_m = s.particles.ks_n_m;
    w.materials[kSoilMaterial].friction = s.particles.friction;
    w.params.local_damping = s.solver.local_damping;
    w.invalidate();
    const SettleReport r = settle(w, s.settle, spec_.resettle_max_steps);
    out.info["resettle_steps"] = r.steps;
    out.info["resettle_ratio"] = r.final_ratio;
    out.info["resettle_converged"] = r.converged;
  }
  const double surface = surface_height(w);
  const size_t n_bonds = install_layered_bonds(w, s, std::min(surface, s.container.height_m));
  const PenetrationRun run = push_cone(w, s, surface, cancel_, {}, 0, {});
  const BinnedProfile b = bin_profile(run.samples, depths, s.penetration.comparison_step_m, s.penetration.trend_degree);
  out.depth_m = b.depth_m;
  out.ci_mpa = b.ci_mpa;
  out.trend_mpa = b.trend_mpa;
  out.info["seed"] = s.seed;
  out.info["n_particles"] = w.p.size();
  out.info["n_bonds"] = n_bonds;
  out.info["bonds_broken"] = run.bonds_end.broken_tension + run.bonds_end.broken_shear;
  out.info["steps"] = run.steps;
  out.info["dt_s"] = run.dt_s;
  out.info["trend_coeffs"] = b.trend_coeffs;
  out.info["wall_s"] = seconds_since(t0);
  return out;
}

EvaluationResult CalibrationEvaluator::evaluate(const std::vector<double>& values, const std::vector<long long>& seeds) {
  const auto t0 = std::chrono::steady_clock::now();
  EvaluationResult r;
  r.values = values;
  const Scenario s = apply_parameters(base_, spec_, values);
  auto one = [&](long long seed) {
    Scenario si = s;
    si.seed = seed;
    ++simulations_;
    if (simulate_) {
      SlotGuard slot(slots_);
      return simulate_(si, cmp_.depth_m, cancel_);
    }
    return simulate_dem(si, cmp_.depth_m);
  };
  std::vector<SimulatedProfile> profiles(seeds.size());
  std::vector<std::exception_ptr> errors(seeds.size());
  if (seeds.size() == 1) {
    try {
      profiles[0] = one(seeds[0]);
    } catch (...) {
      errors[0] = std::current_exception();
    }
  } else {
    std::vector<std::thread> threads;
    for (size_t k = 0; k < seeds.size(); ++k)
      threads.emplace_back([&, k] {
        try {
          profiles[k] = one(seeds[k]);
        } catch (...) {
          errors[k] = std::current_exception();
        }
      });
    for (auto& t : threads) t.join();
  }
  std::string error;
  for (auto& e : errors) {
    if (!e) continue;
    try {
      std::rethrow_exception(e);
    } catch (const Cancelled&) {
      throw;
    } catch (const std::exception& ex) {
      if (error.empty()) error = ex.what();
    }
  }
  r.wall_s = seconds_since(t0);
  if (!error.empty()) {
    r.objective = NAN;
    r.metrics = json{{"error", "simulation failed: " + error}, {"wall_s", r.wall_s}};
    return r;
  }
  // The profile of the seeds' mean (common random numbers over several packings).
  const size_t n = cmp_.size();
  r.profile.depth_m = cmp_.depth_m;
  r.profile.ci_mpa.assign(n, 0.0);
  r.profile.trend_mpa.assign(n, 0.0);
  for (const auto& p : profiles) {
    for (size_t k = 0; k < n; ++k) {
      r.profile.ci_mpa[k] += (k < p.ci_mpa.size() ? p.ci_mpa[k] : NAN) / profiles.size();
      r.profile.trend_mpa[k] += (k < p.trend_mpa.size() ? p.trend_mpa[k] : NAN) / profiles.size();
    }
  }
  json seeds_info = json::array();
  for (const auto& p : profiles) seeds_info.push_back(p.info);
  r.profile.info = json{{"seeds", seeds_info}};
  const Score sc = score_profile(spec_, cmp_, r.profile);
  r.objective = sc.objective;
  r.metrics = sc.metrics;
  r.metrics["wall_s"] = r.wall_s;
  r.metrics["per_seed"] = seeds_info;  // solver facts of each seed's run
  r.per_seed = std::move(profiles);
  return r;
}

}  // namespace conedem
