#include "solver/types.hpp"

#include <cmath>

namespace conedem {

double Rng::normal() {
  // Box-Muller with one draw discarded: stateless apart from the generator itself.
  double u1 = uniform();
  while (u1 <= 0.0) u1 = uniform();
  const double u2 = uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

}  // namespace conedem
