// Times the laws copied by extract.py, in double and in float, on one batch of 64 lanes with
// plausible operands (bench/law_precision.sh). Each round runs a law 200 000 times on the same
// batch, first restoring the arrays the law updates in place; the restore alone is timed too and
// taken off.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>

namespace bond_d { using real = double;
#include "bond_law.inc"
}
namespace bond_f { using real = float;
#include "bond_law.inc"
}
namespace pair_d { using real = double;
#include "pair_law.inc"
}
namespace pair_f { using real = float;
#include "pair_law.inc"
}

namespace {

constexpr int kLanes = 64, kReps = 200000, kRounds = 7;

// A unit vector and uniform draws in [-1, 1).
struct Draw {
  std::mt19937 g;
  std::uniform_real_distribution<double> u{-1.0, 1.0};
  explicit Draw(unsigned seed) : g(seed) {}
  double operator()() { return u(g); }
  void unit(double& x, double& y, double& z) {
    x = (*this)(), y = (*this)(), z = (*this)();
    const double l = std::sqrt(x * x + y * y + z * z);
    x /= l, y /= l, z /= l;
  }
};

// The loaded paper model's bonds: radii 2 +- 0.5 mm, bond radius 0.7 of the smaller ball,
// stiffness 4e10 Pa/m, strengths 1e5 Pa (few break), dt 1.6e-6 s; stored loads of their order.
template <class B>
void fill_bonds(B& b) {
  Draw u(1);
  for (int q = 0; q < kLanes; ++q) {
    double nx, ny, nz;
    u.unit(nx, ny, nz);
    const double ri = 0.002 + 0.0005 * u(), rj = 0.002 + 0.0005 * u(), d = (ri + rj) * (1 + 1e-3 * u());
    b.dx[q] = nx * d, b.dy[q] = ny * d, b.dz[q] = nz * d, b.ri[q] = ri, b.rj[q] = rj;
    b.rb[q] = 0.7 * std::min(ri, rj);
    b.dvx[q] = 1e-3 * u(), b.dvy[q] = 1e-3 * u(), b.dvz[q] = 1e-3 * u();
    b.wix[q] = 0.1 * u(), b.wiy[q] = 0.1 * u(), b.wiz[q] = 0.1 * u();
    b.wjx[q] = 0.1 * u(), b.wjy[q] = 0.1 * u(), b.wjz[q] = 0.1 * u();
    b.kn[q] = 4e10, b.ks[q] = 4e10, b.sigma_c[q] = 1e5, b.tau_c[q] = 1e5, b.tan_phi[q] = 0;
    b.fn[q] = 0.1 * u(), b.fsx[q] = 0.01 * u(), b.fsy[q] = 0.01 * u(), b.fsz[q] = 0.01 * u();
    b.mt[q] = 1e-5 * u(), b.mbx[q] = 1e-5 * u(), b.mby[q] = 1e-5 * u(), b.mbz[q] = 1e-5 * u();
    b.ckn[q] = 2e6, b.cks[q] = 2e6, b.cmu[q] = 0.5, b.ccn[q] = 0, b.ccs[q] = 0;
    b.csx[q] = 0.01 * u(), b.csy[q] = 0.01 * u(), b.csz[q] = 0.01 * u(), b.chas[q] = 1, b.lawd[q] = 1;
  }
}

// The peer problems' contacts (docs/benchmarks.md, "The problems"): R = 2.5 mm, overlaps up to
// 0.5 um, k_n 1e5 N/m, k_t 2/7 k_n, mu 0.5; `shear` sets the stored shear forces (0.1 N: every
// pair slips, as on settle; 0.001 N: none does, as on dense).
template <class B>
void fill_pairs(B& b, double shear) {
  Draw u(2);
  for (int q = 0; q < kLanes; ++q) {
    double nx, ny, nz;
    u.unit(nx, ny, nz);
    const double d = 0.005 * (1 - 1e-4 * (1 + u()));
    b.dx[q] = nx * d, b.dy[q] = ny * d, b.dz[q] = nz * d, b.ri[q] = 0.0025, b.rj[q] = 0.0025;
    b.dvx[q] = 1e-3 * u(), b.dvy[q] = 1e-3 * u(), b.dvz[q] = 1e-3 * u();
    b.wix[q] = 0.1 * u(), b.wiy[q] = 0.1 * u(), b.wiz[q] = 0.1 * u();
    b.wjx[q] = 0.1 * u(), b.wjy[q] = 0.1 * u(), b.wjz[q] = 0.1 * u();
    b.kn[q] = 1e5, b.ks[q] = 1e5 * 2 / 7, b.mu[q] = 0.5, b.cn[q] = 1.26896, b.cs[q] = 0;
    b.sx[q] = shear * u(), b.sy[q] = shear * u(), b.sz[q] = shear * u();
  }
}

#define RESTORE(b, from, field) std::copy(std::begin(from.field), std::begin(from.field) + kLanes, std::begin(b.field))

template <class B>
void restore_bonds(B& b, const B& from) {
  RESTORE(b, from, dx), RESTORE(b, from, dy), RESTORE(b, from, dz), RESTORE(b, from, fn), RESTORE(b, from, mt);
  RESTORE(b, from, fsx), RESTORE(b, from, fsy), RESTORE(b, from, fsz);
  RESTORE(b, from, mbx), RESTORE(b, from, mby), RESTORE(b, from, mbz);
  RESTORE(b, from, csx), RESTORE(b, from, csy), RESTORE(b, from, csz);
}

template <class B>
void restore_pairs(B& b, const B& from) {
  RESTORE(b, from, dx), RESTORE(b, from, dy), RESTORE(b, from, dz);
  RESTORE(b, from, sx), RESTORE(b, from, sy), RESTORE(b, from, sz);
  b.slip_check_in = 0, b.slip_check_gap = 0;
}

// Seconds per lane of law(b), restore taken off: the median of kRounds rounds.
template <class B, class Restore, class Law>
double per_lane_s(const B& from, Restore restore, Law law) {
  static B b;
  b = from;
  double with[kRounds], without[kRounds];
  for (int r = 0; r < kRounds; ++r) {
    for (int pass = 0; pass < 2; ++pass) {
      const auto t0 = std::chrono::steady_clock::now();
      for (int k = 0; k < kReps; ++k) {
        restore(b, from);
        asm volatile("" : : "r"(&b) : "memory");
        if (pass == 0) law(b);
        asm volatile("" : : "r"(&b) : "memory");
      }
      (pass == 0 ? with : without)[r] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    }
  }
  std::sort(with, with + kRounds), std::sort(without, without + kRounds);
  return (with[kRounds / 2] - without[kRounds / 2]) / (double(kReps) * kLanes);
}

void report(const char* what, double double_s, double float_s) {
  std::printf("%-44s double %6.2f ns   float %6.2f ns   double/float %.2f\n", what, double_s * 1e9, float_s * 1e9,
              double_s / float_s);
}

}  // namespace

int main() {
  static bond_d::BondBatch bd;
  static bond_f::BondBatch bf;
  fill_bonds(bd), fill_bonds(bf);
  report("bond law with its pair's contact, per bond",
         per_lane_s(bd, restore_bonds<bond_d::BondBatch>,
                    [](bond_d::BondBatch& b) { bond_d::bond_law<true, false, false>(b, kLanes, 1.6e-6, 1.0); }),
         per_lane_s(bf, restore_bonds<bond_f::BondBatch>,
                    [](bond_f::BondBatch& b) { bond_f::bond_law<true, false, false>(b, kLanes, 1.6e-6f, 1.0f); }));
  for (const double shear : {0.1, 0.001}) {
    static pair_d::PairBatch pd;
    static pair_f::PairBatch pf;
    fill_pairs(pd, shear), fill_pairs(pf, shear);
    report(shear > 0.01 ? "contact law, every pair slipping, per pair" : "contact law, no pair slipping, per pair",
           per_lane_s(pd, restore_pairs<pair_d::PairBatch>,
                      [](pair_d::PairBatch& b) { pair_d::pair_law<true, false>(b, kLanes, 1e-5); }),
           per_lane_s(pf, restore_pairs<pair_f::PairBatch>,
                      [](pair_f::PairBatch& b) { pair_f::pair_law<true, false>(b, kLanes, 1e-5f); }));
  }
}
