#pragma once
// Profile metrics of the paper and of ConeDEM: the paper's eq. 9 mean relative error (signed)
// and the mean absolute relative error. Trend lines come from solver/analysis.hpp.
#include <vector>

#include "solver/analysis.hpp"

namespace conedem {

// Eq. 9 of the paper: (1/n) sum (sim - field) / field * 100, over entries with field != 0.
double mean_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field);
// (1/n) sum |sim - field| / |field| * 100.
double mean_abs_relative_error_pct(const std::vector<double>& sim, const std::vector<double>& field);

}  // namespace conedem
