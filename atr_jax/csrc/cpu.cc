// The CPU handlers of the native kernels, on XLA's intra-op thread pool: atr_native_energy
// (atr::evaluate over a batch of states) and atr_native_plan (atr::run_chain over a batch of
// chains). Built by atr_jax/native.py with the host's C++ compiler.
#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>

#include "chain.h"
#include "state.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;
using Dims = ffi::Span<const int64_t>;

namespace {

// Work shared by the caller and the pool's tasks: chunks are taken from `next`; the call
// returns once `done` reaches the chunk count, so a task that starts late finds no chunk and
// touches nothing of the (by then finished) call.
struct Work {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> done{0};
  int64_t n_chunks = 0;
};

template <typename F>
void parallel_for(ffi::ThreadPool& pool, int64_t total, int64_t chunk, F body) {
  if (total == 0) return;
  auto work = std::make_shared<Work>();
  work->n_chunks = (total + chunk - 1) / chunk;
  auto drain = [work, body, total, chunk]() {
    for (int64_t c; (c = work->next.fetch_add(1)) < work->n_chunks;) {
      body(c * chunk, std::min(total, (c + 1) * chunk));
      work->done.fetch_add(1, std::memory_order_release);
    }
  };
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), work->n_chunks - 1);
  for (int64_t t = 0; t < helpers; ++t) pool.Schedule([drain]() { drain(); });
  drain();
  while (work->done.load(std::memory_order_acquire) < work->n_chunks) {
  }
}

ffi::Error Energy(ffi::AnyBuffer states, ffi::Buffer<ffi::F32> fblob,
                  ffi::Buffer<ffi::S32> iblob, ffi::Buffer<ffi::F32> field,
                  ffi::Buffer<ffi::F16> cells, ffi::Result<ffi::Buffer<ffi::F32>> energy,
                  ffi::Result<ffi::Buffer<ffi::PRED>> legal, ffi::ThreadPool pool,
                  Dims sizes_attr, bool always) {
  atr::Sizes sizes;
  if (!atr::sizes_from(sizes_attr.begin(), (int64_t)sizes_attr.size(), &sizes)) {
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
  atr::Batch bt{};
  int64_t total = 0;
  if (const char* why = atr::batch_of(ops, core, 4, rank, &bt, &total)) {
    return ffi::Error::InvalidArgument(why);
  }
  const atr::Layout lay = atr::layout(sizes);
  if (fd[rank] != lay.n_float || iblob.element_count() != lay.n_int ||
      sd[rank] != atr::kPose + sizes.n_dof || sizes.n_bodies > atr::kMaxBodies) {
    return ffi::Error::InvalidArgument("atr_native_energy: table sizes do not match the scene");
  }
  const float* x = states.typed_data<float>();
  const float* fb = fblob.typed_data();
  const int32_t* ib = iblob.typed_data();
  const float* gv = field.typed_data();
  const uint16_t* cv = cells.typed_data();
  float* e_out = energy->typed_data();
  bool* l_out = legal->typed_data();
  parallel_for(pool, total, 256, [=](int64_t lo, int64_t hi) {
    int64_t off[atr::kMaxOps];
    for (int64_t m = lo; m < hi; ++m) {
      atr::offsets(bt, m, off);
      atr::Scene sc{sizes, lay, fb + off[1], ib, gv + off[2], cv + off[3]};
      atr::Result r = atr::evaluate(sc, x + off[0], always);
      e_out[m] = r.energy;
      l_out[m] = r.legal;
    }
  });
  return ffi::Error::Success();
}

ffi::Error Plan(ffi::Buffer<ffi::U32> keys, ffi::Buffer<ffi::F32> fblob,
                ffi::Buffer<ffi::S32> iblob, ffi::Buffer<ffi::F32> field,
                ffi::Buffer<ffi::F16> cells, ffi::Buffer<ffi::F32> space,
                ffi::Buffer<ffi::F32> params, ffi::Buffer<ffi::F32> threshold,
                ffi::Result<ffi::Buffer<ffi::F32>> x, ffi::Result<ffi::Buffer<ffi::F32>> energy,
                ffi::Result<ffi::Buffer<ffi::S32>> k, ffi::Result<ffi::Buffer<ffi::F32>> best_x,
                ffi::Result<ffi::Buffer<ffi::F32>> best_energy,
                ffi::Result<ffi::Buffer<ffi::S32>> n_legal,
                ffi::Result<ffi::Buffer<ffi::S32>> n_accept,
                ffi::Result<ffi::Buffer<ffi::S32>> step,
                ffi::Result<ffi::Buffer<ffi::S32>> steps_to_threshold,
                ffi::Result<ffi::Buffer<ffi::S32>> n_draws,
                ffi::Result<ffi::Buffer<ffi::F32>> trace, ffi::ThreadPool pool,
                Dims sizes_attr, Dims chain_attr) {
  atr::Sizes sizes;
  atr::ChainSettings cs;
  atr::PlanOperands po;
  if (const char* why = atr::plan_operands(keys.dimensions(), fblob.dimensions(),
                                           field.dimensions(), cells.dimensions(),
                                           space.dimensions(), params.dimensions(),
                                           threshold.dimensions(), iblob.element_count(),
                                           sizes_attr, chain_attr, &sizes, &cs, &po)) {
    return ffi::Error::InvalidArgument(why);
  }
  const atr::PlanData pd{keys.typed_data(), fblob.typed_data(), iblob.typed_data(),
                         field.typed_data(), cells.typed_data(), space.typed_data(),
                         params.typed_data(), threshold.typed_data()};
  const atr::ChainOut out{x->typed_data(),          energy->typed_data(),
                          k->typed_data(),          best_x->typed_data(),
                          best_energy->typed_data(), n_legal->typed_data(),
                          n_accept->typed_data(),   step->typed_data(),
                          steps_to_threshold->typed_data(), n_draws->typed_data(),
                          trace->typed_data()};
  parallel_for(pool, po.total, 1, [=](int64_t lo, int64_t hi) {
    for (int64_t m = lo; m < hi; ++m) atr::plan_one(po, pd, sizes, cs, out, m);
  });
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativeEnergy, Energy,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F16>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::PRED>>()
                                  .Ctx<ffi::ThreadPool>()
                                  .Attr<Dims>("sizes")
                                  .Attr<bool>("always"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativePlan, Plan,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::U32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F16>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ctx<ffi::ThreadPool>()
                                  .Attr<Dims>("sizes")
                                  .Attr<Dims>("chain"));

// Test hooks (ctypes): JAX's uniform of a raw key, and one neighbour.
extern "C" float atr_uniform(uint32_t a, uint32_t b, uint32_t i) {
  return atr::uniform(atr::Key{a, b}, i);
}
extern "C" void atr_fold_in(uint32_t a, uint32_t b, uint32_t d, uint32_t* out) {
  atr::Key k = atr::fold_in(atr::Key{a, b}, d);
  out[0] = k.a;
  out[1] = k.b;
}
extern "C" void atr_neighbour(uint32_t a, uint32_t b, const float* x, const float* space,
                              float log_ty, int64_t n, float* out) {
  atr::neighbour(atr::Key{a, b}, x, atr::space_of(space, n), log_ty, n, out);
}
