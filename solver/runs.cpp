#include "solver/runs.hpp"

#include <chrono>

#include "solver/output.hpp"

namespace conedem {

json sample_info_json(const SampleInfo& info, const World& w) {
  return json{{"n_particles", info.n_particles},
              {"n_generated", info.n_generated},
              {"porosity", info.porosity},
              {"mean_coordination", info.stats.mean_coordination},
              {"max_overlap_ratio", info.stats.max_overlap_ratio},
              {"n_contacts", info.stats.n_contacts},
              {"n_wall_contacts", info.stats.n_wall_contacts},
              {"surface_m", info.surface_m},
              {"deposit_steps", info.deposit_steps},
              {"settle_steps", info.final_steps},
              {"unbalanced_ratio", info.final_ratio},
              {"converged", info.converged},
              {"steps", w.step_index},
              {"time_s", w.time_s},
              {"dt_s", w.dt_s}};
}

json run_settle(const Scenario& s, const RunContext& ctx) {
  const auto t0 = std::chrono::steady_clock::now();
  const bool files = !ctx.out_dir.empty();
  if (files) ensure_directory(ctx.out_dir);
  VtuSeries vtu;
  if (files && s.output.vtu) vtu = VtuSeries(ctx.out_dir, "settle");
  CsvWriter csv;
  if (files)
    csv = CsvWriter(ctx.out_dir + "/settle.csv", {"step", "time_s", "unbalanced_ratio", "kinetic_energy_j",
                                                  "n_particles", "mean_coordination", "dt_s"});
  // Frames: a bounded number over the run, whatever its length.
  long long checks = 0;
  const long long frame_every =
      std::max<long long>(1, s.settle.max_steps / s.settle.check_every_steps / std::max(1, s.output.vtu_frames));
  SampleInfo info;
  std::atomic<bool>* cancel = ctx.cancel;
  auto frame = [&](const World& w) {
    if (cancel && cancel->load()) throw Cancelled();
    if (csv.is_open()) {
      const PackingStats st = w.packing_stats();
      csv.row({static_cast<double>(w.step_index), w.time_s, w.unbalanced_force_ratio(), w.kinetic_energy(),
               static_cast<double>(w.p.size()), st.mean_coordination, w.dt_s});
    }
    if (vtu.enabled() && checks % frame_every == 0) vtu.write_frame(w);
    ++checks;
  };
  World w = prepare_sample(s, info, ctx.progress, frame);
  json summary = sample_info_json(info, w);
  summary["wall_s"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  summary["config"] = scenario_to_json(s);
  if (files) {
    if (vtu.enabled()) vtu.write_frame(w);
    w.save_file(ctx.out_dir + "/sample.ckpt");
    summary["files"] = {"summary.json", "sample.ckpt", "settle.csv", "settle.pvd"};
    write_text_file(ctx.out_dir + "/summary.json", summary.dump(2) + "\n");
  }
  return summary;
}

}  // namespace conedem
