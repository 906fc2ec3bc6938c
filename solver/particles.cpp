#include "solver/particles.hpp"

#include <cmath>

namespace conedem {

namespace {
template <class T>
void compact(std::vector<T>& a, const std::vector<int>& map, size_t n_new) {
  std::vector<T> out(n_new);
  for (size_t i = 0; i < a.size(); ++i)
    if (map[i] >= 0) out[map[i]] = a[i];
  a.swap(out);
}
template <class T>
void reorder(std::vector<T>& a, const std::vector<int>& order) {
  std::vector<T> out(order.size());
  for (size_t k = 0; k < order.size(); ++k) out[k] = a[order[k]];
  a.swap(out);
}
}  // namespace

int ParticleStore::add(const Vec3& x, double r, double density, uint16_t mat, int64_t identity) {
  const double m = density * 4.0 / 3.0 * M_PI * r * r * r;
  pos.push_back(x);
  vel.push_back(Vec3::Zero());
  angvel.push_back(Vec3::Zero());
  force.push_back(Vec3::Zero());
  torque.push_back(Vec3::Zero());
  radius.push_back(r);
  inv_mass.push_back(1.0 / m);
  inv_inertia.push_back(1.0 / (0.4 * m * r * r));
  material.push_back(mat);
  id.push_back(identity);
  mass.push_back(m);
  pos0.push_back(x);
  layer.push_back(0);
  return static_cast<int>(pos.size() - 1);
}

void ParticleStore::set_density(int i, double density) {
  const double r = radius[i];
  const double m = density * 4.0 / 3.0 * M_PI * r * r * r;
  mass[i] = m;
  inv_mass[i] = 1.0 / m;
  inv_inertia[i] = 1.0 / (0.4 * m * r * r);
}

std::vector<int> ParticleStore::remove_if(const std::vector<uint8_t>& flag) {
  std::vector<int> map(size(), -1);
  int n = 0;
  for (size_t i = 0; i < size(); ++i)
    if (!flag[i]) map[i] = n++;
  const size_t nn = static_cast<size_t>(n);
  compact(pos, map, nn);
  compact(vel, map, nn);
  compact(angvel, map, nn);
  compact(force, map, nn);
  compact(torque, map, nn);
  compact(radius, map, nn);
  compact(inv_mass, map, nn);
  compact(inv_inertia, map, nn);
  compact(material, map, nn);
  compact(id, map, nn);
  compact(mass, map, nn);
  compact(pos0, map, nn);
  compact(layer, map, nn);
  return map;
}

void ParticleStore::permute(const std::vector<int>& order) {
  reorder(pos, order);
  reorder(vel, order);
  reorder(angvel, order);
  reorder(force, order);
  reorder(torque, order);
  reorder(radius, order);
  reorder(inv_mass, order);
  reorder(inv_inertia, order);
  reorder(material, order);
  reorder(id, order);
  reorder(mass, order);
  reorder(pos0, order);
  reorder(layer, order);
}

}  // namespace conedem
