// The CUDA handler of atr_native_energy: one thread per state, the same atr::evaluate as the
// CPU handler (state.h). Built by atr_jax/native.py with nvcc where a CUDA GPU is present.
#include <cuda_runtime.h>

#include <algorithm>
#include <cstdint>

#include "state.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

__global__ void EnergyKernel(atr::Batch bt, atr::Sizes sizes, atr::Layout lay, int64_t total,
                             const float* x, const float* fb, const int32_t* ib,
                             const float* gv, const uint16_t* cv, float* e_out, bool* l_out,
                             bool always) {
  for (int64_t m = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; m < total;
       m += (int64_t)gridDim.x * blockDim.x) {
    int64_t off[4];
    atr::offsets(bt, m, off);
    atr::Scene sc{sizes, lay, fb + off[1], ib, gv + off[2], cv + off[3]};
    atr::Result r = atr::evaluate(sc, x + off[0], always);
    e_out[m] = r.energy;
    l_out[m] = r.legal;
  }
}

ffi::Error Energy(cudaStream_t stream, ffi::AnyBuffer states, ffi::Buffer<ffi::F32> fblob,
                  ffi::Buffer<ffi::S32> iblob, ffi::Buffer<ffi::F32> field,
                  ffi::Buffer<ffi::F16> cells, ffi::Result<ffi::Buffer<ffi::F32>> energy,
                  ffi::Result<ffi::Buffer<ffi::PRED>> legal, ffi::Span<const int64_t> sizes_attr,
                  bool always, int64_t block) {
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
  const atr::Layout lay = atr::layout(sizes);
  const auto sd = states.dimensions();
  if (fblob.dimensions()[bt.rank] != lay.n_float || iblob.element_count() != lay.n_int ||
      sd[bt.rank] != atr::kPose + sizes.n_dof || sizes.n_bodies > atr::kMaxBodies) {
    return ffi::Error::InvalidArgument("atr_native_energy: table sizes do not match the scene");
  }
  if (total == 0) return ffi::Error::Success();
  const int threads = (int)std::clamp<int64_t>(block, 32, 1024);
  const int64_t blocks = std::min<int64_t>((total + threads - 1) / threads, 1 << 20);
  EnergyKernel<<<(unsigned)blocks, threads, 0, stream>>>(
      bt, sizes, lay, total, states.typed_data<float>(), fblob.typed_data(),
      iblob.typed_data(), field.typed_data(), cells.typed_data(), energy->typed_data(),
      legal->typed_data(), always);
  cudaError_t err = cudaGetLastError();
  if (err != cudaSuccess) return ffi::Error::Internal(cudaGetErrorString(err));
  return ffi::Error::Success();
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
                                  .Attr<ffi::Span<const int64_t>>("sizes")
                                  .Attr<bool>("always")
                                  .Attr<int64_t>("block"));
