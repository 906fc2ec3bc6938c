#pragma once
// The solver's own threads: a fixed team that runs one function on every member and waits for
// all of them, with signals one member publishes and others wait for inside that function. Waiting threads sleep in the kernel
// (a futex) instead of spinning: on the two-core virtual machines this project runs on, the two
// cores share one physical core's resources, and a thread spinning at a barrier slows the one
// still working by 20-40 % (docs/benchmarks.md, "Threads that wait without spinning"), more than
// the sleep and wake-up cost (after a short spin; a worker between two closely following runs
// spins longer, see kLaunchSpinNs). Not for whole independent runs (solver/parallel.hpp).
#include <atomic>
#include <cstdint>
#include <exception>
#include <memory>
#include <thread>
#include <type_traits>
#include <vector>

namespace conedem {

// A value one member publishes and others wait for: a futex word on its own cache line. Copies
// take the value (so that vectors of them can grow), never waiters.
struct alignas(64) TeamSignal {
  std::atomic<uint32_t> value{0};
  TeamSignal() = default;
  TeamSignal(const TeamSignal& o) : value(o.value.load(std::memory_order_relaxed)) {}
  TeamSignal& operator=(const TeamSignal& o) {
    value.store(o.value.load(std::memory_order_relaxed), std::memory_order_relaxed);
    return *this;
  }
};

class ThreadTeam {
 public:
  // `threads` members in all, the calling thread of run() included (so threads - 1 are started).
  explicit ThreadTeam(int threads);
  ~ThreadTeam();
  ThreadTeam(const ThreadTeam&) = delete;
  ThreadTeam& operator=(const ThreadTeam&) = delete;

  int size() const { return size_; }

  // body(member) on every member, member 0 on the calling thread; returns once all have
  // returned. The first exception thrown by a member is rethrown here (a member that throws must
  // not leave others waiting for a signal it would have published: the sweep's bodies do not
  // throw).
  template <class F>
  void run(F&& body) {
    using Body = std::remove_reference_t<F>;
    launch([](void* ctx, int member) { (*static_cast<Body*>(ctx))(member); },
           const_cast<void*>(static_cast<const void*>(&body)));
  }

  // Chunks 0..n-1, chunk c on member c % size(): the split depends on n and size() only.
  template <class F>
  void for_chunks(int n, F&& chunk) {
    run([&](int member) {
      for (int c = member; c < n; c += size_) chunk(c);
    });
  }

  // Inside run(): sets the signal to v (memory written before is visible to whoever sees v), and
  // waits until it holds v.
  void publish(TeamSignal& signal, uint32_t v);
  void wait_for(TeamSignal& signal, uint32_t v);

 private:
  using Call = void (*)(void*, int);
  void launch(Call call, void* ctx);
  void worker(int member);
  void invoke(int member);
  void wait_change(std::atomic<uint32_t>& word, uint32_t seen, long spin_ns = kSpinNs);
  void bump(std::atomic<uint32_t>& word);

  int size_ = 1;
  std::vector<std::thread> threads_;
  Call call_ = nullptr;
  void* ctx_ = nullptr;
  bool stop_ = false;
  std::exception_ptr failure_;
  // Each word on its own cache line: they are the futex words the members sleep on.
  alignas(64) std::atomic<uint32_t> start_{0};    // bumped by launch(): a new body to run
  alignas(64) std::atomic<int> running_{0};       // workers still in the current body
  alignas(64) std::atomic<uint32_t> finished_{0}; // bumped when the last worker returns
  alignas(64) std::atomic<bool> failed_{false};
  alignas(64) std::atomic<int> sleepers_{0};      // members in (or about to enter) a futex wait
  // How long a waiting member spins before it sleeps: 20 us measured best on the settle problem
  // (3.2e7 particle-steps/s on two threads against 3.0e7 without a spin and 2.75e7 spinning
  // throughout), about the time between two steps' sweeps; longer spins for every wait of the
  // worker or the caller did not help (docs/benchmarks.md). The one longer spin kept is below.
  static constexpr long kSpinNs = 20000;
  // A worker waiting for the next run spins longer, up to kLaunchSpinNs, while runs follow each
  // other that closely (the previous wait was shorter): then it seldom sleeps between two steps.
  // A sleeping worker was woken late, by 0.8-1 ms, in about one step in ten of the host's slow
  // spells, and each time the caller swept both partitions alone; in a step loop this wait is
  // the caller's serial part between two sweeps plus the partitions' imbalance, 20-50 us. After
  // a longer wait (the world idle, or more threads than cores) the next spin is kSpinNs again, so
  // an idle team does not keep a core busy; past kSpinNs the spin yields the core to any thread
  // ready to run, so that two such teams on the same cores do not spin against each other's work
  // (docs/benchmarks.md, "A worker that stays awake between steps").
  static constexpr long kLaunchSpinNs = 200000;
};

// A World's team, made when first needed: copying a world does not share (or copy) its
// threads, since two copies may step at the same time on different threads.
class TeamSlot {
 public:
  TeamSlot() = default;
  TeamSlot(const TeamSlot&) {}
  TeamSlot& operator=(const TeamSlot&) { return *this; }
  TeamSlot(TeamSlot&&) noexcept = default;
  TeamSlot& operator=(TeamSlot&&) noexcept = default;
  // The team of `threads` members (made or remade when the count changes); null for one thread.
  ThreadTeam* get(int threads);

 private:
  std::unique_ptr<ThreadTeam> team_;
};

}  // namespace conedem
