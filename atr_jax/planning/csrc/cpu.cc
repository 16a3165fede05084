// The CPU handlers of the native kernels, on XLA's intra-op thread pool: atr_native_energy
// (atr::evaluate over a batch of states) and atr_native_plan (atr::run_chain over a batch of
// chains). Built by atr_jax/planning/native.py with the host's C++ compiler.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "handlers.h"

namespace ffi = xla::ffi;
using atr_ffi::Dims;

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

// Every item of a call struct (handlers.h), `chunk` items per task (`run(item)`).
template <typename Call, typename Run>
ffi::Error run_all(ffi::ThreadPool& pool, const Call& c, int64_t chunk, Run run) {
  parallel_for(pool, c.count(), chunk, [c, run](int64_t lo, int64_t hi) {
    for (int64_t m = lo; m < hi; ++m) run(c, m);
  });
  return ffi::Error::Success();
}

ffi::Error Energy(ATR_ENERGY_PARAMS, ffi::ThreadPool pool, Dims sizes, bool always) {
  atr_ffi::EnergyCall c;
  c.always = always;
  ffi::Error err = atr_ffi::energy_call(ATR_ENERGY_NAMES, sizes, &c);
  auto run = [](const atr_ffi::EnergyCall& c, int64_t m) { c.run(m); };
  return err.failure() ? err : run_all(pool, c, 256, run);
}

// The CUDA layout's lanes emulated (lanes > 1 on the CPU: for testing that layout's logic, the
// same run_chain and evaluate_split as cuda.cu's RunChains with a thread per lane; slow).
// first() and bcast() (a chain's) and a query group's first() and shfl() are collectives, as
// __ballot_sync and __shfl_sync are: every lane of the chain, or of the slot, must reach each
// one, in the same order. Each collective reads every lane's value once all have written it,
// so its result does not depend on the threads' timing. A lane that waits over kWait for the
// others (the lanes diverged, a hang or undefined behaviour on a GPU) marks the group failed
// and every later collective of it returns at once; the call then fails.
struct Rendezvous {
  std::mutex mu;
  std::condition_variable cv;
  int width = 1, arrived = 0;
  uint64_t generation = 0;
  bool failed = false;
  bool flags[32] = {};
  float values[32] = {};
  int ints[32] = {};
  int ops[32] = {};  // the collective each lane is in (1: first, 2: float, 3: int exchange)

  // Wait until every lane has arrived (false: they did not, within kWait).
  bool barrier() {
    static constexpr auto kWait = std::chrono::seconds(20);
    std::unique_lock<std::mutex> lock(mu);
    if (failed) return false;
    const uint64_t gen = generation;
    if (++arrived == width) {
      arrived = 0;
      ++generation;
      cv.notify_all();
      return true;
    }
    if (!cv.wait_for(lock, kWait, [&] { return generation != gen || failed; })) failed = true;
    if (failed) cv.notify_all();
    return !failed;
  }

  // barrier() for lane `lane` entering collective `op`; false also if another lane is in
  // another collective.
  bool enter(int lane, int op) {
    ops[lane] = op;
    if (!barrier()) return false;
    for (int j = 0; j < width; ++j) {
      if (ops[j] != op) {
        std::lock_guard<std::mutex> lock(mu);
        failed = true;
        cv.notify_all();
        return false;
      }
    }
    return true;
  }

  // The lowest lane whose flag is set (-1: none), lane `lane` contributing `flag`.
  int first(int lane, bool flag) {
    flags[lane] = flag;
    if (!enter(lane, 1)) return -1;
    int src = -1;
    for (int j = 0; j < width && src < 0; ++j) src = flags[j] ? j : -1;
    barrier();  // every lane has read the flags before the next collective writes them
    return src;
  }

  // Lane src's value of `slots` (values or ints), lane `lane` contributing v.
  template <typename T>
  T exchange(int lane, int op, T* slots, T v, int src) {
    slots[lane] = v;
    if (!enter(lane, op)) return v;
    const T got = slots[src];
    barrier();
    return got;
  }
};

// A slot's query group (state.h's One on a lone thread): its own rendezvous.
struct EmulatedQuery {
  static constexpr bool kBatched = false;
  Rendezvous* r;
  int rank_;
  int rank() const { return rank_; }
  int width() const { return r->width; }
  int first(bool flag) const { return r->first(rank_, flag); }
  float shfl(float v, int src) const { return r->exchange(rank_, 2, r->values, v, src); }
  int shfl(int v, int src) const { return r->exchange(rank_, 3, r->ints, v, src); }
};

// A chain's lanes: the chain's rendezvous, and its slot's (`split` lanes each).
struct EmulatedLanes {
  Rendezvous* r;
  Rendezvous* slot_r;
  int lane_, split;
  int slot() const { return lane_ / split; }
  int slots() const { return r->width / split; }
  bool writer() const { return lane_ == 0; }
  int first(bool flag) const {
    const int src = r->first(lane_, flag);
    return src < 0 ? -1 : src / split;
  }
  float bcast(float v, int src) const { return r->exchange(lane_, 2, r->values, v, src * split); }
  EmulatedQuery query() const { return EmulatedQuery{slot_r, lane_ % split}; }
};

// Chain m of the call on `width` threads of EmulatedLanes in slots of `split`; false if its
// lanes diverged.
bool run_emulated(const atr_ffi::PlanCall& c, int64_t m, int width, int split) {
  Rendezvous r;
  r.width = width;
  std::vector<Rendezvous> slots(width / split);
  for (auto& s : slots) s.width = split;
  std::vector<std::thread> threads;
  threads.reserve(width);
  for (int lane = 0; lane < width; ++lane) {
    Rendezvous* slot_r = &slots[lane / split];
    threads.emplace_back([&c, &r, slot_r, m, lane, split]() {
      c.run(EmulatedLanes{&r, slot_r, lane, split}, m);
    });
  }
  for (auto& t : threads) t.join();
  bool failed = r.failed;
  for (const auto& s : slots) failed = failed || s.failed;
  return !failed;
}

ffi::Error Plan(ATR_PLAN_PARAMS, ffi::ThreadPool pool, Dims sizes, Dims chain, int64_t lanes,
                int64_t split) {
  atr_ffi::PlanCall c;
  ffi::Error err = atr_ffi::plan_call(ATR_PLAN_NAMES, sizes, chain, lanes, split, &c);
  if (err.failure()) return err;
  if (lanes == 1) {
    auto run = [](const atr_ffi::PlanCall& c, int64_t m) { c.run(atr::Solo{}, m); };
    return run_all(pool, c, 1, run);  // one chain per task: chains differ
  }
  std::atomic<bool> diverged{false};
  parallel_for(pool, c.count(), 1, [&c, &diverged, lanes, split](int64_t lo, int64_t hi) {
    for (int64_t m = lo; m < hi; ++m) {
      if (!run_emulated(c, m, (int)lanes, (int)split)) diverged = true;
    }
  });
  if (diverged) return ffi::Error::Internal("atr_native_plan: the lanes of a chain diverged");
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativeEnergy, Energy,
                              atr_ffi::energy_buffers(ffi::Ffi::Bind())
                                  .Ctx<ffi::ThreadPool>()
                                  .Attr<Dims>("sizes")
                                  .Attr<bool>("always"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(AtrNativePlan, Plan,
                              atr_ffi::plan_buffers(ffi::Ffi::Bind())
                                  .Ctx<ffi::ThreadPool>()
                                  .Attr<Dims>("sizes")
                                  .Attr<Dims>("chain")
                                  .Attr<int64_t>("lanes")
                                  .Attr<int64_t>("split"));

// Test hooks (ctypes): JAX's uniform of a raw key, fold_in, one neighbour, and the
// neighbour's expm1 / log1p of n values.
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
extern "C" void atr_expm1_log1p(const float* x, int64_t n, float* expm1_out, float* log1p_out) {
  for (int64_t i = 0; i < n; ++i) {
    expm1_out[i] = atr::expm1_pos(x[i]);
    log1p_out[i] = atr::log1p_pos(x[i]);
  }
}
