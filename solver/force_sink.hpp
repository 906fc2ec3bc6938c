#pragma once
// Where a partition of the force sweep puts the force and torque on a pair's second particle j
// (internal to World's sweep: solver/world.cpp, solver/bonds.cpp).
#include <cstddef>
#include <cstdint>

#include "solver/types.hpp"

namespace conedem {

// Written directly when the partition owns j, spilled into the partition's buffer otherwise
// (the owner adds the buffer after the barrier, in partition order).
struct ForceSink {
  Vec3* force;
  Vec3* torque;
  double* spill;
  int32_t end;
  inline void add(int32_t j, const Vec3& f, const Vec3& t) const {
    if (j < end) {
      // Both loads before both stores: force and torque are arrays of one size, so force[j] and
      // torque[j] share their address bits below 4 KiB, and a load of torque[j] issued after the
      // store to force[j] would wait on it (4K aliasing).
      const Vec3 f0 = force[j], t0 = torque[j];
      force[j] = f0 + f;
      torque[j] = t0 + t;
    } else {
      double* s = spill + 6 * static_cast<size_t>(j - end);
      s[0] += f.x();
      s[1] += f.y();
      s[2] += f.z();
      s[3] += t.x();
      s[4] += t.y();
      s[5] += t.z();
    }
  }
};

}  // namespace conedem
