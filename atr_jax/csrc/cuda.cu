// The CUDA handlers of the native kernels: atr_native_energy (one thread per state) and
// atr_native_plan (a group of `lanes` threads per chain, the whole annealing loop in one
// launch, an iteration's tries spread over the lanes), the same atr::evaluate and
// atr::run_chain as the CPU handlers. Built by atr_jax/native.py with nvcc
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

// A chain's lanes (chain.h's Solo on the CPU): `width` consecutive threads of a warp (a power
// of two), the group's bits `mask` of the warp, this thread's `lane` and the group's first
// lane `base` in the warp.
struct Lanes {
  unsigned mask;
  int width, lane_, base;
  __device__ int lane() const { return lane_; }
  __device__ int size() const { return width; }
  __device__ int first(bool flag) const {
    const unsigned b = (__ballot_sync(mask, flag) & mask) >> base;
    return b ? __ffs(b) - 1 : -1;
  }
  __device__ float bcast(float v, int src) const { return __shfl_sync(mask, v, src, width); }
};

// Every chain of a plan call, `width` threads each (grid-stride over the chains).
template <typename Call>
__global__ void RunChains(Call c, int width) {
  const int64_t t = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  const int in_warp = (int)(threadIdx.x % 32), base = in_warp / width * width;
  const unsigned bits = width == 32 ? 0xffffffffu : (1u << width) - 1u;
  const Lanes g{bits << base, width, in_warp - base, base};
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
                int64_t lanes) {
  atr_ffi::PlanCall c;
  ffi::Error err = atr_ffi::plan_call(ATR_PLAN_NAMES, sizes, chain, lanes, &c);
  if (err.failure()) return err;
  return Launch(stream, c.count() * lanes, block, RunChains<atr_ffi::PlanCall>, c, (int)lanes);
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
                                  .Attr<int64_t>("lanes"));
