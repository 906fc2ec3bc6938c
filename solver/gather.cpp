#include "solver/gather.hpp"

#include <immintrin.h>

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

// Four rows (x, y, z, and a fourth lane never read: the masked load does not touch it, so the
// last row of an array is safe) transposed into x, y, z vectors.
__attribute__((target("avx2"))) inline void load4(const double* rows, const int32_t* idx, __m256d& x, __m256d& y,
                                                 __m256d& z) {
  const __m256i three = _mm256_set_epi64x(0, -1, -1, -1);
  const __m256d r0 = _mm256_maskload_pd(rows + 3 * static_cast<size_t>(idx[0]), three);
  const __m256d r1 = _mm256_maskload_pd(rows + 3 * static_cast<size_t>(idx[1]), three);
  const __m256d r2 = _mm256_maskload_pd(rows + 3 * static_cast<size_t>(idx[2]), three);
  const __m256d r3 = _mm256_maskload_pd(rows + 3 * static_cast<size_t>(idx[3]), three);
  const __m256d t0 = _mm256_unpacklo_pd(r0, r1);  // x0 x1 z0 z1
  const __m256d t1 = _mm256_unpackhi_pd(r0, r1);  // y0 y1 -  -
  const __m256d t2 = _mm256_unpacklo_pd(r2, r3);  // x2 x3 z2 z3
  const __m256d t3 = _mm256_unpackhi_pd(r2, r3);  // y2 y3 -  -
  x = _mm256_permute2f128_pd(t0, t2, 0x20);
  y = _mm256_permute2f128_pd(t1, t3, 0x20);
  z = _mm256_permute2f128_pd(t0, t2, 0x31);
}

__attribute__((target("avx2"))) void rows3_avx2(const double* rows, const int32_t* idx, int m, double* x, double* y,
                                               double* z) {
  int q = 0;
  for (; q + 4 <= m; q += 4) {
    __m256d vx, vy, vz;
    load4(rows, idx + q, vx, vy, vz);
    _mm256_storeu_pd(x + q, vx);
    _mm256_storeu_pd(y + q, vy);
    _mm256_storeu_pd(z + q, vz);
  }
  rows3_scalar(rows, idx + q, m - q, x + q, y + q, z + q);
}

__attribute__((target("avx2"))) void rows3_diff_avx2(const double* rows, const int32_t* ia, const int32_t* ib, int m,
                                                    double* x, double* y, double* z) {
  int q = 0;
  for (; q + 4 <= m; q += 4) {
    __m256d ax, ay, az, bx, by, bz;
    load4(rows, ia + q, ax, ay, az);
    load4(rows, ib + q, bx, by, bz);
    _mm256_storeu_pd(x + q, _mm256_sub_pd(bx, ax));
    _mm256_storeu_pd(y + q, _mm256_sub_pd(by, ay));
    _mm256_storeu_pd(z + q, _mm256_sub_pd(bz, az));
  }
  rows3_diff_scalar(rows, ia + q, ib + q, m - q, x + q, y + q, z + q);
}

using Rows3 = void (*)(const double*, const int32_t*, int, double*, double*, double*);
using Rows3Diff = void (*)(const double*, const int32_t*, const int32_t*, int, double*, double*, double*);

// Chosen once, from what the processor running the binary supports.
const bool kHasAvx2 = cpu_has_avx2();
const Rows3 kRows3 = kHasAvx2 ? rows3_avx2 : rows3_scalar;
const Rows3Diff kRows3Diff = kHasAvx2 ? rows3_diff_avx2 : rows3_diff_scalar;


}  // namespace

void gather_rows3(const double* rows, const int32_t* idx, int m, double* x, double* y, double* z) {
  kRows3(rows, idx, m, x, y, z);
}

void gather_rows3_diff(const double* rows, const int32_t* ia, const int32_t* ib, int m, double* x, double* y,
                       double* z) {
  kRows3Diff(rows, ia, ib, m, x, y, z);
}

}  // namespace conedem
