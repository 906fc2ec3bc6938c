#include "solver/penetration.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <cstring>
#include <fstream>

#include "solver/analysis.hpp"
#include "solver/lateral_boundary.hpp"
#include "solver/output.hpp"

namespace conedem {

namespace {

void check_cancel(std::atomic<bool>* cancel) {
  if (cancel && cancel->load(std::memory_order_relaxed)) throw Cancelled();
}

// The inputs that shape a settled packing. Bonds, layers and the virtual tests do not, so a
// calibration of bond parameters reuses one packing; ball stiffness and friction do.
json packing_inputs(const Scenario& s) {
  const json full = scenario_to_json(s);
  json key;
  for (const char* section : {"seed", "container", "particles", "walls", "contact", "solver", "settle"})
    key[section] = full[section];
  return key;
}

}  // namespace

PenetrometerGeometry penetrometer_geometry(const PenetrationConfig& c) {
  PenetrometerGeometry g;
  g.base_radius_m = std::sqrt(c.projected_area_m2 / M_PI);
  g.half_angle_rad = 0.5 * c.apex_angle_deg * M_PI / 180.0;
  g.cone_height_m = g.base_radius_m / std::tan(g.half_angle_rad);
  g.shaft_radius_m = 0.5 * c.shaft_diameter_m;
  return g;
}

void validate_penetration(const Scenario& s) {
  const PenetrometerGeometry g = penetrometer_geometry(s.penetration);
  const double width = s.container.shape == "box" ? s.container.side_m : s.container.diameter_m;
  if (2.0 * g.base_radius_m >= width)
    throw ConfigError("penetration.projected_area_m2", "the cone (base diameter " + std::to_string(2 * g.base_radius_m) +
                                                           " m) must be narrower than the container");
  if (s.penetration.shaft_diameter_m > 2.0 * g.base_radius_m)
    throw ConfigError("penetration.shaft_diameter_m", "must not exceed the cone base diameter");
  if (s.penetration.depth_m + g.cone_height_m >= s.container.height_m)
    throw ConfigError("penetration.depth_m", "the sample (container.height_m = " + std::to_string(s.container.height_m) +
                                                 " m) must be deeper than the penetration depth plus the cone height");
  if (s.penetration.comparison_step_m > s.penetration.depth_m)
    throw ConfigError("penetration.comparison_step_m", "must not exceed penetration.depth_m");
}

PushState begin_push(World& w, const Scenario& s, double surface_m, int n_frames) {
  const PenetrationConfig& pc = s.penetration;
  const PenetrometerGeometry g = penetrometer_geometry(pc);
  // The tool's surface, with the soil-metal interface effect when it is on.
  const ToolInterfaceEffect& ti = s.effects.tool_interface;
  const Material tool{"tool", pc.tool_kn_n_m, pc.tool_ks_n_m, ti.enabled ? ti.friction : pc.tool_friction, 0.0,
                      ti.enabled ? 1e3 * ti.adhesion_kpa : 0.0, /*own_friction=*/true};
  while (w.materials.size() <= kToolMaterial) w.add_material(tool);
  w.materials[kToolMaterial] = tool;
  // Rolling resistance acts from the push on: the packing is the base model's, so that a
  // calibration or a diagnosis compares effects on the same settled sample.
  w.materials[kSoilMaterial].rolling_friction =
      s.effects.rolling_resistance.enabled ? s.effects.rolling_resistance.coefficient : 0.0;
  w.materials[kSoilMaterial].suction_pa = s.effects.moisture_suction.enabled ? 1e3 * s.effects.moisture_suction.suction_kpa : 0.0;
  w.invalidate();
  const Vec3 apex(0.0, 0.0, surface_m);
  const double shaft_len = pc.depth_m + 0.05;
  const Vec3 v(0.0, 0.0, -pc.velocity_m_s);
  PushState st;
  st.surface_m = surface_m;
  st.cone_wall = w.add_wall(make_cone("cone", apex, 2.0 * g.half_angle_rad, g.base_radius_m, g.shaft_radius_m, kToolMaterial));
  st.shaft_wall = w.add_wall(make_shaft("shaft", apex, g.cone_height_m, g.shaft_radius_m, shaft_len, kToolMaterial));
  w.walls[st.cone_wall].velocity = v;
  w.walls[st.shaft_wall].velocity = v;
  st.start_step = w.step_index;
  st.next_sample_m = pc.sample_every_m;
  st.next_frame_m = pc.depth_m / std::max(1, n_frames);
  return st;
}

PenetrationRun continue_push(World& w, const Scenario& s, PushState& st, std::atomic<bool>* cancel,
                             const ProgressFn& progress, int n_frames,
                             const std::function<void(const World&, double)>& frame, long long max_steps,
                             double checkpoint_every_m, const PushCheckpointFn& checkpoint) {
  const auto t0 = std::chrono::steady_clock::now();
  const PenetrationConfig& pc = s.penetration;
  const PenetrometerGeometry g = penetrometer_geometry(pc);
  if (st.cone_wall < 0 || st.shaft_wall < 0 || st.cone_wall >= static_cast<int>(w.walls.size()) ||
      st.shaft_wall >= static_cast<int>(w.walls.size()))
    throw std::invalid_argument("continue_push: the world has no penetrometer (begin_push first)");
  const int cone = st.cone_wall, shaft = st.shaft_wall;
  w.cancel = cancel;
  // The lateral boundary: from the push on the side walls hold the lateral stress, their contact
  // areas taken over the sample height at the push's start, their velocity capped at the push's
  // (solver/lateral_boundary.hpp). The servo has no state of its own beyond the walls'.
  const bool lateral = s.effects.lateral_boundary.enabled;
  LateralServo servo;
  if (lateral)
    servo = make_lateral_servo(w, 1e3 * s.effects.lateral_boundary.lateral_stress_kpa, st.surface_m, pc.velocity_m_s,
                               kSoilMaterial);

  const double area = pc.projected_area_m2;
  const double d_mean = 2.0 * s.mean_radius_m();
  const double rate = pc.velocity_m_s / (2.0 * g.base_radius_m);  // shear rate scale v / D_cone
  const double frame_step = pc.depth_m / std::max(1, n_frames);
  const bool checkpoints = checkpoint_every_m > 0.0 && checkpoint;
  if (checkpoints && st.next_checkpoint_m <= 0.0) st.next_checkpoint_m = checkpoint_every_m;
  const long long call_start = w.step_index;
  auto depth_now = [&]() { return st.surface_m - w.walls[cone].origin.z(); };
  while (depth_now() < pc.depth_m && (max_steps <= 0 || w.step_index - call_start < max_steps)) {
    w.step();
    if (lateral) update_lateral_servo(w, servo);
    ++st.since_sample;
    const double depth = depth_now();
    const bool by_depth = pc.sample_every_m > 0.0;
    if ((by_depth && depth >= st.next_sample_m) || (!by_depth && st.since_sample >= pc.sample_every_steps)) {
      st.since_sample = 0;
      st.next_sample_m += pc.sample_every_m;
      PenetrationSample smp;
      smp.time_s = w.time_s;
      smp.depth_m = depth;
      smp.cone_force_n = w.walls[cone].force.z();
      smp.shaft_force_n = w.walls[shaft].force.z();
      smp.ci_mpa = smp.cone_force_n / area / 1e6;
      smp.n_tip_contacts = w.walls[cone].n_contacts;
      // Inertial number of the flow around the cone: I = (v / D) d sqrt(rho / p), p = cone stress.
      const double p_pa = std::max(smp.cone_force_n / area, 1.0);
      smp.inertial_number = rate * d_mean * std::sqrt(s.particles.density_kg_m3 / p_pa);
      st.samples.push_back(smp);
      check_cancel(cancel);
      if (progress)
        progress({std::min(1.0, depth / pc.depth_m), "penetrate",
                  "depth " + std::to_string(depth) + " m, CI " + std::to_string(smp.ci_mpa) + " MPa"});
    }
    if (frame && depth >= st.next_frame_m) {
      frame(w, depth);
      st.next_frame_m += frame_step;
    }
    if (checkpoints && depth >= st.next_checkpoint_m && depth < pc.depth_m) {
      st.next_checkpoint_m += checkpoint_every_m;
      PushState saved = st;  // the push's wall time so far goes into the file, not into st
      saved.wall_s_before += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      checkpoint(w, saved);
    }
    if (((w.step_index - call_start) & 1023) == 0) check_cancel(cancel);
  }
  if (lateral) stop_lateral_servo(w, servo);
  PenetrationRun run;
  run.surface_m = st.surface_m;
  run.samples = st.samples;
  run.steps = w.step_index - st.start_step;
  run.dt_s = w.dt_s;
  run.bonds_end = w.bonds.counts();
  run.wall_s = st.wall_s_before + std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return run;
}

PenetrationRun push_cone(World& w, const Scenario& s, double surface_m, std::atomic<bool>* cancel,
                         const ProgressFn& progress, int n_frames,
                         const std::function<void(const World&, double)>& frame, long long max_steps) {
  const auto t0 = std::chrono::steady_clock::now();
  PushState st = begin_push(w, s, surface_m, n_frames);
  if (frame) frame(w, 0.0);
  PenetrationRun run = continue_push(w, s, st, cancel, progress, n_frames, frame, max_steps);
  run.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return run;
}

namespace {

constexpr char kPushMagic[8] = {'C', 'D', 'P', 'U', 'S', 'H', '0', '1'};

json sample_to_json(const PenetrationSample& p) {
  return json::array({p.time_s, p.depth_m, p.cone_force_n, p.shaft_force_n, p.ci_mpa, p.n_tip_contacts,
                      p.inertial_number});
}

}  // namespace

json push_state_to_json(const PushState& st) {
  json samples = json::array();
  for (const auto& p : st.samples) samples.push_back(sample_to_json(p));
  return json{{"surface_m", st.surface_m},
              {"cone_wall", st.cone_wall},
              {"shaft_wall", st.shaft_wall},
              {"start_step", st.start_step},
              {"next_frame_m", st.next_frame_m},
              {"next_sample_m", st.next_sample_m},
              {"next_checkpoint_m", st.next_checkpoint_m},
              {"since_sample", st.since_sample},
              {"wall_s_before", st.wall_s_before},
              {"segments", st.segments},
              {"samples_columns", {"time_s", "depth_m", "cone_force_n", "shaft_force_n", "ci_mpa", "n_tip_contacts",
                                   "inertial_number"}},
              {"samples", samples}};
}

PushState push_state_from_json(const json& j) {
  auto num = [&](const char* key) {
    if (!j.contains(key) || !j[key].is_number()) throw ConfigError(std::string("push_state.") + key, "missing or not a number");
    return j[key];
  };
  PushState st;
  st.surface_m = num("surface_m").get<double>();
  st.cone_wall = num("cone_wall").get<int>();
  st.shaft_wall = num("shaft_wall").get<int>();
  st.start_step = num("start_step").get<long long>();
  st.next_frame_m = num("next_frame_m").get<double>();
  st.next_sample_m = num("next_sample_m").get<double>();
  st.next_checkpoint_m = num("next_checkpoint_m").get<double>();
  st.since_sample = num("since_sample").get<long long>();
  st.wall_s_before = num("wall_s_before").get<double>();
  st.segments = num("segments").get<int>();
  if (!j.contains("samples") || !j["samples"].is_array()) throw ConfigError("push_state.samples", "missing or not a list");
  for (const json& r : j["samples"]) {
    if (!r.is_array() || r.size() != 7) throw ConfigError("push_state.samples", "each sample is a list of 7 numbers");
    for (const json& v : r)
      if (!v.is_number()) throw ConfigError("push_state.samples", "each sample is a list of 7 numbers");
    PenetrationSample p;
    p.time_s = r[0].get<double>();
    p.depth_m = r[1].get<double>();
    p.cone_force_n = r[2].get<double>();
    p.shaft_force_n = r[3].get<double>();
    p.ci_mpa = r[4].get<double>();
    p.n_tip_contacts = r[5].get<int>();
    p.inertial_number = r[6].get<double>();
    st.samples.push_back(p);
  }
  return st;
}

void write_push_checkpoint(const std::string& path, const json& doc, const World& w) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw std::runtime_error("cannot write " + tmp);
    const std::string text = doc.dump();
    const uint64_t size = text.size();
    out.write(kPushMagic, sizeof kPushMagic);
    out.write(reinterpret_cast<const char*>(&size), sizeof size);
    out.write(text.data(), static_cast<std::streamsize>(text.size()));
    w.save(out);
    out.flush();
    if (!out) throw std::runtime_error("write failed: " + tmp);
  }
  std::filesystem::rename(tmp, path);
}

namespace {

json read_header(std::istream& in, const std::string& path) {
  char magic[8];
  uint64_t size = 0;
  in.read(magic, sizeof magic);
  in.read(reinterpret_cast<char*>(&size), sizeof size);
  if (!in || std::memcmp(magic, kPushMagic, sizeof magic) != 0 || size > (uint64_t{1} << 32))
    throw std::runtime_error(path + " is not a push checkpoint");
  std::string text(size, '\0');
  in.read(text.data(), static_cast<std::streamsize>(size));
  if (!in) throw std::runtime_error(path + ": truncated push checkpoint");
  json doc = json::parse(text, nullptr, false);
  if (doc.is_discarded() || !doc.is_object()) throw std::runtime_error(path + ": corrupt push checkpoint header");
  return doc;
}

}  // namespace

json read_push_checkpoint_header(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read the push checkpoint " + path);
  return read_header(in, path);
}

bool push_checkpoint_matches(const std::string& path, const Scenario& s) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return false;
  try {
    return read_push_checkpoint_header(path).value("config", json()) == scenario_to_json(s);
  } catch (const std::exception&) {
    return false;
  }
}

json read_push_checkpoint(const std::string& path, World& w) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read the push checkpoint " + path);
  json doc = read_header(in, path);
  try {
    w.load(in);
  } catch (const std::exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
  return doc;
}

std::vector<double> comparison_depths(double step_m, double max_depth_m) {
  std::vector<double> d;
  for (int k = 1;; ++k) {
    const double z = k * step_m;
    if (z > max_depth_m + 1e-9) break;
    d.push_back(z);
  }
  return d;
}

BinnedProfile bin_profile(const std::vector<PenetrationSample>& raw, const std::vector<double>& depths_m,
                          double bin_width_m, int trend_degree) {
  BinnedProfile b;
  std::vector<double> x, y;
  for (const auto& s : raw) {
    x.push_back(s.depth_m);
    y.push_back(s.ci_mpa);
  }
  if (x.size() > static_cast<size_t>(trend_degree)) b.trend_coeffs = polyfit(x, y, trend_degree);
  for (double d : depths_m) {
    double sum = 0.0;
    int n = 0;
    for (const auto& s : raw)
      if (std::abs(s.depth_m - d) <= 0.5 * bin_width_m) {
        sum += s.ci_mpa;
        ++n;
      }
    b.depth_m.push_back(d);
    b.ci_mpa.push_back(n ? sum / n : std::nan(""));
    b.n_samples.push_back(n);
    b.trend_mpa.push_back(b.trend_coeffs.empty() ? std::nan("") : polyval(b.trend_coeffs, d));
  }
  return b;
}

std::string sample_key(const Scenario& s) {
  const std::string text = packing_inputs(s).dump();
  uint64_t h = 1469598103934665603ull;
  for (unsigned char c : text) {
    h ^= c;
    h *= 1099511628211ull;
  }
  char buf[32];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

World load_or_prepare_sample(const Scenario& s, const std::string& cache_dir, SampleInfo& info,
                             const ProgressFn& progress, std::atomic<bool>* cancel, bool* from_cache) {
  if (from_cache) *from_cache = false;
  std::string ckpt, meta;
  if (!cache_dir.empty()) {
    const std::string key = sample_key(s);
    ckpt = cache_dir + "/" + key + ".ckpt";
    meta = cache_dir + "/" + key + ".json";
    if (std::filesystem::exists(ckpt) && std::filesystem::exists(meta)) {
      World w;
      w.load_file(ckpt);
      const json m = json::parse(read_text_file(meta));
      // The key is a hash: make sure the stored inputs really are ours.
      if (m.value("inputs", json()) == packing_inputs(s)) {
        info.n_particles = m.value("n_particles", w.p.size());
        info.n_generated = m.value("n_generated", 0);
        info.porosity = m.value("porosity", 0.0);
        info.surface_m = m.value("surface_m", surface_height(w));
        info.converged = m.value("converged", true);
        info.stats = w.packing_stats();
        if (from_cache) *from_cache = true;
        return w;
      }
    }
  }
  World w = prepare_sample(s, info, progress, [&](const World&) { check_cancel(cancel); });
  if (!cache_dir.empty()) {
    ensure_directory(cache_dir);
    // Write to temporary names and rename, so a concurrent reader never sees half a file.
    const std::string tmp = ckpt + ".tmp" + std::to_string(reinterpret_cast<uintptr_t>(&w));
    w.save_file(tmp);
    std::filesystem::rename(tmp, ckpt);
    json m{{"inputs", packing_inputs(s)},     {"n_particles", info.n_particles}, {"n_generated", info.n_generated},
           {"porosity", info.porosity},       {"surface_m", info.surface_m},     {"converged", info.converged},
           {"mean_coordination", info.stats.mean_coordination}};
    write_text_file(meta + ".tmp", m.dump(2));
    std::filesystem::rename(meta + ".tmp", meta);
  }
  return w;
}

namespace {

// The first key path at which two JSON documents differ ("" when equal), for the resume check.
std::string first_difference(const json& a, const json& b, const std::string& path) {
  if (a.is_object() && b.is_object()) {
    for (auto it = a.begin(); it != a.end(); ++it) {
      const std::string sub = path.empty() ? it.key() : path + "." + it.key();
      if (!b.contains(it.key())) return sub;
      const std::string d = first_difference(it.value(), b[it.key()], sub);
      if (!d.empty()) return d;
    }
    for (auto it = b.begin(); it != b.end(); ++it)
      if (!a.contains(it.key())) return path.empty() ? it.key() : path + "." + it.key();
    return "";
  }
  return a == b ? "" : (path.empty() ? std::string("(document)") : path);
}

json frames_to_json(const std::vector<std::pair<std::string, double>>& entries) {
  json out = json::array();
  for (const auto& [file, t] : entries) out.push_back(json::array({file, t}));
  return out;
}

std::vector<std::pair<std::string, double>> frames_from_json(const json& j, const char* field) {
  std::vector<std::pair<std::string, double>> out;
  if (!j.is_array()) throw ConfigError(field, "missing or not a list");
  for (const json& e : j) {
    if (!e.is_array() || e.size() != 2 || !e[0].is_string() || !e[1].is_number())
      throw ConfigError(field, "each frame is [file, time_s]");
    out.emplace_back(e[0].get<std::string>(), e[1].get<double>());
  }
  return out;
}

}  // namespace

PenetrationOutcome run_penetration(const Scenario& s, const RunContext& ctx, const std::vector<double>& binned_depths,
                                   const std::string& sample_cache_dir, const PushCheckpointing& checkpoints) {
  validate_penetration(s);
  const auto t0 = std::chrono::steady_clock::now();
  const bool files = !ctx.out_dir.empty();
  if (files) ensure_directory(ctx.out_dir);
  if (checkpoints.resume && checkpoints.path.empty())
    throw std::invalid_argument("run_penetration: resume needs a checkpoint path");
  if (!checkpoints.path.empty() && !checkpoints.resume && !(checkpoints.every_m > 0.0))
    throw ConfigError("checkpoint_every_m", "must be > 0");
  SampleInfo info;
  bool cached = false;
  World w;
  PushState st;
  size_t n_bonds = 0;
  double checkpoint_every_m = checkpoints.every_m;
  json resumed;  // the checkpoint's document, on resume
  if (checkpoints.resume) {
    resumed = read_push_checkpoint(checkpoints.path, w);
    const std::string diff = first_difference(resumed.value("config", json()), scenario_to_json(s), "");
    if (!diff.empty())
      throw ConfigError(diff, "differs from the config the checkpoint " + checkpoints.path +
                                  " was written with: a push resumes only with the same config");
    st = push_state_from_json(resumed.value("state", json()));
    if (st.cone_wall >= static_cast<int>(w.walls.size()) || st.shaft_wall >= static_cast<int>(w.walls.size()))
      throw ConfigError("push_state.cone_wall", "the checkpoint's world has no such wall");
    ++st.segments;
    const json& sample = resumed.value("sample", json::object());
    info.n_particles = sample.value("n_particles", w.p.size());
    info.porosity = sample.value("porosity", 0.0);
    cached = sample.value("from_cache", false);
    n_bonds = sample.value("n_bonds", w.bonds.size());
    if (!(checkpoint_every_m > 0.0)) checkpoint_every_m = resumed.value("checkpoint_every_m", 0.0);
  } else {
    auto prep_progress = [&](const Progress& p) {
      if (ctx.progress) ctx.progress({0.0, "prepare", p.message});
    };
    w = load_or_prepare_sample(s, sample_cache_dir, info, prep_progress, ctx.cancel, &cached);
    st.surface_m = surface_height(w);
    n_bonds = install_layered_bonds(w, s, std::min(st.surface_m, s.container.height_m));
  }

  VtuSeries vtu;
  PvdIndex tool_pvd;
  int frame_no = 0;
  const PenetrometerGeometry g = penetrometer_geometry(s.penetration);
  if (files && s.output.vtu) {
    vtu = VtuSeries(ctx.out_dir, "particles");
    tool_pvd = PvdIndex(ctx.out_dir + "/penetrometer.pvd");
    if (checkpoints.resume) {
      vtu.restore(frames_from_json(resumed.value("particle_frames", json()), "push_state.particle_frames"));
      auto tool_frames = frames_from_json(resumed.value("penetrometer_frames", json()), "push_state.penetrometer_frames");
      frame_no = static_cast<int>(tool_frames.size());
      tool_pvd.restore(std::move(tool_frames));
    }
  }
  auto frame = [&](const World& world, double depth) {
    if (!vtu.enabled()) return;
    vtu.write_frame(world, bond_fields(world));
    char name[64];
    std::snprintf(name, sizeof name, "penetrometer_%05d.vtu", frame_no++);
    const double shaft_top = g.cone_height_m + s.penetration.depth_m + 0.05;
    write_revolution_vtu(ctx.out_dir + "/" + name, Vec3(0, 0, st.surface_m - depth),
                         {{0.0, 0.0}, {g.base_radius_m, g.cone_height_m}, {g.shaft_radius_m, g.cone_height_m},
                          {g.shaft_radius_m, shaft_top}});
    tool_pvd.add(name, world.time_s);
  };
  if (!checkpoints.resume) {
    st = begin_push(w, s, st.surface_m, s.output.vtu_frames);
    frame(w, 0.0);
  }
  const json config_json = scenario_to_json(s);
  auto write_checkpoint = [&](const World& world, const PushState& state) {
    json doc{{"config", config_json},
             {"state", push_state_to_json(state)},
             {"checkpoint_every_m", checkpoint_every_m},
             {"sample", {{"n_particles", info.n_particles}, {"porosity", info.porosity}, {"from_cache", cached},
                         {"n_bonds", n_bonds}}},
             {"particle_frames", frames_to_json(vtu.index().entries())},
             {"penetrometer_frames", frames_to_json(tool_pvd.entries())}};
    write_push_checkpoint(checkpoints.path, doc, world);
    if (ctx.progress)
      ctx.progress({std::min(1.0, (state.surface_m - world.walls[state.cone_wall].origin.z()) / s.penetration.depth_m),
                    "penetrate", "checkpoint " + checkpoints.path + " at step " + std::to_string(world.step_index)});
  };
  PenetrationOutcome out;
  out.run = continue_push(w, s, st, ctx.cancel, ctx.progress, s.output.vtu_frames, frame, 0,
                          checkpoints.path.empty() ? 0.0 : checkpoint_every_m,
                          checkpoints.path.empty() ? PushCheckpointFn() : PushCheckpointFn(write_checkpoint));
  const std::vector<double> depths =
      binned_depths.empty() ? comparison_depths(s.penetration.comparison_step_m, s.penetration.depth_m) : binned_depths;
  out.binned = bin_profile(out.run.samples, depths, s.penetration.comparison_step_m, s.penetration.trend_degree);

  const double section = s.container.section_area_m2();
  json ci_at = json::object();
  for (double d : {0.05, 0.10, 0.15}) {
    char key[16];
    std::snprintf(key, sizeof key, "%.2f", d);
    ci_at[key] = (d <= s.penetration.depth_m + 1e-9 && !out.binned.trend_coeffs.empty())
                     ? json(polyval(out.binned.trend_coeffs, d))
                     : json(nullptr);
  }
  double tip_sum = 0.0, tip_max = 0.0;
  std::vector<double> inertial;
  for (const auto& smp : out.run.samples) {
    tip_sum += smp.n_tip_contacts;
    tip_max = std::max(tip_max, static_cast<double>(smp.n_tip_contacts));
    // Once the cone is embedded; before that the cone stress is near zero and I meaningless.
    if (smp.depth_m > g.cone_height_m) inertial.push_back(smp.inertial_number);
  }
  double inertial_median = 0.0;
  if (!inertial.empty()) {
    std::nth_element(inertial.begin(), inertial.begin() + inertial.size() / 2, inertial.end());
    inertial_median = inertial[inertial.size() / 2];
  }
  const double n_samples = static_cast<double>(std::max<size_t>(1, out.run.samples.size()));
  out.summary = json{{"n_particles", info.n_particles},
                     {"porosity", info.porosity},
                     {"sample_from_cache", cached},
                     {"sample_key", sample_key(s)},
                     {"n_bonds", n_bonds},
                     {"bonds_intact_end", out.run.bonds_end.intact},
                     {"bonds_broken_tension", out.run.bonds_end.broken_tension},
                     {"bonds_broken_shear", out.run.bonds_end.broken_shear},
                     {"area_ratio", section / s.penetration.projected_area_m2},
                     {"height_ratio", s.container.height_m / s.penetration.depth_m},
                     {"ci_mpa_at", ci_at},
                     {"trend_coeffs", out.binned.trend_coeffs},
                     {"mean_tip_contacts", tip_sum / n_samples},
                     {"max_tip_contacts", tip_max},
                     {"inertial_number_median", inertial_median},
                     {"velocity_m_s", s.penetration.velocity_m_s},
                     {"effects", s.effects.enabled()},
                     {"steps", out.run.steps},
                     {"dt_s", out.run.dt_s},
                     {"penetration_wall_s", out.run.wall_s},
                     {"push_segments", st.segments}};
  if (files) {
    CsvWriter csv(ctx.out_dir + "/profile.csv",
                  {"depth_m", "cone_force_n", "shaft_force_n", "ci_mpa", "n_tip_contacts", "time_s", "inertial_number"});
    for (const auto& smp : out.run.samples)
      csv.row({smp.depth_m, smp.cone_force_n, smp.shaft_force_n, smp.ci_mpa, static_cast<double>(smp.n_tip_contacts),
               smp.time_s, smp.inertial_number});
    if (s.output.vtu) {
      write_bonds_vtu(ctx.out_dir + "/bonds.vtu", w);
      write_contact_network_vtu(ctx.out_dir + "/contact_forces.vtu", w);
    }
  }
  out.summary["wall_s"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

}  // namespace conedem
