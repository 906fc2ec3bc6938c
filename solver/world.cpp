#include "solver/world.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <istream>
#include <ostream>
#include <stdexcept>

#include "solver/force_sink.hpp"
#include "solver/gather.hpp"
#include "solver/rows_avx2.hpp"
#include "solver/tangent_plane.hpp"

namespace conedem {

static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 must be three packed doubles");

namespace {

inline double series(double a, double b) { return (a > 0.0 && b > 0.0) ? a * b / (a + b) : 0.0; }

inline double sgn(double x) { return (x > 0.0) - (x < 0.0); }

inline uint64_t pair_key(int32_t i, int32_t j) {
  return (static_cast<uint64_t>(static_cast<uint32_t>(i)) << 32) | static_cast<uint32_t>(j);
}

#ifndef CONEDEM_PAIR_LAW_CLONES
#define CONEDEM_PAIR_LAW_CLONES __attribute__((noinline, target_clones("default", "avx2", "avx512f")))
#endif

// pair_law's Coulomb pass. Always inlined (as turn_pass): an outlined function would be compiled
// for the baseline target, not for the clone of pair_law that calls it.
template <bool kShearDash, bool kMaySlip>
__attribute__((always_inline)) inline void coulomb_pass(PairBatch& b, int m) {
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const LaneContactForce c = lane_coulomb_contact<kShearDash, kMaySlip>(
        {b.sx[q], b.sy[q], b.sz[q]}, {b.dx[q], b.dy[q], b.dz[q]}, b.fn[q], b.mu[q], {b.vtx[q], b.vty[q], b.vtz[q]},
        kShearDash ? b.cs[q] : 0.0);
    b.sx[q] = c.shear.x;
    b.sy[q] = c.shear.y;
    b.sz[q] = c.shear.z;
    b.fx[q] = c.force.x;
    b.fy[q] = c.force.y;
    b.fz[q] = c.force.z;
  }
}

// pair_law's shear-turn pass; kCheck: returns whether any pair then slips (else 1, as if one did).
// The turn in three loops: the projection, the rescale factors alone (a division and a square root
// per pair, one long chain each: in a loop of their own many pairs' chains are in flight), then
// the choice and the spring's increment. The operations of lane_turned_in_tangent_plane (dense
// 1.010-1.019 x over one loop; settle and penetrate within their A/A; docs/benchmarks.md, "The
// turn's rescale in a loop of its own").
template <bool kCheck>
__attribute__((always_inline)) inline int turn_pass(PairBatch& b, int m, double dt) {
  LaneTurns<PairBatch::kSize> turns;
  turns.project(b.sx, b.sy, b.sz, b.dx, b.dy, b.dz, b.twist, m);
  int slips = 0;
#pragma omp simd reduction(| : slips)
  for (int q = 0; q < m; ++q) {
    const Lane3 g = turns.chosen({b.sx[q], b.sy[q], b.sz[q]}, q);
    const double ksdt = b.ks[q] * dt;
    const Lane3 s{g.x - ksdt * b.vtx[q], g.y - ksdt * b.vty[q], g.z - ksdt * b.vtz[q]};
    b.sx[q] = s.x;
    b.sy[q] = s.y;
    b.sz[q] = s.z;
    if constexpr (kCheck) slips |= lane_slips(s, b.fn[q], b.mu[q]);
  }
  return kCheck ? slips : 1;
}

// The linear contact law on a batch of touching pairs, structure of arrays: the loops have no
// gathers, no scatters and no branches (both sides of every condition are computed and one is
// selected), so they vectorise; the law is cut into several short loops so that many pairs' long
// divide and square-root chains are in flight at once. Every lane performs the same IEEE
// operations in the same order as the scalar law (Eigen's squaredNorm, dot and cross orders), so
// the results are bit for bit those of one pair at a time.
template <bool kNormalDash, bool kShearDash>
CONEDEM_PAIR_LAW_CLONES void pair_law(PairBatch& b, int m, double dt) {
  // Geometry: unit normal (into dx, dy, dz) and overlap. One reciprocal and three products, not
  // three divisions: the law waits on its divider (on AVX2 dense and settle 1.02 x, the profiles
  // within their seed-to-seed spread; docs/benchmarks.md, "One division for the unit normal").
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double dx = b.dx[q], dy = b.dy[q], dz = b.dz[q];
    const double dist = std::sqrt((dx * dx + dy * dy) + dz * dz);
    const double inv_dist = 1.0 / dist;
    b.dx[q] = dx * inv_dist;
    b.dy[q] = dy * inv_dist;
    b.dz[q] = dz * inv_dist;
    b.ov[q] = (b.ri[q] + b.rj[q]) - dist;
  }
  // Relative velocity at the contact point (the middle of the overlap: a rigid motion of the pair
  // gives zero there), normal force, and the pair's twist over the step.
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double nx = b.dx[q], ny = b.dy[q], nz = b.dz[q];
    const double overlap = b.ov[q];
    const double si = b.ri[q] - 0.5 * overlap, sj = b.rj[q] - 0.5 * overlap;
    const double wix = b.wix[q], wiy = b.wiy[q], wiz = b.wiz[q];
    const double wjx = b.wjx[q], wjy = b.wjy[q], wjz = b.wjz[q];
    const Lane3 vr = lane_contact_velocity({b.dvx[q], b.dvy[q], b.dvz[q]}, {nx, ny, nz}, si, {wix, wiy, wiz}, sj,
                                           {wjx, wjy, wjz});
    const double vn = lane_dot(vr, {nx, ny, nz});
    const Lane3 vt = lane_less_along(vr, {nx, ny, nz}, vn);
    b.vtx[q] = vt.x;
    b.vty[q] = vt.y;
    b.vtz[q] = vt.z;
    // Normal part: linear spring (never tensile) + optional dashpot.
    double fn = b.kn[q] * overlap;
    if constexpr (kNormalDash) fn -= b.cn[q] * vn;
    b.fn[q] = fn;
    b.twist[q] = 0.5 * lane_dot({wix + wjx, wiy + wjy, wiz + wjz}, {nx, ny, nz}) * dt;
  }
  // The stored shear force turned with the contact plane (rotate_in_tangent_plane) and
  // incremented by the tangential spring. Loops of their own: its division and square root are
  // one long chain per pair, and in short loops the processor keeps more pairs' chains in flight
  // (on AVX2 dense 1.014-1.020 x, settle 1.016-1.021 x; docs/benchmarks.md, "Whole-row loads";
  // turn_pass has the rescale factors in a loop apart).
  // Coulomb slip and the contact force then. Where no pair of the batch slips (most batches of a
  // packing at rest: 96 % on dense) the cap's square root and division are left out, with the
  // same result. Whether one slips is checked in the turn's loop, where nearly every batch slips
  // (settle: 99 %) only now and then: after each batch found slipping the next check waits
  // twice as many batches as the last wait (1, 3, 7, ... up to 63), and a batch found without
  // slip ends the waits. docs/benchmarks.md, "The touch test four at a time".
  int slips = 1;
  if (b.slip_check_in > 0) {
    --b.slip_check_in;
    turn_pass<false>(b, m, dt);
  } else {
    slips = turn_pass<true>(b, m, dt);
    b.slip_check_gap = slips ? std::min(2 * b.slip_check_gap + 1, 63) : 0;
    b.slip_check_in = b.slip_check_gap;
  }
  if (slips) coulomb_pass<kShearDash, true>(b, m);
  else coulomb_pass<kShearDash, false>(b, m);
  // Torques: arm_i x f on i (subtracted), arm_j x f on j; with arm_i = s_i n and arm_j = -s_j n,
  // s_i (n x f) and -s_j (n x f) (one cross product; see lane_contact_velocity).
#pragma omp simd
  for (int q = 0; q < m; ++q) {
    const double overlap = b.ov[q];
    const double si = b.ri[q] - 0.5 * overlap, sj = b.rj[q] - 0.5 * overlap;
    const Lane3 c = lane_cross({b.dx[q], b.dy[q], b.dz[q]}, {b.fx[q], b.fy[q], b.fz[q]});
    b.tix[q] = si * c.x;
    b.tiy[q] = si * c.y;
    b.tiz[q] = si * c.z;
    b.tjx[q] = -sj * c.x;
    b.tjy[q] = -sj * c.y;
    b.tjz[q] = -sj * c.z;
  }
}


// The contact batch's loads onto the particles, no rolling or suction part, with AVX2: the
// lanes' force and torques transposed into rows four at a time, then per lane two loads and two
// stores per Vec3 instead of three of each. Every addition is the scalar loop's, per component
// and in lane order (bit for bit); the fourth element of a row is never stored. Particle i's
// force and torque stay in registers over its run of pairs, as in the scalar loop. (Reading and
// writing i's per pair instead, branch-free, was the better match for the scalar compaction;
// after the vector compaction the runs are faster with both touch tests: settle 1.006-1.016 x,
// dense 1.047-1.057 x, penetrate 1.018 x. docs/benchmarks.md, "The touch test four at a time".)
struct ScatterRun {
  int32_t i;
  __m256d f, t;  // particle i's force and torque, kept over its run of pairs
};

CONEDEM_AVX2 void scatter_lane(const PairBatch& pb, int q, __m256d f, __m256d t_i, __m256d t_j, Vec3* force,
                               Vec3* torque, Vec3* shear, const ForceSink& sink, ScatterRun& run) {
  const int32_t i = pb.first[q], j = pb.second[q];
  double* const sh = shear[pb.pair[q]].data();
  sh[0] = pb.sx[q], sh[1] = pb.sy[q], sh[2] = pb.sz[q];
  // The partition's last particle (end - 1) is read and written by three-double widths: its next
  // row belongs to the next partition, which another thread may be writing.
  const int32_t last_owned = sink.end - 1;
  if (i != run.i) {
    store3(force[run.i].data(), run.f);
    store3(torque[run.i].data(), run.t);
    run.i = i;
    // Whole rows (the fourth element is never stored; settle 1.007-1.012 x, dense 1.004-1.006 x).
    const bool whole = i < last_owned;
    run.f = whole ? _mm256_loadu_pd(force[i].data()) : load3(force[i].data());
    run.t = whole ? _mm256_loadu_pd(torque[i].data()) : load3(torque[i].data());
  }
  run.f = _mm256_sub_pd(run.f, f);
  run.t = _mm256_sub_pd(run.t, t_i);
  // j's force and torque by whole rows: one 32-byte load and store each instead of three and three;
  // the fourth double, the next row's first, is written back unchanged (rows4's -0.0). The spill's
  // slots are padded by one double. (Dense 1.020-1.027 x, settle 1.028-1.033 x. The same in the
  // bond loads lost, 0.98 x: there the rows were last stored by three-double widths, and a
  // whole-row load is not forwarded from those stores; docs/benchmarks.md, "Whole-row adds in the
  // contact scatter".) Loads before stores: force and torque alias below 4 KiB, see ForceSink::add.
  double *fj, *tj;
  sink.slots(j, fj, tj);
  if (j != last_owned) {
    const __m256d f0 = _mm256_loadu_pd(fj), t0 = _mm256_loadu_pd(tj);
    _mm256_storeu_pd(fj, _mm256_add_pd(f0, f));
    _mm256_storeu_pd(tj, _mm256_add_pd(t0, t_j));
  } else {
    const __m256d f0 = load3(fj), t0 = load3(tj);
    store3(fj, _mm256_add_pd(f0, f));
    store3(tj, _mm256_add_pd(t0, t_j));
  }
}

__attribute__((target("avx2"))) void scatter_pairs_avx2(const PairBatch& pb, int nq, Vec3* force, Vec3* torque,
                                                        Vec3* shear, const ForceSink& sink) {
  ScatterRun run{pb.first[0], load3(force[pb.first[0]].data()), load3(torque[pb.first[0]].data())};
  int q = 0;
  for (; q + 4 <= nq; q += 4) {
    __m256d f[4], a[4], b[4];
    rows4(pb.fx + q, pb.fy + q, pb.fz + q, f);
    rows4(pb.tix + q, pb.tiy + q, pb.tiz + q, a);
    rows4(pb.tjx + q, pb.tjy + q, pb.tjz + q, b);
    // Unrolled: with the lane's two forms GCC would otherwise keep the rows on the stack and loop
    // over them (more instructions than with three-double adds).
#pragma GCC unroll 4
    for (int c = 0; c < 4; ++c) scatter_lane(pb, q + c, f[c], a[c], b[c], force, torque, shear, sink, run);
  }
  for (; q < nq; ++q)
    scatter_lane(pb, q, _mm256_set_pd(-0.0, pb.fz[q], pb.fy[q], pb.fx[q]),
                 _mm256_set_pd(-0.0, pb.tiz[q], pb.tiy[q], pb.tix[q]),
                 _mm256_set_pd(-0.0, pb.tjz[q], pb.tjy[q], pb.tjx[q]), force, torque, shear, sink, run);
  store3(force[run.i].data(), run.f);
  store3(torque[run.i].data(), run.t);
}

// The touch test's compaction, four candidates at a time (AVX2). Per lane the arithmetic of the
// scalar test (the squared distance summed x, y, then z; no contraction), so every form finds the
// same pairs touching. The touching lanes of a group are packed to the front by one permutation
// per array and stored whole, four lanes at a time, into the batch and its slack (the pairs past
// a full batch open the next one, in list order: the law is per pair and the scatter keeps list
// order, so batch boundaries change no result). Like the branch form it writes the pairs'
// particles and radii, so the batch does not reload them.
struct CompressTables {
  alignas(32) int32_t doubles[16][8];  // per mask of touching lanes: _mm256_permutevar8x32_ps indices
  alignas(16) int32_t words[16][4];    // the same for four 32-bit lanes (_mm_permutevar_ps)
  uint32_t flag_bytes[16];             // the four contact flags (bytes 0 or 1) of those lanes
};
constexpr CompressTables make_compress_tables() {
  CompressTables t{};
  for (int mask = 0; mask < 16; ++mask) {
    int s = 0;
    for (int lane = 0; lane < 4; ++lane)
      if ((mask >> lane) & 1) {
        t.doubles[mask][2 * s] = 2 * lane;
        t.doubles[mask][2 * s + 1] = 2 * lane + 1;
        t.words[mask][s] = lane;
        ++s;
      }
    for (int lane = 0; lane < 4; ++lane) t.flag_bytes[mask] |= static_cast<uint32_t>((mask >> lane) & 1) << (8 * lane);
    for (int rest = s; rest < 4; ++rest) {  // lanes past the touching ones: stored, then overwritten
      t.doubles[mask][2 * rest] = 2 * rest;
      t.doubles[mask][2 * rest + 1] = 2 * rest + 1;
      t.words[mask][rest] = rest;
    }
  }
  return t;
}
constexpr CompressTables kCompress = make_compress_tables();

// The candidates of particles i0 .. i1 - 1: pairs first[i] .. first[i + 1] - 1 of the list,
// or kRouted, positions in the list of pairs without a bond, whose pair indices are
// free_k[e]. Returns the batch's pending pairs; top_p and top_k receive the batch's largest
// particle and pair indices (over all its candidates: bounds for the gathers' row loads) before
// each flush and at the end. kWide: whole-row loads of the positions (no candidate's particle is
// the array's last).
// Unrouted, the loop runs per particle i, whose position and radius stay in registers (settle
// 1.014-1.028 x, dense 1.008-1.017 x over one loop over all candidates); routed, over all the
// candidates at once (penetrate 1.009-1.012 x over per particle: few pairs per particle have no
// bond, so per particle most lanes would be empty).
template <bool kWide, bool kRouted, class Flush>
__attribute__((target("avx2,popcnt"))) int touch_compact_avx2(const int32_t i0, const int32_t i1, const int32_t* first,
                                                       const int32_t* free_k,
                                                       const int32_t* ci, const int32_t* cj, const double* pos,
                                                       const double* radius, uint8_t* flag, Vec3* shear,
                                                       PairBatch& pb, int32_t& top_p, int32_t& top_k,
                                                       Flush&& flush) {
  const __m128i lane_offsets = _mm_setr_epi32(0, 1, 2, 3);
  __m128i top_j = _mm_setzero_si128(), top_kv = _mm_setzero_si128();
  auto largest = [](__m128i v) CONEDEM_AVX2_LAMBDA {
    v = _mm_max_epi32(v, _mm_shuffle_epi32(v, 0x4e));
    v = _mm_max_epi32(v, _mm_shuffle_epi32(v, 0xb1));
    return _mm_cvtsi128_si32(v);
  };
  auto radii = [&](const int32_t* idx) CONEDEM_AVX2_LAMBDA {
    // Scalar loads: the processor's gather instruction is slower here (Zen 2: 0.96 x).
    return _mm256_set_pd(radius[idx[3]], radius[idx[2]], radius[idx[1]], radius[idx[0]]);
  };
  int m = 0;
  // One group of candidates: lanes 0 .. lanes - 1 (the others repeat a candidate of the group and
  // count as not touching); kk: their pair indices where gathered, else the pairs e .. e + 3.
  auto group = [&](const int32_t e, const int lanes, const bool gathered, const int32_t* kk, const int32_t* pj,
                   const __m128i kv, const __m128i iv, const __m256d xi, const __m256d yi, const __m256d zi,
                   const __m256d ri) CONEDEM_AVX2_LAMBDA {
    __m256d xj, yj, zj;
    columns4<kWide>(pos, pj, xj, yj, zj);
    const __m256d rj = radii(pj);
    const __m256d rsum = _mm256_add_pd(ri, rj);
    const __m256d dx = _mm256_sub_pd(xj, xi), dy = _mm256_sub_pd(yj, yi), dz = _mm256_sub_pd(zj, zi);
    const __m256d d2 =
        _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)), _mm256_mul_pd(dz, dz));
    const int lane_mask = (1 << lanes) - 1;
    const int touching = _mm256_movemask_pd(_mm256_cmp_pd(d2, _mm256_mul_pd(rsum, rsum), _CMP_LT_OQ)) & lane_mask;
    // Which pairs touched before (flag bytes 0 or 1): compared at once with the bytes the
    // touching lanes would give (dense 1.007 x over a mask of the flags and its comparison).
    uint32_t bytes = 0;
    if (!gathered) {
      std::memcpy(&bytes, flag + e, sizeof bytes);
      if (lanes < 4) bytes &= (1u << (8 * lanes)) - 1;
    } else {
      for (int l = 0; l < lanes; ++l) bytes |= static_cast<uint32_t>(flag[kk[l]] != 0) << (8 * l);
    }
    // Pairs that came into touch or separated (rare): a separated pair loses its history.
    if (bytes != kCompress.flag_bytes[touching]) {
      int flagged = 0;
      for (int l = 0; l < 4; ++l) flagged |= ((bytes >> (8 * l)) & 1) << l;
      for (int changed = flagged ^ touching; changed != 0; changed &= changed - 1) {
        const int l = __builtin_ctz(changed);
        const int32_t k = gathered ? kk[l] : e + l;
        if ((touching >> l) & 1) {
          flag[k] = 1;
        } else {
          flag[k] = 0;
          shear[k].setZero();
        }
      }
    }
    const __m256i perm = _mm256_load_si256(reinterpret_cast<const __m256i*>(kCompress.doubles[touching]));
    const __m128i wperm = _mm_load_si128(reinterpret_cast<const __m128i*>(kCompress.words[touching]));
    auto packed = [&](__m256d v) CONEDEM_AVX2_LAMBDA {
      return _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(v), perm));
    };
    auto packed4 = [&](__m128i v) CONEDEM_AVX2_LAMBDA {
      return _mm_castps_si128(_mm_permutevar_ps(_mm_castsi128_ps(v), wperm));
    };
    const __m128i jv = _mm_loadu_si128(reinterpret_cast<const __m128i*>(pj));
    _mm256_storeu_pd(pb.dx + m, packed(dx));
    _mm256_storeu_pd(pb.dy + m, packed(dy));
    _mm256_storeu_pd(pb.dz + m, packed(dz));
    if constexpr (kRouted) _mm256_storeu_pd(pb.ri + m, packed(ri));
    else _mm256_storeu_pd(pb.ri + m, ri);  // one particle i: the same in every lane
    _mm256_storeu_pd(pb.rj + m, packed(rj));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(pb.pair + m), packed4(kv));
    if constexpr (kRouted) _mm_storeu_si128(reinterpret_cast<__m128i*>(pb.first + m), packed4(iv));
    else _mm_storeu_si128(reinterpret_cast<__m128i*>(pb.first + m), iv);
    _mm_storeu_si128(reinterpret_cast<__m128i*>(pb.second + m), packed4(jv));
    top_j = _mm_max_epi32(top_j, jv);  // every j > i
    top_kv = _mm_max_epi32(top_kv, kv);
    m += __builtin_popcount(touching);
    if (m >= PairBatch::kSize) {
      // Full batches of 64, as the other forms (61-64 pairs per batch instead: settle 0.98-0.99 x,
      // dense 0.98 x); the group's pairs past the batch move to the front of the next one, and
      // their particles stay in its bounds.
      top_p = largest(top_j);
      top_k = largest(top_kv);
      flush(PairBatch::kSize);
      m -= PairBatch::kSize;
      for (int q = 0; q < m; ++q) {
        const int from = PairBatch::kSize + q;
        pb.dx[q] = pb.dx[from], pb.dy[q] = pb.dy[from], pb.dz[q] = pb.dz[from];
        pb.ri[q] = pb.ri[from], pb.rj[q] = pb.rj[from];
        pb.pair[q] = pb.pair[from], pb.first[q] = pb.first[from], pb.second[q] = pb.second[from];
      }
      if (m == 0) top_j = top_kv = _mm_setzero_si128();
    }
  };
  alignas(16) int32_t kk[4], ii[4], jj[4];
  if constexpr (kRouted) {
    for (int32_t e = first[i0], e_end = first[i1]; e < e_end; e += 4) {
      const int lanes = std::min(4, e_end - e);
      for (int l = 0; l < 4; ++l) {
        const int32_t k = free_k[e + (l < lanes ? l : 0)];
        kk[l] = k;
        ii[l] = ci[k];
        jj[l] = cj[k];
      }
      __m256d xi, yi, zi;
      columns4<kWide>(pos, ii, xi, yi, zi);
      group(e, lanes, true, kk, jj, _mm_load_si128(reinterpret_cast<const __m128i*>(kk)),
            _mm_load_si128(reinterpret_cast<const __m128i*>(ii)), xi, yi, zi, radii(ii));
    }
  } else {
    const int32_t e_block_end = first[i1];
    for (int32_t i = i0; i < i1; ++i) {
      const int32_t e1 = first[i + 1];
      int32_t e = first[i];
      if (e == e1) continue;
      const double* const xyz = pos + 3 * static_cast<size_t>(i);
      const __m256d xi = _mm256_broadcast_sd(xyz), yi = _mm256_broadcast_sd(xyz + 1);
      const __m256d zi = _mm256_broadcast_sd(xyz + 2), ri = _mm256_broadcast_sd(radius + i);
      const __m128i iv = _mm_set1_epi32(i);
      for (; e < e1; e += 4) {
        const int lanes = std::min(4, e1 - e);
        // A short group reads the next particles' candidates as its missing lanes where they
        // are the block's (so within kWide's bound and the list); past the block's last
        // candidate the missing lanes repeat the group's first pair.
        if (e + 4 > e_block_end) {
          for (int l = 0; l < 4; ++l) {
            kk[l] = e + (l < lanes ? l : 0);
            jj[l] = cj[kk[l]];
          }
          group(e, lanes, true, kk, jj, _mm_load_si128(reinterpret_cast<const __m128i*>(kk)), iv, xi, yi, zi, ri);
        } else {
          group(e, lanes, false, nullptr, cj + e, _mm_add_epi32(_mm_set1_epi32(e), lane_offsets), iv, xi, yi, zi, ri);
        }
      }
    }
  }
  top_p = largest(top_j);
  top_k = largest(top_kv);
  return m;
}

// The row forms of the sweep and the integration (solver/rows_avx2.hpp), where the processor has AVX2.
const bool kAvx2 = cpu_has_avx2();

}  // namespace

int World::add_particle(const Vec3& x, double radius, double density, uint16_t material) {
  // A new identity is one past the largest: rescanning the ids for every particle made adding N
  // particles O(N^2), so the next id is kept while the store only grew through this function.
  if (p.id.size() != id_scan_size_)
    next_id_ = p.id.empty() ? 0 : *std::max_element(p.id.begin(), p.id.end()) + 1;
  const int64_t identity = next_id_++;
  const int k = p.add(x, radius, density, material, identity);
  id_scan_size_ = p.id.size();
  motion.push_back(kDynamic);
  invalidate();
  return k;
}

int World::add_material(const Material& m) {
  materials.push_back(m);
  invalidate();
  return static_cast<int>(materials.size() - 1);
}

int World::add_wall(const Wall& w) {
  walls.push_back(w);
  invalidate();
  return static_cast<int>(walls.size() - 1);
}

void World::invalidate() {
  need_rebuild_ = true;
  need_plan_ = true;
  pair_props_.clear();
}

void World::refresh_props() {
  need_plan_ = true;  // the batches may hold the pair properties
  n_materials_ = materials.size();
  pair_props_.assign(n_materials_ * n_materials_, PairProps{});
  for (size_t a = 0; a < n_materials_; ++a)
    for (size_t b = 0; b < n_materials_; ++b) {
      PairProps& pp = pair_props_[a * n_materials_ + b];
      pp.kn = series(materials[a].kn_n_m, materials[b].kn_n_m);
      pp.ks = series(materials[a].ks_n_m, materials[b].ks_n_m);
      pp.mu = materials[a].own_friction   ? materials[a].friction
              : materials[b].own_friction ? materials[b].friction
                                          : std::min(materials[a].friction, materials[b].friction);
      pp.mu_roll = std::min(materials[a].rolling_friction, materials[b].rolling_friction);
      pp.adhesion_pa = std::max(materials[a].adhesion_pa, materials[b].adhesion_pa);
      pp.suction_pa = std::min(materials[a].suction_pa, materials[b].suction_pa);
    }
  extras_ = false;
  for (const PairProps& pp : pair_props_) extras_ = extras_ || pp.mu_roll > 0.0 || pp.suction_pa > 0.0;
}

void World::check_cancel() const {
  if (cancel && cancel->load(std::memory_order_relaxed)) throw Cancelled();
}

void World::rebuild_neighbors() {
  if (pair_props_.empty() || n_materials_ != materials.size()) refresh_props();
  // Pairs: build the new sorted list, then carry history from the old one (both sorted by (i, j)).
  grid_.build_pairs(p.pos, p.radius, params.skin_m, new_i_, new_j_, team_.get(params.threads));
  const size_t n_new = new_i_.size(), n_old = contacts.size();
  new_shear_.resize(n_new);
  size_t a = 0;
  for (size_t b = 0; b < n_new; ++b) {
    const uint64_t key = pair_key(new_i_[b], new_j_[b]);
    while (a < n_old && pair_key(contacts.i[a], contacts.j[a]) < key) ++a;
    new_shear_[b] = (a < n_old && pair_key(contacts.i[a], contacts.j[a]) == key) ? contacts.shear[a] : Vec3::Zero();
  }
  contacts.i.swap(new_i_);
  contacts.j.swap(new_j_);
  contacts.shear.swap(new_shear_);
  // Both sets of list buffers (the current one and the one the next rebuild writes into) get
  // room to grow and are written once here, so that rebuilds in the step loop neither allocate
  // nor take the first-touch page faults of fresh memory (some 7 ms for the 140 000 pairs of a
  // 25k-particle bed on this virtual machine, more than a step). A list that outgrows its room
  // by an eighth is given a quarter more.
  const size_t nc = contacts.size(), need = nc + nc / 8 + 64, room = nc + nc / 4 + 64;
  auto grow = [&](auto& v) {
    if (v.capacity() < need) v.reserve(room);
  };
  grow(contacts.i), grow(contacts.j), grow(contacts.shear);
  grow(new_i_), grow(new_j_), grow(new_shear_);
  if (new_i_.size() < nc) {
    new_i_.resize(nc);
    new_j_.resize(nc);
    new_shear_.resize(nc, Vec3::Zero());  // (Eigen's default constructor writes nothing)
  }
  ref_pos_.assign(p.pos.begin(), p.pos.end());
  max_disp2_ = 0.0;
  rebuild_wall_candidates();
  need_rebuild_ = false;
  bounds_valid_ = false;
  need_plan_ = true;
  ++n_rebuilds_;
}

void World::rebuild_wall_candidates() {
  // Candidates in (particle, wall) order, built in particle chunks (in parallel) and
  // concatenated in chunk order: the same list for any thread count.
  const size_t n = p.size();
  const int chunks = std::max(1, std::min<int>(params.threads, static_cast<int>(n / 2000) + 1));
  if (static_cast<int>(wall_parts_.size()) < chunks) wall_parts_.resize(chunks);
  auto work = [&](int c) {
    std::vector<int32_t>& out = wall_parts_[c];
    out.clear();
    const size_t begin = n * c / chunks, end = n * (c + 1) / chunks;
    for (size_t i = begin; i < end; ++i)
      for (size_t w = 0; w < walls.size(); ++w) {
        if (!walls[w].active) continue;
        double gap;
        Vec3 nrm, cp;
        if (wall_geometry(walls[w], p.pos[i], gap, nrm, cp) && gap - p.radius[i] < params.skin_m) {
          out.push_back(static_cast<int32_t>(i));
          out.push_back(static_cast<int32_t>(w));
        }
      }
  };
  if (chunks == 1) work(0);
  else team_.get(params.threads)->for_chunks(chunks, work);
  new_particle_.clear();
  new_wall_.clear();
  for (int c = 0; c < chunks; ++c)
    for (size_t q = 0; q < wall_parts_[c].size(); q += 2) {
      new_particle_.push_back(wall_parts_[c][q]);
      new_wall_.push_back(wall_parts_[c][q + 1]);
    }
  const size_t n_new = new_particle_.size(), n_old = wall_contacts.size();
  new_wall_shear_.resize(n_new);
  size_t a = 0;
  for (size_t b = 0; b < n_new; ++b) {
    const uint64_t key = pair_key(new_particle_[b], new_wall_[b]);
    while (a < n_old && pair_key(wall_contacts.particle[a], wall_contacts.wall[a]) < key) ++a;
    new_wall_shear_[b] = (a < n_old && pair_key(wall_contacts.particle[a], wall_contacts.wall[a]) == key)
                        ? wall_contacts.shear[a]
                        : Vec3::Zero();
  }
  wall_contacts.particle.swap(new_particle_);
  wall_contacts.wall.swap(new_wall_);
  wall_contacts.shear.swap(new_wall_shear_);
  wall_ref_origin_.resize(walls.size());
  wall_ref_radius_.resize(walls.size());
  for (size_t w = 0; w < walls.size(); ++w) {
    wall_ref_origin_[w] = walls[w].origin;
    wall_ref_radius_[w] = walls[w].radius;
  }
  need_plan_ = true;
}

// ---------------------------------------------------------------- partitions of the sweep

void World::plan_lists() {
  const int32_t n = static_cast<int32_t>(p.size());
  const size_t nc = contacts.size(), nb = bonds.size();
  // CSR of the pair list by i; the flags say which stored shear forces may be non-zero.
  c_first_.assign(static_cast<size_t>(n) + 1, 0);
  for (size_t k = 0; k < nc; ++k) ++c_first_[contacts.i[k] + 1];
  for (int32_t i = 0; i < n; ++i) c_first_[i + 1] += c_first_[i];
  c_flag_.resize(nc);
  for (size_t k = 0; k < nc; ++k) c_flag_[k] = !contacts.shear[k].isZero(0.0);
  // Bonds by their first particle, kept in that order (stable), so that the sweep runs each
  // block's bonds as one run of the list and the law reads their stored forces in place.
  bonds.sort_by_first();
  bb_first_.assign(static_cast<size_t>(n) + 1, 0);
  for (size_t k = 0; k < nb; ++k) ++bb_first_[bonds.i[k] + 1];
  for (int32_t i = 0; i < n; ++i) bb_first_[i + 1] += bb_first_[i];
  planned_bonds_ = nb;
  // Fused bonded contacts: each bond's pair found among i's candidates (a short run), one bond
  // per pair; the touch test then skips those pairs.
  planned_fuse_ = fuse_bonded_contacts;
  routed_ = false;
  bond_cidx_.assign(nb, 0);
  bond_chas_.assign(nb, 0.0);
  if (fuse_bonded_contacts && !extras_ && nb > 0) {
    routed_pair_.assign(nc, 0);
    for (size_t b = 0; b < nb; ++b) {
      const int32_t a = bonds.i[b], c = bonds.j[b];
      if (a >= c) continue;
      for (int32_t k = c_first_[a]; k < c_first_[a + 1]; ++k)
        if (contacts.j[k] == c) {
          if (!routed_pair_[k]) {
            routed_pair_[k] = 1;
            bond_cidx_[b] = k;
            bond_chas_[b] = 1.0;
            routed_ = true;
          }
          break;
        }
    }
  }
  if (routed_) {
    free_first_.assign(static_cast<size_t>(n) + 1, 0);
    free_k_.clear();
    free_k_.reserve(nc);
    for (int32_t i = 0; i < n; ++i) {
      for (int32_t k = c_first_[i]; k < c_first_[i + 1]; ++k)
        if (!routed_pair_[k]) free_k_.push_back(k);
      free_first_[i + 1] = static_cast<int32_t>(free_k_.size());
    }
  }
}

void World::plan(bool structure) {
  const int32_t n = static_cast<int32_t>(p.size());
  const int T = partition_count();
  // The lists by particle change with the lists only; a re-balance between two rebuilds
  // recomputes the partitions alone.
  if (structure) plan_lists();

  bool bounds_ok = bounds_valid_ && part_bounds_.size() == static_cast<size_t>(T) + 1 && part_bounds_[0] == 0 &&
                   part_bounds_.back() == n;
  for (int t = 0; bounds_ok && t < T; ++t) bounds_ok = part_bounds_[t] <= part_bounds_[t + 1];
  if (!bounds_ok) {
    // Balance the estimated work: per particle the integration, per candidate pair the distance
    // test, per touching pair the contact law, per bond and wall contact their laws (relative
    // costs fitted to timings of 64-particle blocks on the benchmark problems, docs/benchmarks.md;
    // a block at a wall costs more than its wall law, and its wall contacts carry that). Depends
    // on the state only, so that a run repeats bit for bit for its thread count.
    part_bounds_.assign(static_cast<size_t>(T) + 1, n);
    part_bounds_[0] = 0;
    if (T > 1) {
      weight_.assign(n, 3.0);
      // Each particle's weight alone (so any split of this loop gives the same weights): it runs
      // every kRebalanceSteps, and on one thread it would cost about a step.
      auto weigh = [&](int32_t i0, int32_t i1) {
        for (int32_t i = i0; i < i1; ++i) {
          const Vec3 xi = p.pos[i];
          const double ri = p.radius[i];
          double w = 0.0;
          for (int32_t k = c_first_[i]; k < c_first_[i + 1]; ++k) {
            const int32_t j = contacts.j[k];
            const double rs = ri + p.radius[j];
            w += (p.pos[j] - xi).squaredNorm() < rs * rs ? 5.0 : 1.0;
          }
          // A bond's lane runs in the partition of its first particle (bond_block), loads onto
          // the second included: the whole bond weighs there. (7 on each end had the same mean,
          // but put half of the bonds across a boundary on the wrong side: on the bonded model
          // the first of two partitions then took 3-14 % longer than the second.)
          weight_[i] += w + 14.0 * (bb_first_[i + 1] - bb_first_[i]);
        }
      };
      ThreadTeam* const team = static_cast<size_t>(n) >= kParallelMin ? team_.get(params.threads) : nullptr;
      if (team) {
        const int m = team->size();
        team->for_chunks(m, [&](int c) { weigh(int64_t{n} * c / m, int64_t{n} * (c + 1) / m); });
      } else {
        weigh(0, n);
      }
      for (size_t k = 0; k < wall_contacts.size(); ++k) weight_[wall_contacts.particle[k]] += 12.0;
      double total = 0.0;
      for (int32_t i = 0; i < n; ++i) total += weight_[i];
      double acc = 0.0;
      int t = 1;
      for (int32_t i = 0; i < n && t < T; ++i) {
        acc += weight_[i];
        while (t < T && acc >= total * t / T) part_bounds_[t++] = i + 1;
      }
      for (int s = 1; s <= T; ++s) part_bounds_[s] = std::max(part_bounds_[s], part_bounds_[s - 1]);
    }
    bounds_valid_ = true;
  }
  parts_.resize(T);
  scratch_.resize(T);
  uniform_material_ = n > 0 && std::all_of(p.material.begin(), p.material.end(),
                                           [&](uint16_t m) { return m == p.material[0]; });
  int32_t defer = -1;
  for (int t = 0; t < T; ++t) {
    PartitionPlan& pl = parts_[t];
    pl.begin = part_bounds_[t];
    pl.end = part_bounds_[t + 1];
    pl.hi = pl.end - 1;
    // Per block of the sweep, the largest particle index it writes to (its pairs' and bonds'
    // second particles): the sweep zeroes the owned forces up to it before the block runs.
    LineVector<int32_t>& block_hi = scratch_[t].block_hi;
    block_hi.clear();
    for (int32_t i0 = pl.begin; i0 < pl.end; i0 += kBlock) {
      const int32_t i1 = std::min(pl.end, i0 + kBlock);
      int32_t hi = i1 - 1;
      for (int32_t i = i0; i < i1; ++i) {
        if (c_first_[i + 1] > c_first_[i]) hi = std::max(hi, contacts.j[c_first_[i + 1] - 1]);
        for (int32_t q = bb_first_[i]; q < bb_first_[i + 1]; ++q) hi = std::max(hi, bonds.j[q]);
      }
      block_hi.push_back(hi);
      pl.hi = std::max(pl.hi, hi);
    }
    pl.defer_hi = std::min(defer, pl.end - 1);
    defer = std::max(defer, pl.hi);
    pl.spill_from = t;
    for (int s = 0; s < t; ++s)
      if (parts_[s].hi >= pl.begin) {
        pl.spill_from = s;
        break;
      }
    PartitionScratch& sc = scratch_[t];
    // One double past the last slot: the contact scatter adds whole 32-byte rows (scatter_lane).
    sc.spill.assign(6 * static_cast<size_t>(pl.hi - pl.end + 1) + 1, 0.0);
    if (uniform_material_) {
      // One material: its pair properties stay in the batch (the gather skips them).
      const PairProps& pp = pair_props_[p.material[0] * n_materials_ + p.material[0]];
      PairBatch& pb = sc.batch[0];
      std::fill(pb.kn, pb.kn + PairBatch::kSize, pp.kn);
      std::fill(pb.ks, pb.ks + PairBatch::kSize, pp.ks);
      std::fill(pb.mu, pb.mu + PairBatch::kSize, pp.mu);
      BondBatch& bb = sc.bond_batch[0];  // the bonded pairs' contacts (fused_bonded_contacts)
      std::fill(bb.ckn, bb.ckn + BondBatch::kSize, pp.kn);
      std::fill(bb.cks, bb.cks + BondBatch::kSize, pp.ks);
      std::fill(bb.cmu, bb.cmu + BondBatch::kSize, pp.mu);
    }
    sc.wall_force.resize(walls.size());
    sc.wall_normal.resize(walls.size());
    sc.wall_contacts.resize(walls.size());
  }
  plan_walls();
  need_plan_ = false;
}

void World::plan_walls() {
  const auto& wp = wall_contacts.particle;
  for (auto& pl : parts_) {
    pl.wall_begin = std::lower_bound(wp.begin(), wp.end(), pl.begin) - wp.begin();
    pl.wall_end = std::lower_bound(wp.begin(), wp.end(), pl.end) - wp.begin();
  }
  for (auto& sc : scratch_) {
    sc.wall_force.resize(walls.size());
    sc.wall_normal.resize(walls.size());
    sc.wall_contacts.resize(walls.size());
  }
}


template <bool kNormalDash, bool kShearDash>
void World::contact_props(const int32_t* first, const int32_t* second, const int n, double* kn, double* ks,
                          double* mu, double* cn, double* cs) const {
  const uint16_t* const material = p.material.data();
  if (!uniform_material_)
    for (int q = 0; q < n; ++q) {
      const PairProps& pp = pair_props_[material[first[q]] * n_materials_ + material[second[q]]];
      kn[q] = pp.kn;
      ks[q] = pp.ks;
      mu[q] = pp.mu;
    }
  if constexpr (kNormalDash || kShearDash) {
    if (constant_dashpots<kNormalDash, kShearDash>()) return;  // the batches hold them (sweep_partition)
    const double zeta_n = params.damping_normal_ratio, zeta_s = params.damping_shear_ratio;
    const double cn_pp = params.dashpot_normal_pp_n_s_m;
    const bool need_meff = kShearDash || !(cn_pp > 0.0);
    for (int q = 0; q < n; ++q) {
      const int32_t i = first[q], j = second[q];
      const double m_eff = need_meff ? 1.0 / (p.inv_mass[i] + p.inv_mass[j]) : 0.0;
      if constexpr (kNormalDash) cn[q] = cn_pp > 0.0 ? cn_pp : 2.0 * zeta_n * std::sqrt(m_eff * kn[q]);
      if constexpr (kShearDash) cs[q] = 2.0 * zeta_s * std::sqrt(m_eff * ks[q]);
    }
  }
}

template void World::contact_props<false, false>(const int32_t*, const int32_t*, int, double*, double*, double*,
                                                 double*, double*) const;
template void World::contact_props<false, true>(const int32_t*, const int32_t*, int, double*, double*, double*,
                                                double*, double*) const;
template void World::contact_props<true, false>(const int32_t*, const int32_t*, int, double*, double*, double*,
                                                double*, double*) const;
template void World::contact_props<true, true>(const int32_t*, const int32_t*, int, double*, double*, double*,
                                               double*, double*) const;

template <bool kNormalDash, bool kShearDash, bool kExtras>
void World::sweep_partition(int t) {
  const PartitionPlan& pl = parts_[t];
  PartitionScratch& sc = scratch_[t];
  std::fill(sc.spill.begin(), sc.spill.end(), 0.0);
  std::fill(sc.wall_force.begin(), sc.wall_force.end(), Vec3::Zero());
  std::fill(sc.wall_normal.begin(), sc.wall_normal.end(), 0.0);
  std::fill(sc.wall_contacts.begin(), sc.wall_contacts.end(), 0);
  sc.max_disp2 = 0.0;

  Vec3* const force = p.force.data();
  Vec3* const torque = p.torque.data();
  const Vec3* const pos = p.pos.data();
  const Vec3* const vel = p.vel.data();
  const Vec3* const angvel = p.angvel.data();
  const double* const radius = p.radius.data();
  const uint16_t* const material = p.material.data();
  const int32_t* const cj = contacts.j.data();
  const int32_t* const ci = contacts.i.data();
  Vec3* const shear = contacts.shear.data();
  const size_t n_particles = p.size(), n_pairs = contacts.shear.size();
  uint8_t* const flag = c_flag_.data();
  const ForceSink sink{force, torque, sc.spill.data(), pl.end};
  PairBatch& pb = sc.batch[0];
  if (constant_dashpots<kNormalDash, kShearDash>()) {
    std::fill(pb.cn, pb.cn + PairBatch::kSize, params.dashpot_normal_pp_n_s_m);
    std::fill(sc.bond_batch[0].ccn, sc.bond_batch[0].ccn + BondBatch::kSize, params.dashpot_normal_pp_n_s_m);
  }

  const double dt = dt_s;
  const double zeta_n = params.damping_normal_ratio, zeta_s = params.damping_shear_ratio;
  const double cn_pw = params.dashpot_normal_pw_n_s_m;

  int32_t zeroed = pl.begin;  // force and torque of owned particles below this are initialised
  size_t wp = pl.wall_begin;
  const int32_t* block_hi = sc.block_hi.data();
  for (int32_t i0 = pl.begin; i0 < pl.end;) {
    const int32_t i1 = std::min(pl.end, i0 + kBlock);
    // Forces of owned particles that this block writes to start from zero (the largest index it
    // writes to was found by plan()).
    const int32_t lim = *block_hi++;
    for (const int32_t z = std::min(lim, pl.end - 1); zeroed <= z; ++zeroed) {
      force[zeroed].setZero();
      torque[zeroed].setZero();
    }
    // The contact law on the touching pairs, in batches: gather, law, scatter in list order, so
    // every particle receives its forces in the same order as one pair at a time.
    // The largest particle and pair indices of the batch, for the gathers' row loads, where the
    // touch test has found them (the branch form and the vector compaction).
    int32_t tested_top_p = 0, tested_top_k = 0;
    auto contact_batch = [&](const int nq, const bool indices_written) {
      const int32_t* const bk = pb.pair;
      int32_t* const bi = pb.first;
      int32_t* const bj = pb.second;
      int32_t top_p = 0, top_k = 0;
      if (indices_written) {
        top_p = tested_top_p;
        top_k = tested_top_k;
        tested_top_p = tested_top_k = 0;
      } else {
        // The pair's particles and radii from its index: the scalar compaction writes only what
        // it computed (the centre offset) and the index, so it stores the particles and radii
        // for no candidate, while these loads run for the touching pairs only. (The vector
        // compaction stores them four lanes at a time, as cheaply as the offsets.)
        for (int q = 0; q < nq; ++q) {
          const int32_t k = bk[q], i = ci[k], j = cj[k];
          bi[q] = i;
          bj[q] = j;
          pb.ri[q] = radius[i];
          pb.rj[q] = radius[j];
          top_p = std::max(top_p, std::max(i, j));
          top_k = std::max(top_k, k);
        }
      }
      // Transposing gathers (solver/gather.hpp): the batch is bound by its memory operations.
      const RowLoads particle_rows = row_loads(top_p, n_particles), pair_rows = row_loads(top_k, n_pairs);
      // The law needs only the centres' relative velocity: one difference instead of two rows
      // (dense 1.01 x, settle 1.02 x; docs/benchmarks.md, "One division for the unit normal").
      gather_rows3_diff(vel->data(), bi, bj, nq, pb.dvx, pb.dvy, pb.dvz, particle_rows);
      gather_rows3(angvel->data(), bi, nq, pb.wix, pb.wiy, pb.wiz, particle_rows);
      gather_rows3(angvel->data(), bj, nq, pb.wjx, pb.wjy, pb.wjz, particle_rows);
      gather_rows3(shear->data(), bk, nq, pb.sx, pb.sy, pb.sz, pair_rows);
      contact_props<kNormalDash, kShearDash>(bi, bj, nq, pb.kn, pb.ks, pb.mu, pb.cn, pb.cs);
      pair_law<kNormalDash, kShearDash>(pb, nq, dt);
      if constexpr (!kExtras) {
        if (kAvx2) {
          scatter_pairs_avx2(pb, nq, force, torque, shear, sink);
          return;
        }
      }
      // The pairs of one particle i are consecutive: its force and torque stay in registers for
      // the run, with the same additions in the same order (bit for bit one pair at a time).
      // Scalars throughout, not Vec3 temporaries (see ForceSink::add: no stack round trips).
      int32_t run_i = bi[0];
      double fix = force[run_i].x(), fiy = force[run_i].y(), fiz = force[run_i].z();
      double tix = torque[run_i].x(), tiy = torque[run_i].y(), tiz = torque[run_i].z();
      for (int q = 0; q < nq; ++q) {
        const int32_t k = bk[q], i = bi[q], j = bj[q];
        if (i != run_i) {
          double* const f = force[run_i].data();
          double* const tq = torque[run_i].data();
          f[0] = fix, f[1] = fiy, f[2] = fiz;
          tq[0] = tix, tq[1] = tiy, tq[2] = tiz;
          run_i = i;
          fix = force[i].x(), fiy = force[i].y(), fiz = force[i].z();
          tix = torque[i].x(), tiy = torque[i].y(), tiz = torque[i].z();
        }
        double* const sh = shear[k].data();
        sh[0] = pb.sx[q], sh[1] = pb.sy[q], sh[2] = pb.sz[q];
        double fx = pb.fx[q], fy = pb.fy[q], fz = pb.fz[q];
        double ax = pb.tix[q], ay = pb.tiy[q], az = pb.tiz[q];  // torque on i, subtracted
        double bx = pb.tjx[q], by = pb.tjy[q], bz = pb.tjz[q];  // torque on j
        if constexpr (kExtras) {
          const PairProps& pp = pair_props_[material[i] * n_materials_ + material[j]];
          const Vec3 n(pb.dx[q], pb.dy[q], pb.dz[q]);
          const double r_eff = pb.ri[q] * pb.rj[q] / (pb.ri[q] + pb.rj[q]);
          // Rolling part (constant torque): mu_r R* |Fn| against the relative rolling
          // (w_i - w_j in the contact plane), capped at what stops that rolling in one step,
          // so the torque never reverses it (no chatter about zero).
          if (pp.mu_roll > 0.0) {
            Vec3 w = angvel[i] - angvel[j];
            w -= w.dot(n) * n;
            const double wn = w.norm();
            if (wn > 0.0) {
              const double inv_i = p.inv_inertia[i] + p.inv_inertia[j];
              const double cap = inv_i > 0.0 ? wn / (inv_i * dt) : 0.0;
              const Vec3 mr = (std::min(pp.mu_roll * r_eff * std::abs(pb.fn[q]), cap) / wn) * w;
              ax += mr.x(), ay += mr.y(), az += mr.z();  // torque[i] -= ti: -mr on i
              bx += mr.x(), by += mr.y(), bz += mr.z();  // +mr on j
            }
          }
          // Suction part: a pull s pi R*^2 between the touching pair (on j towards i).
          if (pp.suction_pa > 0.0) {
            const double pull = pp.suction_pa * M_PI * r_eff * r_eff;
            fx -= pull * n.x(), fy -= pull * n.y(), fz -= pull * n.z();
          }
        }
        fix -= fx, fiy -= fy, fiz -= fz;
        tix -= ax, tiy -= ay, tiz -= az;
        sink.add(j, fx, fy, fz, bx, by, bz);
      }
      double* const f = force[run_i].data();
      double* const tq = torque[run_i].data();
      f[0] = fix, f[1] = fiy, f[2] = fiz;
      tq[0] = tix, tq[1] = tiy, tq[2] = tiz;
    };
    // Which candidate pairs touch, straight into the batch, whose centre offsets the test has
    // just computed; a separated pair loses its history. Two forms with the same outcome
    // (WorldParams::touch_test): a branch-free compaction that writes every candidate and keeps
    // the touching ones (with AVX2 four candidates at a time, touch_compact_avx2), or a branch
    // that writes only those.
    // With fused bonded contacts the test runs over the pairs without a bond (free_k_).
    auto touch_test = [&](auto branch, auto free_only) {
      int m = 0;
      const int32_t* const first = decltype(free_only)::value ? free_first_.data() : c_first_.data();
      const int32_t* const free_k = free_k_.data();
      if constexpr (!decltype(branch)::value) {
        if (kAvx2 && vector_compaction) {
          // Four candidates at a time (touch_compact_avx2). lim bounds every candidate's particles.
          constexpr bool kRouted = decltype(free_only)::value;
          const bool wide = row_loads(lim, n_particles) == RowLoads::kWide;
          const double* const rows = pos->data();
          auto flush = [&](int nq) { contact_batch(nq, true); };
          m = wide ? touch_compact_avx2<true, kRouted>(i0, i1, first, free_k, ci, cj, rows, radius, flag, shear, pb,
                                                       tested_top_p, tested_top_k, flush)
                   : touch_compact_avx2<false, kRouted>(i0, i1, first, free_k, ci, cj, rows, radius, flag, shear, pb,
                                                        tested_top_p, tested_top_k, flush);
          if (m > 0) contact_batch(m, true);
          return;
        }
      }
      for (int32_t i = i0; i < i1; ++i) {
        const Vec3 xi = pos[i];
        const double ri = radius[i];
        for (int32_t e = first[i], e1 = first[i + 1]; e < e1; ++e) {
          int32_t k = e;
          if constexpr (decltype(free_only)::value) k = free_k[e];
          const int32_t j = cj[k];
          const double rj = radius[j];
          const double rsum = ri + rj;
          const Vec3 d = pos[j] - xi;
          const int touching = d.squaredNorm() < rsum * rsum;
          if constexpr (decltype(branch)::value) {
            if (!touching) {
              if (flag[k]) {
                shear[k].setZero();
                flag[k] = 0;
              }
              continue;
            }
            if (!flag[k]) flag[k] = 1;
            // The branch writes touching pairs only, so it also writes what it has in registers
            // (the particles and radii) and saves the batch their reloads from the pair list
            // (dense and settle's branch steps 1.036 x; docs/benchmarks.md, "The branch's
            // indices"). The compaction would write them for every candidate (settle 0.87 x).
            pb.first[m] = i;
            pb.second[m] = j;
            pb.ri[m] = ri;
            pb.rj[m] = rj;
            tested_top_p = std::max(tested_top_p, std::max(i, j));
            tested_top_k = std::max(tested_top_k, k);
          }
          pb.dx[m] = d.x();
          pb.dy[m] = d.y();
          pb.dz[m] = d.z();
          pb.pair[m] = k;
          if constexpr (!decltype(branch)::value) {
            if (flag[k] != touching) {
              if (!touching) shear[k].setZero();
              flag[k] = static_cast<uint8_t>(touching);
            }
          }
          m += touching;
          if (m == PairBatch::kSize) {
            contact_batch(m, decltype(branch)::value);
            m = 0;
          }
        }
      }
      if (m > 0) contact_batch(m, decltype(branch)::value);
    };
    if (routed_) {
      if (touch_branch_) touch_test(std::true_type{}, std::true_type{});
      else touch_test(std::false_type{}, std::true_type{});
    } else {
      if (touch_branch_) touch_test(std::true_type{}, std::false_type{});
      else touch_test(std::false_type{}, std::false_type{});
    }
    // The block's bonds, while its particles and their neighbours are in cache.
    bond_block<kNormalDash, kShearDash>(t, i0, i1, lim);

    // Walls touching the block's particles (always owned).
    for (; wp < pl.wall_end && wall_contacts.particle[wp] < i1; ++wp) {
      const int32_t wi = wall_contacts.wall[wp];
      const Wall& w = walls[wi];
      const int32_t i = wall_contacts.particle[wp];
      double gap;
      Vec3 n, cp;
      if (!w.active || !wall_geometry(w, pos[i], gap, n, cp) || gap >= radius[i]) {
        wall_contacts.shear[wp].setZero();
        continue;
      }
      const double overlap = radius[i] - gap;
      const PairProps& pp = pair_props_[material[i] * n_materials_ + w.material];
      const Vec3 arm = -n * (radius[i] - 0.5 * overlap);
      Vec3 vrel = vel[i] + angvel[i].cross(arm) - w.velocity;  // particle relative to wall
      // A cylinder whose radius changes: its surface moves along -n (inner) or +n (outer).
      if (w.radius_rate != 0.0 && (w.type == WallType::CylinderInner || w.type == WallType::CylinderOuter))
        vrel += (w.type == WallType::CylinderInner ? w.radius_rate : -w.radius_rate) * n;
      const double vn = vrel.dot(n);
      const Vec3 vt = vrel - vn * n;
      double fn = pp.kn * overlap;
      double cs = 0.0;
      if constexpr (kNormalDash || kShearDash) {
        const double m_eff = p.mass[i];
        if constexpr (kNormalDash) fn -= (cn_pw > 0.0 ? cn_pw : 2.0 * zeta_n * std::sqrt(m_eff * pp.kn)) * vn;
        if constexpr (kShearDash) cs = 2.0 * zeta_s * std::sqrt(m_eff * pp.ks);
      }
      Vec3 fs = wall_contacts.shear[wp];
      rotate_in_tangent_plane(fs, n, angvel[i].dot(n) * 0.5 * dt);
      fs -= pp.ks * dt * vt;
      // Adhesion adds c_a times the contact area 2 pi R delta to the slip limit.
      const double fs_max = pp.mu * std::abs(fn) + pp.adhesion_pa * 2.0 * M_PI * radius[i] * overlap;
      const double fs2 = fs.squaredNorm();
      bool slipping = false;
      if (fs2 > fs_max * fs_max) {
        fs *= fs_max / std::sqrt(fs2);
        slipping = true;
      }
      wall_contacts.shear[wp] = fs;
      Vec3 f = fn * n + fs;
      if constexpr (kShearDash) {
        if (!slipping) f -= cs * vt;
      }
      (void)slipping;
      force[i] += f;
      torque[i] += arm.cross(f);
      sc.wall_force[wi] -= f;
      sc.wall_normal[wi] += fn;
      ++sc.wall_contacts[wi];
    }

    // Every force on the block's particles is known, except on those that earlier partitions
    // also write to: integrate the others now.
    integrate_range(t, std::max(i0, pl.defer_hi + 1), i1, false);
    i0 = i1;
  }
  for (const int32_t z = pl.end - 1; zeroed <= z; ++zeroed) {  // only for an empty range
    force[zeroed].setZero();
    torque[zeroed].setZero();
  }
}

void World::integrate_range(int t, int32_t i0, int32_t i1, bool add_spill) {
  if (i0 >= i1) return;
  if (kAvx2) {
    // The last particle's rows are read by 16 + 8-byte loads, every other one's by one 32-byte
    // load where the row was not just stored (its reads reach into the next row's first double).
    const int32_t wide_end = std::min<int32_t>(i1, static_cast<int32_t>(p.size()) - 1);
    if (i0 < wide_end) integrate_range_avx2<true>(t, i0, wide_end, add_spill);
    if (std::max(i0, wide_end) < i1) integrate_range_avx2<false>(t, std::max(i0, wide_end), i1, add_spill);
    return;
  }
  const double dt = dt_s;
  const double alpha = params.local_damping;
  const double gx = params.gravity.x(), gy = params.gravity.y(), gz = params.gravity.z();
  const size_t n_ext = external_force.size();
  double max_d2 = scratch_[t].max_disp2;
  // Scalars, not Vec3 temporaries: the damped components, computed one by one, were packed on
  // the stack and read back by 16-byte loads the store buffer cannot forward (ForceSink::add).
  // The operations and their order are Vec3's, so the results are bit for bit the same.
  for (int32_t i = i0; i < i1; ++i) {
    double* const fp = p.force[i].data();
    double* const mp = p.torque[i].data();
    double fx = fp[0], fy = fp[1], fz = fp[2], mx = mp[0], my = mp[1], mz = mp[2];
    if (add_spill) {
      // Earlier partitions' contributions, in partition order.
      for (int s = parts_[t].spill_from; s < t; ++s) {
        const PartitionPlan& ps = parts_[s];
        if (i < ps.end || i > ps.hi) continue;
        const double* sp = scratch_[s].spill.data() + 6 * static_cast<size_t>(i - ps.end);
        fx += sp[0], fy += sp[1], fz += sp[2];
        mx += sp[3], my += sp[4], mz += sp[5];
      }
    }
    // The totals are stored for the outputs; unchanged (no spill, no external force), the
    // particle's force and torque need no store.
    if (static_cast<size_t>(i) < n_ext) {
      const Vec3& e = external_force[i];
      fx += e.x(), fy += e.y(), fz += e.z();
    }
    if (add_spill || static_cast<size_t>(i) < n_ext) {
      fp[0] = fx, fp[1] = fy, fp[2] = fz;
      mp[0] = mx, mp[1] = my, mp[2] = mz;
    }
    double* const v = p.vel[i].data();
    if (motion[i] == kDynamic) {
      double* const w = p.angvel[i].data();
      const double mass = p.mass[i];
      fx += mass * gx, fy += mass * gy, fz += mass * gz;
      if (alpha > 0.0) {
        fx -= alpha * std::abs(fx) * sgn(v[0]);
        fy -= alpha * std::abs(fy) * sgn(v[1]);
        fz -= alpha * std::abs(fz) * sgn(v[2]);
        mx -= alpha * std::abs(mx) * sgn(w[0]);
        my -= alpha * std::abs(my) * sgn(w[1]);
        mz -= alpha * std::abs(mz) * sgn(w[2]);
      }
      const double a = dt * p.inv_mass[i], b = dt * p.inv_inertia[i];
      v[0] += a * fx, v[1] += a * fy, v[2] += a * fz;
      w[0] += b * mx, w[1] += b * my, w[2] += b * mz;
    }
    double* const x = p.pos[i].data();
    const double* const r = ref_pos_[i].data();
    x[0] += dt * v[0], x[1] += dt * v[1], x[2] += dt * v[2];
    const double dx = x[0] - r[0], dy = x[1] - r[1], dz = x[2] - r[2];
    max_d2 = std::max(max_d2, (dx * dx + dy * dy) + dz * dz);
  }
  scratch_[t].max_disp2 = max_d2;
}

// integrate_range with each Vec3 as one AVX2 register (16 + 8-byte stores, and loads of the same
// widths or, kWide, of 32 bytes; see solver/rows_avx2.hpp): the same operations in the same order,
// component by component, so the results are bit for bit the scalar loop's.
template <bool kWide>
__attribute__((target("avx2"))) void World::integrate_range_avx2(int t, int32_t i0, int32_t i1, bool add_spill) {
  const double dt = dt_s;
  const double alpha = params.local_damping;
  const __m256d g = _mm256_set_pd(0.0, params.gravity.z(), params.gravity.y(), params.gravity.x());
  const __m256d vdt = _mm256_set1_pd(dt), valpha = _mm256_set1_pd(alpha), one = _mm256_set1_pd(1.0);
  const __m256d sign_bit = _mm256_set1_pd(-0.0);
  const size_t n_ext = external_force.size();
  double max_d2 = scratch_[t].max_disp2;
  // (v > 0) - (v < 0), as sgn()
  auto sgn4 = [&](__m256d v) CONEDEM_AVX2_LAMBDA {
    const __m256d zero = _mm256_setzero_pd();
    return _mm256_sub_pd(_mm256_and_pd(_mm256_cmp_pd(v, zero, _CMP_GT_OQ), one),
                         _mm256_and_pd(_mm256_cmp_pd(v, zero, _CMP_LT_OQ), one));
  };
  // Rows stored in this step (force and torque by the sweep's scatters) keep the loads of their
  // stores' widths (load3), so that the stores forward to them; the others are read whole.
  for (int32_t i = i0; i < i1; ++i) {
    double* const fp = p.force[i].data();
    double* const mp = p.torque[i].data();
    __m256d f = load3(fp), m = load3(mp);
    if (add_spill) {
      for (int s = parts_[t].spill_from; s < t; ++s) {
        const PartitionPlan& ps = parts_[s];
        if (i < ps.end || i > ps.hi) continue;
        const double* sp = scratch_[s].spill.data() + 6 * static_cast<size_t>(i - ps.end);
        f = _mm256_add_pd(f, load3(sp));
        m = _mm256_add_pd(m, load3(sp + 3));
      }
    }
    // The totals are stored for the outputs; unchanged (no spill, no external force), the
    // particle's force and torque need no store.
    if (static_cast<size_t>(i) < n_ext) f = _mm256_add_pd(f, load3(external_force[i].data()));
    if (add_spill || static_cast<size_t>(i) < n_ext) {
      store3(fp, f);
      store3(mp, m);
    }
    double* const v = p.vel[i].data();
    __m256d vv = load_row<kWide>(v);
    if (motion[i] == kDynamic) {
      double* const w = p.angvel[i].data();
      __m256d ww = load_row<kWide>(w);
      f = _mm256_add_pd(f, _mm256_mul_pd(_mm256_set1_pd(p.mass[i]), g));
      if (alpha > 0.0) {
        f = _mm256_sub_pd(f, _mm256_mul_pd(_mm256_mul_pd(valpha, _mm256_andnot_pd(sign_bit, f)), sgn4(vv)));
        m = _mm256_sub_pd(m, _mm256_mul_pd(_mm256_mul_pd(valpha, _mm256_andnot_pd(sign_bit, m)), sgn4(ww)));
      }
      const __m256d a = _mm256_set1_pd(dt * p.inv_mass[i]), b = _mm256_set1_pd(dt * p.inv_inertia[i]);
      vv = _mm256_add_pd(vv, _mm256_mul_pd(a, f));
      ww = _mm256_add_pd(ww, _mm256_mul_pd(b, m));
      store3(v, vv);
      store3(w, ww);
    }
    double* const x = p.pos[i].data();
    const __m256d xx = _mm256_add_pd(load_row<kWide>(x), _mm256_mul_pd(vdt, vv));
    store3(x, xx);
    const __m256d d = _mm256_sub_pd(xx, load_row<kWide>(ref_pos_[i].data()));
    const __m256d d2 = _mm256_mul_pd(d, d);
    const __m128d lo = _mm256_castpd256_pd128(d2);
    const double sum = (_mm_cvtsd_f64(lo) + _mm_cvtsd_f64(_mm_unpackhi_pd(lo, lo))) +
                       _mm_cvtsd_f64(_mm256_extractf128_pd(d2, 1));
    max_d2 = std::max(max_d2, sum);
  }
  scratch_[t].max_disp2 = max_d2;
}

template <bool kNormalDash, bool kShearDash, bool kExtras>
void World::run_sweep() {
  const int T = static_cast<int>(parts_.size());
  auto deferred = [&](int t) {
    const PartitionPlan& pl = parts_[t];
    integrate_range(t, pl.begin, std::min(pl.defer_hi, pl.end - 1) + 1, true);
  };
  ThreadTeam* const team = T > 1 && p.size() >= kParallelMin ? team_.get(params.threads) : nullptr;
  if (team) {
    const int members = team->size();
    if (sweep_busy_s_.size() != static_cast<size_t>(members)) sweep_busy_s_.assign(members, 0.0);
    using clock = std::chrono::steady_clock;
    auto since = [](clock::time_point t0) { return std::chrono::duration<double>(clock::now() - t0).count(); };
    // The partitions go in order to whichever member is free, the deferred integrations after
    // them likewise (no result depends on which member runs what): when the host stalls one core
    // (its virtual processor descheduled for a few hundred microseconds, about one step in five
    // on the shared machines measured), the other takes over the stalled one's share. A
    // deferred integration waits only for its own partition's sweep and the earlier ones that
    // read or spill into its particles (spill_from .. t).
    if (done_.size() != static_cast<size_t>(T)) done_.assign(T, TeamSignal{});
    const uint32_t seq = ++sweep_seq_;
    std::atomic<int> next_sweep{0}, next_deferred{0};
    team->run([&](const int member) {
      const auto t0 = clock::now();
      for (int t; (t = next_sweep.fetch_add(1, std::memory_order_relaxed)) < T;) {
        sweep_partition<kNormalDash, kShearDash, kExtras>(t);
        team->publish(done_[t], seq);
      }
      double busy = since(t0);
      for (int t; (t = next_deferred.fetch_add(1, std::memory_order_relaxed)) < T;) {
        for (int s = parts_[t].spill_from; s <= t; ++s) team->wait_for(done_[s], seq);
        const auto t1 = clock::now();
        deferred(t);
        busy += since(t1);
      }
      sweep_busy_s_[member] += busy;
    });
    return;
  }
  for (int t = 0; t < T; ++t) sweep_partition<kNormalDash, kShearDash, kExtras>(t);
  for (int t = 0; t < T; ++t) deferred(t);
}

void World::force_sweep() {
  // The contact law's parts are chosen once per step, not per pair.
  const bool normal_dash = params.damping_normal_ratio > 0.0 || params.dashpot_normal_pp_n_s_m > 0.0 ||
                           params.dashpot_normal_pw_n_s_m > 0.0;
  const bool shear_dash = params.damping_shear_ratio > 0.0;
  if (extras_) {
    if (normal_dash) {
      if (shear_dash) run_sweep<true, true, true>();
      else run_sweep<true, false, true>();
    } else {
      if (shear_dash) run_sweep<false, true, true>();
      else run_sweep<false, false, true>();
    }
  } else if (normal_dash) {
    if (shear_dash) run_sweep<true, true, false>();
    else run_sweep<true, false, false>();
  } else {
    if (shear_dash) run_sweep<false, true, false>();
    else run_sweep<false, false, false>();
  }
  // Wall loads and the displacement since the last build, reduced in partition order.
  for (size_t w = 0; w < walls.size(); ++w) {
    Vec3 f = Vec3::Zero();
    double fn = 0.0;
    int nc = 0;
    for (const auto& sc : scratch_) {
      f += sc.wall_force[w];
      fn += sc.wall_normal[w];
      nc += sc.wall_contacts[w];
    }
    walls[w].force = f;
    walls[w].normal_force = fn;
    walls[w].n_contacts = nc;
  }
  for (const auto& sc : scratch_) max_disp2_ = std::max(max_disp2_, sc.max_disp2);
  const double dt = dt_s;
  for (auto& w : walls) {
    w.origin += dt * w.velocity;
    if (w.radius_rate != 0.0 && (w.type == WallType::CylinderInner || w.type == WallType::CylinderOuter))
      w.radius += dt * w.radius_rate;
  }
}

double World::estimate_dt() const {
  // Every active spring of a body counts: translational sum of max(kn, ks) per contact, rotational
  // sum of ks * arm^2. A body without contacts is given one contact of its own material so that
  // free-flying bodies never get a step that the first impact cannot survive.
  const size_t n = p.size();
  if (n == 0) return params.dt_fixed_s;
  std::vector<double>& kt = kt_;
  std::vector<double>& kr = kr_;
  kt.assign(n, 0.0);
  kr.assign(n, 0.0);
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double rsum = p.radius[i] + p.radius[j];
    if ((p.pos[j] - p.pos[i]).squaredNorm() >= rsum * rsum) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    const double k_t = std::max(pp.kn, pp.ks);
    kt[i] += k_t;
    kt[j] += k_t;
    kr[i] += pp.ks * p.radius[i] * p.radius[i];
    kr[j] += pp.ks * p.radius[j] * p.radius[j];
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 nn, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, nn, cp) || gap >= p.radius[i]) continue;
    const PairProps& pp = props(p.material[i], w.material);
    kt[i] += std::max(pp.kn, pp.ks);
    kr[i] += pp.ks * p.radius[i] * p.radius[i];
  }
  for (size_t k = 0; k < bonds.size(); ++k) {
    if (bonds.state[k] != kBondIntact) continue;
    const int32_t i = bonds.i[k], j = bonds.j[k];
    const BondLayerProps& pr = bonds.props[bonds.layer[k]];
    const double rb = bonds.radius[k];
    const double k_t = std::max(pr.kn_pa_m, pr.ks_pa_m) * bond_area(rb);
    const double k_r = std::max(pr.kn_pa_m * bond_inertia(rb), pr.ks_pa_m * bond_polar(rb));
    kt[i] += k_t;
    kt[j] += k_t;
    kr[i] += k_r + pr.ks_pa_m * bond_area(rb) * p.radius[i] * p.radius[i];
    kr[j] += k_r + pr.ks_pa_m * bond_area(rb) * p.radius[j] * p.radius[j];
  }
  double dt2_min = 1e300;
  for (size_t i = 0; i < n; ++i) {
    if (motion[i] != kDynamic) continue;
    double k_t = kt[i], k_r = kr[i];
    if (k_t == 0.0) {
      const PairProps& pp = props(p.material[i], p.material[i]);
      k_t = std::max(pp.kn, pp.ks);
      k_r = pp.ks * p.radius[i] * p.radius[i];
    }
    dt2_min = std::min(dt2_min, p.mass[i] / k_t);
    if (k_r > 0.0) dt2_min = std::min(dt2_min, 1.0 / (p.inv_inertia[i] * k_r));
  }
  if (dt2_min >= 1e300) return params.dt_fixed_s;
  return params.dt_safety * std::sqrt(dt2_min);
}

void World::step() {
  if (pair_props_.empty() || n_materials_ != materials.size()) refresh_props();
  if (ref_pos_.size() != p.size() || wall_ref_origin_.size() != walls.size() ||
      wall_ref_radius_.size() != walls.size())
    need_rebuild_ = true;
  const double half_skin = 0.5 * params.skin_m;
  if (need_rebuild_ || max_disp2_ > half_skin * half_skin) {
    if (sort_every_rebuilds > 0 && p.size() > 1) {
      if (rebuilds_since_sort_ == 0 || rebuilds_since_sort_ >= sort_every_rebuilds) {
        sort_spatially();
        rebuilds_since_sort_ = 0;
      }
      ++rebuilds_since_sort_;
    }
    rebuild_neighbors();
    if (params.dt_auto) dt_s = estimate_dt();
  } else {
    // Walls move too: a wall and a particle approaching each other close the gap together. A
    // cylinder's surface also moves with its radius.
    double wall_move2 = 0.0, radius_move = 0.0;
    for (size_t w = 0; w < walls.size(); ++w) {
      wall_move2 = std::max(wall_move2, (walls[w].origin - wall_ref_origin_[w]).squaredNorm());
      radius_move = std::max(radius_move, std::abs(walls[w].radius - wall_ref_radius_[w]));
    }
    if ((wall_move2 > 0.0 || radius_move > 0.0) &&
        std::sqrt(wall_move2) + radius_move + std::sqrt(max_disp2_) > half_skin)
      rebuild_wall_candidates();
    if (params.dt_auto && step_index % params.dt_refresh_steps == 0) dt_s = estimate_dt();
  }
  if (!params.dt_auto) dt_s = params.dt_fixed_s;
  if (dt_s <= 0.0) dt_s = estimate_dt();
  // Work changes as contacts form and break: re-balance the partitions now and then (a
  // deterministic function of the state, so runs repeat bit for bit).
  if (params.threads > 1 && step_index % kRebalanceSteps == 0) bounds_valid_ = false;
  const bool structure_stale = need_plan_ || bonds.size() != planned_bonds_ || fuse_bonded_contacts != planned_fuse_ ||
                               parts_.size() != static_cast<size_t>(partition_count()) ||
                               c_first_.size() != p.size() + 1 || scratch_.empty() ||
                               scratch_[0].wall_force.size() != walls.size();
  if (structure_stale || !bounds_valid_) plan(structure_stale);
  const bool timed = choose_touch_test();
  touch_branch_steps_ += touch_branch_;
  if (timed) {
    const auto t0 = std::chrono::steady_clock::now();
    force_sweep();
    touch_probe_s_[touch_branch_] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (++touch_probe_ == kTouchProbeSteps) {
      touch_branch_ = touch_probe_s_[1] < touch_probe_s_[0];
      touch_probe_ = -1;
    }
  } else {
    force_sweep();
  }
  time_s += dt_s;
  ++step_index;
}

bool World::choose_touch_test() {
  if (params.touch_test != TouchTest::kAuto) {
    touch_branch_ = params.touch_test == TouchTest::kBranch;
    touch_probe_ = -1;
    return false;
  }
  if (touch_probe_ < 0) {
    if (step_index < touch_next_probe_) return false;
    // The probe's first step is untimed: after a checkpoint load, a setup or a long pause its
    // caches are cold, which would bias the form it timed.
    touch_probe_ = 0;
    touch_probe_s_[0] = touch_probe_s_[1] = 0.0;
    touch_next_probe_ = step_index + kTouchRetuneSteps;
    touch_branch_ = false;
    return false;
  }
  // Timed steps touch_probe_ = 0 .. kTouchProbeSteps - 1: compact, branch, branch, compact, compact, ...
  touch_branch_ = ((touch_probe_ + 1) >> 1) & 1;
  return true;
}

void World::run(long long n_steps, long long every, const std::function<void()>& observe) {
  for (long long s = 0; s < n_steps; ++s) {
    step();
    if ((s & 127) == 0) check_cancel();
    if (every > 0 && observe && (s + 1) % every == 0) observe();
  }
}

double World::kinetic_energy() const {
  double ke = 0.0;
  for (size_t i = 0; i < p.size(); ++i)
    ke += 0.5 * p.mass[i] * p.vel[i].squaredNorm() + 0.5 / p.inv_inertia[i] * p.angvel[i].squaredNorm();
  return ke;
}

Energy World::energy() const {
  Energy e;
  for (size_t i = 0; i < p.size(); ++i) {
    e.kinetic_translation_j += 0.5 * p.mass[i] * p.vel[i].squaredNorm();
    e.kinetic_rotation_j += 0.5 / p.inv_inertia[i] * p.angvel[i].squaredNorm();
    e.gravity_j -= p.mass[i] * params.gravity.dot(p.pos[i]);
  }
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double dist = (p.pos[j] - p.pos[i]).norm();
    const double overlap = p.radius[i] + p.radius[j] - dist;
    if (overlap <= 0.0) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    e.strain_contact_j += 0.5 * pp.kn * overlap * overlap;
    if (pp.ks > 0.0) e.strain_contact_j += 0.5 * contacts.shear[k].squaredNorm() / pp.ks;
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    const double overlap = p.radius[i] - gap;
    const PairProps& pp = props(p.material[i], w.material);
    e.strain_contact_j += 0.5 * pp.kn * overlap * overlap;
    if (pp.ks > 0.0) e.strain_contact_j += 0.5 * wall_contacts.shear[k].squaredNorm() / pp.ks;
  }
  return e;
}

double World::unbalanced_force_ratio() const {
  double sum_unbalanced = 0.0;
  size_t n_dyn = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    if (motion[i] != kDynamic) continue;
    sum_unbalanced += (p.force[i] + p.mass[i] * params.gravity).norm();
    ++n_dyn;
  }
  double sum_contact = 0.0;
  size_t n_c = 0;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double overlap = p.radius[i] + p.radius[j] - (p.pos[j] - p.pos[i]).norm();
    if (overlap <= 0.0) continue;
    const PairProps& pp = props(p.material[i], p.material[j]);
    sum_contact += std::hypot(pp.kn * overlap, contacts.shear[k].norm());
    ++n_c;
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    const PairProps& pp = props(p.material[i], w.material);
    sum_contact += std::hypot(pp.kn * (p.radius[i] - gap), wall_contacts.shear[k].norm());
    ++n_c;
  }
  if (n_dyn == 0) return 0.0;
  if (n_c == 0) return 1.0;  // nothing carries load yet: not in equilibrium
  return (sum_unbalanced / n_dyn) / (sum_contact / n_c);
}

double World::max_unbalanced_over_weight() const {
  const double g = params.gravity.norm();
  if (g == 0.0) return 0.0;
  double worst = 0.0;
  for (size_t i = 0; i < p.size(); ++i) {
    if (motion[i] != kDynamic) continue;
    worst = std::max(worst, (p.force[i] + p.mass[i] * params.gravity).norm() / (p.mass[i] * g));
  }
  return worst;
}

PackingStats World::packing_stats() const {
  PackingStats s;
  s.n_particles = p.size();
  double r_mean = 0.0;
  for (double r : p.radius) r_mean += r;
  if (!p.radius.empty()) r_mean /= p.radius.size();
  double max_overlap = 0.0;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int32_t i = contacts.i[k], j = contacts.j[k];
    const double overlap = p.radius[i] + p.radius[j] - (p.pos[j] - p.pos[i]).norm();
    if (overlap <= 0.0) continue;
    ++s.n_contacts;
    max_overlap = std::max(max_overlap, overlap);
  }
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const Wall& w = walls[wall_contacts.wall[k]];
    const int32_t i = wall_contacts.particle[k];
    double gap;
    Vec3 n, cp;
    if (!w.active || !wall_geometry(w, p.pos[i], gap, n, cp) || gap >= p.radius[i]) continue;
    ++s.n_wall_contacts;
    max_overlap = std::max(max_overlap, p.radius[i] - gap);
  }
  s.mean_coordination = s.n_particles ? 2.0 * s.n_contacts / s.n_particles : 0.0;
  s.max_overlap_ratio = r_mean > 0.0 ? max_overlap / r_mean : 0.0;
  return s;
}

size_t World::install_bonds(double gap_m, double radius_multiplier,
                            const std::function<uint8_t(const Vec3&)>& layer_of) {
  std::vector<int32_t> ci, cj;
  grid_.build_pairs(p.pos, p.radius, std::max(gap_m, 0.0), ci, cj, team_.get(params.threads));
  size_t added = 0;
  for (size_t k = 0; k < ci.size(); ++k) {
    const int32_t i = ci[k], j = cj[k];
    const double gap = (p.pos[j] - p.pos[i]).norm() - p.radius[i] - p.radius[j];
    if (gap >= gap_m) continue;
    const Vec3 mid = 0.5 * (p.pos[i] + p.pos[j]);
    bonds.add(i, j, layer_of(mid), radius_multiplier * std::min(p.radius[i], p.radius[j]));
    ++added;
  }
  return added;
}

double World::total_mass() const {
  double m = 0.0;
  for (double x : p.mass) m += x;
  return m;
}

void World::remove_particles(const std::vector<uint8_t>& flag) {
  const std::vector<int> map = p.remove_if(flag);
  std::vector<uint8_t> new_motion;
  for (size_t i = 0; i < motion.size(); ++i)
    if (map[i] >= 0) new_motion.push_back(motion[i]);
  motion.swap(new_motion);
  ContactList c;
  for (size_t k = 0; k < contacts.size(); ++k) {
    const int a = map[contacts.i[k]], b = map[contacts.j[k]];
    if (a < 0 || b < 0) continue;
    c.i.push_back(a);
    c.j.push_back(b);
    c.shear.push_back(contacts.shear[k]);
  }
  contacts = std::move(c);
  WallContactList wc;
  for (size_t k = 0; k < wall_contacts.size(); ++k) {
    const int a = map[wall_contacts.particle[k]];
    if (a < 0) continue;
    wc.wall.push_back(wall_contacts.wall[k]);
    wc.particle.push_back(a);
    wc.shear.push_back(wall_contacts.shear[k]);
  }
  wall_contacts = std::move(wc);
  BondList nb;
  nb.props = bonds.props;
  nb.moment_factor = bonds.moment_factor;
  nb.mohr_coulomb = bonds.mohr_coulomb;
  for (size_t k = 0; k < bonds.size(); ++k) {
    const int a = map[bonds.i[k]], b = map[bonds.j[k]];
    if (a < 0 || b < 0) continue;
    nb.add(a, b, bonds.layer[k], bonds.radius[k], bonds.strength_scale[k]);
    const size_t q = nb.size() - 1;
    nb.state[q] = bonds.state[k];
    nb.fn[q] = bonds.fn[k];
    nb.fs.set(q, bonds.fs[k]);
    nb.mt[q] = bonds.mt[k];
    nb.mb.set(q, bonds.mb[k]);
  }
  bonds = std::move(nb);
  if (!external_force.empty()) {
    std::vector<Vec3> ef;
    for (size_t i = 0; i < map.size() && i < external_force.size(); ++i)
      if (map[i] >= 0) ef.push_back(external_force[i]);
    external_force.swap(ef);
  }
  need_rebuild_ = true;
  need_plan_ = true;
}

void World::sort_spatially() {
  if (p.size() < 2) return;
  const double r_max = *std::max_element(p.radius.begin(), p.radius.end());
  const std::vector<int> order = grid_.spatial_order(p.pos, 2.0 * r_max + params.skin_m);
  std::vector<int> inverse(order.size());
  for (size_t k = 0; k < order.size(); ++k) inverse[order[k]] = static_cast<int>(k);
  p.permute(order);
  std::vector<uint8_t> m2(order.size());
  for (size_t k = 0; k < order.size(); ++k) m2[k] = motion[order[k]];
  motion.swap(m2);
  // Remap and re-sort the contact history by the new indices (i < j kept).
  struct Item {
    uint64_t key;
    Vec3 shear;
  };
  std::vector<Item> items;
  items.reserve(contacts.size());
  for (size_t k = 0; k < contacts.size(); ++k) {
    int a = inverse[contacts.i[k]], b = inverse[contacts.j[k]];
    Vec3 s = contacts.shear[k];
    if (a > b) {
      std::swap(a, b);
      s = -s;  // the stored force acts on the second particle of the pair
    }
    items.push_back({pair_key(a, b), s});
  }
  std::sort(items.begin(), items.end(), [](const Item& x, const Item& y) { return x.key < y.key; });
  for (size_t k = 0; k < items.size(); ++k) {
    contacts.i[k] = static_cast<int32_t>(items[k].key >> 32);
    contacts.j[k] = static_cast<int32_t>(items[k].key & 0xffffffffu);
    contacts.shear[k] = items[k].shear;
  }
  for (size_t k = 0; k < bonds.size(); ++k) {
    int a = inverse[bonds.i[k]], b = inverse[bonds.j[k]];
    if (a > b) {
      std::swap(a, b);
      bonds.fs.set(k, -bonds.fs[k]);  // forces and moments are stored as acting on the second particle
      bonds.mb.set(k, -bonds.mb[k]);
      // the twist about the (reversed) normal keeps its sign: -(-m) along -n
    }
    bonds.i[k] = a;
    bonds.j[k] = b;
  }
  if (!external_force.empty()) {
    std::vector<Vec3> ef(order.size());
    for (size_t k = 0; k < order.size(); ++k) ef[k] = external_force[order[k]];
    external_force.swap(ef);
  }
  std::vector<Item> witems;
  for (size_t k = 0; k < wall_contacts.size(); ++k)
    witems.push_back({pair_key(inverse[wall_contacts.particle[k]], wall_contacts.wall[k]), wall_contacts.shear[k]});
  std::sort(witems.begin(), witems.end(), [](const Item& x, const Item& y) { return x.key < y.key; });
  for (size_t k = 0; k < witems.size(); ++k) {
    wall_contacts.particle[k] = static_cast<int32_t>(witems[k].key >> 32);
    wall_contacts.wall[k] = static_cast<int32_t>(witems[k].key & 0xffffffffu);
    wall_contacts.shear[k] = witems[k].shear;
  }
  need_rebuild_ = true;
  need_plan_ = true;
}

// ---------------------------------------------------------------- checkpoint and hash

namespace {

// Version 3 added the per-bond strength scale and the material adhesion and own-friction flag,
// version 4 the material suction, version 5 the walls' radius rate and normal force and the
// radii at the last wall-list build; older files load with the defaults.
constexpr char kMagic[8] = {'C', 'D', 'E', 'M', 'C', 'K', 'P', '5'};
constexpr char kMagicV4[8] = {'C', 'D', 'E', 'M', 'C', 'K', 'P', '4'};
constexpr char kMagicV3[8] = {'C', 'D', 'E', 'M', 'C', 'K', 'P', '3'};
constexpr char kMagicV2[8] = {'C', 'D', 'E', 'M', 'C', 'K', 'P', '2'};
constexpr char kExtraTag[8] = {'C', 'D', 'E', 'M', 'X', 'T', 'R', '1'};

struct Writer {
  std::ostream& out;
  template <class T>
  void pod(const T& v) {
    out.write(reinterpret_cast<const char*>(&v), sizeof(T));
  }
  template <class T>
  void vec(const std::vector<T>& v) {
    const uint64_t n = v.size();
    pod(n);
    if (n) out.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(n * sizeof(T)));
  }
  void str(const std::string& s) {
    const uint64_t n = s.size();
    pod(n);
    out.write(s.data(), static_cast<std::streamsize>(n));
  }
};

struct Reader {
  std::istream& in;
  template <class T>
  void pod(T& v) {
    in.read(reinterpret_cast<char*>(&v), sizeof(T));
    if (!in) throw std::runtime_error("checkpoint: truncated file");
  }
  template <class T>
  void vec(std::vector<T>& v) {
    uint64_t n = 0;
    pod(n);
    if (n > (1ull << 34) / sizeof(T)) throw std::runtime_error("checkpoint: corrupt array size");
    v.resize(n);
    if (n) in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(n * sizeof(T)));
    if (!in) throw std::runtime_error("checkpoint: truncated file");
  }
  void str(std::string& s) {
    uint64_t n = 0;
    pod(n);
    if (n > (1u << 20)) throw std::runtime_error("checkpoint: corrupt string");
    s.resize(n);
    in.read(s.data(), static_cast<std::streamsize>(n));
  }
};

template <class A, class W>
void wall_fields(A& a, W& w, bool with_radius_rate = true) {
  a.pod(w.type);
  a.str(w.name);
  a.pod(w.origin);
  a.pod(w.normal);
  a.pod(w.u_axis);
  a.pod(w.half_u);
  a.pod(w.half_v);
  a.pod(w.radius);
  a.pod(w.half_angle_rad);
  a.pod(w.inner_radius);
  a.pod(w.z_min);
  a.pod(w.z_max);
  a.pod(w.velocity);
  a.pod(w.material);
  a.pod(w.active);
  a.pod(w.force);
  a.pod(w.n_contacts);
  if (with_radius_rate) {  // since version 5
    a.pod(w.radius_rate);
    a.pod(w.normal_force);
  }
}

template <class A, class M>
void material_fields(A& a, M& m, bool with_adhesion = true, bool with_suction = true) {
  a.str(m.name);
  a.pod(m.kn_n_m);
  a.pod(m.ks_n_m);
  a.pod(m.friction);
  a.pod(m.rolling_friction);
  if (with_adhesion) {  // since checkpoint version 3
    a.pod(m.adhesion_pa);
    a.pod(m.own_friction);
  }
  if (with_suction) a.pod(m.suction_pa);  // since version 4
}

}  // namespace

void World::save(std::ostream& out) const {
  Writer w{out};
  out.write(kMagic, sizeof kMagic);
  w.pod(time_s);
  w.pod(step_index);
  w.pod(dt_s);
  uint64_t rs[4];
  std::memcpy(rs, rng.raw_state(), sizeof rs);
  w.pod(rs);
  w.pod(params);
  w.vec(p.pos);
  w.vec(p.vel);
  w.vec(p.angvel);
  w.vec(p.force);
  w.vec(p.torque);
  w.vec(p.radius);
  w.vec(p.inv_mass);
  w.vec(p.inv_inertia);
  w.vec(p.material);
  w.vec(p.id);
  w.vec(p.mass);
  w.vec(p.pos0);
  w.vec(p.layer);
  w.vec(motion);
  const uint64_t nm = materials.size();
  w.pod(nm);
  for (const auto& m : materials) material_fields(w, m);
  const uint64_t nw = walls.size();
  w.pod(nw);
  for (const auto& wl : walls) wall_fields(w, wl);
  w.vec(contacts.i);
  w.vec(contacts.j);
  w.vec(contacts.shear);
  w.vec(wall_contacts.wall);
  w.vec(wall_contacts.particle);
  w.vec(wall_contacts.shear);
  w.vec(bonds.i);
  w.vec(bonds.j);
  w.vec(bonds.layer);
  w.vec(bonds.state);
  w.vec(bonds.radius);
  w.vec(bonds.fn);
  w.vec(bonds.fs.rows());
  w.vec(bonds.mt);
  w.vec(bonds.mb.rows());
  w.vec(bonds.strength_scale);
  w.vec(bonds.props);
  w.pod(bonds.moment_factor);
  w.pod(bonds.mohr_coulomb);
  w.vec(external_force);
  w.vec(ref_pos_);
  w.vec(wall_ref_origin_);
  w.vec(wall_ref_radius_);
  w.pod(max_disp2_);
  const uint8_t nr = need_rebuild_;
  w.pod(nr);
  // Optional trailing section (older checkpoints end above): the sweep partitions and the sort
  // schedule, so that a restart repeats the straight run bit for bit with any thread count.
  out.write(kExtraTag, sizeof kExtraTag);
  const std::vector<int32_t> bounds = bounds_valid_ ? part_bounds_ : std::vector<int32_t>{};
  w.vec(bounds);
  w.pod(sort_every_rebuilds);
  w.pod(rebuilds_since_sort_);
  if (!out) throw std::runtime_error("checkpoint: write failed");
}

void World::load(std::istream& in) {
  id_scan_size_ = static_cast<size_t>(-1);  // the ids are replaced: rescan on the next add
  char magic[8];
  in.read(magic, sizeof magic);
  const bool version2 = in && std::memcmp(magic, kMagicV2, sizeof magic) == 0;
  const bool version3 = in && std::memcmp(magic, kMagicV3, sizeof magic) == 0;
  const bool version4 = in && std::memcmp(magic, kMagicV4, sizeof magic) == 0;
  if (!in || (std::memcmp(magic, kMagic, sizeof magic) != 0 && !version2 && !version3 && !version4))
    throw std::runtime_error("checkpoint: not a ConeDEM checkpoint");
  Reader r{in};
  r.pod(time_s);
  r.pod(step_index);
  r.pod(dt_s);
  uint64_t rs[4];
  r.pod(rs);
  rng.set_raw_state(rs);
  r.pod(params);
  r.vec(p.pos);
  r.vec(p.vel);
  r.vec(p.angvel);
  r.vec(p.force);
  r.vec(p.torque);
  r.vec(p.radius);
  r.vec(p.inv_mass);
  r.vec(p.inv_inertia);
  r.vec(p.material);
  r.vec(p.id);
  r.vec(p.mass);
  r.vec(p.pos0);
  r.vec(p.layer);
  r.vec(motion);
  uint64_t nm = 0;
  r.pod(nm);
  if (nm > 65535) throw std::runtime_error("checkpoint: corrupt material count");
  materials.assign(nm, Material{});
  for (auto& m : materials) material_fields(r, m, !version2, !version2 && !version3);
  uint64_t nw = 0;
  r.pod(nw);
  if (nw > 65535) throw std::runtime_error("checkpoint: corrupt wall count");
  walls.assign(nw, Wall{});
  for (auto& wl : walls) wall_fields(r, wl, !version2 && !version3 && !version4);
  r.vec(contacts.i);
  r.vec(contacts.j);
  r.vec(contacts.shear);
  r.vec(wall_contacts.wall);
  r.vec(wall_contacts.particle);
  r.vec(wall_contacts.shear);
  r.vec(bonds.i);
  r.vec(bonds.j);
  r.vec(bonds.layer);
  r.vec(bonds.state);
  r.vec(bonds.radius);
  r.vec(bonds.fn);
  std::vector<Vec3> rows;
  r.vec(rows);
  bonds.fs.assign_rows(rows);
  r.vec(bonds.mt);
  r.vec(rows);
  bonds.mb.assign_rows(rows);
  if (version2)
    bonds.strength_scale.assign(bonds.i.size(), 1.0);
  else
    r.vec(bonds.strength_scale);
  r.vec(bonds.props);
  r.pod(bonds.moment_factor);
  r.pod(bonds.mohr_coulomb);
  r.vec(external_force);
  r.vec(ref_pos_);
  r.vec(wall_ref_origin_);
  if (version2 || version3 || version4) {
    // No wall changed its radius before version 5.
    wall_ref_radius_.assign(wall_ref_origin_.size(), 0.0);
    for (size_t k = 0; k < wall_ref_radius_.size() && k < walls.size(); ++k) wall_ref_radius_[k] = walls[k].radius;
  } else {
    r.vec(wall_ref_radius_);
  }
  r.pod(max_disp2_);
  uint8_t nr = 0;
  r.pod(nr);
  need_rebuild_ = nr != 0;
  part_bounds_.clear();
  sort_every_rebuilds = 0;
  rebuilds_since_sort_ = 0;
  char tag[sizeof kExtraTag];
  if (in.peek() != std::char_traits<char>::eof()) {
    in.read(tag, sizeof tag);
    if (!in || std::memcmp(tag, kExtraTag, sizeof tag) != 0) throw std::runtime_error("checkpoint: corrupt trailer");
    r.vec(part_bounds_);
    r.pod(sort_every_rebuilds);
    r.pod(rebuilds_since_sort_);
  }
  bounds_valid_ = !part_bounds_.empty();
  need_plan_ = true;
  // Older checkpoints kept the wall contacts in (wall, particle) order; the sweep needs them by
  // particle.
  {
    const size_t nwc = wall_contacts.size();
    if (wall_contacts.wall.size() != nwc || wall_contacts.shear.size() != nwc)
      throw std::runtime_error("checkpoint: inconsistent wall contact arrays");
    bool sorted = true;
    for (size_t k = 1; k < nwc && sorted; ++k)
      sorted = pair_key(wall_contacts.particle[k - 1], wall_contacts.wall[k - 1]) <
               pair_key(wall_contacts.particle[k], wall_contacts.wall[k]);
    if (!sorted) {
      std::vector<size_t> idx(nwc);
      for (size_t k = 0; k < nwc; ++k) idx[k] = k;
      std::stable_sort(idx.begin(), idx.end(), [&](size_t a, size_t b) {
        return pair_key(wall_contacts.particle[a], wall_contacts.wall[a]) <
               pair_key(wall_contacts.particle[b], wall_contacts.wall[b]);
      });
      WallContactList wc;
      for (size_t k : idx) {
        wc.wall.push_back(wall_contacts.wall[k]);
        wc.particle.push_back(wall_contacts.particle[k]);
        wc.shear.push_back(wall_contacts.shear[k]);
      }
      wall_contacts = std::move(wc);
    }
  }
  if (wall_ref_radius_.size() != wall_ref_origin_.size())
    throw std::runtime_error("checkpoint: inconsistent wall reference arrays");
  const size_t n = p.pos.size();
  if (p.vel.size() != n || p.radius.size() != n || motion.size() != n || contacts.i.size() != contacts.shear.size())
    throw std::runtime_error("checkpoint: inconsistent array sizes");
  if (p.angvel.size() != n || p.force.size() != n || p.torque.size() != n || p.inv_mass.size() != n ||
      p.inv_inertia.size() != n || p.material.size() != n || p.id.size() != n || p.mass.size() != n ||
      p.pos0.size() != n || p.layer.size() != n || contacts.j.size() != contacts.i.size())
    throw std::runtime_error("checkpoint: inconsistent array sizes");
  const auto in_range = [n](int32_t k) { return k >= 0 && static_cast<size_t>(k) < n; };
  for (size_t k = 0; k < contacts.size(); ++k)
    if (!in_range(contacts.i[k]) || !in_range(contacts.j[k]) || contacts.i[k] >= contacts.j[k] ||
        (k > 0 && pair_key(contacts.i[k - 1], contacts.j[k - 1]) >= pair_key(contacts.i[k], contacts.j[k])))
      throw std::runtime_error("checkpoint: corrupt contact list");
  for (size_t k = 0; k < wall_contacts.size(); ++k)
    if (!in_range(wall_contacts.particle[k]) || wall_contacts.wall[k] < 0 ||
        static_cast<size_t>(wall_contacts.wall[k]) >= walls.size())
      throw std::runtime_error("checkpoint: corrupt wall contact list");
  const size_t nb = bonds.i.size();
  if (bonds.j.size() != nb || bonds.layer.size() != nb || bonds.state.size() != nb || bonds.radius.size() != nb ||
      bonds.fn.size() != nb || bonds.fs.size() != nb || bonds.mt.size() != nb || bonds.mb.size() != nb ||
      bonds.strength_scale.size() != nb)
    throw std::runtime_error("checkpoint: inconsistent bond arrays");
  for (size_t k = 0; k < nb; ++k)
    if (!in_range(bonds.i[k]) || !in_range(bonds.j[k]) || bonds.layer[k] >= bonds.props.size())
      throw std::runtime_error("checkpoint: corrupt bond list");
  for (uint16_t m : p.material)
    if (m >= materials.size()) throw std::runtime_error("checkpoint: corrupt material index");
  refresh_props();
}

void World::save_file(const std::string& path) const {
  std::ofstream out(path, std::ios::binary);
  if (!out) throw std::runtime_error("cannot write checkpoint " + path);
  save(out);
}

void World::load_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read checkpoint " + path);
  load(in);
}

uint64_t World::state_hash() const {
  uint64_t h = 1469598103934665603ull;
  auto mix = [&](const void* data, size_t bytes) {
    const auto* c = static_cast<const unsigned char*>(data);
    for (size_t k = 0; k < bytes; ++k) {
      h ^= c[k];
      h *= 1099511628211ull;
    }
  };
  mix(p.pos.data(), p.pos.size() * sizeof(Vec3));
  mix(p.vel.data(), p.vel.size() * sizeof(Vec3));
  mix(p.angvel.data(), p.angvel.size() * sizeof(Vec3));
  mix(contacts.shear.data(), contacts.shear.size() * sizeof(Vec3));
  mix(wall_contacts.shear.data(), wall_contacts.shear.size() * sizeof(Vec3));
  mix(bonds.fn.data(), bonds.fn.size() * sizeof(double));
  const std::vector<Vec3> fs_rows = bonds.fs.rows();  // hashed as rows, as before the columns
  mix(fs_rows.data(), fs_rows.size() * sizeof(Vec3));
  mix(bonds.state.data(), bonds.state.size());
  mix(bonds.strength_scale.data(), bonds.strength_scale.size() * sizeof(double));
  mix(&step_index, sizeof step_index);
  mix(&time_s, sizeof time_s);
  return h;
}

}  // namespace conedem
