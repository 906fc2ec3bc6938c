// The solver's thread team (solver/thread_team.hpp) and the parallel sweep built on it.
#include <catch2/catch.hpp>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <thread>
#include <vector>

#include "solver/bench.hpp"
#include "solver/thread_team.hpp"

using namespace conedem;

TEST_CASE("thread team: every member runs the body once per run, the caller as member 0", "[core][threads]") {
  for (int size : {1, 2, 3}) {
    ThreadTeam team(size);
    REQUIRE(team.size() == size);
    for (int round = 0; round < 200; ++round) {
      std::vector<int> calls(size, 0);
      std::vector<std::thread::id> who(size);
      team.run([&](int member) {
        ++calls[member];
        who[member] = std::this_thread::get_id();
      });
      for (int m = 0; m < size; ++m) CHECK(calls[m] == 1);
      CHECK(who[0] == std::this_thread::get_id());
    }
  }
}

TEST_CASE("thread team: runs close together and far apart all start every member (spin, then sleep)",
          "[core][threads]") {
  // Pauses below, around and above the worker's spins (kSpinNs, kLaunchSpinNs), in an order that
  // takes its spin budget both ways: a wake-up lost on any path would leave a run unfinished.
  ThreadTeam team(3);
  const std::vector<long> pauses_us = {0, 5, 50, 150, 400, 0, 2000, 0, 0, 250, 10, 1000, 0};
  std::vector<int> calls(3, 0);
  int rounds = 0;
  for (int repeat = 0; repeat < 4; ++repeat)
    for (const long us : pauses_us) {
      std::this_thread::sleep_for(std::chrono::microseconds(us));
      team.run([&](int member) { ++calls[member]; });
      ++rounds;
    }
  for (int m = 0; m < 3; ++m) CHECK(calls[m] == rounds);
}

TEST_CASE("thread team: a published value is seen with what was written before it", "[core][threads]") {
  ThreadTeam team(2);
  TeamSignal ready;
  std::vector<double> data(1000, 0.0);
  bool all_seen = true;
  for (uint32_t round = 1; round <= 300; ++round) {
    team.run([&](int member) {
      if (member == 1) {
        for (size_t k = 0; k < data.size(); ++k) data[k] = round + 0.001 * k;
        team.publish(ready, round);
      } else {
        team.wait_for(ready, round);
        for (size_t k = 0; k < data.size(); ++k) all_seen = all_seen && data[k] == round + 0.001 * k;
      }
    });
  }
  CHECK(all_seen);
}

TEST_CASE("thread team: chunks split the same way for any team size; a member's exception reaches the caller",
          "[core][threads]") {
  for (int size : {1, 2, 4}) {
    ThreadTeam team(size);
    std::vector<int> hits(13, 0);
    team.for_chunks(13, [&](int c) { ++hits[c]; });
    for (int h : hits) CHECK(h == 1);
    if (size > 1) {
      CHECK_THROWS_WITH(team.run([size](int member) {
                          if (member == size - 1) throw std::runtime_error("member failed");
                        }),
                        "member failed");
      // The team still works afterwards.
      std::atomic<int> count{0};
      team.run([&](int) { ++count; });
      CHECK(count.load() == size);
    }
  }
}

TEST_CASE("the parallel sweep repeats bit for bit for its thread count, however the threads interleave",
          "[core][threads][determinism]") {
  // 3000 particles: above the size where the partitions run on the team. The partitions go to
  // whichever thread is free, so the two runs share them out differently; the results must not
  // show it. Two threads also agree with one to rounding: the same physics, other summation orders.
  auto run = [](int threads) {
    World w = make_bench_world("settle", 3000, threads);
    w.rebuild_neighbors();
    w.run(600);
    return w;
  };
  const World a = run(2), b = run(2), c = run(3), one = run(1);
  CHECK(a.contacts.size() > 1000);
  CHECK(a.state_hash() == b.state_hash());
  CHECK(a.sweep_busy_s().size() == 2);
  CHECK(c.sweep_busy_s().size() == 3);
  const double ke_a = a.kinetic_energy(), ke_one = one.kinetic_energy(), ke_c = c.kinetic_energy();
  REQUIRE(ke_one > 0.0);
  CHECK(ke_a == Approx(ke_one).epsilon(1e-6));
  CHECK(ke_c == Approx(ke_one).epsilon(1e-6));
}
