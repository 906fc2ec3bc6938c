#pragma once
// The reference problems of the peer benchmark (../shared/bench): the same FCC lattice, the
// same contact parameters, so ConeDEM's throughput compares with LAMMPS and LIGGGHTS.
#include <cstdint>
#include <string>
#include <vector>

#include "solver/scenario.hpp"
#include "solver/world.hpp"

namespace conedem {

struct BenchResult {
  std::string problem;
  size_t n = 0;
  long long steps = 0;
  int threads = 1;
  double loop_s = 0.0;      // stepping loop only (wall clock)
  double loop_cpu_s = 0.0;  // CPU time of the process (all threads) during the loop
  double particle_steps_per_s = 0.0;
  double peak_rss_mb = 0.0;
  double setup_s = 0.0;
  double final_kinetic_j = 0.0;
  uint64_t state_hash = 0;  // World::state_hash at the end: equal hashes, bit-for-bit equal runs
  double mean_z_m = 0.0;
  size_t n_contacts = 0;
  long long touch_branch_steps = 0;  // steps whose touch test was the branching form
  std::vector<double> thread_busy_s;  // per thread: seconds on its partitions of the sweep (World::sweep_busy_s)
};

// A state hash as 16 hexadecimal digits (the bench lines' "state_hash").
std::string hex_hash(uint64_t h);

// "settle": a lattice with 50 nm gaps falling into a 0.12 m box; "dense": the same lattice
// pre-compressed by its own weight, at rest.
World make_bench_world(const std::string& problem, size_t n, int threads);
BenchResult run_bench(const std::string& problem, size_t n, long long steps, int threads,
                      const std::string& dump_path = "", TouchTest touch_test = TouchTest::kAuto);
// "penetrate": the bonded penetration model of a scenario (the paper's best rectangular model in
// bench/penetrate_paper.json): the settled sample from `cache_dir` (prepared and stored when
// missing; its time is `setup_s`), the layered bonds, then `steps` steps of the push timed
// (all steps when <= 0). Besides the throughput it reports the stiffnesses in use, the step,
// and the wall time the whole push to the target depth takes at the measured rate.
// fuse_bonded_contacts: World::fuse_bonded_contacts (false: the bonded pairs' contacts through the
// touch test, to compare the two forms).
json run_penetrate_bench(Scenario s, long long steps, int threads, const std::string& cache_dir,
                         TouchTest touch_test = TouchTest::kAuto, bool fuse_bonded_contacts = true);
double peak_rss_mb();
double process_cpu_s();  // CPU time of the process so far (all threads)

}  // namespace conedem
