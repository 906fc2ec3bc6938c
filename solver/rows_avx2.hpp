#pragma once
// Rows of three doubles (a Vec3) in AVX2 registers, for the force sweep's transposing gathers and
// scatters (internal to solver/). Callers are compiled for the baseline and call these only from
// functions with target("avx2"), chosen at run time.
#include <immintrin.h>

#include <cstddef>
#include <cstdint>

namespace conedem {

#define CONEDEM_AVX2 __attribute__((target("avx2"), always_inline)) inline
#define CONEDEM_AVX2_LAMBDA __attribute__((target("avx2"), always_inline))

// Four rows of a Vec3 array (by index) as x, y, z vectors: each row loaded whole by a masked load
// that never touches its fourth element (so the array's last row is safe), then transposed.
CONEDEM_AVX2 void columns4(const double* rows, const int32_t* idx, __m256d& x, __m256d& y, __m256d& z) {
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

// The inverse: lanes q .. q + 3 of three coordinate arrays as four rows (x, y, z, -).
CONEDEM_AVX2 void rows4(const double* x, const double* y, const double* z, __m256d r[4]) {
  const __m256d vx = _mm256_loadu_pd(x), vy = _mm256_loadu_pd(y), vz = _mm256_loadu_pd(z);
  const __m256d t0 = _mm256_unpacklo_pd(vx, vy), t1 = _mm256_unpackhi_pd(vx, vy);  // x0 y0 x2 y2, x1 y1 x3 y3
  const __m256d t2 = _mm256_unpacklo_pd(vz, vz), t3 = _mm256_unpackhi_pd(vz, vz);  // z0 z0 z2 z2, z1 z1 z3 z3
  r[0] = _mm256_permute2f128_pd(t0, t2, 0x20);
  r[1] = _mm256_permute2f128_pd(t1, t3, 0x20);
  r[2] = _mm256_permute2f128_pd(t0, t2, 0x31);
  r[3] = _mm256_permute2f128_pd(t1, t3, 0x31);
}

// A Vec3 as one register: x and y by one 16-byte access, z by an 8-byte one. (Masked 32-byte
// accesses would be one each, but a masked store does not forward to a later load of the same
// particle, and on the lattice the next run's particle i is often the last lane's j.)
CONEDEM_AVX2 __m256d load3(const double* p) {
  return _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(p)), _mm_load_sd(p + 2), 1);
}
CONEDEM_AVX2 void store3(double* p, __m256d v) {
  _mm_storeu_pd(p, _mm256_castpd256_pd128(v));
  _mm_store_sd(p + 2, _mm256_extractf128_pd(v, 1));
}

}  // namespace conedem
