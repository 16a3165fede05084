// The CPU handler of atr_native_energy: atr::evaluate over a batch of states, on XLA's
// intra-op thread pool. Built by atr_jax/native.py with the host's C++ compiler.
#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>

#include "state.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// Work shared by the caller and the pool's tasks: chunks are taken from `next`; the call
// returns once `done` reaches the chunk count, so a task that starts late finds no chunk and
// touches nothing of the (by then finished) call.
struct Work {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> done{0};
  int64_t n_chunks = 0;
};

constexpr int64_t kChunk = 256;

ffi::Error Energy(ffi::AnyBuffer states, ffi::Buffer<ffi::F32> fblob,
                  ffi::Buffer<ffi::S32> iblob, ffi::Buffer<ffi::F32> field,
                  ffi::Buffer<ffi::F16> cells, ffi::Result<ffi::Buffer<ffi::F32>> energy,
                  ffi::Result<ffi::Buffer<ffi::PRED>> legal, ffi::ThreadPool pool,
                  ffi::Span<const int64_t> sizes_attr, bool always) {
  atr::Sizes sizes;
  if (!atr::sizes_from(sizes_attr.begin(), (int64_t)sizes_attr.size(), &sizes)) {
    return ffi::Error::InvalidArgument("atr_native_energy: wrong number of sizes");
  }
  if (states.element_type() != ffi::F32) {
    return ffi::Error::InvalidArgument("atr_native_energy: states must be float32");
  }
  atr::Batch bt{};
  int64_t total = 0;
  const char* why = atr::batch_of(states.dimensions(), fblob.dimensions(), field.dimensions(),
                                  cells.dimensions(), &bt, &total);
  if (why) return ffi::Error::InvalidArgument(why);
  const int rank = bt.rank;
  const auto sd = states.dimensions();
  const auto fd = fblob.dimensions();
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

  auto run = [=](int64_t lo, int64_t hi) {
    int64_t off[4];
    for (int64_t m = lo; m < hi; ++m) {
      atr::offsets(bt, m, off);
      atr::Scene sc{sizes, lay, fb + off[1], ib, gv + off[2], cv + off[3]};
      atr::Result r = atr::evaluate(sc, x + off[0], always);
      e_out[m] = r.energy;
      l_out[m] = r.legal;
    }
  };
  if (total == 0) return ffi::Error::Success();
  auto work = std::make_shared<Work>();
  work->n_chunks = (total + kChunk - 1) / kChunk;
  auto drain = [work, run, total]() {
    for (int64_t c; (c = work->next.fetch_add(1)) < work->n_chunks;) {
      run(c * kChunk, std::min(total, (c + 1) * kChunk));
      work->done.fetch_add(1, std::memory_order_release);
    }
  };
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), work->n_chunks - 1);
  for (int64_t t = 0; t < helpers; ++t) pool.Schedule([drain]() { drain(); });
  drain();
  while (work->done.load(std::memory_order_acquire) < work->n_chunks) {
  }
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
                                  .Attr<ffi::Span<const int64_t>>("sizes")
                                  .Attr<bool>("always"));
