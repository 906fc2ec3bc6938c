#pragma once
// Neighbour search: a uniform cell grid yields the candidate pairs (i < j) whose surfaces are
// closer than a skin. It knows nothing of forces or contact history; the caller keeps the list
// until some particle has moved more than half the skin (a Verlet list), so the list contains
// every pair that can touch before the next rebuild.
#include <cstdint>
#include <vector>

#include "solver/thread_team.hpp"
#include "solver/types.hpp"

namespace conedem {

class CellGrid {
 public:
  // Candidate pairs sorted by (i, j), i < j, with |x_i - x_j| < r_i + r_j + skin.
  // A team splits the search by ranges of i over its members; the result is identical for any
  // team size, and without one.
  void build_pairs(const std::vector<Vec3>& pos, const std::vector<double>& radius, double skin,
                   std::vector<int32_t>& out_i, std::vector<int32_t>& out_j, ThreadTeam* team = nullptr);

  // Spatial order of the particles (cell by cell, cells in z-y-x order) for cache locality.
  std::vector<int> spatial_order(const std::vector<Vec3>& pos, double cell_size);

 private:
  void bin(const std::vector<Vec3>& pos, double cell_size);
  Vec3 lo_;
  double inv_cell_ = 1.0;
  int nx_ = 0, ny_ = 0, nz_ = 0;
  std::vector<int32_t> cell_start_;  // CSR: particles of cell c are sorted_[cell_start_[c] .. +1)
  std::vector<int32_t> sorted_;
  std::vector<int32_t> cell_of_;
  // Scratch kept between builds so that a rebuild does not allocate once the sizes settle.
  std::vector<int32_t> fill_;
  struct Part {
    std::vector<int32_t> i, j, cand;
  };
  std::vector<Part> parts_;
};

// Brute-force reference used by the tests: all pairs closer than r_i + r_j + skin.
void brute_force_pairs(const std::vector<Vec3>& pos, const std::vector<double>& radius, double skin,
                       std::vector<int32_t>& out_i, std::vector<int32_t>& out_j);

}  // namespace conedem
