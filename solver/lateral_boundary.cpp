#include "solver/lateral_boundary.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace conedem {

std::vector<int> container_side_walls(const World& w) {
  std::vector<int> out;
  for (const char* name : {"wall_x-", "wall_x+", "wall_y-", "wall_y+", "wall_cylinder"})
    for (size_t k = 0; k < w.walls.size(); ++k)
      if (w.walls[k].name == name) out.push_back(static_cast<int>(k));
  if (out.empty()) throw std::invalid_argument("lateral boundary: the world has no container side walls");
  return out;
}

LateralServo make_lateral_servo(const World& w, double target_pa, double height_m, double max_velocity_m_s,
                                uint16_t soil_material) {
  LateralServo s;
  s.walls = container_side_walls(w);
  s.target_pa = target_pa;
  s.height_m = height_m;
  s.max_velocity_m_s = max_velocity_m_s;
  s.soil_material = soil_material;
  return s;
}

double side_wall_area(const World& w, const LateralServo& s, int wall) {
  const Wall& wl = w.walls[wall];
  if (wl.type == WallType::CylinderInner) return 2.0 * M_PI * wl.radius * s.height_m;
  // A box side: its width is the distance between the two side walls across it.
  double lo = 0.0, hi = 0.0;
  int across = 0;
  for (int k : s.walls) {
    const Wall& o = w.walls[k];
    if (o.type != WallType::Plane || std::abs(o.normal.dot(wl.normal)) > 0.5) continue;
    const double x = o.origin.dot(wl.normal.cross(Vec3::UnitZ()));
    lo = across == 0 ? x : std::min(lo, x);
    hi = across == 0 ? x : std::max(hi, x);
    ++across;
  }
  if (across < 2) throw std::invalid_argument("lateral boundary: wall '" + wl.name + "' has no walls across it");
  return (hi - lo) * s.height_m;
}

double side_wall_stress(const World& w, const LateralServo& s, int wall) {
  return std::max(0.0, w.walls[wall].normal_force) / side_wall_area(w, s, wall);
}

void update_lateral_servo(World& w, const LateralServo& s) {
  const double dt = w.dt_s;
  for (int k : s.walls) {
    Wall& wl = w.walls[k];
    double v_out = -s.max_velocity_m_s;  // no contact: move in until the sample is met
    if (wl.n_contacts > 0 && dt > 0.0) {
      const double area = side_wall_area(w, s, k);
      const double kn = w.props(s.soil_material, wl.material).kn;
      const double gain = s.gain_fraction * area / (kn * wl.n_contacts * dt);
      v_out = gain * (side_wall_stress(w, s, k) - s.target_pa);
    }
    v_out = std::clamp(v_out, -s.max_velocity_m_s, s.max_velocity_m_s);
    if (wl.type == WallType::CylinderInner)
      wl.radius_rate = v_out;
    else
      wl.velocity = -v_out * wl.normal;  // the normal points into the sample
  }
}

void stop_lateral_servo(World& w, const LateralServo& s) {
  for (int k : s.walls) {
    w.walls[k].velocity = Vec3::Zero();
    w.walls[k].radius_rate = 0.0;
  }
}

}  // namespace conedem
