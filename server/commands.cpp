#include "server/commands.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <iostream>
#include <map>

#include "server/cli_data.hpp"
#include "server/cli_util.hpp"
#include "server/http_serve.hpp"
#include "solver/bench.hpp"
#include "solver/output.hpp"
#include "solver/runs.hpp"
#include "solver/scenario.hpp"
#include "solver/shear.hpp"
#include "optimizer/measured_profile.hpp"
#include "optimizer/penetration_job.hpp"
#include "optimizer/sweep_job.hpp"

namespace conedem::cli {

namespace {

struct Command {
  const char* name;
  const char* summary;
  int (*fn)(int, char**);
};

const char* kUsage =
    "usage: conedem <command> [options]\n"
    "\n"
    "ConeDEM: DEM simulation and calibration of soil cone-penetrometer tests.\n"
    "\n"
    "commands:\n";

int cmd_help(int, char**);

const std::vector<Command>& commands() {
  static const std::vector<Command> list = {
      {"defaults", "print the fully resolved default scenario as JSON", cmd_defaults},
      {"settle", "prepare a settled sample: deposit, trim, settle", cmd_settle},
      {"penetrate", "cone penetration test: CI profile, trend, errors against data", cmd_penetrate},
      {"sweep", "the paper's geometry study: shape x area ratio x height", cmd_sweep},
      {"shear", "virtual direct shear test and Mohr-Coulomb fit", cmd_shear},
      {"bench", "throughput benchmark on the peer reference problems", cmd_bench},
      {"calibrate", "NLopt calibration against a measured profile, resumable (docs/calibration.md)", cmd_calibrate},
      {"runs", "list and show the runs of a run database", cmd_runs},
      {"synth", "synthetic field profile with a withheld effect (docs/diagnosis.md)", cmd_synth},
      {"diagnose", "where a calibrated model misses the field, and which effect explains it", cmd_diagnose},
      {"blindcheck", "score the diagnosis on synthetic data with withheld effects", cmd_blindcheck},
      {"serve", "REST API, job queue and dashboard (see docs/service.md)", cmd_serve},
      {"help", "show this help", cmd_help},
  };
  return list;
}

int cmd_help(int, char**) {
  std::printf("%s", kUsage);
  for (const auto& c : commands()) std::printf("  %-10s %s\n", c.name, c.summary);
  std::printf("\nRun 'conedem <command> --help' for the options of a command.\n");
  return 0;
}

// An output folder that already holds a run is not overwritten silently.
void check_out_dir(const std::string& dir) {
  if (std::filesystem::exists(dir + "/summary.json"))
    throw UsageError("output folder " + dir + " already holds a run (summary.json); choose another --out");
}

}  // namespace

int cmd_defaults(int argc, char** argv) {
  Args args(argc, argv, 2, {}, {});
  if (args.help()) {
    std::printf("usage: conedem defaults\n\nPrints the fully resolved default scenario (SI units) as JSON.\n");
    return 0;
  }
  std::printf("%s\n", scenario_to_json(Scenario{}).dump(2).c_str());
  return 0;
}

namespace {

// The common tail of the run commands: a fresh output folder, a progress printer (silent with
// --quiet), the run, then its summary on stdout without the keys named in `drop` (the resolved
// config, which summary.json holds, and long arrays).
int run_printing_summary(const Args& args, const std::string& out, const std::function<json(const RunContext&)>& run,
                         std::initializer_list<const char*> drop = {"config"}) {
  check_out_dir(out);
  ProgressPrinter printer(args.has("quiet"));
  RunContext ctx{out, [&](const Progress& p) { printer(p); }, nullptr};
  json summary = run(ctx);
  printer.finish();
  for (const char* key : drop) summary.erase(key);
  std::printf("%s\n", summary.dump(2).c_str());
  return 0;
}

}  // namespace

// Reads and validates a scenario file; an absent path gives the defaults.
Scenario load_scenario(const std::string& path) {
  if (path.empty()) return Scenario{};
  return scenario_from_json(read_json_file(path));
}

int cmd_settle(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "out"}, {"quiet"});
  if (args.help()) {
    std::printf(
        "usage: conedem settle --config FILE --out DIR [--quiet]\n\n"
        "Generates particles in the container, deposits them under gravity, trims to the model\n"
        "height and settles again. Writes DIR/summary.json (n_particles, porosity,\n"
        "mean_coordination, max_overlap_ratio, steps, dt_s, wall_s), DIR/sample.ckpt (restartable\n"
        "checkpoint), DIR/settle.csv and the VTU series DIR/settle.pvd.\n"
        "  --config FILE  scenario JSON (any key omitted takes its default; see 'conedem defaults')\n"
        "  --out DIR      output folder\n"
        "  --quiet        no progress output\n");
    return 0;
  }
  const Scenario s = load_scenario(args.get("config"));
  return run_printing_summary(args, args.require("out"), [&](const RunContext& ctx) { return run_settle(s, ctx); });
}

namespace {

// --paper-rate (0.01 m/s, the default) or --fast (0.03 m/s), overriding the config.
void apply_rate_flags(const Args& args, Scenario& s) {
  if (args.has("paper-rate") && args.has("fast")) throw UsageError("--paper-rate and --fast exclude each other");
  if (args.has("paper-rate")) s.penetration.velocity_m_s = 0.01;
  if (args.has("fast")) s.penetration.velocity_m_s = 0.03;
}

// --data PROFILE [--data-format F]: the measured profile, checked against the penetration depth.
std::optional<MeasuredProfile> load_data_option(const Args& args, const Scenario& s) {
  if (!args.has("data")) return std::nullopt;
  std::optional<ProfileFormat> fmt;
  if (args.has("data-format")) fmt = profile_format_from_string(args.get("data-format"));
  MeasuredProfile data;
  try {
    data = load_profile_file(args.get("data"), fmt);
  } catch (const ProfileError& e) {
    throw UsageError(args.get("data") + ": " + e.what());
  }
  if (usable_depths(data, s.penetration.depth_m).empty())
    throw UsageError(args.get("data") + ": no measured depth within penetration.depth_m");
  return data;
}

}  // namespace

int cmd_sweep(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "out", "data", "data-format", "cache"}, {"quiet", "paper-rate", "fast"});
  if (args.help()) {
    std::printf(
        "usage: conedem sweep --config FILE --out DIR [--data PROFILE] [--paper-rate|--fast] [--cache DIR] [--quiet]\n\n"
        "Runs the penetration test for every model of the scenario's 'sweep' section (shapes x\n"
        "area_ratios x heights_m; default the paper's grid: box and cylinder x 18, 32, 50, 72, 98 x\n"
        "0.20, 0.25, 0.30, 0.35 m), models in parallel (sweep.parallel, 0 = one per core), settled\n"
        "samples reused from --cache (default DIR/sample_cache). Writes DIR/sweep.csv (one row per\n"
        "model), DIR/summary.json and each model's files under DIR/models/.\n");
    return 0;
  }
  Scenario s = load_scenario(args.get("config"));
  apply_rate_flags(args, s);
  sweep_models(s);  // validates every model before anything runs
  const std::optional<MeasuredProfile> data = load_data_option(args, s);
  const std::string out = args.require("out");
  return run_printing_summary(
      args, out, [&](const RunContext& ctx) { return sweep_job(s, data, ctx, args.get("cache", out + "/sample_cache")); },
      {"config", "models"});
}

int cmd_penetrate(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "out", "data", "data-format", "cache", "checkpoint-every-m"},
            {"quiet", "paper-rate", "fast", "resume"});
  if (args.help()) {
    std::printf(
        "usage: conedem penetrate --config FILE --out DIR [--data PROFILE] [--paper-rate|--fast] [--cache DIR]\n"
        "                         [--checkpoint-every-m D] [--resume] [--quiet]\n\n"
        "Prepares (or reuses) the settled sample, installs the layered bonds and pushes the cone\n"
        "(scenario key 'penetration') to the target depth. Writes DIR/profile.csv (raw samples:\n"
        "depth_m, cone_force_n, shaft_force_n, ci_mpa, n_tip_contacts), DIR/profile_binned.csv\n"
        "(depth_m, ci_mpa, trend_mpa and, with --data, field_mpa, field_sd_mpa, rel_err_pct),\n"
        "DIR/summary.json and the ParaView files (particles.pvd, penetrometer.pvd, bonds.vtu,\n"
        "contact_forces.vtu).\n"
        "  --data PROFILE    measured profile (CSV depth_m,ci_mpa[,sd_mpa,n], JSON or Eijkelkamp export)\n"
        "  --data-format F   csv|json|eijkelkamp (default: detected)\n"
        "  --paper-rate      the paper's 0.01 m/s (the default) whatever the config says\n"
        "  --fast            0.03 m/s: 3x fewer steps, CI 20-29 %% high (docs/penetration.md, rate study)\n"
        "  --cache DIR       settled-sample cache (reused when the packing inputs match)\n"
        "  --checkpoint-every-m D  write DIR/push.ckpt every D m of depth (world and push state)\n"
        "  --resume          continue the push checkpointed in DIR/push.ckpt (same command line:\n"
        "                    the config must equal the stored one); the result is bit for bit the\n"
        "                    uninterrupted run's\n");
    return 0;
  }
  Scenario s = load_scenario(args.get("config"));
  apply_rate_flags(args, s);
  validate_penetration(s);
  const std::optional<MeasuredProfile> data = load_data_option(args, s);
  const std::string out = args.require("out");
  PushCheckpointing checkpoints;
  checkpoints.resume = args.has("resume");
  if (args.has("checkpoint-every-m")) {
    checkpoints.every_m = args.get_double("checkpoint-every-m", 0.0);
    if (!(checkpoints.every_m > 0.0) || checkpoints.every_m > s.penetration.depth_m)
      throw UsageError("--checkpoint-every-m must be in (0, penetration.depth_m]");
  }
  if (checkpoints.resume || checkpoints.every_m > 0.0) checkpoints.path = out + "/push.ckpt";
  if (checkpoints.resume && !std::filesystem::exists(checkpoints.path))
    throw UsageError("--resume: no push checkpoint " + checkpoints.path + " (start with --checkpoint-every-m D)");
  if (!checkpoints.resume && std::filesystem::exists(out + "/push.ckpt"))
    throw UsageError("output folder " + out + " holds an interrupted push (push.ckpt): add --resume, or choose another --out");
  return run_printing_summary(
      args, out, [&](const RunContext& ctx) { return penetration_job(s, data, ctx, args.get("cache"), checkpoints); },
      {"config", "binned"});
}

int cmd_shear(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "out"}, {"quiet"});
  if (args.help()) {
    std::printf(
        "usage: conedem shear --config FILE --out DIR [--quiet]\n\n"
        "Prepares a bonded specimen in the split shear box (scenario key 'shear': box size, normal\n"
        "loads, layer whose bond properties it gets, shear velocity and distance), shears it under\n"
        "each normal load in parallel and fits Mohr-Coulomb T = c A + N tan(phi).\n"
        "Writes DIR/curves.csv (one column set per load) and DIR/summary.json (cohesion_kpa,\n"
        "friction_deg, r2, peaks).\n");
    return 0;
  }
  const Scenario s = load_scenario(args.get("config"));
  validate_shear(s);
  return run_printing_summary(args, args.require("out"), [&](const RunContext& ctx) { return run_shear(s, ctx); });
}

// After R > 1 repeats: the median rate (one more JSON line with --json).
void print_median_rate(const std::string& problem, std::vector<double> rates, bool as_json) {
  if (rates.size() < 2) return;
  std::sort(rates.begin(), rates.end());
  const size_t m = rates.size();
  const double median = m % 2 ? rates[m / 2] : 0.5 * (rates[m / 2 - 1] + rates[m / 2]);
  if (as_json)
    std::printf("%s\n", json{{"problem", problem}, {"repeats", m}, {"median_particle_steps_per_s", median},
                             {"min_particle_steps_per_s", rates.front()}, {"max_particle_steps_per_s", rates.back()}}
                             .dump()
                             .c_str());
  else
    std::printf("%s: median of %zu repeats %.3g particle-steps/s (min %.3g, max %.3g)\n", problem.c_str(), m, median,
                rates.front(), rates.back());
}

int cmd_bench(int argc, char** argv) {
  Args args(argc, argv, 2, {"n", "steps", "threads", "dump", "repeat", "config", "cache", "touch-test", "bonded-contacts"},
            {"json", "fast", "paper-rate"});
  if (args.help() || args.positional().empty()) {
    std::printf(
        "usage: conedem bench settle|dense [--n N] [--steps S] [--threads T] [--repeat R] [--json] [--dump FILE]\n"
        "                                 [--touch-test auto|compact|branch]\n"
        "       conedem bench penetrate [--config FILE] [--n N] [--steps S] [--threads T] [--repeat R]\n"
        "                               [--fast|--paper-rate] [--cache DIR] [--bonded-contacts fused|separate]\n"
        "                               [--json]\n\n"
        "settle, dense: a peer reference problem of the benchmark suite (same lattice and parameters\n"
        "as the LAMMPS and LIGGGHTS decks). penetrate: the bonded penetration model (default: the\n"
        "paper's best rectangular model, 0.12 x 0.12 x 0.20 m, pushed to 0.15 m at the paper's\n"
        "0.01 m/s); the settled sample comes from the cache (prepared once, its time is setup_s) and\n"
        "S steps of the push are timed; projected_full_push_wall_s is the whole push at that rate.\n"
        "Prints particle-steps per second of the stepping loop and the peak resident memory.\n"
        "  --n N        particles (default 10000; penetrate: the container is scaled, shape kept,\n"
        "               to hold about N; default the model as configured)\n"
        "  --steps S    steps (default 1000; penetrate: 2000, 0 = the whole push)\n"
        "  --threads T  threads (default 1)\n"
        "  --repeat R   repeat and report the median (default 1)\n"
        "  --json       one JSON line per run: particle_steps_per_s, wall_s, peak_rss_mb, threads\n"
        "  --dump FILE  final state 'id x y z vx vy vz wx wy wz' for the equivalence check\n"
        "  --touch-test auto|compact|branch\n"
        "               the sweep's touch test (default auto: both timed now and then, the faster\n"
        "               kept; results are the same with either)\n"
        "  --config F   penetrate: scenario (default: the built-in defaults, the paper's model)\n"
        "  --fast       penetrate: 0.03 m/s (the documented fast rate); --paper-rate: 0.01 m/s\n"
        "  --cache DIR  penetrate: settled-sample cache (default out/bench/sample_cache)\n"
        "  --bonded-contacts fused|separate\n"
        "               penetrate: a bonded pair's contact law in the bond's lane of the sweep\n"
        "               (default, fused) or through the touch test like any other pair (separate);\n"
        "               the same law, results differ in their last bits\n");
    return args.help() ? 0 : 2;
  }
  const std::string problem = args.positional()[0];
  if (problem != "settle" && problem != "dense" && problem != "penetrate")
    throw UsageError("unknown bench problem '" + problem + "' (settle, dense, penetrate)");
  const bool penetrate = problem == "penetrate";
  const long long n = args.get_int("n", penetrate ? 0 : 10000), steps = args.get_int("steps", penetrate ? 2000 : 1000);
  const int threads = static_cast<int>(args.get_int("threads", 1));
  const int repeat = static_cast<int>(args.get_int("repeat", 1));
  if ((n < 2 && !(penetrate && n == 0)) || n > 2000000) throw UsageError("--n must be in [2, 2000000]");
  if (steps < (penetrate ? 0 : 1)) throw UsageError(penetrate ? "--steps must be >= 0" : "--steps must be >= 1");
  if (threads < 1 || threads > 256) throw UsageError("--threads must be in [1, 256]");
  if (repeat < 1) throw UsageError("--repeat must be >= 1");
  const std::string touch_name = args.has("touch-test") ? args.get("touch-test") : std::string("auto");
  TouchTest touch = TouchTest::kAuto;
  if (touch_name == "compact") touch = TouchTest::kCompact;
  else if (touch_name == "branch") touch = TouchTest::kBranch;
  else if (touch_name != "auto") throw UsageError("--touch-test must be auto, compact or branch, not '" + touch_name + "'");
  const std::string bonded_name = args.has("bonded-contacts") ? args.get("bonded-contacts") : std::string("fused");
  if (bonded_name != "fused" && bonded_name != "separate")
    throw UsageError("--bonded-contacts must be fused or separate, not '" + bonded_name + "'");
  if (args.has("bonded-contacts") && !penetrate) throw UsageError("--bonded-contacts applies to penetrate only");
  if (penetrate) {
    Scenario s = args.has("config") ? load_scenario(args.get("config")) : Scenario{};
    apply_rate_flags(args, s);
    if (n > 0) {
      // Same shape, linear size scaled so that the model holds about N particles.
      const double f = std::cbrt(static_cast<double>(n) / s.expected_particle_count());
      s.container.side_m *= f;
      s.container.diameter_m *= f;
      s.container.height_m *= f;
      s.penetration.depth_m *= f;
    }
    const std::string cache = args.has("cache") ? args.get("cache") : std::string("out/bench/sample_cache");
    std::vector<double> rates;
    for (int r = 0; r < repeat; ++r) {
      const json b = run_penetrate_bench(s, steps, threads, cache, touch, bonded_name == "fused");
      rates.push_back(b["particle_steps_per_s"].get<double>());
      if (args.has("json")) {
        std::printf("%s\n", b.dump().c_str());
      } else {
        std::printf("penetrate N=%zu steps=%lld threads=%d: loop %.3f s, %.3g particle-steps/s, peak RSS %.1f MiB, "
                    "dt %.3g s, whole push %.0f steps ~ %.0f s\n",
                    b["n"].get<size_t>(), b["steps"].get<long long>(), threads, b["wall_s"].get<double>(),
                    b["particle_steps_per_s"].get<double>(), b["peak_rss_mb"].get<double>(), b["dt_s"].get<double>(),
                    b["steps_full_push"].get<double>(), b["projected_full_push_wall_s"].get<double>());
      }
      std::fflush(stdout);
    }
    print_median_rate(problem, rates, args.has("json"));
    return 0;
  }
  std::vector<double> rates;
  for (int r = 0; r < repeat; ++r) {
    const BenchResult b = run_bench(problem, static_cast<size_t>(n), steps, threads, args.get("dump"), touch);
    rates.push_back(b.particle_steps_per_s);
    if (args.has("json")) {
      json line{{"problem", b.problem},         {"n", b.n},
                {"steps", b.steps},             {"threads", b.threads},
                {"wall_s", b.loop_s},           {"loop_cpu_s", b.loop_cpu_s},
                {"setup_s", b.setup_s},
                {"particle_steps_per_s", b.particle_steps_per_s},
                {"peak_rss_mb", b.peak_rss_mb}, {"bytes_per_particle", b.peak_rss_mb * 1048576.0 / b.n},
                {"kinetic_energy_j", b.final_kinetic_j}, {"mean_z_m", b.mean_z_m},
                {"n_contacts", b.n_contacts},   {"state_hash", hex_hash(b.state_hash)},
                {"touch_branch_fraction", static_cast<double>(b.touch_branch_steps) / static_cast<double>(b.steps)},
                {"thread_busy_s", b.thread_busy_s}};
      std::printf("%s\n", line.dump().c_str());
    } else {
      std::printf("%s N=%zu steps=%lld threads=%d: loop %.3f s, %.3g particle-steps/s, peak RSS %.1f MiB, KE %.6e J\n",
                  b.problem.c_str(), b.n, b.steps, b.threads, b.loop_s, b.particle_steps_per_s, b.peak_rss_mb,
                  b.final_kinetic_j);
    }
    std::fflush(stdout);
  }
  print_median_rate(problem, rates, args.has("json"));
  return 0;
}

int main_dispatch(int argc, char** argv) {
  if (argc < 2) {
    cmd_help(argc, argv);
    return 2;
  }
  const std::string name = argv[1];
  if (name == "--help" || name == "-h") return cmd_help(argc, argv);
  if (name == "--version") {
    std::printf("conedem %s\n", CONEDEM_VERSION);
    return 0;
  }
  for (const auto& c : commands()) {
    if (name != c.name) continue;
    try {
      return c.fn(argc, argv);
    } catch (const ConfigError& e) {
      std::fprintf(stderr, "error: %s\n", e.what());
      return 2;
    } catch (const UsageError& e) {
      std::fprintf(stderr, "error: %s\n(see 'conedem %s --help')\n", e.what(), c.name);
      return 2;
    } catch (const std::exception& e) {
      std::fprintf(stderr, "error: %s\n", e.what());
      return 1;
    }
  }
  std::fprintf(stderr, "error: unknown command '%s'\n\n", name.c_str());
  cmd_help(argc, argv);
  return 2;
}

}  // namespace conedem::cli
