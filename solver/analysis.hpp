#pragma once
// Least-squares fits used by the virtual tests and the metrics (Eigen).
#include <vector>

namespace conedem {

// y ~ sum_k c_k x^k; coefficients lowest order first.
std::vector<double> polyfit(const std::vector<double>& x, const std::vector<double>& y, int degree);
double polyval(const std::vector<double>& coeffs, double x);

struct LineFit {
  double intercept = 0.0, slope = 0.0, r2 = 0.0;
};
// y = intercept + slope x, with the coefficient of determination.
LineFit fit_line(const std::vector<double>& x, const std::vector<double>& y);

}  // namespace conedem
