#include "solver/neighbor.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace conedem {

void CellGrid::bin(const std::vector<Vec3>& pos, double cell_size) {
  const size_t n = pos.size();
  Vec3 lo = Vec3::Constant(1e300), hi = Vec3::Constant(-1e300);
  for (const auto& x : pos) {
    lo = lo.cwiseMin(x);
    hi = hi.cwiseMax(x);
  }
  if (n == 0) lo = hi = Vec3::Zero();
  lo_ = lo;
  // Particles flying far away (a broken sample, a bad config) must not blow up the grid: grow
  // the cells until there are at most a few per particle. Larger cells stay correct, only slower.
  const double max_cells = std::max(4.0 * static_cast<double>(n), 1.0e5);
  for (;;) {
    inv_cell_ = 1.0 / cell_size;
    auto dim = [&](double extent) { return static_cast<int>(std::floor(extent * inv_cell_)) + 1; };
    const double ex = hi.x() - lo.x(), ey = hi.y() - lo.y(), ez = hi.z() - lo.z();
    if ((std::floor(ex * inv_cell_) + 1) * (std::floor(ey * inv_cell_) + 1) * (std::floor(ez * inv_cell_) + 1) <= max_cells) {
      nx_ = dim(ex);
      ny_ = dim(ey);
      nz_ = dim(ez);
      break;
    }
    cell_size *= 1.5;
  }
  const size_t n_cells = static_cast<size_t>(nx_) * ny_ * nz_;
  cell_start_.assign(n_cells + 1, 0);
  cell_of_.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const Vec3 c = (pos[i] - lo_) * inv_cell_;
    const int cx = std::min(nx_ - 1, static_cast<int>(c.x()));
    const int cy = std::min(ny_ - 1, static_cast<int>(c.y()));
    const int cz = std::min(nz_ - 1, static_cast<int>(c.z()));
    const int32_t cell = (cz * ny_ + cy) * nx_ + cx;
    cell_of_[i] = cell;
    ++cell_start_[cell + 1];
  }
  for (size_t c = 0; c < n_cells; ++c) cell_start_[c + 1] += cell_start_[c];
  sorted_.resize(n);
  fill_.assign(cell_start_.begin(), cell_start_.end() - 1);
  for (size_t i = 0; i < n; ++i) sorted_[fill_[cell_of_[i]]++] = static_cast<int32_t>(i);
}

void CellGrid::build_pairs(const std::vector<Vec3>& pos, const std::vector<double>& radius, double skin,
                           std::vector<int32_t>& out_i, std::vector<int32_t>& out_j, ThreadTeam* team) {
  const size_t n = pos.size();
  out_i.clear();
  out_j.clear();
  if (n < 2) return;
  const double r_max = *std::max_element(radius.begin(), radius.end());
  bin(pos, 2.0 * r_max + skin);

  // Each worker handles a contiguous range of i and writes its own list; concatenating the
  // lists in range order gives the same sorted result for any thread count.
  const int workers = std::max(1, std::min<int>(team ? team->size() : 1, static_cast<int>(n / 2000) + 1));
  if (static_cast<int>(parts_.size()) < workers) parts_.resize(workers);
  const double* r = radius.data();
  auto work = [&](int w) {
    const size_t begin = n * w / workers, end = n * (w + 1) / workers;
    Part& part = parts_[w];
    part.i.clear();
    part.j.clear();
    for (size_t i = begin; i < end; ++i) {
      const int32_t cell = cell_of_[i];
      const int cx = cell % nx_, cy = (cell / nx_) % ny_, cz = cell / (nx_ * ny_);
      const Vec3 xi = pos[i];
      const double ri = r[i];
      part.cand.clear();
      for (int z = std::max(0, cz - 1); z <= std::min(nz_ - 1, cz + 1); ++z)
        for (int y = std::max(0, cy - 1); y <= std::min(ny_ - 1, cy + 1); ++y) {
          const int x_lo = std::max(0, cx - 1), x_hi = std::min(nx_ - 1, cx + 1);
          // Cells x_lo..x_hi of one row are contiguous in the CSR arrays.
          const int32_t row = (z * ny_ + y) * nx_;
          for (int32_t k = cell_start_[row + x_lo]; k < cell_start_[row + x_hi + 1]; ++k) {
            const int32_t j = sorted_[k];
            if (j <= static_cast<int32_t>(i)) continue;
            // Same expressions as brute_force_pairs: the two agree bit for bit.
            const double reach = ri + r[j] + skin;
            if ((pos[j] - xi).squaredNorm() < reach * reach) part.cand.push_back(j);
          }
        }
      // Few candidates per particle: insertion sort beats std::sort here.
      for (size_t a = 1; a < part.cand.size(); ++a) {
        const int32_t v = part.cand[a];
        size_t b = a;
        for (; b > 0 && part.cand[b - 1] > v; --b) part.cand[b] = part.cand[b - 1];
        part.cand[b] = v;
      }
      for (int32_t j : part.cand) {
        part.i.push_back(static_cast<int32_t>(i));
        part.j.push_back(j);
      }
    }
  };
  if (workers == 1) work(0);
  else team->for_chunks(workers, work);
  size_t total = 0;
  for (int w = 0; w < workers; ++w) total += parts_[w].i.size();
  out_i.resize(total);
  out_j.resize(total);
  size_t at = 0;
  for (int w = 0; w < workers; ++w) {
    const size_t m = parts_[w].i.size();
    if (m) {
      std::memcpy(out_i.data() + at, parts_[w].i.data(), m * sizeof(int32_t));
      std::memcpy(out_j.data() + at, parts_[w].j.data(), m * sizeof(int32_t));
    }
    at += m;
  }
}

std::vector<int> CellGrid::spatial_order(const std::vector<Vec3>& pos, double cell_size) {
  bin(pos, cell_size);
  return std::vector<int>(sorted_.begin(), sorted_.end());
}

void brute_force_pairs(const std::vector<Vec3>& pos, const std::vector<double>& radius, double skin,
                       std::vector<int32_t>& out_i, std::vector<int32_t>& out_j) {
  out_i.clear();
  out_j.clear();
  for (size_t i = 0; i < pos.size(); ++i)
    for (size_t j = i + 1; j < pos.size(); ++j) {
      const double reach = radius[i] + radius[j] + skin;
      if ((pos[j] - pos[i]).squaredNorm() < reach * reach) {
        out_i.push_back(static_cast<int32_t>(i));
        out_j.push_back(static_cast<int32_t>(j));
      }
    }
}

}  // namespace conedem
