#include "solver/analysis.hpp"

#include <Eigen/Dense>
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

LineFit fit_line(const std::vector<double>& x, const std::vector<double>& y) {
  const std::vector<double> c = polyfit(x, y, 1);
  LineFit f{c[0], c[1], 0.0};
  double mean = 0.0;
  for (double v : y) mean += v;
  mean /= static_cast<double>(y.size());
  double ss_res = 0.0, ss_tot = 0.0;
  for (size_t k = 0; k < y.size(); ++k) {
    const double r = y[k] - (f.intercept + f.slope * x[k]);
    ss_res += r * r;
    ss_tot += (y[k] - mean) * (y[k] - mean);
  }
  f.r2 = ss_tot > 0.0 ? 1.0 - ss_res / ss_tot : 1.0;
  return f;
}

}  // namespace conedem
