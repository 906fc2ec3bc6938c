#include "solver/bench.hpp"

#include "solver/penetration.hpp"
#include "solver/sample.hpp"

#include <sys/resource.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>
#include <vector>

namespace conedem {

namespace {

// Parameters of ../shared/bench/params.txt.
constexpr double kR = 2.5e-3, kD = 2 * kR, kRho = 2650.0, kL = 0.12;
constexpr double kEps = 1.0e-5, kGapWall = 5.0e-8;
constexpr double kKn = 1.0e5, kKt = 28571.4286, kMu = 0.5;
constexpr double kCnPP = 1.26895533, kCnPW = 1.79457384;
constexpr double kG = 9.81, kDt = 1.0e-5, kSkin = 5.0e-4;

// The peers read the lattice from a text file written with %.12g: round the same way.
double as_written(double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.12g", x);
  return std::strtod(buf, nullptr);
}

struct Site {
  double x, y, z;
};

std::vector<Site> lattice(size_t n, bool dense) {
  const double a_nn = kD * (1 + kEps);
  const double h = a_nn / std::sqrt(2.0);
  const int nx = static_cast<int>(std::floor((kL - kD) / h)) + 1;
  const double x0 = 0.5 * (kL - (nx - 1) * h);
  const double z0 = kR + kGapWall;
  std::vector<Site> pts;
  std::vector<int> layer_of;
  int k = 0;
  while (pts.size() < n) {
    for (int j = 0; j < nx && pts.size() < n; ++j)
      for (int i = 0; i < nx && pts.size() < n; ++i)
        if ((i + j + k) % 2 == 0) {
          pts.push_back({x0 + i * h, x0 + j * h, z0 + k * h});
          layer_of.push_back(k);
        }
    ++k;
  }
  if (dense) {
    const int ktop = layer_of.back();
    std::vector<double> count(ktop + 1, 0.0), zk(ktop + 1, 0.0);
    for (int l : layer_of) count[l] += 1;
    const double m = kRho * 4.0 / 3.0 * M_PI * kR * kR * kR;
    const double hd = (kL - kD) / (nx - 1);
    auto above = [&](int from) {
      double s = 0;
      for (int l = from; l <= ktop; ++l) s += count[l];
      return s;
    };
    zk[0] = kR - above(0) / count[0] * m * kG / kKn;
    for (int l = 1; l <= ktop; ++l) {
      const double w = above(l) / count[l] * m * kG;
      const double delta = w * std::sqrt(2.0) / 4.0 / kKn;
      zk[l] = zk[l - 1] + std::sqrt((kD - delta) * (kD - delta) - hd * hd);
    }
    for (size_t q = 0; q < pts.size(); ++q) {
      pts[q].x = kR + std::round((pts[q].x - x0) / h) * hd;
      pts[q].y = kR + std::round((pts[q].y - x0) / h) * hd;
      pts[q].z = zk[layer_of[q]];
    }
  }
  for (auto& s : pts) s = {as_written(s.x), as_written(s.y), as_written(s.z)};
  return pts;
}

}  // namespace

double process_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

double peak_rss_mb() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss / 1024.0;  // Linux reports KiB
}

World make_bench_world(const std::string& problem, size_t n, int threads) {
  if (problem != "settle" && problem != "dense") throw std::invalid_argument("unknown bench problem: " + problem);
  World w;
  w.params.gravity = Vec3(0, 0, -kG);
  w.params.local_damping = 0.0;
  w.params.dt_auto = false;
  w.params.dt_fixed_s = kDt;
  w.params.skin_m = kSkin;
  w.params.dashpot_normal_pp_n_s_m = kCnPP;
  w.params.dashpot_normal_pw_n_s_m = kCnPW;
  w.params.threads = threads;
  // Ball and wall stiffnesses combine in series: twice the contact value on each side.
  w.add_material({"sphere", 2 * kKn, 2 * kKt, kMu, 0.0});
  w.add_material({"wall", 2 * kKn, 2 * kKt, kMu, 0.0});
  w.add_wall(make_plane("floor", Vec3::Zero(), Vec3::UnitZ(), 1));
  w.add_wall(make_plane("x0", Vec3::Zero(), Vec3::UnitX(), 1));
  w.add_wall(make_plane("x1", Vec3(kL, 0, 0), -Vec3::UnitX(), 1));
  w.add_wall(make_plane("y0", Vec3::Zero(), Vec3::UnitY(), 1));
  w.add_wall(make_plane("y1", Vec3(0, kL, 0), -Vec3::UnitY(), 1));
  for (const auto& s : lattice(n, problem == "dense")) w.add_particle(Vec3(s.x, s.y, s.z), kR, kRho, 0);
  return w;
}

std::string hex_hash(uint64_t h) {
  char text[17];
  std::snprintf(text, sizeof text, "%016llx", static_cast<unsigned long long>(h));
  return text;
}

BenchResult run_bench(const std::string& problem, size_t n, long long steps, int threads, const std::string& dump_path,
                      TouchTest touch_test) {
  const auto t0 = std::chrono::steady_clock::now();
  World w = make_bench_world(problem, n, threads);
  w.params.touch_test = touch_test;
  w.rebuild_neighbors();
  const auto t1 = std::chrono::steady_clock::now();
  const double c1 = process_cpu_s();
  w.reset_sweep_busy();
  w.run(steps);
  const double c2 = process_cpu_s();
  const auto t2 = std::chrono::steady_clock::now();
  BenchResult r;
  r.problem = problem;
  r.n = n;
  r.steps = steps;
  r.threads = threads;
  r.setup_s = std::chrono::duration<double>(t1 - t0).count();
  r.loop_s = std::chrono::duration<double>(t2 - t1).count();
  r.loop_cpu_s = c2 - c1;
  r.particle_steps_per_s = r.loop_s > 0 ? static_cast<double>(n) * steps / r.loop_s : 0.0;
  r.peak_rss_mb = peak_rss_mb();
  r.final_kinetic_j = w.kinetic_energy();
  r.state_hash = w.state_hash();
  double z = 0;
  for (const auto& x : w.p.pos) z += x.z();
  r.mean_z_m = z / n;
  r.n_contacts = w.packing_stats().n_contacts;
  r.touch_branch_steps = w.touch_branch_steps();
  r.thread_busy_s = w.sweep_busy_s();
  if (!dump_path.empty()) {
    FILE* f = std::fopen(dump_path.c_str(), "w");
    if (!f) throw std::runtime_error("cannot write " + dump_path);
    for (size_t i = 0; i < w.p.size(); ++i) {
      const auto& x = w.p.pos[i];
      const auto& v = w.p.vel[i];
      const auto& o = w.p.angvel[i];
      std::fprintf(f, "%lld %.15g %.15g %.15g %.15g %.15g %.15g %.15g %.15g %.15g\n",
                   static_cast<long long>(w.p.id[i] + 1), x.x(), x.y(), x.z(), v.x(), v.y(), v.z(), o.x(), o.y(), o.z());
    }
    std::fclose(f);
  }
  return r;
}

json run_penetrate_bench(Scenario s, long long steps, int threads, const std::string& cache_dir,
                         TouchTest touch_test, bool fuse_bonded_contacts) {
  s.threads = threads;
  validate_penetration(s);
  const auto t0 = std::chrono::steady_clock::now();
  SampleInfo info;
  bool cached = false;
  World w = load_or_prepare_sample(s, cache_dir, info, {}, nullptr, &cached);
  w.params.threads = threads;
  w.params.touch_test = touch_test;
  w.fuse_bonded_contacts = fuse_bonded_contacts;
  const double surface = surface_height(w);
  const size_t n_bonds = install_layered_bonds(w, s, std::min(surface, s.container.height_m));
  const auto t1 = std::chrono::steady_clock::now();
  const double c1 = process_cpu_s();
  const long long branch0 = w.touch_branch_steps();
  w.reset_sweep_busy();
  const PenetrationRun run = push_cone(w, s, surface, nullptr, {}, 0, {}, steps);
  const double c2 = process_cpu_s();
  const auto t2 = std::chrono::steady_clock::now();
  const double loop_s = std::chrono::duration<double>(t2 - t1).count();
  const double n = static_cast<double>(w.p.size());
  const double rate = loop_s > 0 ? n * run.steps / loop_s : 0.0;
  // The whole push at the rate measured: depth / (velocity dt) steps.
  const double steps_full = s.penetration.depth_m / (s.penetration.velocity_m_s * run.dt_s);
  const double depth_reached = run.samples.empty() ? 0.0 : run.samples.back().depth_m;
  // The push's mean and largest cone index, to compare forms of the same physics (a whole push
  // with --steps 0 gives the profile's scale).
  double ci_sum = 0.0, ci_max = 0.0;
  for (const auto& smp : run.samples) {
    ci_sum += smp.ci_mpa;
    ci_max = std::max(ci_max, smp.ci_mpa);
  }
  const double ci_mean = run.samples.empty() ? 0.0 : ci_sum / static_cast<double>(run.samples.size());
  const double rss_mb = peak_rss_mb();
  json layers = json::array();
  for (const auto& l : s.layers)
    layers.push_back({{"bottom_depth_m", l.bottom_depth_m}, {"bond_kn_pa_m", l.bond_kn_pa_m}, {"bond_ks_pa_m", l.bond_ks_pa_m}});
  return json{{"problem", "penetrate"},
              {"n", w.p.size()},
              {"steps", run.steps},
              {"threads", threads},
              {"wall_s", loop_s},
              {"loop_cpu_s", c2 - c1},
              {"setup_s", std::chrono::duration<double>(t1 - t0).count()},
              {"sample_from_cache", cached},
              {"particle_steps_per_s", rate},
              {"touch_branch_fraction", run.steps > 0 ? static_cast<double>(w.touch_branch_steps() - branch0) / run.steps : 0.0},
              {"bonded_contacts", fuse_bonded_contacts ? "fused" : "separate"},
              {"thread_busy_s", w.sweep_busy_s()},
              {"peak_rss_mb", rss_mb},
              {"bytes_per_particle", rss_mb * 1048576.0 / std::max(1.0, n)},
              {"n_bonds", n_bonds},
              {"bonds_intact_end", run.bonds_end.intact},
              {"state_hash", hex_hash(w.state_hash())},
              {"dt_s", run.dt_s},
              {"velocity_m_s", s.penetration.velocity_m_s},
              {"depth_m", s.penetration.depth_m},
              {"depth_reached_m", depth_reached},
              {"ci_mean_mpa", ci_mean},
              {"ci_max_mpa", ci_max},
              {"steps_full_push", steps_full},
              {"projected_full_push_wall_s", rate > 0 ? steps_full * n / rate : 0.0},
              {"container", {{"shape", s.container.shape}, {"side_m", s.container.side_m}, {"height_m", s.container.height_m}}},
              {"ball_kn_n_m", s.particles.kn_n_m},
              {"ball_ks_n_m", s.particles.ks_n_m},
              {"tool_kn_n_m", s.penetration.tool_kn_n_m},
              {"bond_layers", layers}};
}

}  // namespace conedem
