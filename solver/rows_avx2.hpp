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

// Four rows of a Vec3 array (by index) as x, y, z vectors: each row loaded whole, then
// transposed. kWide: by one 32-byte load per row, whose fourth double (the next row's first) is
// dropped, so no index may be the array's last row; else by masked loads that never touch the
// fourth double (safe for any row, but dearer: docs/benchmarks.md, "Whole-row loads").
template <bool kWide>
CONEDEM_AVX2 void columns4(const double* rows, const int32_t* idx, __m256d& x, __m256d& y, __m256d& z) {
  const double* const p0 = rows + 3 * static_cast<size_t>(idx[0]);
  const double* const p1 = rows + 3 * static_cast<size_t>(idx[1]);
  const double* const p2 = rows + 3 * static_cast<size_t>(idx[2]);
  const double* const p3 = rows + 3 * static_cast<size_t>(idx[3]);
  __m256d r0, r1, r2, r3;
  if constexpr (kWide) {
    r0 = _mm256_loadu_pd(p0), r1 = _mm256_loadu_pd(p1), r2 = _mm256_loadu_pd(p2), r3 = _mm256_loadu_pd(p3);
  } else {
    const __m256i three = _mm256_set_epi64x(0, -1, -1, -1);
    r0 = _mm256_maskload_pd(p0, three), r1 = _mm256_maskload_pd(p1, three);
    r2 = _mm256_maskload_pd(p2, three), r3 = _mm256_maskload_pd(p3, three);
  }
  const __m256d t0 = _mm256_unpacklo_pd(r0, r1);  // x0 x1 z0 z1
  const __m256d t1 = _mm256_unpackhi_pd(r0, r1);  // y0 y1 -  -
  const __m256d t2 = _mm256_unpacklo_pd(r2, r3);  // x2 x3 z2 z3
  const __m256d t3 = _mm256_unpackhi_pd(r2, r3);  // y2 y3 -  -
  x = _mm256_permute2f128_pd(t0, t2, 0x20);
  y = _mm256_permute2f128_pd(t1, t3, 0x20);
  z = _mm256_permute2f128_pd(t0, t2, 0x31);
}

// The inverse: lanes q .. q + 3 of three coordinate arrays as four rows (x, y, z, -0.0). The
// fourth element is -0.0 because x + (-0.0) == x for every x (+0.0 would turn -0.0 into +0.0):
// added to a whole 32-byte row (a Vec3 and the next row's first double), the row leaves that
// double as it was.
CONEDEM_AVX2 void rows4(const double* x, const double* y, const double* z, __m256d r[4]) {
  const __m256d vx = _mm256_loadu_pd(x), vy = _mm256_loadu_pd(y), vz = _mm256_loadu_pd(z);
  const __m256d nz = _mm256_set1_pd(-0.0);
  const __m256d t0 = _mm256_unpacklo_pd(vx, vy), t1 = _mm256_unpackhi_pd(vx, vy);  // x0 y0 x2 y2, x1 y1 x3 y3
  const __m256d t2 = _mm256_unpacklo_pd(vz, nz), t3 = _mm256_unpackhi_pd(vz, nz);  // z0 -0 z2 -0, z1 -0 z3 -0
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
// A Vec3 as one register, kWide: by one 32-byte load whose fourth element (the next row's first
// double, so never for an array's last row) is garbage; else load3.
template <bool kWide>
CONEDEM_AVX2 __m256d load_row(const double* p) {
  if constexpr (kWide) return _mm256_loadu_pd(p);
  else return load3(p);
}

}  // namespace conedem
