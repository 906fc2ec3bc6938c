#include "solver/shear.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <mutex>

#include "solver/analysis.hpp"
#include "solver/output.hpp"
#include "solver/parallel.hpp"

namespace conedem {

namespace {

// Wall indices of the split box.
constexpr int kFloor = 0, kLowerFirst = 1, kUpperFirst = 5, kPlate = 9;

Wall rect_plane(const std::string& name, const Vec3& centre, const Vec3& normal, const Vec3& u_axis, double half_u,
                double half_v, uint16_t material) {
  Wall w = make_plane(name, centre, normal, material);
  w.u_axis = u_axis.normalized();
  w.half_u = half_u;
  w.half_v = half_v;
  return w;
}

// Replace the container by the split box: floor, lower and upper rings of four rectangular
// sides, and a top plate just above the specimen.
void build_split_box(World& w, const Scenario& s, double surface_m) {
  const double l = s.shear.box_side_m, h = s.shear.box_height_m, half = 0.5 * l;
  const double margin = 2.0 * s.particles.radius_max_m;  // corners stay closed
  const double upper_h = 1.5 * h;                          // room for the plate to move
  std::vector<Wall> walls;
  walls.push_back(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), kContainerMaterial));
  auto ring = [&](const char* tag, double z_centre, double half_height, double extra_x) {
    walls.push_back(rect_plane(std::string(tag) + "_x-", Vec3(-half, 0, z_centre), Vec3::UnitX(), Vec3::UnitY(),
                               half + margin, half_height, kContainerMaterial));
    walls.push_back(rect_plane(std::string(tag) + "_x+", Vec3(half, 0, z_centre), -Vec3::UnitX(), Vec3::UnitY(),
                               half + margin, half_height, kContainerMaterial));
    walls.push_back(rect_plane(std::string(tag) + "_y-", Vec3(0, -half, z_centre), Vec3::UnitY(), Vec3::UnitX(),
                               half + margin + extra_x, half_height, kContainerMaterial));
    walls.push_back(rect_plane(std::string(tag) + "_y+", Vec3(0, half, z_centre), -Vec3::UnitY(), Vec3::UnitX(),
                               half + margin + extra_x, half_height, kContainerMaterial));
  };
  ring("lower", 0.25 * h, 0.25 * h, s.shear.shear_distance_m);
  ring("upper", 0.5 * h + 0.5 * upper_h, 0.5 * upper_h, 0.0);
  walls.push_back(rect_plane("plate", Vec3(0, 0, surface_m + 0.1 * s.particles.radius_min_m), -Vec3::UnitZ(),
                             Vec3::UnitX(), half, half, kContainerMaterial));
  w.walls = std::move(walls);
  w.wall_contacts = WallContactList{};
  w.invalidate();
}

// Servo on the top plate: velocity proportional to the force error, with a gain that moves the
// force by at most `servo_gain` of the error per step given the plate's contact stiffness.
void servo_plate(World& w, const Scenario& s, double target_n) {
  Wall& plate = w.walls[kPlate];
  const double f = plate.force.z();
  double v = -s.shear.servo_max_velocity_m_s;
  if (plate.n_contacts > 0) {
    const double k = w.props(kSoilMaterial, kContainerMaterial).kn * plate.n_contacts;
    v = s.shear.servo_gain * (f - target_n) / (k * w.dt_s);
  }
  plate.velocity.z() = std::clamp(v, -s.shear.servo_max_velocity_m_s, s.shear.servo_max_velocity_m_s);
}

double lower_half_shear(const World& w) {
  double t = w.walls[kFloor].force.x();
  for (int k = kLowerFirst; k < kLowerFirst + 4; ++k) t += w.walls[k].force.x();
  return t;
}

void check_cancel(std::atomic<bool>* cancel) {
  if (cancel && cancel->load(std::memory_order_relaxed)) throw Cancelled();
}

}  // namespace

void validate_shear(const Scenario& s) {
  const double d_max = 2.0 * s.particles.radius_max_m;
  if (s.shear.box_side_m < 5.0 * d_max)
    throw ConfigError("shear.box_side_m", "must be at least 5 particle diameters (" + std::to_string(5 * d_max) + " m)");
  if (s.shear.box_height_m < 4.0 * d_max)
    throw ConfigError("shear.box_height_m", "must be at least 4 particle diameters (" + std::to_string(4 * d_max) + " m)");
  if (s.shear.normal_loads_n.empty()) throw ConfigError("shear.normal_loads_n", "needs at least one load");
  for (size_t k = 0; k < s.shear.normal_loads_n.size(); ++k)
    if (!(s.shear.normal_loads_n[k] > 0.0))
      throw ConfigError("shear.normal_loads_n[" + std::to_string(k) + "]", "must be > 0");
  if (s.shear.shear_distance_m >= 0.5 * s.shear.box_side_m)
    throw ConfigError("shear.shear_distance_m", "must be smaller than half the box side");
  if (s.shear.layer >= static_cast<int>(s.layers.size()))
    throw ConfigError("shear.layer", "must name one of the " + std::to_string(s.layers.size()) + " layers");
}

ShearCurve shear_one_load(World w, const Scenario& s, double normal_n, std::atomic<bool>* cancel,
                          const std::function<void(double)>& progress, const std::function<void(const World&)>& done) {
  const auto t0 = std::chrono::steady_clock::now();
  ShearCurve c;
  c.normal_target_n = normal_n;
  w.cancel = cancel;
  // Consolidation under the servo until the normal force holds within the tolerance.
  const double tol = s.shear.consolidation_tolerance;
  long long within = 0;
  for (long long k = 0; k < s.shear.max_consolidation_steps; ++k) {
    w.step();
    servo_plate(w, s, normal_n);
    const double err = std::abs(w.walls[kPlate].force.z() - normal_n) / normal_n;
    within = err < tol ? within + 1 : 0;
    if (within >= 2000 && w.unbalanced_force_ratio() < 1e-2) break;
    if ((k & 1023) == 0) check_cancel(cancel);
  }
  // Shear: the upper ring and the plate move together along +x.
  const double v = s.shear.shear_velocity_m_s;
  for (int k = kUpperFirst; k < kUpperFirst + 4; ++k) w.walls[k].velocity.x() = v;
  w.walls[kPlate].velocity.x() = v;
  const double plate_z0 = w.walls[kPlate].origin.z();
  const size_t broken0 = w.bonds.size() - w.bonds.counts().intact;
  double u = 0.0;
  long long step = 0;
  while (u < s.shear.shear_distance_m) {
    w.step();
    servo_plate(w, s, normal_n);
    u += v * w.dt_s;
    ++step;
    const double nf = w.walls[kPlate].force.z();
    c.normal_error_max = std::max(c.normal_error_max, std::abs(nf - normal_n) / normal_n);
    if (step % s.shear.record_every_steps == 0) {
      c.displacement_m.push_back(u);
      c.shear_force_n.push_back(lower_half_shear(w));
      c.normal_force_n.push_back(nf);
      c.plate_dz_m.push_back(w.walls[kPlate].origin.z() - plate_z0);
      c.bonds_broken.push_back(static_cast<double>(w.bonds.size() - w.bonds.counts().intact - broken0));
      check_cancel(cancel);
      if (progress) progress(u / s.shear.shear_distance_m);
    }
  }
  c.steps = w.step_index;
  c.bonds_end = w.bonds.counts();
  if (done) done(w);
  if (!c.shear_force_n.empty()) {
    // The paper's rule, made robust to the spikes of a DEM force signal: the peak is the largest
    // mean of the values within +-window of a displacement, i.e. the maximum of the windowed
    // mean, reported at that displacement.
    const size_t n = c.shear_force_n.size();
    size_t lo = 0, hi = 0;
    double sum = 0.0, best = -1e300;
    for (size_t k = 0; k < n; ++k) {
      while (hi < n && c.displacement_m[hi] <= c.displacement_m[k] + s.shear.peak_window_m) sum += c.shear_force_n[hi++];
      while (c.displacement_m[lo] < c.displacement_m[k] - s.shear.peak_window_m) sum -= c.shear_force_n[lo++];
      const double mean = sum / static_cast<double>(hi - lo);
      if (mean > best) {
        best = mean;
        c.displacement_at_max_m = c.displacement_m[k];
      }
    }
    c.peak_shear_n = best;
    c.max_shear_n = *std::max_element(c.shear_force_n.begin(), c.shear_force_n.end());
    // Normal load held by the servo: mean over the test and the worst windowed mean.
    double nsum = 0.0;
    for (double f : c.normal_force_n) nsum += f;
    c.normal_mean_n = nsum / static_cast<double>(n);
  }
  c.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return c;
}

json run_shear(const Scenario& s_in, const RunContext& ctx) {
  validate_shear(s_in);
  const auto t0 = std::chrono::steady_clock::now();
  // The specimen: the sample preparation in a box of the shear box's size.
  Scenario s = s_in;
  s.container.shape = "box";
  s.container.side_m = s.shear.box_side_m;
  s.container.height_m = s.shear.box_height_m;
  SampleInfo info;
  auto prep_progress = [&](const Progress& p) {
    if (ctx.progress) ctx.progress({0.3 * p.fraction, "prepare", p.message});
  };
  World specimen = prepare_sample(s, info, prep_progress, [&](const World&) { check_cancel(ctx.cancel); });
  // Bonded with one layer's properties throughout.
  Scenario one = s;
  LayerConfig layer = s.layers[s.shear.layer];
  layer.bottom_depth_m = 1e3;
  one.layers = {layer};
  const size_t n_bonds = install_layered_bonds(specimen, one, info.surface_m);
  build_split_box(specimen, s, info.surface_m);

  const auto& loads = s.shear.normal_loads_n;
  std::vector<ShearCurve> curves(loads.size());
  std::vector<double> fraction(loads.size(), 0.0);
  std::mutex mu;  // guards fraction and the progress callback
  parallel_for_index(loads.size(), s.shear.parallel, [&](size_t k) {
    auto write_state = [&, k](const World& end) {
      if (ctx.out_dir.empty() || !s.output.vtu) return;
      const std::string tag = ctx.out_dir + "/shear_" + std::to_string(std::llround(loads[k])) + "N";
      VtuSeries series(ctx.out_dir, "shear_" + std::to_string(std::llround(loads[k])) + "N_particles");
      series.write_frame(end, bond_fields(end));
      write_bonds_vtu(tag + "_bonds.vtu", end);
    };
    curves[k] = shear_one_load(specimen, s, loads[k], ctx.cancel, [&, k](double f) {
      std::lock_guard<std::mutex> lock(mu);
      fraction[k] = f;
      double total = 0.0;
      for (double x : fraction) total += x;
      if (ctx.progress)
        ctx.progress({0.3 + 0.7 * total / loads.size(), "shear",
                      std::to_string(static_cast<int>(loads[k])) + " N: " + std::to_string(static_cast<int>(100 * f)) + " %"});
    }, write_state);
  });

  const double area = s.shear.box_side_m * s.shear.box_side_m;
  json peaks = json::array();
  std::vector<double> normals, shears;
  for (const auto& c : curves) {
    peaks.push_back({{"normal_n", c.normal_target_n},
                     {"normal_stress_kpa", c.normal_target_n / area / 1000.0},
                     {"peak_shear_n", c.peak_shear_n},
                     {"max_shear_n", c.max_shear_n},
                     {"displacement_at_max_m", c.displacement_at_max_m},
                     {"normal_error_max", c.normal_error_max},
                     {"normal_mean_n", c.normal_mean_n},
                     {"normal_mean_error", std::abs(c.normal_mean_n - c.normal_target_n) / c.normal_target_n},
                     {"bonds_broken", c.bonds_broken.empty() ? 0.0 : c.bonds_broken.back()},
                     {"bonds_intact_end", c.bonds_end.intact},
                     {"bonds_broken_tension_end", c.bonds_end.broken_tension},
                     {"bonds_broken_shear_end", c.bonds_end.broken_shear},
                     {"steps", c.steps},
                     {"wall_s", c.wall_s}});
    normals.push_back(c.normal_target_n);
    shears.push_back(c.peak_shear_n);
  }
  json summary{{"n_particles", info.n_particles},
               {"porosity", info.porosity},
               {"n_bonds", n_bonds},
               {"box_area_m2", area},
               {"peaks", peaks}};
  if (normals.size() >= 2) {
    const LineFit f = fit_line(normals, shears);
    summary["cohesion_kpa"] = f.intercept / area / 1000.0;
    summary["friction_deg"] = std::atan(f.slope) * 180.0 / M_PI;
    summary["r2"] = f.r2;
  } else {
    summary["cohesion_kpa"] = nullptr;
    summary["friction_deg"] = nullptr;
    summary["r2"] = nullptr;
  }
  summary["wall_s"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  summary["dt_s"] = specimen.dt_s;
  summary["config"] = scenario_to_json(s_in);

  if (!ctx.out_dir.empty()) {
    ensure_directory(ctx.out_dir);
    std::ofstream csv(ctx.out_dir + "/curves.csv");
    size_t rows = 0;
    for (size_t k = 0; k < curves.size(); ++k) {
      const std::string tag = std::to_string(static_cast<long long>(std::llround(curves[k].normal_target_n))) + "N";
      csv << (k ? "," : "") << "displacement_m_" << tag << ",shear_force_n_" << tag << ",normal_force_n_" << tag
          << ",plate_dz_m_" << tag << ",bonds_broken_" << tag;
      rows = std::max(rows, curves[k].displacement_m.size());
    }
    csv << '\n';
    char buf[160];
    for (size_t r = 0; r < rows; ++r) {
      for (size_t k = 0; k < curves.size(); ++k) {
        const ShearCurve& c = curves[k];
        if (k) csv << ',';
        if (r < c.displacement_m.size()) {
          std::snprintf(buf, sizeof buf, "%.9g,%.9g,%.9g,%.9g,%.0f", c.displacement_m[r], c.shear_force_n[r],
                        c.normal_force_n[r], c.plate_dz_m[r], c.bonds_broken[r]);
          csv << buf;
        } else {
          csv << ",,,,";
        }
      }
      csv << '\n';
    }
    summary["files"] = {"summary.json", "curves.csv"};
    if (s.output.vtu)
      for (double load : loads) {
        const std::string tag = "shear_" + std::to_string(std::llround(load)) + "N";
        summary["files"].push_back(tag + "_particles.pvd");
        summary["files"].push_back(tag + "_bonds.vtu");
      }
    write_text_file(ctx.out_dir + "/summary.json", summary.dump(2) + "\n");
  }
  return summary;
}

}  // namespace conedem
