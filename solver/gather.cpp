#include "solver/gather.hpp"

#include "solver/rows_avx2.hpp"

namespace conedem {

bool cpu_has_avx2() {
  // The explicit init: static initialisers may run before the runtime's own.
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2");
}

namespace {

void rows3_scalar(const double* rows, const int32_t* idx, int m, double* x, double* y, double* z) {
  for (int q = 0; q < m; ++q) {
    const double* r = rows + 3 * static_cast<size_t>(idx[q]);
    x[q] = r[0], y[q] = r[1], z[q] = r[2];
  }
}

void rows3_diff_scalar(const double* rows, const int32_t* ia, const int32_t* ib, int m, double* x, double* y,
                       double* z) {
  for (int q = 0; q < m; ++q) {
    const double* a = rows + 3 * static_cast<size_t>(ia[q]);
    const double* b = rows + 3 * static_cast<size_t>(ib[q]);
    x[q] = b[0] - a[0], y[q] = b[1] - a[1], z[q] = b[2] - a[2];
  }
}

template <bool kWide>
__attribute__((target("avx2"))) void rows3_avx2(const double* rows, const int32_t* idx, int m, double* x, double* y,
                                               double* z) {
  int q = 0;
  for (; q + 4 <= m; q += 4) {
    __m256d vx, vy, vz;
    columns4<kWide>(rows, idx + q, vx, vy, vz);
    _mm256_storeu_pd(x + q, vx);
    _mm256_storeu_pd(y + q, vy);
    _mm256_storeu_pd(z + q, vz);
  }
  rows3_scalar(rows, idx + q, m - q, x + q, y + q, z + q);
}

template <bool kWide>
__attribute__((target("avx2"))) void rows3_diff_avx2(const double* rows, const int32_t* ia, const int32_t* ib, int m,
                                                    double* x, double* y, double* z) {
  int q = 0;
  for (; q + 4 <= m; q += 4) {
    __m256d ax, ay, az, bx, by, bz;
    columns4<kWide>(rows, ia + q, ax, ay, az);
    columns4<kWide>(rows, ib + q, bx, by, bz);
    _mm256_storeu_pd(x + q, _mm256_sub_pd(bx, ax));
    _mm256_storeu_pd(y + q, _mm256_sub_pd(by, ay));
    _mm256_storeu_pd(z + q, _mm256_sub_pd(bz, az));
  }
  rows3_diff_scalar(rows, ia + q, ib + q, m - q, x + q, y + q, z + q);
}

using Rows3 = void (*)(const double*, const int32_t*, int, double*, double*, double*);
using Rows3Diff = void (*)(const double*, const int32_t*, const int32_t*, int, double*, double*, double*);

// Chosen once, from what the processor running the binary supports: [RowLoads].
const bool kHasAvx2 = cpu_has_avx2();
const Rows3 kRows3[2] = {kHasAvx2 ? rows3_avx2<false> : rows3_scalar, kHasAvx2 ? rows3_avx2<true> : rows3_scalar};
const Rows3Diff kRows3Diff[2] = {kHasAvx2 ? rows3_diff_avx2<false> : rows3_diff_scalar,
                                 kHasAvx2 ? rows3_diff_avx2<true> : rows3_diff_scalar};

}  // namespace

void gather_rows3(const double* rows, const int32_t* idx, int m, double* x, double* y, double* z, RowLoads loads) {
  kRows3[loads == RowLoads::kWide](rows, idx, m, x, y, z);
}

void gather_rows3_diff(const double* rows, const int32_t* ia, const int32_t* ib, int m, double* x, double* y,
                       double* z, RowLoads loads) {
  kRows3Diff[loads == RowLoads::kWide](rows, ia, ib, m, x, y, z);
}

}  // namespace conedem
