#pragma once
// Independent whole runs (shear loads, sweep models, replicate seeds) on a few threads: each
// index is handed out once, in order, to whichever thread is free. Not for the step loop:
// the solver's own threads live in World.
#include <algorithm>
#include <cstddef>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace conedem {

// Calls body(k) for k = 0..n-1 on min(n, max_threads) threads (max_threads <= 0: one per
// core), the calling thread included. After a body throws, no further index is started, the
// ones running finish, and the first exception is rethrown here.
inline void parallel_for_index(size_t n, int max_threads, const std::function<void(size_t)>& body) {
  if (n == 0) return;
  const int hw = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const int threads = static_cast<int>(std::min<size_t>(n, static_cast<size_t>(max_threads > 0 ? max_threads : hw)));
  std::mutex mu;
  size_t next = 0;
  std::exception_ptr failure;
  auto worker = [&] {
    for (;;) {
      size_t k;
      {
        std::lock_guard<std::mutex> lock(mu);
        if (next >= n || failure) return;
        k = next++;
      }
      try {
        body(k);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mu);
        if (!failure) failure = std::current_exception();
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  if (failure) std::rethrow_exception(failure);
}

}  // namespace conedem
