#pragma once
// Whole runs as the CLI and the job service execute them: inputs are a validated scenario and
// an output folder, results are a JSON summary plus files in that folder.
#include <atomic>
#include <string>

#include "solver/sample.hpp"
#include "solver/scenario.hpp"

namespace conedem {

struct RunContext {
  std::string out_dir;         // files go here (created); empty: no files
  ProgressFn progress;         // may be empty
  std::atomic<bool>* cancel = nullptr;
};

// Prepare (deposit, trim, settle) a sample and write summary.json, sample.ckpt (a checkpoint of
// the settled state), settle.csv (the settling history) and the VTU series.
json run_settle(const Scenario& s, const RunContext& ctx);

json sample_info_json(const SampleInfo& info, const World& w);

}  // namespace conedem
