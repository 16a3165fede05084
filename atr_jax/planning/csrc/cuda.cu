// The CUDA handlers of the native kernels: atr_native_energy (one thread per state) and
// atr_native_plan (a group of `lanes` threads per chain, the whole annealing loop in one
// launch, an iteration's tries spread over slots of `split` lanes, a try's queries over its
// slot's lanes), the same atr::evaluate and
// atr::run_chain as the CPU handlers. Built by atr_jax/planning/native.py with nvcc
// where a CUDA GPU is present.
#include <cuda_runtime.h>

#include <algorithm>
#include <cstdint>

#include "handlers.h"

namespace ffi = xla::ffi;
using atr_ffi::Dims;

namespace {

// Every item of a call struct (handlers.h), one thread each (grid-stride).
template <typename Call>
__global__ void RunAll(Call c) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < c.count();
       m += (int64_t)gridDim.x * blockDim.x) {
    c.run(m);
  }
}

// One try's query group (state.h: One, evaluate_split): `width` consecutive threads of a warp
// (a power of two), the group's bits `mask` of the warp, this thread's `rank` and the group's
// first lane `base` in the warp. ATR_CUDA_BATCHED=1 (with split 1 only): the one-thread
// evaluation with its query batch instead (the layout before evaluate_split, for comparison).
#ifndef ATR_CUDA_BATCHED
#define ATR_CUDA_BATCHED 0
#endif
struct Query {
  static constexpr bool kBatched = ATR_CUDA_BATCHED != 0;
  unsigned mask;
  int width_, rank_, base;
  __device__ int rank() const { return rank_; }
  __device__ int width() const { return width_; }
  __device__ int first(bool flag) const {
    if (width_ == 1) return flag ? 0 : -1;
    const unsigned b = (__ballot_sync(mask, flag) & mask) >> base;
    return b ? __ffs(b) - 1 : -1;
  }
  __device__ float shfl(float v, int src) const {
    return width_ == 1 ? v : __shfl_sync(mask, v, src, width_);
  }
  __device__ int shfl(int v, int src) const {
    return width_ == 1 ? v : __shfl_sync(mask, v, src, width_);
  }
};

// A chain's lanes (chain.h's Solo on the CPU): `width` consecutive threads of a warp (a power
// of two), the group's bits `mask` of the warp, this thread's `lane` and the group's first
// lane `base` in the warp; its slots are `split` consecutive lanes each (a try's Query).
struct Lanes {
  unsigned mask;
  int width, lane_, base, split;
  __device__ int slot() const { return lane_ / split; }
  __device__ int slots() const { return width / split; }
  __device__ bool writer() const { return lane_ == 0; }
  __device__ int first(bool flag) const {
    const unsigned b = (__ballot_sync(mask, flag) & mask) >> base;
    return b ? (__ffs(b) - 1) / split : -1;
  }
  __device__ float bcast(float v, int src) const {
    return __shfl_sync(mask, v, src * split, width);
  }
  __device__ Query query() const {
    const int qbase = base + lane_ / split * split;
    const unsigned bits = split == 32 ? 0xffffffffu : (1u << split) - 1u;
    return Query{bits << qbase, split, lane_ % split, qbase};
  }
};

// Every chain of a plan call, `width` threads each in slots of `split` (grid-stride over the
// chains).
template <typename Call>
__global__ void RunChains(Call c, int width, int split) {
  const int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  const int in_warp = (int)(threadIdx.x % 32), base = in_warp / width * width;
  const unsigned bits = width == 32 ? 0xffffffffu : (1u << width) - 1u;
  const Lanes g{bits << base, width, in_warp - base, base, split};
  const int64_t stride = (int64_t)gridDim.x * blockDim.x / width;
  for (int64_t m = t / width; m < c.count(); m += stride) c.run(g, m);
}

ffi::Error Launched() {
  cudaError_t err = cudaGetLastError();
  if (err != cudaSuccess) return ffi::Error::Internal(cudaGetErrorString(err));
  return ffi::Error::Success();
}

// Launch `kernel(args...)` on `n_threads` threads in blocks of `block` (whole warps, 32..1024;
// at most 2^20 blocks, the kernels' threads stride over the rest).
template <typename Kernel, typename... Args>
ffi::Error Launch(cudaStream_t stream, int64_t n_threads, int64_t block, Kernel kernel,
                  Args... args) {
  if (n_threads == 0) return ffi::Error::Success();
  const int threads = (int)std::clamp<int64_t>(block, 32, 1024) / 32 * 32;
  const auto blocks = (unsigned)std::min<int64_t>((n_threads + threads - 1) / threads, 1 << 20);
  kernel<<<blocks, threads, 0, stream>>>(args...);
  return Launched();
}

ffi::Error Energy(cudaStream_t stream, ATR_ENERGY_PARAMS, Dims sizes, bool always,
                  int64_t block) {
  atr_ffi::EnergyCall c;
  c.always = always;
  ffi::Error err = atr_ffi::energy_call(ATR_ENERGY_NAMES, sizes, &c);
  return err.failure() ? err : Launch(stream, c.count(), block, RunAll<atr_ffi::EnergyCall>, c);
}

ffi::Error Plan(cudaStream_t stream, ATR_PLAN_PARAMS, Dims sizes, Dims chain, int64_t block,
                int64_t lanes, int64_t split) {
  atr_ffi::PlanCall c;
  ffi::Error err = atr_ffi::plan_call(ATR_PLAN_NAMES, sizes, chain, lanes, split, &c);
  if (err.failure()) return err;
  if (Query::kBatched && split != 1) {
    return ffi::Error::InvalidArgument(
        "atr_native_plan: a build with ATR_CUDA_BATCHED=1 takes split 1");
  }
  return Launch(stream, c.count() * lanes, block, RunChains<atr_ffi::PlanCall>, c, (int)lanes,
                (int)split);
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativeEnergy, Energy,
                              atr_ffi::energy_buffers(
                                  ffi::Ffi::Bind().Ctx<ffi::PlatformStream<cudaStream_t>>())
                                  .Attr<Dims>("sizes")
                                  .Attr<bool>("always")
                                  .Attr<int64_t>("block"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativePlan, Plan,
                              atr_ffi::plan_buffers(
                                  ffi::Ffi::Bind().Ctx<ffi::PlatformStream<cudaStream_t>>())
                                  .Attr<Dims>("sizes")
                                  .Attr<Dims>("chain")
                                  .Attr<int64_t>("block")
                                  .Attr<int64_t>("lanes")
                                  .Attr<int64_t>("split"));

// The compiled kernels' resources (ctypes; native.kernel_info): `which` 0 the planner's
// RunChains, 1 the energy kernel's RunAll, at `block` threads per block. out: registers per
// thread, local memory per thread (bytes: the stack frame and spills), static shared memory,
// the most threads per block, the most resident blocks per SM
// (cudaOccupancyMaxActiveBlocksPerMultiprocessor), the device's SMs, its resident threads per
// SM, the kernel's PTX and binary versions. Returns 0, else the CUDA error code.
extern "C" int atr_kernel_info(int which, int block, int* out) {
  cudaFuncAttributes a;
  cudaError_t err;
  int blocks = 0;
  if (which == 0) {
    err = cudaFuncGetAttributes(&a, RunChains<atr_ffi::PlanCall>);
    if (err == cudaSuccess) {
      err = cudaOccupancyMaxActiveBlocksPerMultiprocessor(&blocks, RunChains<atr_ffi::PlanCall>,
                                                          block, 0);
    }
  } else {
    err = cudaFuncGetAttributes(&a, RunAll<atr_ffi::EnergyCall>);
    if (err == cudaSuccess) {
      err = cudaOccupancyMaxActiveBlocksPerMultiprocessor(&blocks, RunAll<atr_ffi::EnergyCall>,
                                                          block, 0);
    }
  }
  int dev = 0, sms = 0, threads = 0;
  if (err == cudaSuccess) err = cudaGetDevice(&dev);
  if (err == cudaSuccess) err = cudaDeviceGetAttribute(&sms, cudaDevAttrMultiProcessorCount, dev);
  if (err == cudaSuccess) {
    err = cudaDeviceGetAttribute(&threads, cudaDevAttrMaxThreadsPerMultiProcessor, dev);
  }
  if (err != cudaSuccess) return (int)err;
  out[0] = a.numRegs;
  out[1] = (int)a.localSizeBytes;
  out[2] = (int)a.sharedSizeBytes;
  out[3] = a.maxThreadsPerBlock;
  out[4] = blocks;
  out[5] = sms;
  out[6] = threads;
  out[7] = a.ptxVersion;
  out[8] = a.binaryVersion;
  return 0;
}
