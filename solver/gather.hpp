#pragma once
// Transposing gathers for the force sweep's batches: rows of three packed doubles (the x, y, z of
// a Vec3 array) picked by index into three coordinate arrays. A scalar transposition costs two
// memory operations per coordinate (a load and a store), and the sweep's batches are bound by
// their count of memory operations, not by misses (docs/benchmarks.md, "The bond pass taken
// apart"); where the processor has AVX2, four rows are loaded whole and transposed in registers.
// Pure data movement (and, for the difference, the same subtraction): results are bit for bit
// the scalar code's.
#include <cstddef>
#include <cstdint>

namespace conedem {

// Whether the processor running the binary has AVX2 (the sweep's row forms; scalar otherwise).
// Safe to call from static initialisers.
bool cpu_has_avx2();

// How a gather may load its rows. kWide: every index is below the array's last row, so each
// row may be read by one 32-byte load that also reads (and drops) the next row's first double;
// masked loads, which never read past a row, cost more (docs/benchmarks.md, "Whole-row loads").
enum class RowLoads { kMasked, kWide };

// kWide where the largest index gathered from an array of n_rows rows is not its last.
inline RowLoads row_loads(int32_t largest_index, size_t n_rows) {
  return static_cast<size_t>(largest_index) + 1 < n_rows ? RowLoads::kWide : RowLoads::kMasked;
}

// x[q], y[q], z[q] = rows[3 idx[q] + 0, 1, 2] for q < m.
void gather_rows3(const double* rows, const int32_t* idx, int m, double* x, double* y, double* z,
                  RowLoads loads = RowLoads::kMasked);
// x[q], y[q], z[q] = rows[3 ib[q] + c] - rows[3 ia[q] + c] for q < m.
void gather_rows3_diff(const double* rows, const int32_t* ia, const int32_t* ib, int m, double* x, double* y,
                       double* z, RowLoads loads = RowLoads::kMasked);

}  // namespace conedem
