// The CUDA handlers of the native kernels: atr_native_energy (one thread per state) and
// atr_native_plan (one thread per chain, the whole annealing loop in one launch), the same
// atr::evaluate and atr::run_chain as the CPU handlers. Built by atr_jax/native.py with nvcc
// where a CUDA GPU is present.
#include <cuda_runtime.h>

#include <algorithm>
#include <cstdint>

#include "chain.h"
#include "state.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;
using Dims = ffi::Span<const int64_t>;

namespace {

__global__ void EnergyKernel(atr::Batch bt, atr::Sizes sizes, atr::Layout lay, int64_t total,
                             const float* x, const float* fb, const int32_t* ib,
                             const float* gv, const uint16_t* cv, float* e_out, bool* l_out,
                             bool always) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < total;
       m += (int64_t)gridDim.x * blockDim.x) {
    int64_t off[atr::kMaxOps];
    atr::offsets(bt, m, off);
    atr::Scene sc{sizes, lay, fb + off[1], ib, gv + off[2], cv + off[3]};
    atr::Result r = atr::evaluate(sc, x + off[0], always);
    e_out[m] = r.energy;
    l_out[m] = r.legal;
  }
}

__global__ void PlanKernel(atr::PlanOperands po, atr::PlanData d, atr::Sizes sizes,
                           atr::ChainSettings cs, atr::ChainOut out) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < po.total;
       m += (int64_t)gridDim.x * blockDim.x) {
    atr::plan_one(po, d, sizes, cs, out, m);
  }
}

ffi::Error Launched() {
  cudaError_t err = cudaGetLastError();
  if (err != cudaSuccess) return ffi::Error::Internal(cudaGetErrorString(err));
  return ffi::Error::Success();
}

int Threads(int64_t block) { return (int)std::clamp<int64_t>(block, 32, 1024); }

ffi::Error Energy(cudaStream_t stream, ffi::AnyBuffer states, ffi::Buffer<ffi::F32> fblob,
                  ffi::Buffer<ffi::S32> iblob, ffi::Buffer<ffi::F32> field,
                  ffi::Buffer<ffi::F16> cells, ffi::Result<ffi::Buffer<ffi::F32>> energy,
                  ffi::Result<ffi::Buffer<ffi::PRED>> legal, Dims sizes_attr, bool always,
                  int64_t block) {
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
  if (total == 0) return ffi::Error::Success();
  const int threads = Threads(block);
  const int64_t blocks = std::min<int64_t>((total + threads - 1) / threads, 1 << 20);
  EnergyKernel<<<(unsigned)blocks, threads, 0, stream>>>(
      bt, sizes, lay, total, states.typed_data<float>(), fblob.typed_data(),
      iblob.typed_data(), field.typed_data(), cells.typed_data(), energy->typed_data(),
      legal->typed_data(), always);
  return Launched();
}

ffi::Error Plan(cudaStream_t stream, ffi::Buffer<ffi::U32> keys, ffi::Buffer<ffi::F32> fblob,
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
                ffi::Result<ffi::Buffer<ffi::F32>> trace, Dims sizes_attr, Dims chain_attr,
                int64_t block) {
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
  if (po.total == 0) return ffi::Error::Success();
  const atr::PlanData pd{keys.typed_data(), fblob.typed_data(), iblob.typed_data(),
                         field.typed_data(), cells.typed_data(), space.typed_data(),
                         params.typed_data(), threshold.typed_data()};
  const atr::ChainOut out{x->typed_data(),          energy->typed_data(),
                          k->typed_data(),          best_x->typed_data(),
                          best_energy->typed_data(), n_legal->typed_data(),
                          n_accept->typed_data(),   step->typed_data(),
                          steps_to_threshold->typed_data(), n_draws->typed_data(),
                          trace->typed_data()};
  const int threads = Threads(block);
  const int64_t blocks = (po.total + threads - 1) / threads;
  PlanKernel<<<(unsigned)blocks, threads, 0, stream>>>(po, pd, sizes, cs, out);
  return Launched();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativeEnergy, Energy,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::PlatformStream<cudaStream_t>>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F16>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::PRED>>()
                                  .Attr<Dims>("sizes")
                                  .Attr<bool>("always")
                                  .Attr<int64_t>("block"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativePlan, Plan,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::PlatformStream<cudaStream_t>>()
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
                                  .Attr<Dims>("sizes")
                                  .Attr<Dims>("chain")
                                  .Attr<int64_t>("block"));
