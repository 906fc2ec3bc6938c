#pragma once
// Profile metrics of the paper and of ConeDEM: OLS trend lines, the paper's eq. 9 mean
// relative error (signed) and the mean absolute relative error.
#include <vector>

namespace conedem {

// Least-squares polynomial fit y ~ sum_k c_k x^k (Eigen QR); coefficients lowest order first.
std::vector<double> polyfit(const std::vector<double>& x, const std::vector<double>& y, int degree);
double polyval(const std::vector<double>& coeffs, double x);

// Eq. 9 of the paper: (1/n) sum (sim - field) / field * 100, over entries with field != 0.
double mean_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field);
// (1/n) sum |sim - field| / |field| * 100.
double mean_abs_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field);

}  // namespace conedem
