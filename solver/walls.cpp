#include "solver/walls.hpp"

#include <algorithm>
#include <cmath>

namespace conedem {

namespace {

// Closest point on a surface of revolution lies in the meridian plane of the point, so the 3D
// problem is a 2D one in (rho, z). The cone's meridian profile is the generator from the apex
// (0, 0) to the base rim (R, h), h = R / tan(alpha), then the flat shoulder from the rim in to the
// shaft radius (r_shaft, h).
bool cone_geometry(const Wall& w, const Vec3& x, double& gap, Vec3& n, Vec3& cp) {
  const Vec3 d = x - w.origin;
  const double rho = std::hypot(d.x(), d.y());
  const double ta = std::tan(w.half_angle_rad);
  const double h = w.radius / ta;
  const Vec3 er = rho > 1e-14 ? Vec3(d.x() / rho, d.y() / rho, 0.0) : Vec3(1.0, 0.0, 0.0);
  const double r_shaft = std::max(0.0, w.inner_radius);
  // Candidate 1: the generator segment.
  const double sx = w.radius, sz = h, len2 = sx * sx + sz * sz;
  const double t = std::clamp((rho * sx + d.z() * sz) / len2, 0.0, 1.0);
  double qx = t * sx, qz = t * sz;
  double best = std::hypot(rho - qx, d.z() - qz);
  // Candidate 2: the shoulder (horizontal segment at z = h from r_shaft to R).
  const double sq = std::clamp(rho, r_shaft, w.radius);
  const double dist2 = std::hypot(rho - sq, d.z() - h);
  if (dist2 < best) {
    best = dist2;
    qx = sq;
    qz = h;
  }
  const bool inside = d.z() >= 0.0 && d.z() <= h && rho < d.z() * ta;
  if (!inside && d.z() > h && rho < r_shaft) return false;  // inside the shaft: not ours
  cp = w.origin + er * qx + Vec3::UnitZ() * qz;
  if (inside) {
    // Centre inside the solid cone (a deep overlap): push it out through the nearest face.
    gap = -best;
    const double ca = std::cos(w.half_angle_rad), sa = std::sin(w.half_angle_rad);
    n = (qz == h && dist2 <= best) ? Vec3::UnitZ() : Vec3(er * ca - Vec3::UnitZ() * sa);
    return true;
  }
  gap = best;
  if (best < 1e-14) return false;
  n = (er * (rho - qx) + Vec3::UnitZ() * (d.z() - qz)) / best;
  return true;
}

}  // namespace

bool wall_geometry(const Wall& w, const Vec3& x, double& gap, Vec3& n, Vec3& cp) {
  switch (w.type) {
    case WallType::Plane: {
      const Vec3 d = x - w.origin;
      const double dist = d.dot(w.normal);
      if (w.half_u > 0.0) {
        // Rectangular plate: the closest point is the projection clamped to the rectangle, so a
        // sphere near an edge touches the edge (no force jump when it slides past the edge).
        const Vec3 v_axis = w.normal.cross(w.u_axis);
        const double pu = d.dot(w.u_axis), pv = d.dot(v_axis);
        const double cu = std::clamp(pu, -w.half_u, w.half_u), cv = std::clamp(pv, -w.half_v, w.half_v);
        if (cu == pu && cv == pv) {
          if (dist < 0.0) return false;  // behind the face
          gap = dist;
          n = w.normal;
          cp = x - dist * w.normal;
          return true;
        }
        cp = w.origin + cu * w.u_axis + cv * v_axis;
        const Vec3 r = x - cp;
        gap = r.norm();
        if (gap < 1e-14) return false;
        n = r / gap;
        return true;
      }
      if (dist < 0.0) return false;  // behind the plane: never pull a sphere through it
      gap = dist;
      n = w.normal;
      cp = x - dist * w.normal;
      return true;
    }
    case WallType::CylinderInner: {
      const double dx = x.x() - w.origin.x(), dy = x.y() - w.origin.y();
      const double dz = x.z() - w.origin.z();
      if (dz < w.z_min || dz > w.z_max) return false;
      const double rho = std::hypot(dx, dy);
      if (rho < 1e-14 || rho > w.radius) return false;
      gap = w.radius - rho;
      n = Vec3(-dx / rho, -dy / rho, 0.0);
      cp = Vec3(w.origin.x() + dx / rho * w.radius, w.origin.y() + dy / rho * w.radius, x.z());
      return true;
    }
    case WallType::CylinderOuter: {
      const double dx = x.x() - w.origin.x(), dy = x.y() - w.origin.y();
      const double dz = x.z() - w.origin.z();
      if (dz < w.z_min || dz > w.z_max) return false;
      const double rho = std::hypot(dx, dy);
      if (rho < w.radius) return false;
      gap = rho - w.radius;
      n = rho > 1e-14 ? Vec3(dx / rho, dy / rho, 0.0) : Vec3(1.0, 0.0, 0.0);
      cp = Vec3(w.origin.x() + n.x() * w.radius, w.origin.y() + n.y() * w.radius, x.z());
      return true;
    }
    case WallType::Cone:
      return cone_geometry(w, x, gap, n, cp);
  }
  return false;
}

Wall make_plane(const std::string& name, const Vec3& point, const Vec3& normal, uint16_t material) {
  Wall w;
  w.type = WallType::Plane;
  w.name = name;
  w.origin = point;
  w.normal = normal.normalized();
  w.material = material;
  return w;
}

Wall make_cylinder_inner(const std::string& name, double cx, double cy, double radius, uint16_t material) {
  Wall w;
  w.type = WallType::CylinderInner;
  w.name = name;
  w.origin = Vec3(cx, cy, 0.0);
  w.radius = radius;
  w.material = material;
  return w;
}

Wall make_cone(const std::string& name, const Vec3& apex, double apex_angle_rad, double base_radius,
               double shaft_radius, uint16_t material) {
  Wall w;
  w.type = WallType::Cone;
  w.name = name;
  w.origin = apex;
  w.half_angle_rad = 0.5 * apex_angle_rad;
  w.radius = base_radius;
  w.inner_radius = shaft_radius;
  w.material = material;
  return w;
}

Wall make_shaft(const std::string& name, const Vec3& apex, double cone_height, double shaft_radius, double length,
                uint16_t material) {
  Wall w;
  w.type = WallType::CylinderOuter;
  w.name = name;
  w.origin = apex;
  w.radius = shaft_radius;
  w.z_min = cone_height;
  w.z_max = cone_height + length;
  w.material = material;
  return w;
}

}  // namespace conedem
