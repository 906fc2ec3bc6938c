#include "optimizer/metrics.hpp"

#include <Eigen/Dense>
#include <cmath>
#include <stdexcept>

namespace conedem {

std::vector<double> polyfit(const std::vector<double>& x, const std::vector<double>& y, int degree) {
  if (x.size() != y.size()) throw std::invalid_argument("polyfit: x and y differ in length");
  if (degree < 0) throw std::invalid_argument("polyfit: negative degree");
  if (x.size() < static_cast<size_t>(degree) + 1) throw std::invalid_argument("polyfit: too few points for the degree");
  const Eigen::Index n = static_cast<Eigen::Index>(x.size());
  Eigen::MatrixXd a(n, degree + 1);
  Eigen::VectorXd b(n);
  for (Eigen::Index r = 0; r < n; ++r) {
    double p = 1.0;
    for (int c = 0; c <= degree; ++c) {
      a(r, c) = p;
      p *= x[r];
    }
    b(r) = y[r];
  }
  const Eigen::VectorXd coef = a.colPivHouseholderQr().solve(b);
  return std::vector<double>(coef.data(), coef.data() + coef.size());
}

double polyval(const std::vector<double>& coeffs, double x) {
  double y = 0.0;
  for (auto it = coeffs.rbegin(); it != coeffs.rend(); ++it) y = y * x + *it;
  return y;
}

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
