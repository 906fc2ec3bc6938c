#include "optimizer/metrics.hpp"

#include <cmath>
#include <stdexcept>

namespace conedem {

double mean_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field) {
  double sum = 0.0;
  size_t n = 0;
  for (size_t k = 0; k < sim.size() && k < field.size(); ++k) {
    if (field[k] == 0.0) continue;
    sum += (sim[k] - field[k]) / field[k];
    ++n;
  }
  return n ? 100.0 * sum / n : 0.0;
}

double mean_abs_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field) {
  double sum = 0.0;
  size_t n = 0;
  for (size_t k = 0; k < sim.size() && k < field.size(); ++k) {
    if (field[k] == 0.0) continue;
    sum += std::abs(sim[k] - field[k]) / std::abs(field[k]);
    ++n;
  }
  return n ? 100.0 * sum / n : 0.0;
}

}  // namespace conedem
