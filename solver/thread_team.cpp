#include "solver/thread_team.hpp"

#include <chrono>
#include <climits>
#ifdef __linux__
#include <linux/futex.h>
#include <sys/syscall.h>
#include <unistd.h>
#endif

namespace conedem {
namespace {

static_assert(sizeof(std::atomic<uint32_t>) == sizeof(uint32_t), "a futex word is 32 bits");

void futex_wait(std::atomic<uint32_t>& word, uint32_t seen) {
#ifdef __linux__
  syscall(SYS_futex, reinterpret_cast<uint32_t*>(&word), FUTEX_WAIT_PRIVATE, seen, nullptr, nullptr, 0);
#else
  (void)word;
  (void)seen;
  std::this_thread::yield();
#endif
}

void futex_wake(std::atomic<uint32_t>& word) {
#ifdef __linux__
  syscall(SYS_futex, reinterpret_cast<uint32_t*>(&word), FUTEX_WAKE_PRIVATE, INT_MAX, nullptr, nullptr, 0);
#else
  (void)word;
#endif
}

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

}  // namespace

// Returns once `word` no longer holds `seen`: a short spin first (a wake-up from the kernel costs
// tens of microseconds on a virtual machine), then sleep.
void ThreadTeam::wait_change(std::atomic<uint32_t>& word, uint32_t seen, long spin_ns) {
  if (spin_ns > 0) {
    const auto t0 = std::chrono::steady_clock::now();
    for (;;) {
      for (int k = 0; k < 16; ++k) {
        if (word.load(std::memory_order_acquire) != seen) return;
        cpu_relax();
      }
      const auto waited = std::chrono::steady_clock::now() - t0;
      if (waited >= std::chrono::nanoseconds(spin_ns)) break;
      // Past the short spin, hand the core to any other thread that is ready to run (more
      // threads than cores): with none, the call returns at once and the spin goes on.
      if (waited >= std::chrono::nanoseconds(kSpinNs)) std::this_thread::yield();
    }
  }
  while (word.load(std::memory_order_acquire) == seen) {
    sleepers_.fetch_add(1, std::memory_order_seq_cst);
    if (word.load(std::memory_order_seq_cst) == seen) futex_wait(word, seen);
    sleepers_.fetch_sub(1, std::memory_order_seq_cst);
  }
}

// Bumps `word` and wakes whoever sleeps on it (the system call only when someone may).
void ThreadTeam::bump(std::atomic<uint32_t>& word) {
  word.fetch_add(1, std::memory_order_seq_cst);
  if (sleepers_.load(std::memory_order_seq_cst) > 0) futex_wake(word);
}

ThreadTeam::ThreadTeam(int threads) : size_(threads < 1 ? 1 : threads) {
  threads_.reserve(static_cast<size_t>(size_ - 1));
  for (int m = 1; m < size_; ++m) threads_.emplace_back([this, m] { worker(m); });
}

ThreadTeam::~ThreadTeam() {
  stop_ = true;
  bump(start_);
  for (auto& t : threads_) t.join();
}

void ThreadTeam::invoke(int member) {
  try {
    call_(ctx_, member);
  } catch (...) {
    if (!failed_.exchange(true)) failure_ = std::current_exception();
  }
}

void ThreadTeam::launch(Call call, void* ctx) {
  if (size_ == 1) {
    call(ctx, 0);
    return;
  }
  call_ = call;
  ctx_ = ctx;
  failed_.store(false, std::memory_order_relaxed);
  failure_ = nullptr;
  running_.store(size_ - 1, std::memory_order_relaxed);
  bump(start_);
  invoke(0);
  for (;;) {
    const uint32_t seen = finished_.load(std::memory_order_acquire);
    if (running_.load(std::memory_order_acquire) == 0) break;
    wait_change(finished_, seen);
  }
  if (failed_.load(std::memory_order_acquire)) std::rethrow_exception(failure_);
}

void ThreadTeam::worker(int member) {
  using clock = std::chrono::steady_clock;
  uint32_t seen = 0;
  long spin_ns = kSpinNs;
  for (;;) {
    const auto t0 = clock::now();
    wait_change(start_, seen, spin_ns);
    spin_ns = clock::now() - t0 < std::chrono::nanoseconds(kLaunchSpinNs) ? kLaunchSpinNs : kSpinNs;
    seen = start_.load(std::memory_order_acquire);
    if (stop_) return;
    invoke(member);
    if (running_.fetch_sub(1, std::memory_order_acq_rel) == 1) bump(finished_);
  }
}

void ThreadTeam::publish(TeamSignal& signal, uint32_t v) {
  signal.value.store(v, std::memory_order_seq_cst);
  if (sleepers_.load(std::memory_order_seq_cst) > 0) futex_wake(signal.value);
}

void ThreadTeam::wait_for(TeamSignal& signal, uint32_t v) {
  for (uint32_t now; (now = signal.value.load(std::memory_order_acquire)) != v;) wait_change(signal.value, now);
}

ThreadTeam* TeamSlot::get(int threads) {
  if (threads <= 1) return nullptr;
  if (!team_ || team_->size() != threads) team_ = std::make_unique<ThreadTeam>(threads);
  return team_.get();
}

}  // namespace conedem
