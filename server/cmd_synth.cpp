// `conedem synth`: synthetic field data with a withheld effect (docs/diagnosis.md).
#include <cstdio>
#include <filesystem>

#include "optimizer/penetration_job.hpp"
#include "optimizer/synth.hpp"
#include "server/cli_util.hpp"
#include "server/commands.hpp"
#include "solver/output.hpp"
#include "solver/penetration.hpp"

namespace conedem::cli {

namespace {

// "key=value" -> (key, value); the value must be a number.
std::pair<std::string, double> parse_setting(const std::string& text) {
  const auto eq = text.find('=');
  if (eq == std::string::npos || eq == 0) throw UsageError("--set takes KEY=VALUE (got '" + text + "')");
  const std::string key = text.substr(0, eq), value = text.substr(eq + 1);
  char* end = nullptr;
  const double v = std::strtod(value.c_str(), &end);
  if (value.empty() || *end) throw UsageError("--set " + key + ": '" + value + "' is not a number");
  return {key, v};
}

}  // namespace

int cmd_synth(int argc, char** argv) {
  Args args(argc, argv, 2, {"config", "effect", "set", "seed", "probes", "probe-sd-mpa", "correlation-m", "probe-cv", "out", "cache"},
            {"list-effects", "quiet"});
  if (args.help()) {
    std::printf(
        "usage: conedem synth --list-effects\n"
        "       conedem synth --config FILE --effect NAME [--set KEY=VALUE ...] --seed S [--probes P]\n"
        "                     [--probe-sd-mpa SD] [--correlation-m L] [--probe-cv C] [--cache DIR] --out FILE\n\n"
        "Simulates the penetration test of the scenario with one candidate effect switched on (or\n"
        "'none'), on the packing of seed S, then draws P field-like probes around the simulated\n"
        "binned profile (each probe's deviation a correlated Gaussian sequence along depth, clipped\n"
        "at zero) and writes their mean, sd and n per depth as CSV (depth_m,ci_mpa,sd_mpa,n), with\n"
        "the withheld effect, its settings and the seeds as '#' metadata lines.\n"
        "  --list-effects     print the effects with their parameters, bounds and units as JSON\n"
        "  --effect NAME      rolling_resistance, compacted_layer, strength_gradient, moisture_suction,\n"
        "                     tool_interface, lateral_boundary, none (see --list-effects)\n"
        "  --set KEY=VALUE    a parameter of the effect (repeatable; also as plain KEY=VALUE arguments)\n"
        "  --seed S           packing seed (use one the diagnosis does not use)\n"
        "  --probes P         probes (default 16, as the Eijkelkamp series)\n"
        "  --probe-sd-mpa SD  probe-to-probe standard deviation (default 0.5 MPa, the paper's)\n"
        "  --correlation-m L  correlation length of a probe's deviation along depth (default 0.03 m)\n"
        "  --probe-cv C       probe spread growing with the CI: sd = sqrt(SD^2 + (C CI)^2) (default 0)\n"
        "  --cache DIR        settled-sample cache\n");
    return 0;
  }
  if (args.has("list-effects")) {
    std::printf("%s\n", effect_catalogue_json().dump(2).c_str());
    return 0;
  }
  Scenario s = load_scenario(args.get("config"));
  const std::string effect = args.require("effect");
  std::vector<std::pair<std::string, double>> settings;
  for (const auto& text : args.all("set")) settings.push_back(parse_setting(text));
  for (const auto& text : args.positional()) settings.push_back(parse_setting(text));
  if (!args.has("seed")) throw UsageError("--seed is required: the packing seed of the synthetic field");
  s.seed = args.get_int("seed", 1);
  s = with_effect(s, effect, settings);
  validate_penetration(s);
  ProbeNoise noise;
  noise.probes = static_cast<int>(args.get_int("probes", 16));
  noise.sd_mpa = args.get_double("probe-sd-mpa", 0.5);
  noise.correlation_m = args.get_double("correlation-m", 0.03);
  noise.seed = static_cast<std::uint64_t>(s.seed) * 7919u + 17u;
  if (noise.probes < 2 || noise.probes > 1000) throw UsageError("--probes must be in [2, 1000]");
  if (!(noise.sd_mpa >= 0.0)) throw UsageError("--probe-sd-mpa must be >= 0");
  if (!(noise.correlation_m > 0.0)) throw UsageError("--correlation-m must be > 0");
  noise.cv = args.get_double("probe-cv", 0.0);
  if (!(noise.cv >= 0.0)) throw UsageError("--probe-cv must be >= 0");
  const std::string out = args.require("out");

  ProgressPrinter printer(args.has("quiet"));
  RunContext ctx{"", [&](const Progress& p) { printer(p); }, nullptr};
  const PenetrationOutcome run = run_penetration(s, ctx, {}, args.get("cache"));
  printer.finish();
  MeasuredProfile field = synthesize_probes(run.binned.depth_m, run.binned.ci_mpa, noise);
  json settings_json = json::object();
  for (const auto& [k, v] : settings) settings_json[k] = v;
  field.metadata["effect"] = effect;
  field.metadata["settings"] = settings_json;
  field.metadata["packing_seed"] = s.seed;
  field.metadata["n_particles"] = run.summary["n_particles"];
  if (std::filesystem::path(out).has_parent_path()) std::filesystem::create_directories(std::filesystem::path(out).parent_path());
  write_text_file(out, profile_to_csv(field));
  std::printf("%s\n", json{{"out", out}, {"effect", effect}, {"settings", settings_json}, {"seed", s.seed},
                           {"depths", field.size()}, {"probes", noise.probes}, {"n_particles", run.summary["n_particles"]}}
                          .dump(2)
                          .c_str());
  return 0;
}

}  // namespace conedem::cli
