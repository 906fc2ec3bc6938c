#include "optimizer/calibration.hpp"

#include <nlopt.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <sstream>
#include <thread>

#include "db/store.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

namespace conedem {

namespace {

// What NLopt gets back for a failed evaluation (the store keeps NaN). A constant, so that a
// replay of the same history returns the same values.
constexpr double kFailedObjective = 1e10;

json finite_or_null(double x) { return std::isfinite(x) ? json(x) : json(nullptr); }
double number_or_nan(const json& j) { return j.is_number() ? j.get<double>() : NAN; }

json vector_json(const std::vector<double>& v) {
  json a = json::array();
  for (double x : v) a.push_back(finite_or_null(x));
  return a;
}
std::vector<double> vector_from_json(const json& j) {
  std::vector<double> v;
  if (j.is_array())
    for (const auto& e : j) v.push_back(number_or_nan(e));
  return v;
}

json profile_json(const SimulatedProfile& p) {
  return json{{"depth_m", vector_json(p.depth_m)}, {"ci_mpa", vector_json(p.ci_mpa)}, {"trend_mpa", vector_json(p.trend_mpa)}};
}

const char* result_name(nlopt::result r) {
  switch (r) {
    case nlopt::SUCCESS: return "success";
    case nlopt::STOPVAL_REACHED: return "stopval_reached";
    case nlopt::FTOL_REACHED: return "ftol_reached";
    case nlopt::XTOL_REACHED: return "xtol_reached";
    case nlopt::MAXEVAL_REACHED: return "maxeval_reached";
    case nlopt::MAXTIME_REACHED: return "maxtime_reached";
    case nlopt::FORCED_STOP: return "forced_stop";
    case nlopt::ROUNDOFF_LIMITED: return "roundoff_limited";
    case nlopt::FAILURE: return "failure";
    case nlopt::INVALID_ARGS: return "invalid_args";
    case nlopt::OUT_OF_MEMORY: return "out_of_memory";
    default: return "unknown";
  }
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

struct Entry {
  std::vector<double> x, values;
  double objective = NAN;
  json metrics, profile;
  std::int64_t eval_index = -1;
  std::string stage;
};

bool better(const Entry& a, const std::optional<Entry>& best) {
  if (!std::isfinite(a.objective)) return false;
  if (!best) return true;
  if (a.objective < best->objective) return true;
  return a.objective == best->objective && a.eval_index < best->eval_index;
}

double mean_of(const std::vector<double>& v) {
  double s = 0.0;
  for (double x : v) s += x;
  return v.empty() ? NAN : s / v.size();
}
double sd_of(const std::vector<double>& v) {
  if (v.size() < 2) return v.empty() ? NAN : 0.0;
  const double m = mean_of(v);
  double s = 0.0;
  for (double x : v) s += (x - m) * (x - m);
  return std::sqrt(s / (v.size() - 1));
}

// One calibration session: the optimiser's objective with the history cache, the budgets and
// the store writes.
class Session {
 public:
  Session(const CalibrationSpec& spec, CalibrationEvaluator& ev, RunStore& store, std::int64_t run_id,
          const RunContext& ctx, const CalibrationCallbacks& cb)
      : spec_(spec), ev_(ev), store_(store), run_id_(run_id), ctx_(ctx), cb_(cb), t0_(std::chrono::steady_clock::now()) {}

  // Loads the stored iterations of the run: they answer the optimiser without a simulation.
  void load_history() {
    std::set<std::string> ids;
    for (const auto& p : spec_.parameters) ids.insert(p.id);
    for (const IterationRecord& it : store_.list_iterations(run_id_)) {
      std::set<std::string> keys;
      if (it.parameters.is_object())
        for (auto kv = it.parameters.begin(); kv != it.parameters.end(); ++kv) keys.insert(kv.key());
      if (keys != ids)
        throw ConflictError("run " + std::to_string(run_id_) + " has stored evaluations of other parameters (evaluation " +
                            std::to_string(it.eval_index) + "); resume it with its own calibration spec");
      Entry e;
      e.eval_index = it.eval_index;
      e.objective = it.objective;
      e.metrics = it.metrics;
      e.profile = it.simulated_profile;
      e.stage = it.metrics.value("stage", std::string());
      for (const auto& p : spec_.parameters) e.values.push_back(number_or_nan(it.parameters[p.id]));
      e.x = vector_from_json(it.metrics.value("x", json()));
      if (e.x.size() != spec_.size()) e.x = to_units(spec_, e.values);
      cache_.emplace(e.x, e);
      stored_.push_back(e);
      if (better(e, best_)) best_ = e;
      next_index_ = std::max(next_index_, it.eval_index + 1);
    }
  }

  // The objective NLopt calls (normalised coordinates).
  double call(const std::vector<double>& x, const std::string& stage) {
    std::vector<double> values;
    {
      std::lock_guard lock(mutex_);
      if (stop_) throw nlopt::forced_stop();
      if (ctx_.cancel && ctx_.cancel->load()) return stop("cancelled");
      if (calls_ >= spec_.max_evals) return stop("max_evals");
      auto hit = cache_.find(x);
      if (hit != cache_.end()) {
        ++calls_;
        ++replayed_;
        seen_.push_back(hit->second);
        return to_nlopt(hit->second.objective);
      }
      if (spec_.max_wall_s > 0.0 && seconds_since(t0_) >= spec_.max_wall_s) return stop("max_wall_s");
      ++calls_;
      values = to_values(spec_, x);
    }
    EvaluationResult r;
    try {
      r = ev_.evaluate(values, spec_.seeds);
    } catch (const Cancelled&) {
      std::lock_guard lock(mutex_);
      --calls_;
      return stop("cancelled");
    }
    std::lock_guard lock(mutex_);
    Entry e;
    e.x = x;
    e.values = values;
    e.objective = r.objective;
    e.metrics = r.metrics;
    e.metrics["x"] = x;
    e.metrics["stage"] = stage;
    e.metrics["seeds"] = spec_.seeds;
    e.stage = stage;
    e.profile = profile_json(r.profile);
    e.eval_index = next_index_++;
    try {
      NewIteration it;
      it.run_id = run_id_;
      it.eval_index = e.eval_index;
      it.parameters = parameters_json(spec_, values);
      it.objective = e.objective;
      it.metrics = e.metrics;
      it.simulated_profile = e.profile;
      store_.add_iteration(it);
    } catch (...) {
      fatal_ = std::current_exception();
      return stop("error");
    }
    ++simulated_;
    cache_.emplace(x, e);
    seen_.push_back(e);
    if (better(e, best_)) best_ = e;
    report(e);
    return to_nlopt(e.objective);
  }

  // Runs one NLopt stage from x (normalised) in place; returns its record.
  json run_stage(const StageSpec& st, bool global, std::vector<double>& x, const std::string& name, unsigned long seed) {
    const size_t n = spec_.size();
    nlopt::opt opt(st.algorithm.c_str(), static_cast<unsigned>(n));
    opt.set_lower_bounds(std::vector<double>(n, 0.0));
    opt.set_upper_bounds(std::vector<double>(n, 1.0));
    struct Data {
      Session* self;
      std::string name;
    } data{this, name};
    opt.set_min_objective(
        [](const std::vector<double>& xx, std::vector<double>&, void* d) {
          auto* dd = static_cast<Data*>(d);
          return dd->self->call(xx, dd->name);
        },
        &data);
    opt.set_maxeval(st.max_evals);
    if (st.xtol_rel > 0) opt.set_xtol_rel(st.xtol_rel);
    if (st.ftol_rel > 0) opt.set_ftol_rel(st.ftol_rel);
    if (st.ftol_abs > 0) opt.set_ftol_abs(st.ftol_abs);
    if (spec_.stopval) opt.set_stopval(*spec_.stopval);
    if (global && st.population > 0) opt.set_population(static_cast<unsigned>(st.population));
    if (!global) opt.set_initial_step(std::vector<double>(n, st.initial_step));
    nlopt::srand(seed);  // the stochastic algorithms replay identically
    const std::int64_t calls_before = calls();
    const auto t0 = std::chrono::steady_clock::now();
    json rec{{"stage", name}, {"algorithm", st.algorithm}, {"start_x", x}, {"start", parameters_json(spec_, to_values(spec_, x))}};
    nlopt::result res = nlopt::FAILURE;
    std::string error;
    double f = NAN;
    try {
      res = opt.optimize(x, f);
    } catch (const nlopt::forced_stop&) {
      res = nlopt::FORCED_STOP;
    } catch (const nlopt::roundoff_limited&) {
      res = nlopt::ROUNDOFF_LIMITED;
    } catch (const std::exception& e) {
      error = e.what();
    }
    rec["result"] = result_name(res);
    if (res == nlopt::FORCED_STOP) rec["stop_reason"] = stop_reason();
    if (!error.empty()) rec["error"] = error;
    rec["evaluations"] = calls() - calls_before;
    rec["wall_s"] = seconds_since(t0);
    return rec;
  }

  // Start points for the local stage: the best distinct points of `pool` (normalised
  // distance > 0.1), or the spec's start when the pool is empty.
  std::vector<std::vector<double>> local_starts(const std::vector<Entry>& pool, int k) const {
    std::vector<const Entry*> sorted;
    for (const auto& e : pool)
      if (std::isfinite(e.objective)) sorted.push_back(&e);
    std::stable_sort(sorted.begin(), sorted.end(), [](const Entry* a, const Entry* b) { return a->objective < b->objective; });
    std::vector<std::vector<double>> out;
    const double min_dist = 0.1 * std::sqrt(static_cast<double>(spec_.size()));
    for (const Entry* e : sorted) {
      if (static_cast<int>(out.size()) >= k) break;
      bool far = true;
      for (const auto& s : out) {
        double d2 = 0.0;
        for (size_t i = 0; i < s.size(); ++i) d2 += (s[i] - e->x[i]) * (s[i] - e->x[i]);
        far = far && std::sqrt(d2) > min_dist;
      }
      if (far) out.push_back(e->x);
    }
    if (out.empty()) out.push_back(to_units(spec_, start_values(spec_)));
    return out;
  }

  std::vector<Entry> seen() const {
    std::lock_guard lock(mutex_);
    return seen_;
  }
  const std::vector<Entry>& stored() const { return stored_; }
  std::optional<Entry> best() const {
    std::lock_guard lock(mutex_);
    return best_;
  }
  std::int64_t calls() const {
    std::lock_guard lock(mutex_);
    return calls_;
  }
  void set_calls(std::int64_t c) {
    std::lock_guard lock(mutex_);
    calls_ = c;
  }
  std::int64_t replayed() const { return replayed_; }
  std::int64_t simulated() const { return simulated_; }
  bool cancelled() const { return stop_reason() == "cancelled"; }
  std::string stop_reason() const {
    std::lock_guard lock(mutex_);
    return stop_reason_;
  }
  // A budget stop ends one stage; the session goes on with the next one (which then stops at
  // its first call if the budget is all spent). A cancel or an error ends everything.
  void clear_stage_stop() {
    std::lock_guard lock(mutex_);
    if (stop_reason_ != "cancelled" && stop_reason_ != "error") stop_ = false;
  }
  void rethrow_fatal() {
    if (fatal_) std::rethrow_exception(fatal_);
  }
  double wall_s() const { return seconds_since(t0_); }

 private:
  // Under mutex_.
  double stop(const std::string& why) {
    if (stop_reason_.empty() || why == "cancelled" || why == "error") stop_reason_ = why;
    if (why == "cancelled" || why == "error") stop_ = true;
    throw nlopt::forced_stop();
  }
  static double to_nlopt(double objective) { return std::isfinite(objective) ? objective : kFailedObjective; }

  // Under mutex_: the callback and the progress line.
  void report(const Entry& e) {
    if (cb_.on_evaluation) {
      EvaluationRecord rec;
      rec.run_id = run_id_;
      rec.eval_index = e.eval_index;
      rec.stage = e.stage;
      rec.values = e.values;
      rec.parameters = parameters_json(spec_, e.values);
      rec.objective = e.objective;
      rec.metrics = e.metrics;
      rec.best_objective = best_ ? best_->objective : NAN;
      rec.best_parameters = best_ ? parameters_json(spec_, best_->values) : json(nullptr);
      rec.evaluations = calls_;
      rec.max_evaluations = spec_.max_evals;
      try {
        cb_.on_evaluation(rec);
      } catch (...) {
        // A failing observer must not kill the calibration.
      }
    }
    if (ctx_.progress) {
      char buf[200];
      std::snprintf(buf, sizeof buf, "eval %lld (%s): objective %.5g, best %.5g", static_cast<long long>(e.eval_index),
                    e.stage.c_str(), e.objective, best_ ? best_->objective : NAN);
      ctx_.progress({std::min(1.0, static_cast<double>(calls_) / spec_.max_evals), "calibrate", buf});
    }
  }

  const CalibrationSpec& spec_;
  CalibrationEvaluator& ev_;
  RunStore& store_;
  std::int64_t run_id_;
  const RunContext& ctx_;
  const CalibrationCallbacks& cb_;
  std::chrono::steady_clock::time_point t0_;

  mutable std::mutex mutex_;
  std::map<std::vector<double>, Entry> cache_;
  std::vector<Entry> stored_, seen_;
  std::optional<Entry> best_;
  std::int64_t next_index_ = 0, calls_ = 0, replayed_ = 0, simulated_ = 0;
  bool stop_ = false;
  std::string stop_reason_;
  std::exception_ptr fatal_;
};

json replicate_summary(CalibrationEvaluator& ev, const CalibrationSpec& spec, const Entry& best, bool& cancelled) {
  const size_t R = spec.replicate_seeds.size();
  std::vector<EvaluationResult> results(R);
  std::vector<std::exception_ptr> errors(R);
  std::vector<std::thread> threads;
  for (size_t k = 0; k < R; ++k)
    threads.emplace_back([&, k] {
      try {
        results[k] = ev.evaluate(best.values, {spec.replicate_seeds[k]});
      } catch (...) {
        errors[k] = std::current_exception();
      }
    });
  for (auto& t : threads) t.join();
  for (auto& e : errors) {
    if (!e) continue;
    try {
      std::rethrow_exception(e);
    } catch (const Cancelled&) {
      cancelled = true;
      return json(nullptr);
    }
  }
  json out{{"seeds", spec.replicate_seeds}};
  std::vector<double> objective;
  json per = json::array();
  for (size_t k = 0; k < R; ++k) {
    objective.push_back(results[k].objective);
    per.push_back(json{{"seed", spec.replicate_seeds[k]}, {"objective", finite_or_null(results[k].objective)},
                       {"metrics", results[k].metrics}, {"profile", profile_json(results[k].profile)}});
  }
  std::vector<double> finite_obj;
  for (double v : objective)
    if (std::isfinite(v)) finite_obj.push_back(v);
  out["objective"] = vector_json(objective);
  out["objective_mean"] = finite_or_null(mean_of(finite_obj));
  out["objective_sd"] = finite_or_null(sd_of(finite_obj));
  json stats = json::object();
  for (const char* m : {"weighted_binned", "weighted_trend", "eq9_trend_pct", "mare_trend_pct", "eq9_binned_pct",
                        "mare_binned_pct", "rmse_binned_mpa"}) {
    std::vector<double> v;
    for (const auto& r : results)
      if (r.metrics.contains(m) && r.metrics[m].is_number()) v.push_back(r.metrics[m].get<double>());
    stats[m] = json{{"mean", finite_or_null(mean_of(v))}, {"sd", finite_or_null(sd_of(v))}, {"values", vector_json(v)}};
  }
  out["metrics"] = stats;
  // Per-depth spread of the simulated CI across the replicate packings.
  const ComparisonSet& cmp = ev.comparison();
  json depth = json::array();
  for (size_t d = 0; d < cmp.size(); ++d) {
    std::vector<double> b, t;
    for (const auto& r : results) {
      if (d < r.profile.ci_mpa.size() && std::isfinite(r.profile.ci_mpa[d])) b.push_back(r.profile.ci_mpa[d]);
      if (d < r.profile.trend_mpa.size() && std::isfinite(r.profile.trend_mpa[d])) t.push_back(r.profile.trend_mpa[d]);
    }
    depth.push_back(json{{"depth_m", cmp.depth_m[d]},
                         {"binned_mean_mpa", finite_or_null(mean_of(b))},
                         {"binned_sd_mpa", finite_or_null(sd_of(b))},
                         {"trend_mean_mpa", finite_or_null(mean_of(t))},
                         {"trend_sd_mpa", finite_or_null(sd_of(t))}});
  }
  out["profile"] = depth;
  out["runs"] = per;
  return out;
}

// Best point's profile against the data, with the replicate spread.
json best_profile_rows(const ComparisonSet& cmp, const Entry& best, const json& replicates) {
  const std::vector<double> b = vector_from_json(best.profile.value("ci_mpa", json()));
  const std::vector<double> t = vector_from_json(best.profile.value("trend_mpa", json()));
  json rows = json::array();
  for (size_t k = 0; k < cmp.size(); ++k) {
    const double sb = k < b.size() ? b[k] : NAN, st = k < t.size() ? t[k] : NAN;
    json row{{"depth_m", cmp.depth_m[k]},
             {"field_mpa", cmp.field_mpa[k]},
             {"field_sd_mpa", cmp.sd_mpa[k]},
             {"field_n", cmp.n[k]},
             {"sigma_mpa", cmp.sigma_mpa[k]},
             {"sim_binned_mpa", finite_or_null(sb)},
             {"sim_trend_mpa", finite_or_null(st)},
             {"residual_binned_mpa", finite_or_null(sb - cmp.field_mpa[k])},
             {"z_binned", finite_or_null((sb - cmp.field_mpa[k]) / cmp.sigma_mpa[k])},
             {"residual_trend_mpa", finite_or_null(st - cmp.field_mpa[k])}};
    if (replicates.is_object() && replicates.contains("profile") && k < replicates["profile"].size()) {
      row["replicate_binned_mean_mpa"] = replicates["profile"][k]["binned_mean_mpa"];
      row["replicate_binned_sd_mpa"] = replicates["profile"][k]["binned_sd_mpa"];
    }
    rows.push_back(row);
  }
  return rows;
}

std::string csv_number(const json& v) {
  if (!v.is_number()) return "";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.10g", v.get<double>());
  return buf;
}

}  // namespace

std::string iterations_csv(RunStore& store, std::int64_t run_id, const std::vector<std::string>& ids_in) {
  const auto its = store.list_iterations(run_id);
  std::vector<std::string> ids = ids_in;
  if (ids.empty() && !its.empty() && its.front().parameters.is_object())
    for (auto kv = its.front().parameters.begin(); kv != its.front().parameters.end(); ++kv) ids.push_back(kv.key());
  const std::vector<std::string> metrics = {"weighted_binned", "weighted_trend", "eq9_trend_pct", "mare_trend_pct",
                                            "eq9_binned_pct",  "mare_binned_pct", "rmse_binned_mpa", "wall_s"};
  std::ostringstream out;
  out << "eval_index,stage,objective,best_so_far";
  for (const auto& id : ids) out << "," << id;
  for (const auto& m : metrics) out << "," << m;
  out << ",created_at\n";
  double best = INFINITY;
  for (const auto& it : its) {
    if (std::isfinite(it.objective)) best = std::min(best, it.objective);
    out << it.eval_index << "," << it.metrics.value("stage", std::string()) << ","
        << csv_number(finite_or_null(it.objective)) << "," << csv_number(finite_or_null(best));
    for (const auto& id : ids) out << "," << csv_number(it.parameters.value(id, json()));
    for (const auto& m : metrics) out << "," << csv_number(it.metrics.value(m, json()));
    out << "," << it.created_at << "\n";
  }
  return out.str();
}

json run_calibration(const Scenario& s, const MeasuredProfile& data, RunStore& store, std::int64_t run_id,
                     const RunContext& ctx, const CalibrationCallbacks& callbacks, const std::string& sample_cache_dir) {
  const auto t0 = std::chrono::steady_clock::now();
  const CalibrationSpec spec = calibration_spec_from_scenario(s);
  validate_profile(data);
  if (!callbacks.simulate) validate_penetration(s);
  const std::string cache_dir =
      !sample_cache_dir.empty() ? sample_cache_dir : (!ctx.out_dir.empty() ? ctx.out_dir + "/sample_cache" : "");
  if (!ctx.out_dir.empty()) ensure_directory(ctx.out_dir);
  CalibrationEvaluator ev(s, spec, data, cache_dir, callbacks.simulate, &store, ctx.cancel);
  Session session(spec, ev, store, run_id, ctx, callbacks);
  session.load_history();
  const std::int64_t stored_before = static_cast<std::int64_t>(session.stored().size());

  json stages = json::array();
  bool cancelled = false;
  double prepare_s = 0.0;
  try {
    const auto tp = std::chrono::steady_clock::now();
    ev.prepare(spec.seeds, ctx.progress);
    prepare_s = seconds_since(tp);
  } catch (const Cancelled&) {
    cancelled = true;
  }

  const bool resume_best = spec.resume == "best" && stored_before > 0;
  if (!cancelled) {
    std::vector<double> x = to_units(spec, start_values(spec));
    if (resume_best) {
      // Restart from the best stored point: no global stage, the budget counts the history.
      session.set_calls(stored_before);
    } else if (spec.global.enabled) {
      stages.push_back(session.run_stage(spec.global, true, x, "global", spec.rng_seed));
      session.rethrow_fatal();
      cancelled = session.cancelled();
      session.clear_stage_stop();
    }
    if (!cancelled && spec.local.enabled) {
      const std::vector<Entry> pool = resume_best ? session.stored() : session.seen();
      std::vector<std::vector<double>> starts =
          (spec.global.enabled || resume_best) ? session.local_starts(pool, spec.local.starts)
                                               : std::vector<std::vector<double>>{x};
      if (starts.size() == 1) {
        stages.push_back(session.run_stage(spec.local, false, starts[0], "local", spec.rng_seed + 1));
      } else {
        std::vector<json> recs(starts.size());
        std::vector<std::thread> threads;
        for (size_t k = 0; k < starts.size(); ++k)
          threads.emplace_back([&, k] {
            recs[k] = session.run_stage(spec.local, false, starts[k], "local#" + std::to_string(k),
                                        spec.rng_seed + 1 + k);
          });
        for (auto& t : threads) t.join();
        for (auto& r : recs) stages.push_back(r);
      }
      session.rethrow_fatal();
      cancelled = session.cancelled();
    }
  }

  const std::optional<Entry> best = session.best();
  json replicates = json(nullptr);
  if (!cancelled && best && spec.replicates > 0) {
    replicates = replicate_summary(ev, spec, *best, cancelled);
  }
  if (ctx.cancel && ctx.cancel->load()) cancelled = true;

  // Simulation time of the whole history (all sessions), from the stored metrics.
  double sim_wall_total = 0.0;
  std::int64_t total = 0;
  for (const auto& it : store.list_iterations(run_id)) {
    ++total;
    sim_wall_total += it.metrics.value("wall_s", 0.0);
  }
  std::string stop_reason = session.stop_reason();
  if (cancelled) stop_reason = "cancelled";
  if (stop_reason.empty()) stop_reason = stages.empty() ? "none" : stages.back().value("result", std::string());
  json summary{{"run_id", run_id},
               {"status", cancelled ? "cancelled" : "completed"},
               {"stop_reason", stop_reason},
               {"stages", stages},
               {"evaluations",
                {{"total_stored", total},
                 {"stored_before", stored_before},
                 {"new", session.simulated()},
                 {"replayed", session.replayed()},
                 {"optimizer_calls", session.calls()},
                 {"max_evals", spec.max_evals},
                 {"simulations", ev.simulations()}}},
               {"wall_s", seconds_since(t0)},
               {"prepare_wall_s", prepare_s},
               {"simulation_wall_s_all_sessions", sim_wall_total},
               {"packings", ev.packings()},
               {"packing_mode", spec.packing_mode},
               {"sample_cache_dir", cache_dir},
               {"objective", calibration_spec_to_json(spec)["objective"]},
               {"n_depths", ev.comparison().size()},
               {"spec", calibration_spec_to_json(spec)}};
  if (best) {
    summary["best"] = json{{"eval_index", best->eval_index},
                           {"stage", best->stage},
                           {"parameters", parameters_json(spec, best->values)},
                           {"x", best->x},
                           {"objective", best->objective},
                           {"metrics", best->metrics},
                           {"profile", best_profile_rows(ev.comparison(), *best, replicates)}};
  } else {
    summary["best"] = nullptr;
  }
  summary["replicates"] = replicates;

  if (!ctx.out_dir.empty()) {
    std::vector<std::string> ids;
    for (const auto& p : spec.parameters) ids.push_back(p.id);
    write_text_file(ctx.out_dir + "/iterations.csv", iterations_csv(store, run_id, ids));
    if (best) {
      std::ostringstream csv;
      const json rows = summary["best"]["profile"];
      const std::vector<std::string> cols = {"depth_m", "field_mpa", "field_sd_mpa", "field_n", "sigma_mpa",
                                             "sim_binned_mpa", "sim_trend_mpa", "residual_binned_mpa", "z_binned",
                                             "residual_trend_mpa", "replicate_binned_mean_mpa", "replicate_binned_sd_mpa"};
      for (size_t c = 0; c < cols.size(); ++c) csv << (c ? "," : "") << cols[c];
      csv << "\n";
      for (const auto& r : rows) {
        for (size_t c = 0; c < cols.size(); ++c) csv << (c ? "," : "") << csv_number(r.value(cols[c], json()));
        csv << "\n";
      }
      write_text_file(ctx.out_dir + "/best_profile.csv", csv.str());
    }
    summary["files"] = best ? json{"calibration.json", "iterations.csv", "best_profile.csv"}
                            : json{"calibration.json", "iterations.csv"};
    write_text_file(ctx.out_dir + "/calibration.json", summary.dump(2) + "\n");
  }
  return summary;
}

}  // namespace conedem
