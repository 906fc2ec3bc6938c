#pragma once
// Incremental tangential quantities (the contact shear force, a bond's shear force and
// bending moment) are stored in the plane normal to the pair's axis. As the pair turns, the
// stored vector is turned with the pair's mean spin about the normal (small angle), projected
// back onto the current plane, and given its old magnitude, so that a rigid rotation of the
// pair changes neither its magnitude nor its orientation relative to the pair (objectivity).
#include <cmath>

#include "solver/types.hpp"

namespace conedem {

inline void rotate_in_tangent_plane(Vec3& v, const Vec3& n, double twist_angle) {
  const double mag2 = v.squaredNorm();
  if (mag2 == 0.0) return;
  v += twist_angle * n.cross(v);
  v -= v.dot(n) * n;
  const double new2 = v.squaredNorm();
  if (new2 > 0.0) v *= std::sqrt(mag2 / new2);
}

}  // namespace conedem
