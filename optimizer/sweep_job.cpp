#include "optimizer/sweep_job.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <mutex>

#include "optimizer/penetration_job.hpp"
#include "solver/output.hpp"
#include "solver/parallel.hpp"
#include "solver/penetration.hpp"

namespace conedem {

std::vector<SweepModel> sweep_models(const Scenario& base) {
  std::vector<SweepModel> models;
  const double cone_area = base.penetration.projected_area_m2;
  if (base.sweep.shapes.empty()) throw ConfigError("sweep.shapes", "needs at least one shape");
  if (base.sweep.area_ratios.empty()) throw ConfigError("sweep.area_ratios", "needs at least one area ratio");
  if (base.sweep.heights_m.empty()) throw ConfigError("sweep.heights_m", "needs at least one height");
  for (const auto& shape : base.sweep.shapes)
    for (size_t a = 0; a < base.sweep.area_ratios.size(); ++a)
      for (size_t h = 0; h < base.sweep.heights_m.size(); ++h) {
        SweepModel m;
        m.shape = shape;
        m.area_ratio = base.sweep.area_ratios[a];
        m.height_m = base.sweep.heights_m[h];
        m.scenario = base;
        const double section = m.area_ratio * cone_area;
        m.scenario.container.shape = shape;
        m.scenario.container.side_m = std::sqrt(section);
        m.scenario.container.diameter_m = std::sqrt(4.0 * section / M_PI);
        m.scenario.container.height_m = m.height_m;
        char name[96];
        std::snprintf(name, sizeof name, "%s_ar%g_h%g", shape.c_str(), m.area_ratio, m.height_m);
        m.name = name;
        try {
          validate_scenario(m.scenario);
          validate_penetration(m.scenario);
        } catch (const ConfigError& e) {
          const std::string field = e.field().rfind("container.height_m", 0) == 0 || e.field() == "penetration.depth_m"
                                        ? "sweep.heights_m[" + std::to_string(h) + "]"
                                        : "sweep.area_ratios[" + std::to_string(a) + "]";
          throw ConfigError(field, "model " + m.name + ": " + e.detail());
        }
        models.push_back(std::move(m));
      }
  return models;
}

json sweep_job(const Scenario& base, const std::optional<MeasuredProfile>& data, const RunContext& ctx,
               const std::string& sample_cache_dir) {
  const auto t0 = std::chrono::steady_clock::now();
  const std::vector<SweepModel> models = sweep_models(base);
  const bool files = !ctx.out_dir.empty();
  if (files) ensure_directory(ctx.out_dir + "/models");
  std::vector<json> rows(models.size());
  std::vector<double> fraction(models.size(), 0.0);
  std::mutex mu;  // guards rows, fraction and the progress callback
  parallel_for_index(models.size(), base.sweep.parallel, [&](size_t k) {
    const SweepModel& m = models[k];
    RunContext sub;
    if (files) sub.out_dir = ctx.out_dir + "/models/" + m.name;
    sub.cancel = ctx.cancel;
    sub.progress = [&, k](const Progress& p) {
      std::lock_guard<std::mutex> lock(mu);
      fraction[k] = p.fraction;
      double total = 0.0;
      for (double f : fraction) total += f;
      if (ctx.progress) ctx.progress({total / models.size(), "sweep", models[k].name + ": " + p.message});
    };
    const auto tm = std::chrono::steady_clock::now();
    json summary = penetration_job(m.scenario, data, sub, sample_cache_dir);
    json row{{"model", m.name},
             {"shape", m.shape},
             {"side_m", m.shape == "box" ? json(m.scenario.container.side_m) : json(nullptr)},
             {"diameter_m", m.shape == "cylinder" ? json(m.scenario.container.diameter_m) : json(nullptr)},
             {"height_m", m.height_m},
             {"area_ratio", m.area_ratio},
             {"height_ratio", summary["height_ratio"]},
             {"n_particles", summary["n_particles"]},
             {"porosity", summary["porosity"]},
             {"ci_trend_mpa_at", summary["ci_mpa_at"]},
             {"mean_tip_contacts", summary["mean_tip_contacts"]},
             {"max_tip_contacts", summary["max_tip_contacts"]},
             {"binned", summary["binned"]},
             {"steps", summary["steps"]},
             {"wall_s", std::chrono::duration<double>(std::chrono::steady_clock::now() - tm).count()}};
    if (data) {
      row["mean_error_pct"] = summary["mean_error_pct"];
      row["mare_pct"] = summary["mare_pct"];
    }
    std::lock_guard<std::mutex> lock(mu);
    rows[k] = row;
    fraction[k] = 1.0;
  });

  json summary{{"models", rows},
               {"n_models", models.size()},
               {"wall_s", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()},
               {"config", scenario_to_json(base)}};
  if (files) {
    std::ofstream csv(ctx.out_dir + "/sweep.csv");
    csv << "shape,side_m,diameter_m,height_m,area_ratio,height_ratio,n_particles,porosity,"
           "ci_trend_005_mpa,ci_trend_010_mpa,ci_trend_015_mpa,mean_tip_contacts,mean_error_pct,mare_pct,wall_s\n";
    auto num = [](const json& v) {
      if (!v.is_number()) return std::string();
      char buf[40];
      std::snprintf(buf, sizeof buf, "%.8g", v.get<double>());
      return std::string(buf);
    };
    for (const auto& r : rows) {
      const json& at = r["ci_trend_mpa_at"];
      csv << r["shape"].get<std::string>() << ',' << num(r["side_m"]) << ',' << num(r["diameter_m"]) << ','
          << num(r["height_m"]) << ',' << num(r["area_ratio"]) << ',' << num(r["height_ratio"]) << ','
          << num(r["n_particles"]) << ',' << num(r["porosity"]) << ',' << num(at.value("0.05", json()))
          << ',' << num(at.value("0.10", json())) << ',' << num(at.value("0.15", json())) << ','
          << num(r["mean_tip_contacts"]) << ',' << num(r.value("mean_error_pct", json())) << ','
          << num(r.value("mare_pct", json())) << ',' << num(r["wall_s"]) << '\n';
    }
    summary["files"] = {"summary.json", "sweep.csv", "models/"};
    write_text_file(ctx.out_dir + "/summary.json", summary.dump(2) + "\n");
  }
  return summary;
}

}  // namespace conedem
