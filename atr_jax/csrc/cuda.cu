// The CUDA handlers of the native kernels: atr_native_energy (one thread per state) and
// atr_native_plan (one thread per chain, the whole annealing loop in one launch), the same
// atr::evaluate and atr::run_chain as the CPU handlers. Built by atr_jax/native.py with nvcc
// where a CUDA GPU is present.
#include <cuda_runtime.h>

#include <algorithm>
#include <cstdint>

#include "handlers.h"

namespace ffi = xla::ffi;
using atr_ffi::Dims;

namespace {

__global__ void EnergyKernel(atr_ffi::EnergyCall c, bool always) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < c.total;
       m += (int64_t)gridDim.x * blockDim.x) {
    c.run(m, always);
  }
}

__global__ void PlanKernel(atr_ffi::PlanCall c) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < c.po.total;
       m += (int64_t)gridDim.x * blockDim.x) {
    c.run(m);
  }
}

ffi::Error Launched() {
  cudaError_t err = cudaGetLastError();
  if (err != cudaSuccess) return ffi::Error::Internal(cudaGetErrorString(err));
  return ffi::Error::Success();
}

// Blocks of `block` threads (32..1024) covering `total` items (at most 2^20 blocks: the
// kernels stride over the rest).
void Grid(int64_t total, int64_t block, unsigned* blocks, int* threads) {
  *threads = (int)std::clamp<int64_t>(block, 32, 1024);
  *blocks = (unsigned)std::min<int64_t>((total + *threads - 1) / *threads, 1 << 20);
}

ffi::Error Energy(cudaStream_t stream, ATR_ENERGY_PARAMS, Dims sizes, bool always,
                  int64_t block) {
  atr_ffi::EnergyCall c;
  ffi::Error err = atr_ffi::energy_call(ATR_ENERGY_NAMES, sizes, &c);
  if (err.failure() || c.total == 0) return err;
  unsigned blocks;
  int threads;
  Grid(c.total, block, &blocks, &threads);
  EnergyKernel<<<blocks, threads, 0, stream>>>(c, always);
  return Launched();
}

ffi::Error Plan(cudaStream_t stream, ATR_PLAN_PARAMS, Dims sizes, Dims chain, int64_t block) {
  atr_ffi::PlanCall c;
  ffi::Error err = atr_ffi::plan_call(ATR_PLAN_NAMES, sizes, chain, &c);
  if (err.failure() || c.po.total == 0) return err;
  unsigned blocks;
  int threads;
  Grid(c.po.total, block, &blocks, &threads);
  PlanKernel<<<blocks, threads, 0, stream>>>(c);
  return Launched();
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
                                  .Attr<int64_t>("block"));
