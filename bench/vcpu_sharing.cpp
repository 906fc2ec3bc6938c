// Machine check for the benchmark pages: does work on one vCPU slow the other down?
//   fma         a throughput-bound loop of AVX-512 FMAs (twelve independent chains): the time
//               doubles when two threads share one core's execution units
//   chase KIB   a dependent pointer chase over KIB KiB: the load latency of that working set
// Run alone and with a copy on the other vCPU by bench/vcpu_sharing.sh.
#include <immintrin.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <numeric>
#include <random>
#include <vector>

static double seconds_now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

int main(int argc, char** argv) {
  if (argc >= 2 && !std::strcmp(argv[1], "fma")) {
    __m512d acc[12];
    for (int k = 0; k < 12; ++k) acc[k] = _mm512_set1_pd(1.0 + k * 1e-9);
    const __m512d mul = _mm512_set1_pd(0.999999999), add = _mm512_set1_pd(1e-9);
    const double t0 = seconds_now();
    for (long it = 0; it < 200000000L; ++it)
      for (int k = 0; k < 12; ++k) acc[k] = _mm512_fmadd_pd(acc[k], mul, add);
    double keep = 0.0;  // the result is printed so that the loop is not removed
    for (int k = 0; k < 12; ++k) keep += _mm512_reduce_add_pd(acc[k]);
    std::printf("fma %.3f s (%g)\n", seconds_now() - t0, keep);
    return 0;
  }
  if (argc >= 3 && !std::strcmp(argv[1], "chase")) {
    const size_t lines = std::strtoul(argv[2], nullptr, 10) * 1024 / 64;
    // One cycle through every cache line in random order, so that no prefetcher can follow.
    std::vector<size_t> order(lines);
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin() + 1, order.end(), std::mt19937(1));
    std::vector<size_t> next(lines * 8);
    for (size_t k = 0; k < lines; ++k) next[order[k] * 8] = order[(k + 1) % lines] * 8;
    const long loads = 50000000L;
    size_t at = 0;
    const double t0 = seconds_now();
    for (long it = 0; it < loads; ++it) at = next[at];
    std::printf("chase %s KiB %.2f ns/load (%zu)\n", argv[2], (seconds_now() - t0) / loads * 1e9, at);
    return 0;
  }
  std::fprintf(stderr, "usage: vcpu_sharing fma | chase KIB\n");
  return 2;
}
