// One planner state's contact energy and legality, as one C++ function shared by the CPU
// handler (cpu.cc) and the CUDA kernel (cuda.cu): the same arithmetic as
// atr_jax.planning.energy.energy_and_legality over atr_jax.grasp.evaluate.state_energy's state layout
// (wrist position relative to the object's centre of mass, GraspIt's rotation variables, the
// joint angles). The Python side (atr_jax/planning/native.py) packs the scene's small tables into one
// float blob and one int blob in the order of `Layout` below; the two grids travel as their
// own buffers. Tests: tests/test_native.py against the JAX kernels on 1e5 states.
#pragma once

#include <cmath>
#include <cstring>
#include <cstdint>
#if defined(__F16C__) && !defined(__CUDACC__)
#include <immintrin.h>
#endif
#if defined(__CUDACC__)
#include <cuda_fp16.h>
#endif

#if defined(__CUDACC__)
#define ATR_HD __host__ __device__ __forceinline__
#else
#define ATR_HD inline
#endif
// The larger functions called from several places of the planner's loop: with ATR_NOINLINE=1
// the CUDA build keeps one copy of each (calls) instead of inlining every call site, so the
// planner kernel's code shrinks (instruction-cache misses: a warp's loop runs through all of
// it); the CPU build inlines them either way.
#ifndef ATR_NOINLINE
#define ATR_NOINLINE 0
#endif
#if defined(__CUDACC__) && ATR_NOINLINE
#define ATR_CALL __host__ __device__ __noinline__
#else
#define ATR_CALL ATR_HD
#endif

namespace atr {

constexpr float kMM = 1000.0f;       // energy.MM
constexpr float kAlign = 50.0f;      // energy.ALIGN_WEIGHT
constexpr float kLimitTol = 1e-5f;   // energy.LIMIT_TOL
constexpr float kFar = 1e3f;         // distance.FAR
constexpr int kPose = 6;             // anneal.N_POSE
constexpr int kMaxBodies = 64;       // frames kept on the stack per state
// Queries loaded together (group centres, contact sites): their loads overlap on a CPU. A build
// may set it (-DATR_QUERY_BATCH=n in $ATR_NATIVE_FLAGS, native.py): each query held costs a GPU
// thread ~180 bytes of local memory (the CUDA energy kernel; the CUDA planner's evaluate_split
// holds none).
#ifndef ATR_QUERY_BATCH
#define ATR_QUERY_BATCH 32
#endif
constexpr int kBatch = ATR_QUERY_BATCH;
// The CUDA build reads the two grids through the read-only data cache (__ldg; a node of the
// energy grid as one 16-byte load): -DATR_LDG=0 for plain loads.
#ifndef ATR_LDG
#define ATR_LDG 1
#endif
constexpr int kMaxGroupSize = 8;     // spheres of a group held at once (native.GROUP_SIZE)

// Sizes of a scene (the FFI attributes), and where each table starts in the blobs.
struct Sizes {
  int64_t n_bodies, n_sites, n_spheres, n_capsules, n_pairs, n_distal, n_planes, n_dof;
  int64_t fx, fy, fz, f_channels;  // the energy grid's shape and channels (1 or 4)
  int64_t cx, cy, cz;              // the penetration grid's node shape
  int64_t general;                 // 1: joints with slide/reference (MJCF hands)
  int64_t n_groups;                // sphere groups of the penetration test (native.sphere_groups)
};

constexpr int kNumSizes = 17;  // the fields of Sizes, in order (native.py's SIZE_NAMES)

ATR_HD bool sizes_from(const int64_t* v, int64_t n, Sizes* s) {
  if (n != kNumSizes) return false;
  int64_t* dst[kNumSizes] = {&s->n_bodies, &s->n_sites, &s->n_spheres, &s->n_capsules,
                             &s->n_pairs,  &s->n_distal, &s->n_planes, &s->n_dof,
                             &s->fx,       &s->fy,       &s->fz,       &s->f_channels,
                             &s->cx,       &s->cy,       &s->cz,       &s->general,
                             &s->n_groups};
  for (int k = 0; k < kNumSizes; ++k) *dst[k] = v[k];
  return true;
}

struct Layout {  // offsets into the float blob (f) and the int blob (i)
  int64_t body_pos, body_rot, joint_axis, joint_ref, joint_rk, joint_rkk, joint_rk_pos,
      joint_rkk_pos, site_pos, site_normal;
  int64_t field_rot, field_origin, field_inv, cell_rot, cell_origin, cell_inv;
  int64_t plane_normal, plane_offset, plane_valid, sphere_pos, sphere_radius;
  int64_t cap_a, cap_b, cap_radius, palm_radius, palm_thickness, com, lower, upper,
      group_centre, group_threshold, n_float;
  int64_t parent, joint_dof, joint_slide, site_body, sphere_body, capsule_body, pairs, distal,
      group_body, group_start, unit_order, n_int;
};

ATR_HD Layout layout(const Sizes& s) {
  Layout l{};
  int64_t o = 0;
  l.body_pos = o; o += 3 * s.n_bodies;
  l.body_rot = o; o += 9 * s.n_bodies;
  l.joint_axis = o; o += 3 * s.n_bodies;
  l.joint_ref = o; o += s.n_bodies;
  l.joint_rk = o; o += 9 * s.n_bodies;
  l.joint_rkk = o; o += 9 * s.n_bodies;
  l.joint_rk_pos = o; o += 3 * s.n_bodies;
  l.joint_rkk_pos = o; o += 3 * s.n_bodies;
  l.site_pos = o; o += 3 * s.n_sites;
  l.site_normal = o; o += 3 * s.n_sites;
  l.field_rot = o; o += 9;
  l.field_origin = o; o += 3;
  l.field_inv = o; o += 3;
  l.cell_rot = o; o += 9;
  l.cell_origin = o; o += 3;
  l.cell_inv = o; o += 3;
  l.plane_normal = o; o += 3 * s.n_planes;
  l.plane_offset = o; o += s.n_planes;
  l.plane_valid = o; o += s.n_planes;
  l.sphere_pos = o; o += 3 * s.n_spheres;
  l.sphere_radius = o; o += s.n_spheres;
  l.cap_a = o; o += 3 * s.n_capsules;
  l.cap_b = o; o += 3 * s.n_capsules;
  l.cap_radius = o; o += s.n_capsules;
  l.palm_radius = o; o += 1;
  l.palm_thickness = o; o += 1;
  l.com = o; o += 3;
  l.lower = o; o += s.n_dof;
  l.upper = o; o += s.n_dof;
  l.group_centre = o; o += 3 * s.n_groups;
  l.group_threshold = o; o += s.n_groups;
  l.n_float = o;
  o = 0;
  l.parent = o; o += s.n_bodies;
  l.joint_dof = o; o += s.n_bodies;
  l.joint_slide = o; o += s.n_bodies;
  l.site_body = o; o += s.n_sites;
  l.sphere_body = o; o += s.n_spheres;
  l.capsule_body = o; o += s.n_capsules;
  l.pairs = o; o += 2 * s.n_pairs;
  l.distal = o; o += s.n_distal;
  l.group_body = o; o += s.n_groups;
  l.group_start = o; o += s.n_groups + 1;
  l.unit_order = o; o += s.n_pairs + s.n_distal + s.n_groups;
  l.n_int = o;
  return l;
}

// ------------------------------------------------------------------ small vector algebra

struct V3 { float x, y, z; };
struct M3 { float m[9]; };  // row-major

ATR_HD V3 v3(const float* p) { return {p[0], p[1], p[2]}; }
ATR_HD V3 add(V3 a, V3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
ATR_HD V3 sub(V3 a, V3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
ATR_HD V3 scale(V3 a, float s) { return {a.x * s, a.y * s, a.z * s}; }
ATR_HD V3 mul(V3 a, V3 b) { return {a.x * b.x, a.y * b.y, a.z * b.z}; }
ATR_HD float dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
ATR_HD float norm(V3 a) { return sqrtf(dot(a, a)); }

ATR_HD M3 m3(const float* p) {
  M3 r;
  for (int i = 0; i < 9; ++i) r.m[i] = p[i];
  return r;
}
ATR_HD V3 mv(const M3& a, V3 v) {  // a @ v
  return {a.m[0] * v.x + a.m[1] * v.y + a.m[2] * v.z,
          a.m[3] * v.x + a.m[4] * v.y + a.m[5] * v.z,
          a.m[6] * v.x + a.m[7] * v.y + a.m[8] * v.z};
}
ATR_HD V3 mtv(const M3& a, V3 v) {  // a.T @ v
  return {a.m[0] * v.x + a.m[3] * v.y + a.m[6] * v.z,
          a.m[1] * v.x + a.m[4] * v.y + a.m[7] * v.z,
          a.m[2] * v.x + a.m[5] * v.y + a.m[8] * v.z};
}
ATR_HD M3 mm(const M3& a, const M3& b) {  // a @ b
  M3 r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      r.m[3 * i + j] = a.m[3 * i] * b.m[j] + a.m[3 * i + 1] * b.m[3 + j] + a.m[3 * i + 2] * b.m[6 + j];
  return r;
}

// Rodrigues, as kinematics.axis_angle_matrix: I + sin(a) K + (1 - cos a) K K.
ATR_HD M3 axis_angle(V3 k, float angle) {
  float s = sinf(angle), c = 1.0f - cosf(angle);
  float K[9] = {0.0f, -k.z, k.y, k.z, 0.0f, -k.x, -k.y, k.x, 0.0f};
  M3 r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      float kk = K[3 * i] * K[j] + K[3 * i + 1] * K[3 + j] + K[3 * i + 2] * K[6 + j];
      r.m[3 * i + j] = (i == j ? 1.0f : 0.0f) + s * K[3 * i + j] + c * kk;
    }
  return r;
}

// min/max: single instructions on the CPU (the C library's fminf/fmaxf are calls there, as
// their NaN rule differs from minss/maxss); they differ from fminf/fmaxf only for NaNs.
#if defined(__CUDACC__)
ATR_HD float minf(float a, float b) { return fminf(a, b); }
ATR_HD float maxf(float a, float b) { return fmaxf(a, b); }
#else
ATR_HD float minf(float a, float b) { return b < a ? b : a; }
ATR_HD float maxf(float a, float b) { return b > a ? b : a; }
#endif

ATR_HD float clampf(float v, float lo, float hi) { return minf(maxf(v, lo), hi); }

ATR_HD float half_to_float(uint16_t h) {  // IEEE binary16 -> float32 (exact)
  uint32_t sign = (uint32_t)(h & 0x8000u) << 16, exp = (h >> 10) & 0x1fu, man = h & 0x3ffu;
  uint32_t bits;
  if (exp == 0) {
    if (man == 0) {
      bits = sign;
    } else {  // subnormal: renormalise
      int e = -1;
      do { ++e; man <<= 1; } while ((man & 0x400u) == 0);
      bits = sign | ((uint32_t)(127 - 15 - e) << 23) | ((man & 0x3ffu) << 13);
    }
  } else if (exp == 31) {
    bits = sign | 0x7f800000u | (man << 13);
  } else {
    bits = sign | ((exp + 127 - 15) << 23) | (man << 13);
  }
  union { uint32_t u; float f; } cvt;
  cvt.u = bits;
  return cvt.f;
}

// distance._trilinear on 8 corners c (order dx dy dz = 000 001 010 011 100 101 110 111).
ATR_HD float trilinear(V3 f, const float* c, V3* grad) {
  float c00 = c[0] + f.z * (c[1] - c[0]);
  float c01 = c[2] + f.z * (c[3] - c[2]);
  float c10 = c[4] + f.z * (c[5] - c[4]);
  float c11 = c[6] + f.z * (c[7] - c[6]);
  float c0 = c00 + f.y * (c01 - c00);
  float c1 = c10 + f.y * (c11 - c10);
  if (grad) {
    float d0 = (c[1] - c[0]) + f.y * ((c[3] - c[2]) - (c[1] - c[0]));
    float d1 = (c[5] - c[4]) + f.y * ((c[7] - c[6]) - (c[5] - c[4]));
    *grad = {c1 - c0, (c01 - c00) + f.x * ((c11 - c10) - (c01 - c00)), d0 + f.x * (d1 - d0)};
  }
  return c0 + f.x * (c1 - c0);
}

// Grid coordinates: g, its clamp gc into the node box, the cell's lower node i0 and fraction.
struct Cell { V3 g, gc, f; int ix, iy, iz; };

ATR_HD Cell cell_of(const M3& rot, V3 origin, V3 inv, V3 p, int64_t nx, int64_t ny, int64_t nz) {
  Cell c;
  c.g = mul(mv(rot, sub(p, origin)), inv);
  V3 up = {(float)(nx - 1), (float)(ny - 1), (float)(nz - 1)};
  c.gc = {clampf(c.g.x, 0.0f, up.x), clampf(c.g.y, 0.0f, up.y), clampf(c.g.z, 0.0f, up.z)};
  V3 i0 = {minf(floorf(c.gc.x), up.x - 1.0f), minf(floorf(c.gc.y), up.y - 1.0f),
           minf(floorf(c.gc.z), up.z - 1.0f)};
  c.f = sub(c.gc, i0);
  c.ix = (int)i0.x; c.iy = (int)i0.y; c.iz = (int)i0.z;
  return c;
}

ATR_HD float outside_length(const Cell& c, V3 inv) {
  V3 o = {(c.g.x - c.gc.x) / inv.x, (c.g.y - c.gc.y) / inv.y, (c.g.z - c.gc.z) / inv.z};
  return dot(o, o);
}

// ------------------------------------------------------------------ the scene of one state

struct Scene {
  Sizes s;
  Layout l;
  const float* f;         // the float blob
  const int32_t* i;       // the int blob
  const float* field;     // energy grid values (fx*fy*fz, f_channels)
  const uint16_t* cells;  // penetration grid corners ((cx-1)(cy-1)(cz-1), 8) float16
};

// The queries of a state are independent, so each stage first computes every query's grid
// cell and starts fetching its corners (begin_*), then evaluates them (end_load): the memory
// latencies overlap, on a CPU core as in a GPU thread.

// The penetration grid's cell of p; its 8 float16 corners (one 16-byte load, aligned).
ATR_HD Cell collide_cell(const Scene& sc, V3 p) {
  const Sizes& s = sc.s;
  return cell_of(m3(sc.f + sc.l.cell_rot), v3(sc.f + sc.l.cell_origin), v3(sc.f + sc.l.cell_inv),
                 p, s.cx, s.cy, s.cz);
}

struct alignas(16) Corners16 { uint16_t h[8]; };

ATR_HD const uint16_t* cell_corners(const Scene& sc, const Cell& c) {  // its row of the grid
  const Sizes& s = sc.s;
  return sc.cells + 8 * (((int64_t)c.ix * (s.cy - 1) + c.iy) * (s.cz - 1) + c.iz);
}

ATR_HD Corners16 load_corners(const Scene& sc, const Cell& c) {
#if defined(__CUDA_ARCH__) && ATR_LDG
  const uint4 u = __ldg(reinterpret_cast<const uint4*>(cell_corners(sc, c)));  // aligned
  Corners16 r;
  memcpy(r.h, &u, sizeof r.h);
  return r;
#elif defined(__CUDACC__)
  return *reinterpret_cast<const Corners16*>(cell_corners(sc, c));  // device buffers: aligned
#else
  Corners16 r;
  memcpy(r.h, cell_corners(sc, c), sizeof r.h);
  return r;
#endif
}

// A stage's first pass over its queries: on the device it loads each query's corners (into
// `slot`), on a CPU it only requests their cache lines (a prefetch retires at once, so every
// request is in flight together; a load would hold the core's reorder buffer) and the second
// pass loads them (end_load).
ATR_HD void begin_corners(const Scene& sc, const Cell& c, Corners16* slot) {
#if defined(__CUDACC__)
  *slot = load_corners(sc, c);
#else
  __builtin_prefetch(cell_corners(sc, c));
  (void)slot;
#endif
}

// The second pass's corners: the device's first-pass load, or on a CPU the load now (`load`:
// load_corners or load_field).
template <typename T, typename Load>
ATR_HD T end_load(const Scene& sc, const Cell& c, const T& slot, Load load) {
#if defined(__CUDACC__)
  (void)sc; (void)c; (void)load;
  return slot;
#else
  (void)slot;
  return load(sc, c);
#endif
}

// distance.cell_distance of the penetration grid plus distance.plane_distance, from p's cell
// and corners.
ATR_CALL float collide_value(const Scene& sc, V3 p, const Cell& c, const Corners16& h) {
  const Sizes& s = sc.s;
  float corner[8];
#if defined(__F16C__) && !defined(__CUDACC__)
  _mm256_storeu_ps(corner, _mm256_cvtph_ps(_mm_load_si128((const __m128i*)h.h)));
#elif defined(__CUDA_ARCH__)
  for (int k = 0; k < 8; ++k) corner[k] = __half2float(__ushort_as_half(h.h[k]));  // exact
#else
  for (int k = 0; k < 8; ++k) corner[k] = half_to_float(h.h[k]);
#endif
  float d = trilinear(c.f, corner, nullptr) + sqrtf(outside_length(c, v3(sc.f + sc.l.cell_inv)));
  float dp = kFar;
  for (int64_t k = 0; k < s.n_planes; ++k) {
    if (sc.f[sc.l.plane_valid + k] == 0.0f) continue;
    float v = dot(v3(sc.f + sc.l.plane_normal + 3 * k), p) - sc.f[sc.l.plane_offset + k];
    dp = minf(dp, v);
  }
  return minf(d, dp);
}

ATR_HD float collide_distance(const Scene& sc, V3 p) {
  const Cell c = collide_cell(sc, p);
  return collide_value(sc, p, c, load_corners(sc, c));
}

// The energy grid's cell of p and its 8 corners' channels (1 or 4 floats each).
ATR_HD Cell field_cell(const Scene& sc, V3 p) {
  const Sizes& s = sc.s;
  return cell_of(m3(sc.f + sc.l.field_rot), v3(sc.f + sc.l.field_origin),
                 v3(sc.f + sc.l.field_inv), p, s.fx, s.fy, s.fz);
}

struct alignas(16) FieldCorners { float v[8][4]; };  // corner k, channel ch

ATR_HD int64_t field_node(const Scene& sc, const Cell& c) {  // the cell's lower corner node
  const Sizes& s = sc.s;
  return ((int64_t)c.ix * s.fy + c.iy) * s.fz + c.iz;
}

ATR_HD FieldCorners load_field(const Scene& sc, const Cell& c) {
  const Sizes& s = sc.s;
  const int64_t nz = s.fz, nyz = s.fy * s.fz, C = s.f_channels, base = field_node(sc, c);
  const int64_t offs[8] = {0, 1, nz, nz + 1, nyz, nyz + 1, nyz + nz, nyz + nz + 1};
  FieldCorners r;
  for (int k = 0; k < 8; ++k) {
    const float* src = sc.field + (base + offs[k]) * C;
    if (C == 4) {
#if defined(__CUDA_ARCH__) && ATR_LDG
      const float4 v = __ldg(reinterpret_cast<const float4*>(src));  // a node's 16 bytes
      r.v[k][0] = v.x;
      r.v[k][1] = v.y;
      r.v[k][2] = v.z;
      r.v[k][3] = v.w;
#else
      for (int ch = 0; ch < 4; ++ch) r.v[k][ch] = src[ch];
#endif
    } else {
      r.v[k][0] = src[0];
    }
  }
  return r;
}

ATR_HD void begin_field(const Scene& sc, const Cell& c, FieldCorners* slot) {
#if defined(__CUDACC__)
  *slot = load_field(sc, c);
#else
  const Sizes& s = sc.s;
  const int64_t nz = s.fz, nyz = s.fy * s.fz, C = s.f_channels, base = field_node(sc, c);
  const int64_t offs[4] = {0, nz, nyz, nyz + nz};  // each with its +1 neighbour along z
  for (int k = 0; k < 4; ++k) {
    __builtin_prefetch(sc.field + (base + offs[k]) * C);
    __builtin_prefetch(sc.field + (base + offs[k] + 2) * C - 1);
  }
  (void)slot;
#endif
}

// distance.grid_distance_and_normal followed by energy._terms: one contact's |p| + alignment,
// from p's cell and corners.
ATR_HD float contact_value(const Scene& sc, V3 p, V3 pad, const Cell& c, const FieldCorners& fc) {
  const Sizes& s = sc.s;
  M3 rot = m3(sc.f + sc.l.field_rot);
  V3 origin = v3(sc.f + sc.l.field_origin), inv = v3(sc.f + sc.l.field_inv);
  float corner[8];
  for (int k = 0; k < 8; ++k) corner[k] = fc.v[k][0];
  V3 grad;
  float value = trilinear(c.f, corner, &grad);
  V3 n;
  if (s.f_channels == 4) {
    float comp[3];
    for (int ch = 1; ch < 4; ++ch) {
      for (int k = 0; k < 8; ++k) corner[k] = fc.v[k][ch];
      comp[ch - 1] = trilinear(c.f, corner, nullptr);
    }
    n = {comp[0], comp[1], comp[2]};
  } else {
    n = mtv(rot, mul(grad, inv));
  }
  n = scale(n, 1.0f / maxf(norm(n), 1e-12f));
  float d = value;
  if (outside_length(c, inv) > 0.0f) {
    V3 gcw = {c.gc.x / inv.x, c.gc.y / inv.y, c.gc.z / inv.z};
    V3 surface = sub(add(mtv(rot, gcw), origin), scale(n, value));
    V3 v = sub(p, surface);
    float dv = norm(v);
    d = dv;
    n = scale(v, 1.0f / maxf(dv, 1e-12f));
  }
  float sign = d > 0.0f ? 1.0f : (d < 0.0f ? -1.0f : 0.0f);
  float cos = -sign * dot(pad, n);
  return fabsf(d) * kMM + kAlign * (1.0f - cos);
}

// energy.segment_distance (Ericson 5.1.9, branch-free as the JAX kernel).
ATR_HD float segment_distance(V3 p1, V3 q1, V3 p2, V3 q2) {
  V3 d1 = sub(q1, p1), d2 = sub(q2, p2), r = sub(p1, p2);
  float a = dot(d1, d1), e = dot(d2, d2), f = dot(d2, r), c = dot(d1, r), b = dot(d1, d2);
  float denom = a * e - b * b;
  float s = denom > 1e-12f * a * e ? clampf((b * f - c * e) / maxf(denom, 1e-30f), 0.0f, 1.0f)
                                   : 0.0f;
  float t = (b * s + f) / maxf(e, 1e-30f);
  if (t < 0.0f) s = clampf(-c / maxf(a, 1e-30f), 0.0f, 1.0f);
  if (t > 1.0f) s = clampf((b - c) / maxf(a, 1e-30f), 0.0f, 1.0f);
  t = clampf(t, 0.0f, 1.0f);
  return norm(sub(add(p1, scale(d1, s)), add(p2, scale(d2, t))));
}

// energy.palm_distance of one point.
ATR_HD float palm_distance(const Scene& sc, V3 palm_pos, const M3& palm_rot, V3 p) {
  V3 local = mtv(palm_rot, sub(p, palm_pos));  // (p - pos) @ rot
  float half = 0.5f * sc.f[sc.l.palm_thickness];
  float dr = sqrtf(local.x * local.x + local.y * local.y) - sc.f[sc.l.palm_radius];
  float dz = fabsf(local.z + half) - half;
  float mr = maxf(dr, 0.0f), mz = maxf(dz, 0.0f);
  return sqrtf(mr * mr + mz * mz) + minf(maxf(dr, dz), 0.0f);
}

// Legality test t of a state whose frames are xpos/xmat: t < n_pairs a capsule pair, then
// n_distal distal spheres against the palm, then n_spheres spheres against the object.
ATR_CALL bool passes(const Scene& sc, int64_t t, const V3* xpos, const M3* xmat) {
  const Sizes& s = sc.s;
  const Layout& l = sc.l;
  const float* F = sc.f;
  const int32_t* I = sc.i;
  if (t < s.n_pairs) {
    int a = I[l.pairs + 2 * t], c = I[l.pairs + 2 * t + 1];
    int ba = I[l.capsule_body + a], bc = I[l.capsule_body + c];
    const V3 la1 = v3(F + l.cap_a + 3 * a), la2 = v3(F + l.cap_b + 3 * a);
    const V3 lc1 = v3(F + l.cap_a + 3 * c), lc2 = v3(F + l.cap_b + 3 * c);
    const float need = F[l.cap_radius + a] + F[l.cap_radius + c];
    // every point of a segment lies within half its length of its midpoint: far pairs pass
    // on their midpoints alone, without the endpoints or the segment distance (the lengths
    // from the body frames; 10 um covers the float rounding of both sides)
    const V3 ma = add(xpos[ba], mv(xmat[ba], scale(add(la1, la2), 0.5f)));
    const V3 mc = add(xpos[bc], mv(xmat[bc], scale(add(lc1, lc2), 0.5f)));
    const float reach = 0.5f * (norm(sub(la2, la1)) + norm(sub(lc2, lc1))) + need + 1e-5f;
    const V3 dm = sub(ma, mc);
    if (dot(dm, dm) >= reach * reach) return true;
    V3 a1 = add(xpos[ba], mv(xmat[ba], la1)), a2 = add(xpos[ba], mv(xmat[ba], la2));
    V3 c1 = add(xpos[bc], mv(xmat[bc], lc1)), c2 = add(xpos[bc], mv(xmat[bc], lc2));
    return segment_distance(a1, a2, c1, c2) >= need;
  }
  t -= s.n_pairs;
  if (t < s.n_distal) {
    int sp = I[l.distal + t], b = I[l.sphere_body + sp];
    V3 p = add(xpos[b], mv(xmat[b], v3(F + l.sphere_pos + 3 * sp)));
    return palm_distance(sc, xpos[0], xmat[0], p) >= F[l.sphere_radius + sp];
  }
  t -= s.n_distal;
  int b = I[l.sphere_body + t];
  V3 p = add(xpos[b], mv(xmat[b], v3(F + l.sphere_pos + 3 * t)));
  return collide_distance(sc, p) >= F[l.sphere_radius + t];
}

// Sphere group g's spheres (its first kMaxGroupSize): their centres, cells, and their corners'
// loads begun together (begin_corners; end_load reads them).
ATR_HD void begin_group(const Scene& sc, int64_t g, const V3* xpos, const M3* xmat, V3* sphere,
                        Cell* cell, Corners16* corners) {
  const Layout& l = sc.l;
  const int32_t* I = sc.i;
  const int64_t k0 = I[l.group_start + g], k1 = I[l.group_start + g + 1];
  for (int64_t k = k0; k < k1 && k - k0 < kMaxGroupSize; ++k) {
    const int b = I[l.sphere_body + k];
    sphere[k - k0] = add(xpos[b], mv(xmat[b], v3(sc.f + l.sphere_pos + 3 * k)));
    cell[k - k0] = collide_cell(sc, sphere[k - k0]);
    begin_corners(sc, cell[k - k0], &corners[k - k0]);
  }
}

struct Result {
  float energy;
  bool legal;
};

// energy.py's joint limits of the state x (kPose + n_dof floats).
ATR_HD bool within_limits(const Scene& sc, const float* x) {
  const float* F = sc.f;
  const float* q = x + kPose;
  bool legal = true;
  for (int64_t k = 0; k < sc.s.n_dof; ++k) {
    legal = legal && q[k] >= F[sc.l.lower + k] - kLimitTol && q[k] <= F[sc.l.upper + k] + kLimitTol;
  }
  return legal;
}

// The wrist pose (anneal.wrist_pose) and forward kinematics (kinematics.forward) of the state
// x: every body's frame into xpos/xmat. A hinge's rotation in its parent's frame is
// body_rot R(axis, angle) = body_rot + sin(angle) body_rot K + (1 - cos(angle)) body_rot K K
// (Rodrigues, K the axis's cross-product matrix; the two products are tables,
// native.float_blob), and the hinge about joint_pos shifts the body by
// -(sin(angle) body_rot K + (1 - cos(angle)) body_rot K K) joint_pos: one matrix product per
// body instead of two and the axis-angle matrix. Body b's frame (b >= 1) from its parent's:
ATR_CALL void body_frame(const Scene& sc, const float* x, int64_t b, V3* xpos, M3* xmat) {
  const Sizes& s = sc.s;
  const Layout& l = sc.l;
  const float* F = sc.f;
  const int32_t* I = sc.i;
  const float* q = x + kPose;
  const int p = I[l.parent + b], dof = I[l.joint_dof + b];
  M3 rot = m3(F + l.body_rot + 9 * b);  // the body in its parent's frame: rot, offset
  V3 offset = v3(F + l.body_pos + 3 * b);
  if (dof >= 0) {
    float angle = q[dof];
    if (s.general) angle = q[dof] - F[l.joint_ref + b];
    if (s.general && I[l.joint_slide + b]) {
      offset = add(offset, scale(mv(rot, v3(F + l.joint_axis + 3 * b)), angle));
    } else {
      const float sn = sinf(angle), cs = 1.0f - cosf(angle);
      const float* rk = F + l.joint_rk + 9 * b;
      const float* rkk = F + l.joint_rkk + 9 * b;
      for (int i = 0; i < 9; ++i) rot.m[i] += sn * rk[i] + cs * rkk[i];
      offset = sub(offset, add(scale(v3(F + l.joint_rk_pos + 3 * b), sn),
                               scale(v3(F + l.joint_rkk_pos + 3 * b), cs)));
    }
  }
  xpos[b] = add(xpos[p], mv(xmat[p], offset));
  xmat[b] = mm(xmat[p], rot);
}

// The root body's frame: the wrist pose.
ATR_HD void root_frame(const Scene& sc, const float* x, V3* xpos, M3* xmat) {
  float st = sinf(x[3]);
  V3 axis = {st * cosf(x[4]), st * sinf(x[4]), cosf(x[3])};
  xpos[0] = add(v3(x), v3(sc.f + sc.l.com));
  xmat[0] = axis_angle(axis, x[5]);
}

ATR_HD void forward(const Scene& sc, const float* x, V3* xpos, M3* xmat) {
  root_frame(sc, x, xpos, xmat);
  for (int64_t b = 1; b < sc.s.n_bodies; ++b) body_frame(sc, x, b, xpos, xmat);
}

// The frames of the bodies of the mask `want` (bit b: body b; it holds every ancestor of its
// bodies) that `*done` lacks, added to *done: forward's values, bit for bit.
ATR_HD void forward_some(const Scene& sc, const float* x, V3* xpos, M3* xmat, uint64_t want,
                         uint64_t* done) {
  const uint64_t todo = want & ~*done;
  if (todo & 1u) root_frame(sc, x, xpos, xmat);
  for (int64_t b = 1; b < sc.s.n_bodies; ++b) {
    if ((todo >> b) & 1u) body_frame(sc, x, b, xpos, xmat);
  }
  *done |= want;
}

// Every body's bit (n_bodies <= kMaxBodies = 64).
ATR_HD uint64_t all_bodies(const Sizes& s) {
  return s.n_bodies >= 64 ? ~uint64_t{0} : (uint64_t{1} << s.n_bodies) - 1u;
}

// Body b and its ancestors.
ATR_HD uint64_t with_ancestors(const Scene& sc, int64_t b) {
  uint64_t m = 0;
  for (; b >= 0; b = sc.i[sc.l.parent + b]) m |= uint64_t{1} << b;
  return m;
}

// The bodies whose frames legality test t (passes()'s numbering) reads, with their ancestors.
ATR_HD uint64_t test_bodies(const Scene& sc, int64_t t) {
  const Sizes& s = sc.s;
  const Layout& l = sc.l;
  const int32_t* I = sc.i;
  if (t < s.n_pairs) {
    const int a = I[l.pairs + 2 * t], c = I[l.pairs + 2 * t + 1];
    return with_ancestors(sc, I[l.capsule_body + a]) | with_ancestors(sc, I[l.capsule_body + c]);
  }
  t -= s.n_pairs;
  if (t < s.n_distal) return with_ancestors(sc, I[l.sphere_body + I[l.distal + t]]) | 1u;
  return with_ancestors(sc, I[l.sphere_body + t - s.n_distal]);
}

// The state x (kPose + n_dof floats). With `always`, the energy of every state; otherwise the
// tests run cheapest first and an illegal state stops at its first failed test (energy +inf).
// One thread does all of a state's queries, a stage's loads issued together (begin_*, the
// query batch): the CPU's evaluation, and the CUDA energy kernel's; evaluate_split (below)
// spreads them over a group of threads.
ATR_HD Result evaluate_frames(const Scene& sc, const V3* xpos, const M3* xmat, bool legal,
                              bool always, int32_t* hint, bool hint_passed);

ATR_HD Result evaluate(const Scene& sc, const float* x, bool always,
                       int32_t* hint = nullptr) {
  bool legal = within_limits(sc, x);
  if (!legal && !always) return Result{INFINITY, false};
  V3 xpos[kMaxBodies];
  M3 xmat[kMaxBodies];
  forward(sc, x, xpos, xmat);
  return evaluate_frames(sc, xpos, xmat, legal, always, hint, false);
}

// evaluate's tests and energy on the state's frames (`legal`: within its limits). With
// `hint_passed`, the hint's test has passed already (the planner's lazy tries, chain.h).
ATR_HD Result evaluate_frames(const Scene& sc, const V3* xpos, const M3* xmat, bool legal,
                              bool always, int32_t* hint, bool hint_passed) {
  const Sizes& s = sc.s;
  const Layout& l = sc.l;
  const float* F = sc.f;
  const int32_t* I = sc.i;
  Result res{INFINITY, false};

  // self-collision (capsule pairs, then the distal spheres against the palm), then the
  // penetration of the object and its obstacles: test t of n_tests(s). The test that stopped
  // this chain's previous illegal state (`*hint`) runs first, as it often stops the next one
  // too (the same state either way: a state is legal when every test passes).
  // The spheres go by groups (consecutive spheres of one body, native.sphere_groups): one
  // query at a group's centre clears all of them when it is >= the group's threshold (the
  // grid's Lipschitz bound, native.group_thresholds); else they are tested one by one.
  const int64_t n_self = s.n_pairs + s.n_distal, n_tests = n_self + s.n_spheres;
  if (hint && *hint >= 0 && *hint < n_tests && !always && !hint_passed) {
    if (!passes(sc, *hint, xpos, xmat)) return res;
  }
  for (int64_t t = 0; t < n_self && (legal || always); ++t) {
    if (hint && t == *hint && !always) continue;
    const bool ok = passes(sc, t, xpos, xmat);
    legal = legal && ok;
    if (!ok && hint) *hint = (int32_t)t;
  }
  for (int64_t g0 = 0; g0 < s.n_groups && (legal || always); g0 += kBatch) {
    const int64_t gn = s.n_groups - g0 < kBatch ? s.n_groups - g0 : kBatch;
    V3 centre[kBatch];
    Cell cell[kBatch];
    Corners16 corners[kBatch];
    for (int64_t j = 0; j < gn && !always; ++j) {
      const int b = I[l.group_body + g0 + j];
      centre[j] = add(xpos[b], mv(xmat[b], v3(F + l.group_centre + 3 * (g0 + j))));
      cell[j] = collide_cell(sc, centre[j]);
      begin_corners(sc, cell[j], &corners[j]);
    }
    for (int64_t j = 0; j < gn && (legal || always); ++j) {
      const int64_t g = g0 + j;
      if (!always) {
        const Corners16 h = end_load(sc, cell[j], corners[j], load_corners);
        if (collide_value(sc, centre[j], cell[j], h) >= F[l.group_threshold + g]) continue;
      }
      const int64_t k0 = I[l.group_start + g], k1 = I[l.group_start + g + 1];
      V3 sphere[kMaxGroupSize];
      Cell scell[kMaxGroupSize];
      Corners16 scorners[kMaxGroupSize];
      begin_group(sc, g, xpos, xmat, sphere, scell, scorners);
      for (int64_t k = k0; k < k1 && (legal || always); ++k) {
        const int64_t t = n_self + k, i = k - k0;
        if (hint && t == *hint && !always) continue;
        bool ok;
        if (i < kMaxGroupSize) {
          const Corners16 h = end_load(sc, scell[i], scorners[i], load_corners);
          ok = collide_value(sc, sphere[i], scell[i], h) >= F[l.sphere_radius + k];
        } else {
          ok = passes(sc, t, xpos, xmat);
        }
        legal = legal && ok;
        if (!ok && hint) *hint = (int32_t)t;
      }
    }
  }
  if (!legal && !always) return res;

  // the contact energy (energy.contact_energy)
  float total = 0.0f;
  for (int64_t k0 = 0; k0 < s.n_sites; k0 += kBatch) {
    const int64_t kn = s.n_sites - k0 < kBatch ? s.n_sites - k0 : kBatch;
    V3 site[kBatch];
    Cell cell[kBatch];
    FieldCorners corners[kBatch];
    for (int64_t j = 0; j < kn; ++j) {
      const int b = I[l.site_body + k0 + j];
      site[j] = add(xpos[b], mv(xmat[b], v3(F + l.site_pos + 3 * (k0 + j))));
      cell[j] = field_cell(sc, site[j]);
      begin_field(sc, cell[j], &corners[j]);
    }
    for (int64_t j = 0; j < kn; ++j) {
      const int b = I[l.site_body + k0 + j];
      V3 n = mv(xmat[b], v3(F + l.site_normal + 3 * (k0 + j)));
      const FieldCorners fc = end_load(sc, cell[j], corners[j], load_field);
      total += contact_value(sc, site[j], n, cell[j], fc);
    }
  }
  res.energy = total / (float)s.n_sites;
  res.legal = legal && std::isfinite(res.energy);
  return res;
}

// ------------------------------------------------------------------ one state on a group

// The threads that evaluate one state together: a query group. `One` is a lone thread
// (evaluate, batched); the CUDA planner's groups (cuda.cu's Query) and their CPU emulation
// (cpu.cc's EmulatedQuery) run evaluate_split. The collectives: first() is the lowest rank
// whose flag is set (-1: none), shfl() rank src's value in every rank; every rank of the
// group reaches each one, in the same order.
struct One {
  static constexpr bool kBatched = true;  // evaluate's query batch (not evaluate_split)
  ATR_HD int rank() const { return 0; }
  ATR_HD int width() const { return 1; }
  ATR_HD int first(bool flag) const { return flag ? 0 : -1; }
  ATR_HD float shfl(float v, int) const { return v; }
  ATR_HD int shfl(int v, int) const { return v; }
};

// Sphere group g's penetration test (its centre's query clears it, else its spheres one by
// one, as evaluate, their corners loaded together first): the first failed test's number
// (passes()'s numbering), or -1.
ATR_CALL int64_t group_fails(const Scene& sc, int64_t g, const V3* xpos, const M3* xmat) {
  const Layout& l = sc.l;
  const float* F = sc.f;
  const int32_t* I = sc.i;
  const int b = I[l.group_body + g];
  const V3 centre = add(xpos[b], mv(xmat[b], v3(F + l.group_centre + 3 * g)));
  if (collide_distance(sc, centre) >= F[l.group_threshold + g]) return -1;
  const int64_t n_self = sc.s.n_pairs + sc.s.n_distal;
  const int64_t k0 = I[l.group_start + g], k1 = I[l.group_start + g + 1];
  V3 sphere[kMaxGroupSize];
  Cell cell[kMaxGroupSize];
  Corners16 corners[kMaxGroupSize];
  begin_group(sc, g, xpos, xmat, sphere, cell, corners);
  for (int64_t k = k0; k < k1; ++k) {
    const int64_t i = k - k0;
    const bool ok = i < kMaxGroupSize
                        ? collide_value(sc, sphere[i], cell[i],
                                        end_load(sc, cell[i], corners[i], load_corners)) >=
                              F[l.sphere_radius + k]
                        : passes(sc, n_self + k, xpos, xmat);
    if (!ok) return n_self + k;
  }
  return -1;
}

// Contact site k's term of energy.contact_energy (|d| + alignment), as evaluate's.
ATR_CALL float site_value(const Scene& sc, int64_t k, const V3* xpos, const M3* xmat) {
  const Layout& l = sc.l;
  const float* F = sc.f;
  const int b = sc.i[l.site_body + k];
  const V3 site = add(xpos[b], mv(xmat[b], v3(F + l.site_pos + 3 * k)));
  const V3 n = mv(xmat[b], v3(F + l.site_normal + 3 * k));
  const Cell c = field_cell(sc, site);
  return contact_value(sc, site, n, c, load_field(sc, c));
}

// evaluate(sc, x, false, hint) with one state's queries spread over the group q's ranks: every
// rank computes the limits and the frames its queries read (the same values: no exchange),
// then the legality tests go in rounds, rank r taking the r-th block of the units in the
// scene's unit order (a capsule pair, a distal sphere, then a sphere group: passes(),
// group_fails(); native.unit_order sorts them by finger, so that a rank's units read few
// bodies' frames: lane_bodies), a round's failure stopping every rank (first); a legal
// state's contact sites likewise, rank r taking the r-th block of sites, and every rank adds
// the sites' terms in the order of k (shfl from each rank in turn): the one-thread sum, so the
// energy is evaluate's to the bit where each term is (the same functions on the same inputs)
// and the decisions are the one-thread layout's (a state is legal when every test passes, in
// any order). `*hint` (the test that stopped this group's previous illegal state, run first
// by every rank) is the same in every rank. No arrays but the frames and a rank's site terms:
// no query batch (a GPU thread's local memory).
constexpr int kMaxSiteBlock = 8;  // site terms a rank holds (more: one site per rank a round)

// The units and sites per rank of a group of `w` threads (blocks: ceil(n / w)); sites go in
// blocks while a block holds at most kMaxSiteBlock of them, else round-robin.
ATR_HD int64_t unit_block(const Sizes& s, int w) {
  return (s.n_pairs + s.n_distal + s.n_groups + w - 1) / w;
}
ATR_HD int64_t site_block(const Sizes& s, int w) {
  const int64_t b = (s.n_sites + w - 1) / w;
  return b <= kMaxSiteBlock ? b : 0;
}

// The sites of rank r among w: its block, or (site_block 0) every w-th from r.
ATR_HD int64_t site_of(const Sizes& s, int w, int r, int64_t j) {
  const int64_t b = site_block(s, w);
  return b > 0 ? r * b + j : r + j * w;
}
ATR_HD int64_t site_rounds(const Sizes& s, int w) {
  const int64_t b = site_block(s, w);
  return b > 0 ? b : (s.n_sites + w - 1) / w;
}

// The bodies (with their ancestors) whose frames rank r of a group of w threads reads in
// evaluate_split: those of its units and its sites (all bodies for a lone thread).
ATR_HD uint64_t lane_bodies(const Scene& sc, int w, int r) {
  const Sizes& s = sc.s;
  if (w <= 1) return all_bodies(s);
  const int64_t n_self = s.n_pairs + s.n_distal, n_units = n_self + s.n_groups;
  const int64_t per = unit_block(s, w);
  uint64_t m = 1u;
  for (int64_t j = 0; j < per && r * per + j < n_units; ++j) {
    const int64_t u = sc.i[sc.l.unit_order + r * per + j];
    m |= u < n_self ? test_bodies(sc, u) : with_ancestors(sc, sc.i[sc.l.group_body + u - n_self]);
  }
  for (int64_t j = 0; j < site_rounds(s, w); ++j) {
    const int64_t k = site_of(s, w, r, j);
    if (k < s.n_sites) m |= with_ancestors(sc, sc.i[sc.l.site_body + k]);
  }
  return m;
}

template <typename Q>
ATR_CALL Result evaluate_split_frames(const Q& q, const Scene& sc, const V3* xpos,
                                    const M3* xmat, int32_t* hint, bool hint_passed);

template <typename Q>
ATR_HD Result evaluate_split(const Q& q, const Scene& sc, const float* x, int32_t* hint) {
  if (!within_limits(sc, x)) return Result{INFINITY, false};
  V3 xpos[kMaxBodies];
  M3 xmat[kMaxBodies];
  forward(sc, x, xpos, xmat);
  return evaluate_split_frames(q, sc, xpos, xmat, hint, false);
}

// evaluate_split's tests and energy on the state's frames (within its limits; `hint_passed`:
// the hint's test has passed already).
template <typename Q>
ATR_CALL Result evaluate_split_frames(const Q& q, const Scene& sc, const V3* xpos,
                                    const M3* xmat, int32_t* hint, bool hint_passed) {
  const Sizes& s = sc.s;
  Result res{INFINITY, false};
  const int64_t n_self = s.n_pairs + s.n_distal, n_tests = n_self + s.n_spheres;
  const int64_t n_units = n_self + s.n_groups;
  if (!hint_passed && *hint >= 0 && *hint < n_tests && !passes(sc, *hint, xpos, xmat)) {
    return res;
  }
  const int w = q.width(), r = q.rank();
  const int64_t per = unit_block(s, w);
  for (int64_t j = 0; j < per; ++j) {
    const int64_t at = r * per + j;
    const int64_t u = at < n_units ? sc.i[sc.l.unit_order + at] : -1;
    int64_t fail = -1;
    if (u >= n_self) {
      fail = group_fails(sc, u - n_self, xpos, xmat);
    } else if (u >= 0) {
      fail = passes(sc, u, xpos, xmat) ? -1 : u;
    }
    const int src = q.first(fail >= 0);
    if (src >= 0) {
      *hint = (int32_t)q.shfl((int)fail, src);
      return res;
    }
  }
  float total = 0.0f;
  const int64_t sb = site_block(s, w);
  if (sb > 0) {  // rank r's block of sites, then the sum in site order
    float v[kMaxSiteBlock];
    for (int64_t j = 0; j < sb; ++j) {
      const int64_t k = r * sb + j;
      v[j] = k < s.n_sites ? site_value(sc, k, xpos, xmat) : 0.0f;
    }
    for (int64_t k = 0; k < s.n_sites; ++k) total += q.shfl(v[k % sb], (int)(k / sb));
  } else {
    for (int64_t k0 = 0; k0 < s.n_sites; k0 += w) {
      const int64_t k = k0 + r;
      const float v = k < s.n_sites ? site_value(sc, k, xpos, xmat) : 0.0f;
      for (int j = 0; j < w && k0 + j < s.n_sites; ++j) total += q.shfl(v, j);
    }
  }
  res.energy = total / (float)s.n_sites;
  res.legal = std::isfinite(res.energy);
  return res;
}

// The planner's evaluation of x on the group q: evaluate (a lone thread, its query batch) or
// evaluate_split.
template <typename Q>
ATR_HD Result evaluate_on(const Q& q, const Scene& sc, const float* x, int32_t* hint) {
  if constexpr (Q::kBatched) {
    (void)q;
    return evaluate(sc, x, false, hint);
  } else {
    return evaluate_split(q, sc, x, hint);
  }
}

// evaluate_on's tests and energy on the frames of a state within its limits.
template <typename Q>
ATR_HD Result evaluate_frames_on(const Q& q, const Scene& sc, const V3* xpos, const M3* xmat,
                                 int32_t* hint, bool hint_passed) {
  if constexpr (Q::kBatched) {
    (void)q;
    return evaluate_frames(sc, xpos, xmat, true, false, hint, hint_passed);
  } else {
    return evaluate_split_frames(q, sc, xpos, xmat, hint, hint_passed);
  }
}

// ------------------------------------------------------------------ broadcast batches

// Up to kMaxBatch leading batch axes (vmap's "expand_dims": an unbatched operand has size 1
// there), up to kMaxOps operands. Each operand's element offset of batch element `m`.
constexpr int kMaxBatch = 6;
constexpr int kMaxOps = 8;

struct Batch {
  int rank, n_ops;
  int64_t dims[kMaxBatch];              // the output's batch shape
  int64_t stride[kMaxOps][kMaxBatch];  // per operand: 0 where it is broadcast
};

ATR_HD void offsets(const Batch& bt, int64_t m, int64_t* out) {
  for (int o = 0; o < bt.n_ops; ++o) out[o] = 0;
  for (int d = bt.rank - 1; d >= 0; --d) {
    int64_t i = m % bt.dims[d];
    m /= bt.dims[d];
    for (int o = 0; o < bt.n_ops; ++o) out[o] += i * bt.stride[o][d];
  }
}

// The broadcast batch of `n_ops` operands (host side): operand o has `rank` leading batch
// axes and core[o] trailing ones. Returns why not, or nullptr.
template <typename Dims>
inline const char* batch_of(const Dims* const* ops, const int* core, int n_ops, int rank,
                            Batch* bt, int64_t* total) {
  if (rank < 0 || rank > kMaxBatch || n_ops > kMaxOps) return "atr_native: too many axes";
  bt->rank = rank;
  bt->n_ops = n_ops;
  for (int o = 0; o < n_ops; ++o) {
    if ((int)ops[o]->size() != rank + core[o]) return "atr_native: operand ranks do not match";
  }
  *total = 1;
  for (int d = 0; d < rank; ++d) {
    int64_t n = 1;
    for (int o = 0; o < n_ops; ++o) n = (*ops[o])[d] > n ? (*ops[o])[d] : n;
    bt->dims[d] = n;
    *total *= n;
  }
  for (int o = 0; o < n_ops; ++o) {
    int64_t s = 1;
    for (int d = rank; d < rank + core[o]; ++d) s *= (*ops[o])[d];
    for (int d = rank - 1; d >= 0; --d) {
      int64_t n = (*ops[o])[d];
      if (n != 1 && n != bt->dims[d]) return "atr_native: batch shapes do not broadcast";
      bt->stride[o][d] = n == 1 ? 0 : s;
      s *= n;
    }
  }
  return nullptr;
}

}  // namespace atr
