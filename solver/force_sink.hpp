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
  // Where j's force and torque go: its own, or its slot of the spill buffer (force, then torque).
  inline void slots(int32_t j, double*& f, double*& t) const {
    if (j < end) {
      f = force[j].data();
      t = torque[j].data();
    } else {
      f = spill + 6 * static_cast<size_t>(j - end);
      t = f + 3;
    }
  }
  // Components as scalars: a Vec3 built from three separately loaded doubles is often assembled
  // on the stack by two 8-byte stores and read back by one 16-byte load, which the store buffer
  // cannot forward (a stall of some 15 cycles per pair). The additions are those of Vec3's.
  // All loads before the stores: force and torque are arrays of one size, so force[j] and
  // torque[j] share their address bits below 4 KiB, and a load of torque[j] issued after the
  // store to force[j] would wait on it (4K aliasing).
  inline void add(int32_t j, double fx, double fy, double fz, double tx, double ty, double tz) const {
    double *f, *t;
    slots(j, f, t);
    const double f0 = f[0], f1 = f[1], f2 = f[2], t0 = t[0], t1 = t[1], t2 = t[2];
    f[0] = f0 + fx;
    f[1] = f1 + fy;
    f[2] = f2 + fz;
    t[0] = t0 + tx;
    t[1] = t1 + ty;
    t[2] = t2 + tz;
  }
  inline void add(int32_t j, const Vec3& f, const Vec3& t) const { add(j, f.x(), f.y(), f.z(), t.x(), t.y(), t.z()); }
};

}  // namespace conedem
