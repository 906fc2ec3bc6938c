#include "solver/walls.hpp"

#include <algorithm>
#include <cmath>

namespace conedem {

namespace {

// Distance from a point to the surface of a downward cone (apex at the origin, opening upwards
// along +z, half-angle alpha, truncated at height h = base radius / tan(alpha)), measured in the
// meridian plane of the point. The closest point of a surface of revolution lies in that plane,
// so the 3D problem is a 2D point-to-segment problem (rho, z).
bool cone_geometry(const Wall& w, const Vec3& x, double& gap, Vec3& n, Vec3& cp) {
  const Vec3 d = x - w.origin;
  const double rho = std::hypot(d.x(), d.y());
  const double ta = std::tan(w.half_angle_rad);
  const double h = w.radius / ta;  // cone height above the apex
  // Meridian radial unit vector (any direction on the axis).
  Vec3 er = rho > 1e-14 ? Vec3(d.x() / rho, d.y() / rho, 0.0) : Vec3(1.0, 0.0, 0.0);
  // Generator segment from the apex (0, 0) to the base rim (R, h) in (rho, z).
  const double sx = w.radius, sz = h;
  const double len2 = sx * sx + sz * sz;
  double t = (rho * sx + d.z() * sz) / len2;
  if (t < 0.0) t = 0.0;
  if (t > 1.0) t = 1.0;
  const double qx = t * sx, qz = t * sz;
  double px = rho - qx, pz = d.z() - qz;
  double dist = std::hypot(px, pz);
  // Outward normal of the generator in (rho, z): (cos a, -sin a), pointing away from the axis
  // and downwards. Points inside the cone body are on the negative side.
  const double ca = std::cos(w.half_angle_rad), sa = std::sin(w.half_angle_rad);
  const double side = rho * ca - d.z() * sa;
  if (d.z() > h) return false;  // above the base: the shaft handles it
  if (side < 0.0 && t > 0.0 && t < 1.0) {
    // Centre inside the solid cone (deep overlap): keep pushing it out along the face normal.
    gap = -dist;
    n = er * ca - Vec3::UnitZ() * sa;
    cp = w.origin + er * qx + Vec3::UnitZ() * qz;
    return true;
  }
  if (dist < 1e-14) {
    px = ca;
    pz = -sa;
    dist = 0.0;
  }
  gap = dist;
  if (dist > 0.0) {
    px /= dist;
    pz /= dist;
  }
  n = er * px + Vec3::UnitZ() * pz;
  cp = w.origin + er * qx + Vec3::UnitZ() * qz;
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

}  // namespace conedem
