// The XLA FFI side shared by the CPU (cpu.cc) and CUDA (cuda.cu) handlers: the operands of
// atr_native_energy and atr_native_plan checked and unpacked into the plain structs that
// state.h and chain.h work on, and the two targets' operand lists. Each handler only adds how
// it runs the batch (a thread pool, a kernel launch).
#pragma once

#include <cstdint>
#include <utility>

#include "chain.h"
#include "state.h"
#include "xla/ffi/api/ffi.h"

namespace atr_ffi {

namespace ffi = xla::ffi;
using Dims = ffi::Span<const int64_t>;
using F32 = ffi::Buffer<ffi::F32>;
using S32 = ffi::Buffer<ffi::S32>;
using F32Out = ffi::Result<ffi::Buffer<ffi::F32>>;
using S32Out = ffi::Result<ffi::Buffer<ffi::S32>>;

// One atr_native_energy call: the batch, the scene tables and the outputs. Both call structs
// have count() items, each done by run(m): a handler only says how it spreads them.
struct EnergyCall {
  bool always;  // every state's energy (else an illegal state stops at its first failed test)
  atr::Sizes sizes;
  atr::Layout lay;
  atr::Batch bt;
  int64_t total;
  const float* x;
  const float* fb;
  const int32_t* ib;
  const float* gv;
  const uint16_t* cv;
  float* e_out;
  bool* l_out;

  ATR_HD int64_t count() const { return total; }
  ATR_HD void run(int64_t m) const {
    int64_t off[atr::kMaxOps];
    atr::offsets(bt, m, off);
    atr::Scene sc{sizes, lay, fb + off[1], ib, gv + off[2], cv + off[3]};
    atr::Result r = atr::evaluate(sc, x + off[0], always);
    e_out[m] = r.energy;
    l_out[m] = r.legal;
  }
};

inline ffi::Error energy_call(ffi::AnyBuffer states, F32 fblob, S32 iblob, F32 field,
                              ffi::Buffer<ffi::F16> cells, F32Out energy,
                              ffi::Result<ffi::Buffer<ffi::PRED>> legal, Dims sizes_attr,
                              EnergyCall* c) {
  if (!atr::sizes_from(sizes_attr.begin(), (int64_t)sizes_attr.size(), &c->sizes)) {
    return ffi::Error::InvalidArgument("atr_native_energy: wrong number of sizes");
  }
  if (states.element_type() != ffi::F32) {
    return ffi::Error::InvalidArgument("atr_native_energy: states must be float32");
  }
  const Dims sd = states.dimensions(), fd = fblob.dimensions(), gd = field.dimensions(),
             cd = cells.dimensions();
  const Dims* ops[4] = {&sd, &fd, &gd, &cd};
  const int core[4] = {1, 1, 2, 2};
  const int rank = (int)sd.size() - 1;
  c->bt = atr::Batch{};
  if (const char* why = atr::batch_of(ops, core, 4, rank, &c->bt, &c->total)) {
    return ffi::Error::InvalidArgument(why);
  }
  c->lay = atr::layout(c->sizes);
  if (fd[rank] != c->lay.n_float || iblob.element_count() != c->lay.n_int ||
      sd[rank] != atr::kPose + c->sizes.n_dof || c->sizes.n_bodies > atr::kMaxBodies) {
    return ffi::Error::InvalidArgument("atr_native_energy: table sizes do not match the scene");
  }
  c->x = states.typed_data<float>();
  c->fb = fblob.typed_data();
  c->ib = iblob.typed_data();
  c->gv = field.typed_data();
  c->cv = cells.typed_data();
  c->e_out = energy->typed_data();
  c->l_out = legal->typed_data();
  return ffi::Error::Success();
}

// One atr_native_plan call.
struct PlanCall {
  atr::Sizes sizes;
  atr::ChainSettings cs;
  atr::PlanOperands po;
  atr::PlanData pd;
  atr::ChainOut out;

  ATR_HD int64_t count() const { return po.total; }
  template <typename Group>
  ATR_HD void run(const Group& g, int64_t m) const {
    atr::plan_one(g, po, pd, sizes, cs, out, m);
  }
};

inline ffi::Error plan_call(ffi::Buffer<ffi::U32> keys, F32 fblob, S32 iblob, F32 field,
                            ffi::Buffer<ffi::F16> cells, F32 space, F32 params, F32 threshold,
                            F32Out x, F32Out energy, S32Out k, F32Out best_x, F32Out best_energy,
                            S32Out n_legal, S32Out n_accept, S32Out step,
                            S32Out steps_to_threshold, S32Out n_draws, F32Out trace,
                            Dims sizes_attr, Dims chain_attr, int64_t lanes, int64_t split,
                            PlanCall* c) {
  if (lanes < 1 || lanes > 32 || (lanes & (lanes - 1)) != 0) {  // a chain's threads (chain.h)
    return ffi::Error::InvalidArgument("atr_native_plan: lanes must be 1, 2, 4, 8, 16 or 32");
  }
  if (split < 1 || split > lanes || (split & (split - 1)) != 0) {  // a try's threads
    return ffi::Error::InvalidArgument(
        "atr_native_plan: split must be a power of two from 1 to lanes");
  }
  if (const char* why = atr::plan_operands(
          keys.dimensions(), fblob.dimensions(), field.dimensions(), cells.dimensions(),
          space.dimensions(), params.dimensions(), threshold.dimensions(),
          iblob.element_count(), sizes_attr, chain_attr, &c->sizes, &c->cs, &c->po)) {
    return ffi::Error::InvalidArgument(why);
  }
  c->pd = atr::PlanData{keys.typed_data(),  fblob.typed_data(), iblob.typed_data(),
                        field.typed_data(), cells.typed_data(), space.typed_data(),
                        params.typed_data(), threshold.typed_data()};
  c->out = atr::ChainOut{x->typed_data(),          energy->typed_data(),
                         k->typed_data(),          best_x->typed_data(),
                         best_energy->typed_data(), n_legal->typed_data(),
                         n_accept->typed_data(),   step->typed_data(),
                         steps_to_threshold->typed_data(), n_draws->typed_data(),
                         trace->typed_data()};
  return ffi::Error::Success();
}

// The handlers' parameter lists (and their names, to pass them on) of the two targets' buffers.
#define ATR_ENERGY_PARAMS                                                                   \
  ffi::AnyBuffer states, atr_ffi::F32 fblob, atr_ffi::S32 iblob, atr_ffi::F32 field,        \
      ffi::Buffer<ffi::F16> cells, atr_ffi::F32Out energy,                                 \
      ffi::Result<ffi::Buffer<ffi::PRED>> legal
#define ATR_ENERGY_NAMES states, fblob, iblob, field, cells, energy, legal
#define ATR_PLAN_PARAMS                                                                     \
  ffi::Buffer<ffi::U32> keys, atr_ffi::F32 fblob, atr_ffi::S32 iblob, atr_ffi::F32 field,   \
      ffi::Buffer<ffi::F16> cells, atr_ffi::F32 space, atr_ffi::F32 params,                 \
      atr_ffi::F32 threshold, atr_ffi::F32Out x, atr_ffi::F32Out energy, atr_ffi::S32Out k, \
      atr_ffi::F32Out best_x, atr_ffi::F32Out best_energy, atr_ffi::S32Out n_legal,         \
      atr_ffi::S32Out n_accept, atr_ffi::S32Out step, atr_ffi::S32Out steps_to_threshold,   \
      atr_ffi::S32Out n_draws, atr_ffi::F32Out trace
#define ATR_PLAN_NAMES                                                                  \
  keys, fblob, iblob, field, cells, space, params, threshold, x, energy, k, best_x,     \
      best_energy, n_legal, n_accept, step, steps_to_threshold, n_draws, trace

// The targets' buffers, in the order of energy_call / plan_call (a handler adds its context
// and attributes around them).
template <typename B>
auto energy_buffers(B b) {
  return std::move(b).template Arg<ffi::AnyBuffer>()
      .template Arg<F32>()
      .template Arg<S32>()
      .template Arg<F32>()
      .template Arg<ffi::Buffer<ffi::F16>>()
      .template Ret<ffi::Buffer<ffi::F32>>()
      .template Ret<ffi::Buffer<ffi::PRED>>();
}

template <typename B>
auto plan_buffers(B b) {
  auto args = std::move(b).template Arg<ffi::Buffer<ffi::U32>>()
                  .template Arg<F32>()
                  .template Arg<S32>()
                  .template Arg<F32>()
                  .template Arg<ffi::Buffer<ffi::F16>>()
                  .template Arg<F32>()
                  .template Arg<F32>()
                  .template Arg<F32>();
  return std::move(args).template Ret<ffi::Buffer<ffi::F32>>()  // x
      .template Ret<ffi::Buffer<ffi::F32>>()          // energy
      .template Ret<ffi::Buffer<ffi::S32>>()          // k
      .template Ret<ffi::Buffer<ffi::F32>>()          // best_x
      .template Ret<ffi::Buffer<ffi::F32>>()          // best_energy
      .template Ret<ffi::Buffer<ffi::S32>>()          // n_legal
      .template Ret<ffi::Buffer<ffi::S32>>()          // n_accept
      .template Ret<ffi::Buffer<ffi::S32>>()          // step
      .template Ret<ffi::Buffer<ffi::S32>>()          // steps_to_threshold
      .template Ret<ffi::Buffer<ffi::S32>>()          // n_draws
      .template Ret<ffi::Buffer<ffi::F32>>();         // trace
}

}  // namespace atr_ffi
