#include "solver/penetration.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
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

PenetrationRun push_cone(World& w, const Scenario& s, double surface_m, std::atomic<bool>* cancel,
                         const ProgressFn& progress, int n_frames,
                         const std::function<void(const World&, double)>& frame, long long max_steps) {
  const auto t0 = std::chrono::steady_clock::now();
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
  const int cone = w.add_wall(make_cone("cone", apex, 2.0 * g.half_angle_rad, g.base_radius_m, g.shaft_radius_m, kToolMaterial));
  const int shaft = w.add_wall(make_shaft("shaft", apex, g.cone_height_m, g.shaft_radius_m, shaft_len, kToolMaterial));
  w.walls[cone].velocity = v;
  w.walls[shaft].velocity = v;
  w.cancel = cancel;
  // The lateral boundary: from the push on the side walls hold the lateral stress, their contact
  // areas taken over the sample height at the push's start, their velocity capped at the push's
  // (solver/lateral_boundary.hpp).
  const bool lateral = s.effects.lateral_boundary.enabled;
  LateralServo servo;
  if (lateral)
    servo = make_lateral_servo(w, 1e3 * s.effects.lateral_boundary.lateral_stress_kpa, surface_m, pc.velocity_m_s,
                               kSoilMaterial);

  PenetrationRun run;
  run.surface_m = surface_m;
  const double area = pc.projected_area_m2;
  const double d_mean = 2.0 * s.mean_radius_m();
  const double rate = pc.velocity_m_s / (2.0 * g.base_radius_m);  // shear rate scale v / D_cone
  const long long start_step = w.step_index;
  double next_frame = 0.0, next_depth_sample = pc.sample_every_m;
  const double frame_step = pc.depth_m / std::max(1, n_frames);
  auto depth_now = [&]() { return surface_m - w.walls[cone].origin.z(); };
  if (frame) frame(w, 0.0);
  next_frame = frame_step;
  long long since_sample = 0;
  while (depth_now() < pc.depth_m && (max_steps <= 0 || w.step_index - start_step < max_steps)) {
    w.step();
    if (lateral) update_lateral_servo(w, servo);
    ++since_sample;
    const double depth = depth_now();
    const bool by_depth = pc.sample_every_m > 0.0;
    if ((by_depth && depth >= next_depth_sample) || (!by_depth && since_sample >= pc.sample_every_steps)) {
      since_sample = 0;
      next_depth_sample += pc.sample_every_m;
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
      run.samples.push_back(smp);
      check_cancel(cancel);
      if (progress)
        progress({std::min(1.0, depth / pc.depth_m), "penetrate",
                  "depth " + std::to_string(depth) + " m, CI " + std::to_string(smp.ci_mpa) + " MPa"});
    }
    if (frame && depth >= next_frame) {
      frame(w, depth);
      next_frame += frame_step;
    }
    if (((w.step_index - start_step) & 1023) == 0) check_cancel(cancel);
  }
  if (lateral) stop_lateral_servo(w, servo);
  run.steps = w.step_index - start_step;
  run.dt_s = w.dt_s;
  run.bonds_end = w.bonds.counts();
  run.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return run;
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

PenetrationOutcome run_penetration(const Scenario& s, const RunContext& ctx, const std::vector<double>& binned_depths,
                                   const std::string& sample_cache_dir) {
  validate_penetration(s);
  const auto t0 = std::chrono::steady_clock::now();
  const bool files = !ctx.out_dir.empty();
  if (files) ensure_directory(ctx.out_dir);
  SampleInfo info;
  bool cached = false;
  auto prep_progress = [&](const Progress& p) {
    if (ctx.progress) ctx.progress({0.0, "prepare", p.message});
  };
  World w = load_or_prepare_sample(s, sample_cache_dir, info, prep_progress, ctx.cancel, &cached);
  const double surface = surface_height(w);
  const size_t n_bonds = install_layered_bonds(w, s, std::min(surface, s.container.height_m));

  VtuSeries vtu;
  PvdIndex tool_pvd;
  int frame_no = 0;
  const PenetrometerGeometry g = penetrometer_geometry(s.penetration);
  if (files && s.output.vtu) {
    vtu = VtuSeries(ctx.out_dir, "particles");
    tool_pvd = PvdIndex(ctx.out_dir + "/penetrometer.pvd");
  }
  auto frame = [&](const World& world, double depth) {
    if (!vtu.enabled()) return;
    vtu.write_frame(world, bond_fields(world));
    char name[64];
    std::snprintf(name, sizeof name, "penetrometer_%05d.vtu", frame_no++);
    const double shaft_top = g.cone_height_m + s.penetration.depth_m + 0.05;
    write_revolution_vtu(ctx.out_dir + "/" + name, Vec3(0, 0, surface - depth),
                         {{0.0, 0.0}, {g.base_radius_m, g.cone_height_m}, {g.shaft_radius_m, g.cone_height_m},
                          {g.shaft_radius_m, shaft_top}});
    tool_pvd.add(name, world.time_s);
  };
  PenetrationOutcome out;
  out.run = push_cone(w, s, surface, ctx.cancel, ctx.progress, s.output.vtu_frames, frame);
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
                     {"penetration_wall_s", out.run.wall_s}};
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
