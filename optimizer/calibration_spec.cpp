#include "optimizer/calibration_spec.hpp"

#include <nlopt.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <set>

namespace conedem {

namespace {

struct KindName {
  ParameterKind kind;
  const char* name;
};
const KindName kKinds[] = {
    {ParameterKind::ball_stiffness, "ball_stiffness"},
    {ParameterKind::ball_friction, "ball_friction"},
    {ParameterKind::local_damping, "local_damping"},
    {ParameterKind::tool_friction, "tool_friction"},
    {ParameterKind::bond_stiffness, "bond_stiffness"},
    {ParameterKind::bond_kn, "bond_kn"},
    {ParameterKind::bond_ks, "bond_ks"},
    {ParameterKind::bond_strength, "bond_strength"},
    {ParameterKind::bond_tensile_strength, "bond_tensile_strength"},
    {ParameterKind::bond_shear_strength, "bond_shear_strength"},
    {ParameterKind::effect, "effect"},
};

std::string kind_list() {
  std::string out;
  for (const auto& k : kKinds) out += (out.empty() ? "" : ", ") + std::string(k.name);
  return out;
}

std::string fmt(double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%g", x);
  return buf;
}

// A JSON object read key by key: typed getters that name the dotted path, and a final check
// that every key was used.
class Obj {
 public:
  Obj(const json& j, std::string path) : j_(j), path_(std::move(path)) {
    if (!j_.is_object()) throw ConfigError(path_, "must be a JSON object");
  }
  std::string at(const std::string& key) const { return path_ + "." + key; }
  const json* get(const std::string& key) {
    used_.insert(key);
    auto it = j_.find(key);
    if (it == j_.end() || it->is_null()) return nullptr;
    return &*it;
  }
  bool has(const std::string& key) const {
    auto it = j_.find(key);
    return it != j_.end() && !it->is_null();
  }
  double number(const std::string& key, double fallback, double lo, double hi, bool lo_open = false) {
    const json* v = get(key);
    if (!v) return fallback;
    if (!v->is_number()) throw ConfigError(at(key), "must be a number");
    const double x = v->get<double>();
    if (!std::isfinite(x)) throw ConfigError(at(key), "must be a finite number");
    if ((lo_open ? !(x > lo) : !(x >= lo)) || !(x <= hi))
      throw ConfigError(at(key), "must be in " + std::string(lo_open ? "(" : "[") + fmt(lo) + ", " +
                                     (std::isinf(hi) ? std::string("inf") : fmt(hi)) + "] (got " + fmt(x) + ")");
    return x;
  }
  double required_number(const std::string& key) {
    if (!has(key)) throw ConfigError(at(key), "is required");
    const json* v = get(key);
    if (!v->is_number()) throw ConfigError(at(key), "must be a number");
    const double x = v->get<double>();
    if (!std::isfinite(x)) throw ConfigError(at(key), "must be a finite number");
    return x;
  }
  long long integer(const std::string& key, long long fallback, long long lo, long long hi) {
    const json* v = get(key);
    if (!v) return fallback;
    if (!v->is_number_integer()) throw ConfigError(at(key), "must be an integer");
    const long long x = v->get<long long>();
    if (x < lo || x > hi)
      throw ConfigError(at(key), "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "] (got " +
                                     std::to_string(x) + ")");
    return x;
  }
  bool boolean(const std::string& key, bool fallback) {
    const json* v = get(key);
    if (!v) return fallback;
    if (!v->is_boolean()) throw ConfigError(at(key), "must be true or false");
    return v->get<bool>();
  }
  std::string string(const std::string& key, const std::string& fallback, const std::vector<std::string>& choices = {}) {
    const json* v = get(key);
    if (!v) return fallback;
    if (!v->is_string()) throw ConfigError(at(key), "must be a string");
    const std::string s = v->get<std::string>();
    if (!choices.empty() && std::find(choices.begin(), choices.end(), s) == choices.end()) {
      std::string list;
      for (const auto& c : choices) list += (list.empty() ? "" : ", ") + c;
      throw ConfigError(at(key), "must be one of: " + list + " (got \"" + s + "\")");
    }
    return s;
  }
  void finish() const {
    for (auto it = j_.begin(); it != j_.end(); ++it)
      if (!used_.count(it.key())) throw ConfigError(at(it.key()), "unknown key");
  }
  const std::string& path() const { return path_; }

 private:
  const json& j_;
  std::string path_;
  std::set<std::string> used_;
};

const std::vector<std::string> kGlobalAlgorithms = {
    "GN_CRS2_LM", "GN_ISRES",           "GN_ESCH",        "GN_DIRECT",          "GN_DIRECT_L",
    "GN_DIRECT_L_RAND", "GN_DIRECT_NOSCAL", "GN_DIRECT_L_NOSCAL", "GN_DIRECT_L_RAND_NOSCAL",
    "GN_ORIG_DIRECT",   "GN_ORIG_DIRECT_L"};
const std::vector<std::string> kLocalAlgorithms = {"LN_BOBYQA", "LN_SBPLX", "LN_NELDERMEAD", "LN_COBYLA",
                                                   "LN_NEWUOA_BOUND"};

std::string names(const std::vector<std::string>& v) {
  std::string out;
  for (const auto& s : v) out += (out.empty() ? "" : ", ") + s;
  return out;
}

StageSpec read_stage(const json& root, const std::string& key, bool global, StageSpec def, size_t n_params) {
  auto it = root.find(key);
  const std::string path = "calibration." + key;
  if (it == root.end()) return def;
  if (it->is_null() || (it->is_boolean() && !it->get<bool>())) {
    def.enabled = false;
    return def;
  }
  if (it->is_string()) {
    def.algorithm = it->get<std::string>();
  } else {
    Obj o(*it, path);
    def.enabled = o.boolean("enabled", true);
    def.algorithm = o.string("algorithm", def.algorithm);
    def.max_evals = static_cast<int>(o.integer("max_evals", def.max_evals, 1, 100000));
    def.xtol_rel = o.number("xtol_rel", def.xtol_rel, 0.0, 1.0);
    def.ftol_rel = o.number("ftol_rel", def.ftol_rel, 0.0, 1.0);
    def.ftol_abs = o.number("ftol_abs", def.ftol_abs, 0.0, INFINITY);
    if (global) {
      def.population = static_cast<int>(o.integer("population", def.population, 0, 100000));
    } else {
      def.initial_step = o.number("initial_step", def.initial_step, 0.0, 1.0, true);
      def.starts = static_cast<int>(o.integer("starts", def.starts, 1, 64));
    }
    o.finish();
  }
  const auto& allowed = global ? kGlobalAlgorithms : kLocalAlgorithms;
  const std::string apath = it->is_string() ? path : path + ".algorithm";
  if (std::find(allowed.begin(), allowed.end(), def.algorithm) == allowed.end()) {
    const bool known = nlopt_algorithm_from_string(def.algorithm.c_str()) >= 0;
    throw ConfigError(apath, (known ? "\"" + def.algorithm + "\" is not usable as the " + key + " stage"
                                    : "unknown NLopt algorithm \"" + def.algorithm + "\"") +
                                 "; use one of: " + names(allowed));
  }
  if (!global && n_params < 2 && (def.algorithm == "LN_BOBYQA" || def.algorithm == "LN_NEWUOA_BOUND"))
    throw ConfigError(apath, def.algorithm + " needs at least 2 parameters; use LN_SBPLX or LN_COBYLA for one");
  if (global && def.population > 0 && def.population < static_cast<int>(n_params) + 1 &&
      def.algorithm == "GN_CRS2_LM")
    throw ConfigError(path + ".population", "GN_CRS2_LM needs a population of at least n + 1 = " +
                                                std::to_string(n_params + 1));
  return def;
}

std::vector<long long> read_seeds(Obj& o, const std::string& key, bool allow_empty) {
  const json* v = o.get(key);
  std::vector<long long> out;
  if (!v) return out;
  if (!v->is_array() || (v->empty() && !allow_empty))
    throw ConfigError(o.at(key), allow_empty ? "must be an array of integers" : "must be a non-empty array of integers");
  if (v->size() > 64) throw ConfigError(o.at(key), "at most 64 seeds");
  std::set<long long> seen;
  for (size_t k = 0; k < v->size(); ++k) {
    const json& e = (*v)[k];
    const std::string p = o.at(key) + "[" + std::to_string(k) + "]";
    if (!e.is_number_integer() || e.get<long long>() < 0 || e.get<long long>() > 9000000000000000LL)
      throw ConfigError(p, "must be an integer in [0, 9e15]");
    if (!seen.insert(e.get<long long>()).second) throw ConfigError(p, "repeats an earlier seed");
    out.push_back(e.get<long long>());
  }
  return out;
}

// Physical domain of each kind: (lower bound of the range, whether it is open, upper bound).
void check_domain(ParameterKind kind, double v, const std::string& path) {
  switch (kind) {
    case ParameterKind::ball_friction:
    case ParameterKind::tool_friction:
      if (!(v >= 0.0)) throw ConfigError(path, "must be >= 0 (got " + fmt(v) + ")");
      return;
    case ParameterKind::local_damping:
      if (!(v >= 0.0 && v < 1.0)) throw ConfigError(path, "must be in [0, 1) (got " + fmt(v) + ")");
      return;
    case ParameterKind::effect:
      return;  // checked against the effect's own range in read_parameter
    default:
      if (!(v > 0.0)) throw ConfigError(path, "must be > 0 (got " + fmt(v) + ")");
  }
}

// The scenario fields a parameter writes (for the conflict check).
std::vector<std::string> targets(const ParameterSpec& p) {
  std::vector<std::string> out;
  auto per_layer = [&](std::initializer_list<const char*> fields) {
    for (int l : p.layers)
      for (const char* f : fields) out.push_back("layers[" + std::to_string(l) + "]." + f);
  };
  switch (p.kind) {
    case ParameterKind::ball_stiffness: out = {"particles.kn_n_m", "particles.ks_n_m"}; break;
    case ParameterKind::ball_friction: out = {"particles.friction"}; break;
    case ParameterKind::local_damping: out = {"solver.local_damping"}; break;
    case ParameterKind::tool_friction: out = {"penetration.tool_friction"}; break;
    case ParameterKind::bond_stiffness: per_layer({"bond_kn_pa_m", "bond_ks_pa_m"}); break;
    case ParameterKind::bond_kn: per_layer({"bond_kn_pa_m"}); break;
    case ParameterKind::bond_ks: per_layer({"bond_ks_pa_m"}); break;
    case ParameterKind::bond_strength: per_layer({"bond_tensile_strength_pa", "bond_shear_strength_pa"}); break;
    case ParameterKind::bond_tensile_strength: per_layer({"bond_tensile_strength_pa"}); break;
    case ParameterKind::bond_shear_strength: per_layer({"bond_shear_strength_pa"}); break;
    case ParameterKind::effect: out = {"effects." + p.effect + "." + p.key}; break;
  }
  return out;
}

ParameterSpec read_parameter(const json& j, const std::string& path, const Scenario& s) {
  Obj o(j, path);
  ParameterSpec p;
  if (!o.has("name")) throw ConfigError(o.at("name"), "is required (one of: " + kind_list() + ")");
  const std::string name = o.string("name", "");
  const auto kind = parameter_kind_from_string(name);
  if (!kind) throw ConfigError(o.at("name"), "unknown parameter \"" + name + "\"; use one of: " + kind_list());
  p.kind = *kind;
  const int n_layers = static_cast<int>(s.layers.size());
  if (is_layer_kind(p.kind)) {
    if (o.has("layer") && o.has("layers")) throw ConfigError(o.at("layers"), "give either layer or layers, not both");
    if (const json* v = o.get("layer")) {
      if (!v->is_number_integer() || v->get<long long>() < 0 || v->get<long long>() >= n_layers)
        throw ConfigError(o.at("layer"), "must be a layer index in [0, " + std::to_string(n_layers - 1) + "]");
      p.layers = {static_cast<int>(v->get<long long>())};
    }
    if (const json* v = o.get("layers")) {
      if (!v->is_array() || v->empty()) throw ConfigError(o.at("layers"), "must be a non-empty array of layer indices");
      std::set<int> seen;
      for (size_t k = 0; k < v->size(); ++k) {
        const json& e = (*v)[k];
        const std::string pk = o.at("layers") + "[" + std::to_string(k) + "]";
        if (!e.is_number_integer() || e.get<long long>() < 0 || e.get<long long>() >= n_layers)
          throw ConfigError(pk, "must be a layer index in [0, " + std::to_string(n_layers - 1) + "] (the scenario has " +
                                    std::to_string(n_layers) + " layers)");
        if (!seen.insert(static_cast<int>(e.get<long long>())).second) throw ConfigError(pk, "repeats a layer");
        p.layers.push_back(static_cast<int>(e.get<long long>()));
      }
    }
    if (p.layers.empty())
      for (int l = 0; l < n_layers; ++l) p.layers.push_back(l);
  } else {
    if (o.has("layer") || o.has("layers"))
      throw ConfigError(o.at(o.has("layer") ? "layer" : "layers"), "\"" + name + "\" is not a per-layer parameter");
    o.get("layer");
    o.get("layers");
  }
  const EffectParameter* effect_range = nullptr;
  if (p.kind == ParameterKind::effect) {
    p.effect = o.string("effect", "");
    if (!find_effect(p.effect)) throw ConfigError(o.at("effect"), "unknown effect \"" + p.effect + "\"");
    p.key = o.string("key", "");
    try {
      effect_range = &effect_parameter(p.effect, p.key);
    } catch (const std::invalid_argument& e) {
      throw ConfigError(o.at("key"), e.what());
    }
  }  // other kinds: an "effect" or "key" entry is an unknown key (o.finish())
  p.lower = o.required_number("lower");
  p.upper = o.required_number("upper");
  p.log = o.boolean("log", false);
  check_domain(p.kind, p.lower, o.at("lower"));
  check_domain(p.kind, p.upper, o.at("upper"));
  if (!(p.upper > p.lower)) throw ConfigError(o.at("upper"), "must be > lower (" + fmt(p.lower) + ")");
  if (effect_range) {
    if (p.lower < effect_range->lower)
      throw ConfigError(o.at("lower"), "must be >= " + fmt(effect_range->lower) + ", the range of effects." + p.effect + "." + p.key);
    if (p.upper > effect_range->upper)
      throw ConfigError(o.at("upper"), "must be <= " + fmt(effect_range->upper) + ", the range of effects." + p.effect + "." + p.key);
  }
  if (p.log && !(p.lower > 0.0)) throw ConfigError(o.at("lower"), "must be > 0 with log: true");
  p.start = p.log ? std::sqrt(p.lower * p.upper) : 0.5 * (p.lower + p.upper);
  if (o.has("start")) {
    p.start = o.required_number("start");
    if (!(p.start >= p.lower && p.start <= p.upper))
      throw ConfigError(o.at("start"), "must lie within [lower, upper] = [" + fmt(p.lower) + ", " + fmt(p.upper) +
                                           "] (got " + fmt(p.start) + ")");
  }
  o.get("start");
  // Default id: the name, with the layers when they are not all of them.
  p.id = p.kind == ParameterKind::effect ? p.effect + "." + p.key : name;
  if (is_layer_kind(p.kind) && static_cast<int>(p.layers.size()) != n_layers) {
    p.id += "[";
    for (size_t k = 0; k < p.layers.size(); ++k) p.id += (k ? "," : "") + std::to_string(p.layers[k]);
    p.id += "]";
  }
  p.id = o.string("id", p.id);
  if (p.id.empty() || p.id.size() > 64) throw ConfigError(o.at("id"), "must be 1 to 64 characters");
  for (char c : p.id)
    if (c == '"' || c == '\\' || c == ',' || static_cast<unsigned char>(c) < 0x20)
      throw ConfigError(o.at("id"), "must not contain quotes, backslashes, commas or control characters");
  o.finish();
  return p;
}

}  // namespace

std::string to_string(ParameterKind kind) {
  for (const auto& k : kKinds)
    if (k.kind == kind) return k.name;
  return "?";
}

std::optional<ParameterKind> parameter_kind_from_string(const std::string& name) {
  for (const auto& k : kKinds)
    if (name == k.name) return k.kind;
  return std::nullopt;
}

bool is_layer_kind(ParameterKind kind) {
  switch (kind) {
    case ParameterKind::ball_stiffness:
    case ParameterKind::ball_friction:
    case ParameterKind::local_damping:
    case ParameterKind::tool_friction:
    case ParameterKind::effect:
      return false;
    default:
      return true;
  }
}

bool changes_packing(ParameterKind kind) {
  return kind == ParameterKind::ball_stiffness || kind == ParameterKind::ball_friction ||
         kind == ParameterKind::local_damping;
}

bool CalibrationSpec::tunes_packing() const {
  for (const auto& p : parameters)
    if (changes_packing(p.kind)) return true;
  return false;
}

CalibrationSpec calibration_spec_from_json(const json& j, const Scenario& s) {
  Obj o(j, "calibration");
  CalibrationSpec spec;
  const json* params = o.get("parameters");
  if (!params) throw ConfigError("calibration.parameters", "is required: a non-empty array of parameters");
  if (!params->is_array() || params->empty())
    throw ConfigError("calibration.parameters", "must be a non-empty array of parameters");
  if (params->size() > 32) throw ConfigError("calibration.parameters", "at most 32 parameters");
  std::map<std::string, size_t> owner;  // scenario field -> parameter index
  std::set<std::string> ids;
  for (size_t k = 0; k < params->size(); ++k) {
    const std::string path = "calibration.parameters[" + std::to_string(k) + "]";
    ParameterSpec p = read_parameter((*params)[k], path, s);
    if (!ids.insert(p.id).second) throw ConfigError(path + ".id", "repeats the id \"" + p.id + "\"");
    for (const auto& t : targets(p)) {
      auto [it, fresh] = owner.emplace(t, k);
      if (!fresh)
        throw ConfigError(path + ".name", "sets " + t + ", already set by calibration.parameters[" +
                                              std::to_string(it->second) + "] (" + spec.parameters[it->second].id + ")");
    }
    spec.parameters.push_back(std::move(p));
  }
  const size_t n = spec.parameters.size();

  spec.depth_min_m = o.number("depth_min_m", 0.0, 0.0, INFINITY);
  spec.depth_max_m = o.number("depth_max_m", s.penetration.depth_m, 0.0, INFINITY, true);
  if (spec.depth_max_m > s.penetration.depth_m + 1e-12)
    throw ConfigError("calibration.depth_max_m", "must not exceed penetration.depth_m (" + fmt(s.penetration.depth_m) + ")");
  if (!(spec.depth_max_m > spec.depth_min_m))
    throw ConfigError("calibration.depth_max_m", "must be > calibration.depth_min_m (" + fmt(spec.depth_min_m) + ")");

  if (const json* v = o.get("objective")) {
    const json node = v->is_string() ? json{{"kind", *v}} : *v;
    Obj ob(node, "calibration.objective");
    const std::string kind = ob.string("kind", "weighted", {"weighted", "eq9", "mare"});
    spec.objective.kind = kind == "weighted" ? ObjectiveKind::weighted : kind == "eq9" ? ObjectiveKind::eq9 : ObjectiveKind::mare;
    const std::string prof = ob.string("profile", "binned", {"binned", "trend"});
    spec.objective.profile = prof == "binned" ? ProfileSource::binned : ProfileSource::trend;
    spec.objective.sd_floor_mpa = ob.number("sd_floor_mpa", spec.objective.sd_floor_mpa, 0.0, INFINITY);
    spec.objective.sd_floor_fraction = ob.number("sd_floor_fraction", spec.objective.sd_floor_fraction, 0.0, 10.0);
    if (spec.objective.kind == ObjectiveKind::weighted && spec.objective.sd_floor_mpa <= 0.0 &&
        spec.objective.sd_floor_fraction <= 0.0)
      throw ConfigError("calibration.objective.sd_floor_mpa",
                        "sd_floor_mpa and sd_floor_fraction cannot both be 0: a depth with one probe has sd = 0");
    ob.finish();
  }

  StageSpec g;
  g.algorithm = "GN_CRS2_LM";
  g.max_evals = 20;
  StageSpec l;
  l.algorithm = "LN_BOBYQA";
  l.max_evals = 20;
  l.xtol_rel = 1e-3;
  l.ftol_rel = 1e-4;
  if (n < 2) l.algorithm = "LN_SBPLX";  // BOBYQA needs two or more
  spec.global = read_stage(j, "global", true, g, n);
  spec.local = read_stage(j, "local", false, l, n);
  o.get("global");
  o.get("local");
  if (!spec.global.enabled && !spec.local.enabled)
    throw ConfigError("calibration.local", "at least one of the global and local stages must be enabled");

  spec.max_evals = static_cast<int>(o.integer("max_evals", 40, 1, 1000000));
  spec.max_wall_s = o.number("max_wall_s", 0.0, 0.0, INFINITY);
  if (o.has("stopval")) spec.stopval = o.number("stopval", 0.0, -INFINITY, INFINITY);
  o.get("stopval");

  spec.seeds = read_seeds(o, "seeds", false);
  if (spec.seeds.empty()) spec.seeds = {s.seed};
  spec.replicates = static_cast<int>(o.integer("replicates", 3, 0, 64));
  spec.replicate_seeds = read_seeds(o, "replicate_seeds", true);
  if (spec.replicate_seeds.empty() && spec.replicates > 0) {
    for (int k = 0; k < spec.replicates; ++k) spec.replicate_seeds.push_back(s.seed + 1000 + k);
  } else if (static_cast<int>(spec.replicate_seeds.size()) != spec.replicates) {
    throw ConfigError("calibration.replicate_seeds", "must list exactly `replicates` = " +
                                                         std::to_string(spec.replicates) + " seeds");
  }
  for (size_t k = 0; k < spec.replicate_seeds.size(); ++k)
    if (std::find(spec.seeds.begin(), spec.seeds.end(), spec.replicate_seeds[k]) != spec.seeds.end())
      throw ConfigError("calibration.replicate_seeds[" + std::to_string(k) + "]",
                        "must differ from the calibration seeds (a replicate is a fresh packing)");
  spec.parallel = static_cast<int>(o.integer("parallel", 0, 0, 256));
  spec.packing_mode = o.string("packing_mode", "resettle", {"resettle", "repack"});
  spec.resettle_max_steps = o.integer("resettle_max_steps", spec.resettle_max_steps, 1, 1000000000000LL);
  spec.resume = o.string("resume", "replay", {"replay", "best"});
  spec.rng_seed = static_cast<unsigned long>(o.integer("rng_seed", 1, 0, 4294967295LL));
  o.finish();
  return spec;
}

CalibrationSpec calibration_spec_from_scenario(const Scenario& s) {
  auto it = s.extra.find("calibration");
  if (it == s.extra.end() || it->is_null())
    throw ConfigError("calibration", "the scenario has no calibration section");
  return calibration_spec_from_json(*it, s);
}

json calibration_spec_to_json(const CalibrationSpec& spec) {
  json params = json::array();
  for (const auto& p : spec.parameters) {
    json e{{"id", p.id}, {"name", to_string(p.kind)}, {"lower", p.lower}, {"upper", p.upper},
           {"log", p.log}, {"start", p.start}};
    if (is_layer_kind(p.kind)) e["layers"] = p.layers;
    if (p.kind == ParameterKind::effect) {
      e["effect"] = p.effect;
      e["key"] = p.key;
    }
    params.push_back(e);
  }
  auto stage = [](const StageSpec& st, bool global) {
    json e{{"enabled", st.enabled}, {"algorithm", st.algorithm}, {"max_evals", st.max_evals},
           {"xtol_rel", st.xtol_rel}, {"ftol_rel", st.ftol_rel}, {"ftol_abs", st.ftol_abs}};
    if (global) {
      e["population"] = st.population;
    } else {
      e["initial_step"] = st.initial_step;
      e["starts"] = st.starts;
    }
    return e;
  };
  const char* kinds[] = {"weighted", "eq9", "mare"};
  json out{{"parameters", params},
           {"depth_min_m", spec.depth_min_m},
           {"depth_max_m", spec.depth_max_m},
           {"objective",
            {{"kind", kinds[static_cast<int>(spec.objective.kind)]},
             {"profile", spec.objective.profile == ProfileSource::binned ? "binned" : "trend"},
             {"sd_floor_mpa", spec.objective.sd_floor_mpa},
             {"sd_floor_fraction", spec.objective.sd_floor_fraction}}},
           {"global", stage(spec.global, true)},
           {"local", stage(spec.local, false)},
           {"max_evals", spec.max_evals},
           {"max_wall_s", spec.max_wall_s},
           {"seeds", spec.seeds},
           {"replicates", spec.replicates},
           {"replicate_seeds", spec.replicate_seeds},
           {"parallel", spec.parallel},
           {"packing_mode", spec.packing_mode},
           {"resettle_max_steps", spec.resettle_max_steps},
           {"resume", spec.resume},
           {"rng_seed", spec.rng_seed}};
  if (spec.stopval) out["stopval"] = *spec.stopval;
  return out;
}

Scenario calibration_scenario_from_json(const json& j) {
  Scenario s = scenario_from_json(j, {"calibration"});
  const CalibrationSpec spec = calibration_spec_from_scenario(s);
  s.extra["calibration"] = calibration_spec_to_json(spec);
  return s;
}

double to_value(const ParameterSpec& p, double u) {
  u = std::clamp(u, 0.0, 1.0);
  if (p.log) return p.lower * std::pow(p.upper / p.lower, u);
  return p.lower + u * (p.upper - p.lower);
}

double to_unit(const ParameterSpec& p, double value) {
  const double u = p.log ? std::log(value / p.lower) / std::log(p.upper / p.lower)
                         : (value - p.lower) / (p.upper - p.lower);
  return std::clamp(u, 0.0, 1.0);
}

std::vector<double> to_values(const CalibrationSpec& spec, const std::vector<double>& u) {
  std::vector<double> v(spec.size());
  for (size_t k = 0; k < spec.size(); ++k) v[k] = to_value(spec.parameters[k], u[k]);
  return v;
}

std::vector<double> to_units(const CalibrationSpec& spec, const std::vector<double>& values) {
  std::vector<double> u(spec.size());
  for (size_t k = 0; k < spec.size(); ++k) u[k] = to_unit(spec.parameters[k], values[k]);
  return u;
}

std::vector<double> start_values(const CalibrationSpec& spec) {
  std::vector<double> v;
  for (const auto& p : spec.parameters) v.push_back(p.start);
  return v;
}

Scenario apply_parameters(const Scenario& base, const CalibrationSpec& spec, const std::vector<double>& values) {
  Scenario s = base;
  for (size_t k = 0; k < spec.size(); ++k) {
    const ParameterSpec& p = spec.parameters[k];
    const double v = values[k];
    switch (p.kind) {
      case ParameterKind::ball_stiffness: s.particles.kn_n_m = s.particles.ks_n_m = v; break;
      case ParameterKind::ball_friction: s.particles.friction = v; break;
      case ParameterKind::local_damping: s.solver.local_damping = v; break;
      case ParameterKind::tool_friction: s.penetration.tool_friction = v; break;
      case ParameterKind::effect: set_effect_parameter(s.effects, p.effect, p.key, v); break;
      default:
        for (int l : p.layers) {
          LayerConfig& L = s.layers.at(static_cast<size_t>(l));
          switch (p.kind) {
            case ParameterKind::bond_stiffness: L.bond_kn_pa_m = L.bond_ks_pa_m = v; break;
            case ParameterKind::bond_kn: L.bond_kn_pa_m = v; break;
            case ParameterKind::bond_ks: L.bond_ks_pa_m = v; break;
            case ParameterKind::bond_strength: L.bond_tensile_strength_pa = L.bond_shear_strength_pa = v; break;
            case ParameterKind::bond_tensile_strength: L.bond_tensile_strength_pa = v; break;
            case ParameterKind::bond_shear_strength: L.bond_shear_strength_pa = v; break;
            default: break;
          }
        }
    }
  }
  return s;
}

json parameters_json(const CalibrationSpec& spec, const std::vector<double>& values) {
  json out = json::object();
  for (size_t k = 0; k < spec.size() && k < values.size(); ++k) out[spec.parameters[k].id] = values[k];
  return out;
}

}  // namespace conedem
