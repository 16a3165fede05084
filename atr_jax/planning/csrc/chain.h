// One annealing chain on GraspIt's budget, the whole loop in one function with the chain's
// state in registers: atr_jax.planning.anneal.run (init, step, _finish_iteration, finished, _record)
// over atr::evaluate (state.h). Shared by the CPU handler (a thread per chain: Solo, below) and
// the CUDA kernel (a group of threads per chain: cuda.cu's Lanes, a chain's tries and each try's
// queries spread over them). The random numbers are
// JAX's, bit for bit: threefry2x32 with jax_threefry_partitionable's split / fold_in /
// random_bits, and jax.random.uniform's mantissa trick, so a chain draws from the same keys as
// the JAX planner. The float math of a neighbour (log1p, expm1 in double on the CPU, below;
// pow, the C library's; CUDA's intrinsics) may differ from XLA's by an ulp: a chain's
// decisions equal the JAX planner's until such an ulp moves a state across a legality boundary
// or a Metropolis threshold (tests/test_native.py measures how often).
#pragma once

#include "state.h"

namespace atr {

constexpr int kMaxState = 72;  // anneal.N_POSE + DOFs held in registers / on the stack

// ------------------------------------------------------------------ JAX's threefry

struct Key { uint32_t a, b; };

ATR_HD uint32_t rotl(uint32_t v, int r) { return (v << r) | (v >> (32 - r)); }

// threefry2x32 of one counter pair (x0 = high word, x1 = low word), 20 rounds.
ATR_CALL void threefry(Key k, uint32_t x0, uint32_t x1, uint32_t* y0, uint32_t* y1) {
  const uint32_t ks[3] = {k.a, k.b, k.a ^ k.b ^ 0x1BD11BDAu};
  const int rot[2][4] = {{13, 15, 26, 6}, {17, 29, 16, 24}};
  x0 += ks[0];
  x1 += ks[1];
  for (int blk = 0; blk < 5; ++blk) {
    for (int r = 0; r < 4; ++r) {
      x0 += x1;
      x1 = rotl(x1, rot[blk & 1][r]);
      x1 ^= x0;
    }
    x0 += ks[(blk + 1) % 3];
    x1 += ks[(blk + 2) % 3] + (uint32_t)(blk + 1);
  }
  *y0 = x0;
  *y1 = x1;
}

// jax.random.fold_in(key, d) == jax.random.split(key, n)[d] (partitionable threefry).
ATR_HD Key fold_in(Key k, uint32_t d) {
  Key o;
  threefry(k, 0u, d, &o.a, &o.b);
  return o;
}

// Element i of jax.random.uniform(key, shape) in [0, 1) (float32; i = 0 for shape ()).
ATR_HD float uniform(Key k, uint32_t i) {
  uint32_t y0, y1;
  threefry(k, 0u, i, &y0, &y1);
  union { uint32_t u; float f; } cvt;
  cvt.u = ((y0 ^ y1) >> 9) | 0x3F800000u;
  return maxf(0.0f, cvt.f - 1.0f);
}

// ------------------------------------------------------------------ the search space

// Per-entry search space (anneal.SearchSpace) as a float blob: lower, upper, max_jump,
// default, free (0/1), circular (0/1), offset, clamp_lower, clamp_upper, each n floats.
constexpr int kSpaceFields = 9;
struct Space {
  const float* lower;
  const float* upper;
  const float* max_jump;
  const float* deflt;
  const float* free;
  const float* circular;
  const float* offset;
  const float* clamp_lower;
  const float* clamp_upper;
};

ATR_HD Space space_of(const float* blob, int64_t n) {
  return {blob,         blob + n,     blob + 2 * n, blob + 3 * n, blob + 4 * n,
          blob + 5 * n, blob + 6 * n, blob + 7 * n, blob + 8 * n};
}

// anneal.SearchSpace.configuration: the wrist pose and joints clip(offset + x) of a state x
// (variable i: configured).
ATR_HD float configured(const Space& sp, const float* x, int64_t i) {
  return clampf(sp.offset[i] + x[i], sp.clamp_lower[i], sp.clamp_upper[i]);
}

ATR_HD void configuration(const Space& sp, const float* x, int64_t n, float* q) {
  for (int64_t i = 0; i < n; ++i) q[i] = configured(sp, x, i);
}

// GraspIt's annealing constants (anneal.AnnealParams), 8 floats in field order.
struct Params { float t0, k0, y_c, y_dims, h_c, h_dims, nbr_adj, err_adj; };

ATR_HD float log_cooling(float t0, float c, float d, int32_t k) {
  return logf(t0) - c * powf((float)k, 1.0f / d);
}

ATR_HD float signf(float v) { return v > 0.0f ? 1.0f : (v < 0.0f ? -1.0f : 0.0f); }

ATR_HD float softplus(float v) {  // jax.nn.softplus = logaddexp(v, 0)
  float m = maxf(v, 0.0f);
  return m + log1pf(expf(-fabsf(v)));
}

// exp and log in double, branch-free so that the compiler vectorises a neighbour's loop over
// its variables (glibc's exp/log are calls, one variable at a time). Within ~2e-16 relative
// of the exact values, so their float roundings are the correctly rounded ones but for ~1e-8
// of the inputs. The CUDA build uses the device's intrinsics instead (expm1_pos, log1p_pos).
#if !defined(__CUDACC__)
inline double from_bits(uint64_t u) {
  double d;
  memcpy(&d, &u, sizeof d);
  return d;
}
inline uint64_t to_bits(double d) {
  uint64_t u;
  memcpy(&u, &d, sizeof u);
  return u;
}

// c[0] + x (c[1] + x (c[2] + ...)): Horner, unrolled (so the caller's loop still vectorises).
template <int N>
inline double horner(const double (&c)[N], double x) {
  double p = c[N - 1];
#pragma GCC unroll 32
  for (int j = N - 2; j >= 0; --j) p = p * x + c[j];
  return p;
}

// exp(d) for 0 <= d <= 709 (NaN: NaN): d = k ln2 + r with |r| <= ln2 / 2, a degree-13 Taylor
// polynomial of r (remainder < 2e-17), times 2^k.
inline double exp_d(double d) {
  constexpr double inv_fact[14] = {1.0,           1.0,          0.5,
                                   1.0 / 6,       1.0 / 24,     1.0 / 120,
                                   1.0 / 720,     1.0 / 5040,   1.0 / 40320,
                                   1.0 / 362880,  1.0 / 3628800, 1.0 / 39916800,
                                   1.0 / 479001600, 1.0 / 6227020800.0};
  const double shift = 0x1.8p52;  // rounds d / ln2 to an integer in the low mantissa bits
  const double t = d * 0x1.71547652b82fep0 + shift;
  const double kd = t - shift;
  const double r = (d - kd * 0x1.62e42fefa39efp-1) - kd * 0x1.abc9e3b39803fp-56;
  // 2^k from t's bits (k = kd: its low mantissa bits less shift's): integer lanes only, no
  // double -> int64 conversion (which AVX2 lacks), so the caller's loop still vectorises
  const uint64_t k = to_bits(t) - to_bits(shift);
  return horner(inv_fact, r) * from_bits((k + 1023u) << 52);
}

// log(w) for w >= 1 (+inf, NaN: themselves): w = m 2^e with m in [sqrt(1/2), sqrt(2)),
// log m = 2 atanh(f) with f = (m - 1) / (m + 1), |f| <= 0.172, the series to f^21 (remainder
// < 1e-17).
inline double log_d(double w) {
  constexpr double inv_odd[11] = {1.0,      1.0 / 3,  1.0 / 5,  1.0 / 7,  1.0 / 9, 1.0 / 11,
                                  1.0 / 13, 1.0 / 15, 1.0 / 17, 1.0 / 19, 1.0 / 21};
  const uint64_t bits = to_bits(w);
  // the biased exponent as a double by the 2^52 trick (exact: it is below 2^11), not an int64
  // -> double conversion (which AVX2 lacks)
  double e = (from_bits((bits >> 52) | 0x4330000000000000ull) - 0x1p52) - 1023.0;
  double m = from_bits((bits & 0x000fffffffffffffull) | 0x3ff0000000000000ull);
  const bool big = m > 1.4142135623730951;
  m = big ? 0.5 * m : m;
  e = big ? e + 1.0 : e;
  const double f = (m - 1.0) / (m + 1.0), f2 = f * f;
  const double v = e * 0x1.62e42fefa39efp-1 + 2.0 * f * horner(inv_odd, f2);
  return w < (double)INFINITY ? v : w;
}
#endif

// expm1 of x >= 0 in float: in double, a Taylor polynomial below 0.01 and exp(x) - 1 above
// (within 1 ulp of glibc's expm1f); the CUDA intrinsic on the device.
ATR_HD float expm1_pos(float x) {
#if defined(__CUDACC__)
  return expm1f(x);
#else
  const double d = x;
  constexpr double taylor[6] = {1.0, 0.5, 1.0 / 6, 1.0 / 24, 1.0 / 120, 1.0 / 720};
  const double small = d * horner(taylor, d);
  const double large = exp_d(d > 709.0 ? 709.0 : d) - 1.0;  // both computed: a select
                                                             // (inf in float above 88.7)
  return (float)(d < 1e-2 ? small : large);
#endif
}

// log1p of x >= 0 in float: in double, a Taylor polynomial below 1e-4 and log(1 + x) above
// (1 + x is exact in double there). Correctly rounded on 2e5 log-uniform samples of
// [1e-12, 1e6] (glibc's log1pf: within 0.76 ulp); the CUDA intrinsic on the device.
ATR_HD float log1p_pos(float x) {
#if defined(__CUDACC__)
  return log1pf(x);
#else
  const double d = x;
  constexpr double taylor[4] = {1.0, -0.5, 1.0 / 3, -0.25};
  const double small = d * horner(taylor, d);
  const double large = log_d(1.0 + d);
  return (float)(d < 1e-4 ? small : large);
#endif
}

// Ingber's s of a jump y in [-1, 1], with inv_t = exp(-log T) and log1p_1 = log1p(inv_t) (its
// value at |y| = 1, the usual case far from the limits: computed once per neighbour).
ATR_HD float ingber_s(float y, float inv_t, float log1p_1, float log_l) {
  const float a = fabsf(y), l = log1p_pos(a * inv_t);
  return signf(y) * (a == 1.0f ? log1p_1 : l) / log_l;
}

ATR_HD float floor_mod(float v, float p) {  // jnp.mod: the result takes the divisor's sign
  float r = fmodf(v, p);
  if (r != 0.0f && ((r < 0.0f) != (p < 0.0f))) r += p;
  return r;
}

// A neighbour's constants at log Ty (the same for every try of an iteration).
struct Nbr { float log_l, ty, inv_t, log1p_1; };

ATR_HD Nbr nbr_at(float log_ty) {
  const float inv_t = expf(-log_ty);
  return Nbr{softplus(-log_ty), expf(log_ty), inv_t, log1pf(inv_t)};
}

// Variable i's jump from x_i with the draw u: the free non-circular value (clamped; a fixed
// variable its lower limit) into *out, the unclamped one returned (the circular wrap's input).
ATR_CALL float jump(const Space& sp, const Nbr& c, int64_t i, float xi, float u, float* out) {
  const float lo = sp.lower[i], hi = sp.upper[i], mj = sp.max_jump[i];
  const bool circ = sp.circular[i] != 0.0f;
  const float a = clampf((lo - xi) / mj, -1.0f, 0.0f);
  const float b = clampf((hi - xi) / mj, 0.0f, 1.0f);
  const float sa = ingber_s(a, c.inv_t, c.log1p_1, c.log_l);
  const float sb = ingber_s(b, c.inv_t, c.log1p_1, c.log_l);
  const float s_lo = circ ? -1.0f : sa, s_hi = circ ? 1.0f : sb;
  const float s = s_lo + u * (s_hi - s_lo);
  const float v = xi + signf(s) * c.ty * expm1_pos(fabsf(s) * c.log_l) * mj;
  *out = sp.free[i] != 0.0f ? clampf(v, lo, hi) : lo;
  return v;
}

ATR_HD float wrap(const Space& sp, int64_t i, float v) {  // a free circular variable's value
  const float lo = sp.lower[i], hi = sp.upper[i];
  return clampf(lo + floor_mod(v - lo, hi - lo), lo, hi);
}

// anneal.neighbour of x (n values) with the constants c into out. Three loops: the draws
// (integer arithmetic), every variable as a free non-circular one (branch-free: selects, no
// calls, no int64 <-> double conversions, which AVX2 lacks; the compiler vectorises both),
// then the circular variables' wrap-around.
ATR_HD void neighbour(Key key, const float* x, const Space& sp, const Nbr& c, int64_t n,
                      float* out) {
  float us[kMaxState], vs[kMaxState];
  for (int64_t i = 0; i < n; ++i) us[i] = uniform(key, (uint32_t)i);
  for (int64_t i = 0; i < n; ++i) vs[i] = jump(sp, c, i, x[i], us[i], &out[i]);
  for (int64_t i = 0; i < n; ++i) {
    if (sp.circular[i] == 0.0f || sp.free[i] == 0.0f) continue;
    out[i] = wrap(sp, i, vs[i]);
  }
}

ATR_HD void neighbour(Key key, const float* x, const Space& sp, float log_ty, int64_t n,
                      float* out) {
  neighbour(key, x, sp, nbr_at(log_ty), n, out);
}

// Variable i of neighbour(key, x, sp, c, n, out), alone (the same value).
ATR_HD float neighbour_at(Key key, const float* x, const Space& sp, const Nbr& c, int64_t i) {
  float o;
  const float v = jump(sp, c, i, x[i], uniform(key, (uint32_t)i), &o);
  return sp.circular[i] == 0.0f || sp.free[i] == 0.0f ? o : wrap(sp, i, v);
}

// anneal.initial_state "random" (the configuration uniform within its clamp limits, less the
// offset) and "default".
ATR_HD void random_state(Key key, const Space& sp, int64_t n, float* out) {
  for (int64_t i = 0; i < n; ++i) {
    const float lo = sp.clamp_lower[i], hi = sp.clamp_upper[i];
    float v = (lo + uniform(key, (uint32_t)i) * (hi - lo)) - sp.offset[i];
    out[i] = sp.free[i] != 0.0f ? clampf(v, sp.lower[i], sp.upper[i]) : sp.lower[i];
  }
}

ATR_HD void default_state(const Space& sp, int64_t n, float* out) {
  for (int64_t i = 0; i < n; ++i) out[i] = sp.free[i] != 0.0f ? sp.deflt[i] : sp.lower[i];
}

// ------------------------------------------------------------------ one chain

constexpr int kInitDraws = 32;  // anneal.N_INIT_DRAWS
enum Init { kDefault = 0, kRandom = 1, kRandomLegal = 2 };

struct ChainSettings {  // anneal.ChainSettings, resolved
  int64_t n_steps, n_tries, init, record_every, draw_cap, n_blocks;
};

struct ChainOut {  // anneal.AnnealState (tries is 0 at the end) and the trace
  float* x;
  float* energy;
  int32_t* k;
  float* best_x;
  float* best_energy;
  int32_t* n_legal;
  int32_t* n_accept;
  int32_t* step;
  int32_t* steps_to_threshold;
  int32_t* n_draws;
  float* trace;
};

// The energy and legality of state x's configuration (n values), on the query group q
// (state.h: evaluate_on).
template <typename Q>
ATR_HD bool legal_energy(const Q& q, const Scene& sc, const Space& sp, const float* x, int64_t n,
                         float* e, int32_t* hint) {
  float c[kMaxState];
  configuration(sp, x, n, c);
  Result r = evaluate_on(q, sc, c, hint);
  *e = r.energy;
  return r.legal;
}

// The legality tests that stopped a chain's recent illegal states, the most recent first (-1:
// none): a chain's illegal tries mostly fail one of a few tests (the fingertips against the
// object as the chain cools), so try_neighbour runs these first. ATR_HINTS (a build may set
// it) is how many are kept; 1 keeps the last one only.
#ifndef ATR_HINTS
#define ATR_HINTS 8
#endif
constexpr int kHints = ATR_HINTS;
struct Hints { int32_t t[kHints]; };

ATR_HD void hints_clear(Hints* h) {
  for (int k = 0; k < kHints; ++k) h->t[k] = -1;
}

// Test t to the front (the oldest drops out if t was not held).
ATR_HD void hints_front(Hints* h, int32_t t) {
  int k = 0;
  while (k < kHints - 1 && h->t[k] != t) ++k;
  for (; k > 0; --k) h->t[k] = h->t[k - 1];
  h->t[0] = t;
}

// One try of an iteration: the neighbour of x drawn with `key` into cand, then its legality
// and energy on the query group q: neighbour() then legal_energy(), the same state and energy
// (a state is legal when every test passes, in any order). On a group of several threads each
// draws every width()-th variable (neighbour_at: each variable has its own counter, so the
// values are neighbour()'s) and they exchange them. The hints' tests run first, on the frames
// they read alone (their bodies and ancestors, test_bodies), and a failing one ends the try
// there; only then come the other frames the group's rank reads (`bodies`: lane_bodies) and
// its tests. A failed test goes to the hints' front.
template <typename Q>
ATR_HD bool try_neighbour(const Q& q, const Scene& sc, const Space& sp, Key key,
                          const float* x, const Nbr& nb, int64_t n, uint64_t bodies,
                          float* cand, float* e, Hints* hints) {
  const int w = q.width();
  if (w == 1) {
    neighbour(key, x, sp, nb, n, cand);
  } else {
    for (int64_t i0 = 0; i0 < n; i0 += w) {
      const int64_t i = i0 + q.rank();
      const float v = i < n ? neighbour_at(key, x, sp, nb, i) : 0.0f;
      for (int j = 0; j < w && i0 + j < n; ++j) cand[i0 + j] = q.shfl(v, j);
    }
  }
  float c[kMaxState];
  configuration(sp, cand, n, c);
  V3 xpos[kMaxBodies];
  M3 xmat[kMaxBodies];
  uint64_t done = 0;
  const Sizes& s = sc.s;
  const int64_t n_tests = s.n_pairs + s.n_distal + s.n_spheres;
  *e = INFINITY;
  bool hinted = false;  // some hint was tested (and passed)
  if (w == 1) {
    uint64_t want = 0;
    for (int k = 0; k < kHints; ++k) {
      if (hints->t[k] >= 0 && hints->t[k] < n_tests) want |= test_bodies(sc, hints->t[k]);
    }
    if (want) {
      hinted = true;
      forward_some(sc, c, xpos, xmat, want, &done);
      for (int k = 0; k < kHints; ++k) {
        const int32_t t = hints->t[k];
        if (t >= 0 && t < n_tests && !passes(sc, t, xpos, xmat)) {
          hints_front(hints, t);
          return false;
        }
      }
    }
  } else {  // rank r tests hints r, r + w, ... on their own frames; the lowest failing one wins
    hinted = hints->t[0] >= 0;
    for (int k0 = 0; k0 < kHints && hinted; k0 += w) {
      const int k = k0 + q.rank();
      const int32_t t = k < kHints ? hints->t[k] : -1;
      bool fail = false;
      if (t >= 0 && t < n_tests) {
        forward_some(sc, c, xpos, xmat, test_bodies(sc, t), &done);
        fail = !passes(sc, t, xpos, xmat);
      }
      const int src = q.first(fail);
      if (src >= 0) {
        hints_front(hints, (int32_t)q.shfl((int)t, src));
        return false;
      }
    }
  }
  if (!within_limits(sc, c)) return false;
  forward_some(sc, c, xpos, xmat, bodies, &done);
  int32_t hint = hints->t[0];  // passed: the tests skip it
  const Result r = evaluate_frames_on(q, sc, xpos, xmat, &hint, hinted);
  if (hint != hints->t[0]) hints_front(hints, hint);
  *e = r.energy;
  return r.legal;
}

// The lanes that run one chain together (the CPU: one, Solo; CUDA: a power of two up to a
// warp, cuda.cu's Lanes; cpu.cc's EmulatedLanes). Every lane of a chain holds the same state
// and makes the same decisions. The lanes form slots() slots of equal query groups
// (state.h: One, evaluate_split), and the tries of an iteration (and the initial draws) are
// spread over the slots: try j in slot j % slots() of round j / slots(), every lane of a slot
// evaluating that try together (query()), and the first legal try of the first round with one
// wins, exactly the sequential order's choice. first() is the lowest slot whose flag is set
// (-1: none; a slot's lanes hold the same flag), bcast() a slot's value in every lane,
// writer() the one lane that writes the chain's results.
struct Solo {
  ATR_HD int slot() const { return 0; }
  ATR_HD int slots() const { return 1; }
  ATR_HD bool writer() const { return true; }
  ATR_HD int first(bool flag) const { return flag ? 0 : -1; }
  ATR_HD float bcast(float v, int) const { return v; }
  ATR_HD One query() const { return One{}; }
};

// anneal.run of one chain with key `key` on the lanes `g`; the results go to element `m` of
// `out` (written by lane 0).
template <typename Group>
ATR_HD void run_chain(const Group& g, Key key, const Scene& sc, const Space& sp,
                      const Params& pr, float threshold, const ChainSettings& cs, int64_t n,
                      const ChainOut& out, int64_t m) {
  const Key key_init = fold_in(key, 0u), key_steps = fold_in(key, 1u);  // split(key)
  float x[kMaxState], best[kMaxState], cand[kMaxState];
  int32_t hint = -1;  // the legality test that stopped the last illegal initial draw
  const auto q = g.query();  // this lane's slot
  // the frames this lane's queries read (every body for a lone thread)
  const uint64_t bodies = lane_bodies(sc, q.width(), q.rank());
  // the initial state
  if (cs.init == kRandomLegal) {
    bool found = false;
    for (int r0 = 0; r0 < kInitDraws && !found; r0 += g.slots()) {
      const int j = r0 + g.slot();
      bool legal = false;
      if (j < kInitDraws) {
        random_state(fold_in(key_init, (uint32_t)j), sp, n, cand);
        float e;
        legal = legal_energy(q, sc, sp, cand, n, &e, &hint);
      }
      const int src = g.first(legal);
      if (src >= 0) {
        found = true;
        for (int64_t i = 0; i < n; ++i) x[i] = g.bcast(cand[i], src);
      }
    }
    if (!found) default_state(sp, n, x);
  } else if (cs.init == kRandom) {
    random_state(key_init, sp, n, x);
  } else {
    default_state(sp, n, x);
  }
  for (int64_t i = 0; i < n; ++i) best[i] = x[i];
  Hints hints;
  hints_clear(&hints);
  hints.t[0] = hint;
  const bool writer = g.writer();
  float* trace = out.trace + m * cs.n_blocks;
  if (writer) {
    for (int64_t t = 0; t < cs.n_blocks; ++t) trace[t] = INFINITY;
  }
  float energy = INFINITY, best_energy = INFINITY;
  int32_t k = (int32_t)pr.k0, n_legal = 0, n_accept = 0, step = 0, to_threshold = -1;
  int64_t n_draws = 0;
  const float log_nbr = logf(pr.nbr_adj);
  while (!(n_legal >= cs.n_steps || n_draws >= cs.draw_cap)) {
    const Key key_it = fold_in(key_steps, (uint32_t)step);
    const Key key_nbr = fold_in(key_it, 0u), key_accept = fold_in(key_it, 1u);
    const float log_ty = log_cooling(pr.t0, pr.y_c, pr.y_dims, k) + log_nbr;
    const float log_th = log_cooling(pr.t0, pr.h_c, pr.h_dims, k);
    const Nbr nb = nbr_at(log_ty);
    bool found = false;
    float e_new = 0.0f;
    int64_t draws = cs.n_tries;
    int src = -1;
    for (int64_t r0 = 0; r0 < cs.n_tries; r0 += g.slots()) {
      const int64_t j = r0 + g.slot();
      bool legal = false;
      float e = 0.0f;
      if (j < cs.n_tries) {
        legal = try_neighbour(q, sc, sp, fold_in(key_nbr, (uint32_t)j), x, nb, n, bodies, cand,
                              &e, &hints);
      }
      src = g.first(legal);
      if (src >= 0) {
        found = true;
        e_new = g.bcast(e, src);
        draws = r0 + src + 1;
        break;
      }
    }
    const float log_u = logf(uniform(key_accept, 0u));
    const float log_p = pr.err_adj * (energy - e_new) * expf(-log_th);
    const bool accept = found && ((e_new < energy) || (log_u < log_p));
    const bool better = accept && (e_new < best_energy);
    if (accept) {
      for (int64_t i = 0; i < n; ++i) x[i] = cand[i] = g.bcast(cand[i], src);
      energy = e_new;
      ++n_accept;
    }
    if (better) {
      for (int64_t i = 0; i < n; ++i) best[i] = cand[i];
      best_energy = e_new;
    }
    ++step;
    if (found) {
      ++n_legal;
      ++k;
    }
    if (to_threshold < 0 && best_energy < threshold) to_threshold = n_legal;
    n_draws += draws;
    if (writer && found && cs.n_blocks > 0 && n_legal % cs.record_every == 0) {
      const int64_t at = n_legal / cs.record_every - 1;
      if (at < cs.n_blocks) trace[at] = best_energy;
    }
  }
  if (!writer) return;
  for (int64_t i = 0; i < n; ++i) {
    out.x[m * n + i] = x[i];
    out.best_x[m * n + i] = best[i];
  }
  out.energy[m] = energy;
  out.k[m] = k;
  out.best_energy[m] = best_energy;
  out.n_legal[m] = n_legal;
  out.n_accept[m] = n_accept;
  out.step[m] = step;
  out.steps_to_threshold[m] = to_threshold;
  out.n_draws[m] = (int32_t)n_draws;
}

// ------------------------------------------------------------------ a batch of chains

struct PlanOperands {
  Batch bt;  // keys, float blob, field, cells, space, params, threshold
  int64_t total, n;
  Layout lay;
};

struct PlanData {
  const uint32_t* keys;
  const float* fblob;
  const int32_t* iblob;
  const float* field;
  const uint16_t* cells;
  const float* space;
  const float* params;
  const float* threshold;
};

// The shapes of atr_native_plan's operands checked, and its batch (host side).
template <typename Dims>
inline const char* plan_operands(const Dims& kd, const Dims& fd, const Dims& gd, const Dims& cd,
                                 const Dims& sd, const Dims& pd, const Dims& td, int64_t n_int,
                                 const Dims& sizes_attr, const Dims& chain_attr, Sizes* sizes,
                                 ChainSettings* cs, PlanOperands* po) {
  if (!sizes_from(sizes_attr.begin(), (int64_t)sizes_attr.size(), sizes)) {
    return "atr_native_plan: wrong number of sizes";
  }
  if (chain_attr.size() != 6) return "atr_native_plan: wrong number of chain settings";
  const int64_t* c = chain_attr.begin();
  *cs = ChainSettings{c[0], c[1], c[2], c[3], c[4], c[5]};
  const Dims* ops[7] = {&kd, &fd, &gd, &cd, &sd, &pd, &td};
  const int core[7] = {1, 1, 2, 2, 1, 1, 0};
  const int rank = (int)td.size();
  if (const char* why = batch_of(ops, core, 7, rank, &po->bt, &po->total)) return why;
  po->n = kPose + sizes->n_dof;
  po->lay = layout(*sizes);
  if (kd[rank] != 2 || fd[rank] != po->lay.n_float || n_int != po->lay.n_int ||
      sd[rank] != kSpaceFields * po->n || pd[rank] != 8 || po->n > kMaxState ||
      sizes->n_bodies > kMaxBodies || (cs->n_blocks > 0 && cs->record_every <= 0)) {
    return "atr_native_plan: table sizes do not match the scene";
  }
  return nullptr;
}

template <typename Group>
ATR_HD void plan_one(const Group& g, const PlanOperands& po, const PlanData& d,
                     const Sizes& sizes, const ChainSettings& cs, const ChainOut& out,
                     int64_t m) {
  int64_t off[kMaxOps];
  offsets(po.bt, m, off);
  Scene sc{sizes, po.lay, d.fblob + off[1], d.iblob, d.field + off[2], d.cells + off[3]};
  const float* p = d.params + off[5];
  Params pr{p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]};
  Key key{d.keys[off[0]], d.keys[off[0] + 1]};
  run_chain(g, key, sc, space_of(d.space + off[4], po.n), pr, d.threshold[off[6]], cs, po.n,
            out, m);
}

}  // namespace atr
