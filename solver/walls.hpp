#pragma once
// Rigid walls: analytic surfaces that particles touch from one side. Each wall has its own
// material (stiffness, friction) and a prescribed translational velocity (and, for a cylinder, a
// prescribed rate of change of its radius); the forces the particles exert on it are summed for
// reporting (cone force, wall loads, shear force) and for servo control (a lateral boundary).
#include <cstdint>
#include <string>
#include <vector>

#include "solver/types.hpp"

namespace conedem {

enum class WallType : uint8_t {
  Plane = 0,          // infinite or rectangular plane; particles on the +normal side
  CylinderInner = 1,  // inner face of a vertical cylinder (axis along z)
  Cone = 2,           // outer face of a downward-pointing cone (apex at origin, axis along z)
  CylinderOuter = 3,  // outer face of a vertical cylinder: the penetrometer shaft
};

struct Wall {
  WallType type = WallType::Plane;
  std::string name;
  Vec3 origin = Vec3::Zero();  // plane: a point on it; cylinder: a point on the axis; cone: apex
  Vec3 normal = Vec3::UnitZ(); // plane: unit normal towards the particles
  // Rectangular plane extent (ignored when half_u <= 0): axes u, v in the plane.
  Vec3 u_axis = Vec3::UnitX();
  double half_u = 0.0, half_v = 0.0;
  double radius = 0.0;         // cylinder radius; cone: base radius
  double half_angle_rad = 0.0; // cone: half the apex angle
  double inner_radius = 0.0;   // cone: shaft radius; the flat shoulder spans inner_radius..radius
  double z_min = -1e30, z_max = 1e30;  // axial extent relative to origin.z() (cylinders, cone)
  Vec3 velocity = Vec3::Zero();        // prescribed translation, m/s
  // Cylinders (inner and outer): prescribed rate of change of the radius, m/s; the surface moves
  // along its normal (a servo-controlled cylindrical boundary). Ignored by planes and the cone.
  double radius_rate = 0.0;
  uint16_t material = 0;
  bool active = true;

  // Accumulated each step: force the particles exert on the wall (N), the sum of the normal parts
  // of its contact forces (N, > 0 pressing: on a curved wall the pressure the vector sum cancels),
  // and contact count.
  Vec3 force = Vec3::Zero();
  double normal_force = 0.0;
  int n_contacts = 0;
};

// Closest point on the wall surface to a sphere centre, and overlap. `n` is the unit normal
// pointing from the wall towards the sphere centre, `cp` the contact point on the surface.
// Returns false when the sphere cannot touch the wall (behind it or outside its extent).
bool wall_geometry(const Wall& w, const Vec3& x, double& gap, Vec3& n, Vec3& cp);

// Convenience constructors.
Wall make_plane(const std::string& name, const Vec3& point, const Vec3& normal, uint16_t material);
Wall make_cylinder_inner(const std::string& name, double cx, double cy, double radius, uint16_t material);
// Downward cone with its apex at `apex`, apex angle (full) and base radius, joined by a flat
// shoulder to a shaft of `shaft_radius`; and the shaft itself from the cone base upwards.
Wall make_cone(const std::string& name, const Vec3& apex, double apex_angle_rad, double base_radius,
               double shaft_radius, uint16_t material);
Wall make_shaft(const std::string& name, const Vec3& apex, double cone_height, double shaft_radius, double length,
                uint16_t material);

}  // namespace conedem
