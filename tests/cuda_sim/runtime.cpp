// The CUDA simulation's runtime (see shim/cuda_sim.h): the builtins, CUDA's atomics on host
// atomics, launches (their checks and orders; block.cpp runs them), the launch-site registry, and
// the Python module controls (torch.ops.sgn_sim_rt.*). Also defines the op namespaces the
// simulation registers into.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <exception>
#include <map>
#include <mutex>
#include <numeric>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <c10/cuda/CUDAException.h>

#include "op_schemas.h"
#include "sim_internal.h"

SGN_SIM_TLS uint3 threadIdx;
SGN_SIM_TLS uint3 blockIdx;
SGN_SIM_TLS dim3 blockDim;
SGN_SIM_TLS dim3 gridDim;

// ---------------------------------------------------------------- atomics
// Relaxed, as CUDA's atomics; the value returned is the old one.
namespace {

template <typename T, typename F>
T cas_loop(T* address, const F& update) {
  T old = __atomic_load_n(address, __ATOMIC_RELAXED);
  while (!__atomic_compare_exchange_n(address, &old, update(old), true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
  }
  return old;
}

// Floats through their bits, as the GPU's CAS-free float atomics give the same values.
template <typename T, typename Bits, typename F>
T float_cas_loop(T* address, const F& update) {
  static_assert(sizeof(T) == sizeof(Bits));
  Bits* bits = reinterpret_cast<Bits*>(address);
  Bits old = __atomic_load_n(bits, __ATOMIC_RELAXED);
  while (true) {
    T old_v, new_v;
    std::memcpy(&old_v, &old, sizeof(T));
    new_v = update(old_v);
    Bits new_bits;
    std::memcpy(&new_bits, &new_v, sizeof(T));
    if (__atomic_compare_exchange_n(bits, &old, new_bits, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) return old_v;
  }
}

template <typename T>
T cas(T* address, T compare, T val) {
  __atomic_compare_exchange_n(address, &compare, val, false, __ATOMIC_RELAXED, __ATOMIC_RELAXED);
  return compare;
}

}  // namespace

#define SGN_SIM_FETCH(name, T, builtin) \
  T name(T* a, T v) { return builtin(a, v, __ATOMIC_RELAXED); }
#define SGN_SIM_MINMAX(name, T, pick) \
  T name(T* a, T v) { return cas_loop(a, [v](T o) { return pick; }); }

SGN_SIM_FETCH(atomicAdd, int, __atomic_fetch_add)
SGN_SIM_FETCH(atomicAdd, unsigned int, __atomic_fetch_add)
SGN_SIM_FETCH(atomicAdd, unsigned long long int, __atomic_fetch_add)
float atomicAdd(float* a, float v) { return float_cas_loop<float, uint32_t>(a, [v](float o) { return o + v; }); }
double atomicAdd(double* a, double v) { return float_cas_loop<double, uint64_t>(a, [v](double o) { return o + v; }); }
SGN_SIM_FETCH(atomicSub, int, __atomic_fetch_sub)
SGN_SIM_FETCH(atomicSub, unsigned int, __atomic_fetch_sub)
int atomicExch(int* a, int v) { return __atomic_exchange_n(a, v, __ATOMIC_RELAXED); }
unsigned int atomicExch(unsigned int* a, unsigned int v) { return __atomic_exchange_n(a, v, __ATOMIC_RELAXED); }
unsigned long long int atomicExch(unsigned long long int* a, unsigned long long int v) {
  return __atomic_exchange_n(a, v, __ATOMIC_RELAXED);
}
float atomicExch(float* a, float v) { return float_cas_loop<float, uint32_t>(a, [v](float) { return v; }); }
SGN_SIM_MINMAX(atomicMin, int, o < v ? o : v)
SGN_SIM_MINMAX(atomicMin, unsigned int, o < v ? o : v)
SGN_SIM_MINMAX(atomicMin, long long, o < v ? o : v)
SGN_SIM_MINMAX(atomicMin, unsigned long long, o < v ? o : v)
SGN_SIM_MINMAX(atomicMax, int, o > v ? o : v)
SGN_SIM_MINMAX(atomicMax, unsigned int, o > v ? o : v)
SGN_SIM_MINMAX(atomicMax, long long, o > v ? o : v)
SGN_SIM_MINMAX(atomicMax, unsigned long long, o > v ? o : v)
SGN_SIM_MINMAX(atomicInc, unsigned int, o >= v ? 0u : o + 1u)
SGN_SIM_MINMAX(atomicDec, unsigned int, (o == 0u || o > v) ? v : o - 1u)
int atomicCAS(int* a, int c, int v) { return cas(a, c, v); }
unsigned int atomicCAS(unsigned int* a, unsigned int c, unsigned int v) { return cas(a, c, v); }
unsigned long long int atomicCAS(unsigned long long int* a, unsigned long long int c, unsigned long long int v) {
  return cas(a, c, v);
}
unsigned short int atomicCAS(unsigned short int* a, unsigned short int c, unsigned short int v) {
  return cas(a, c, v);
}
SGN_SIM_FETCH(atomicAnd, int, __atomic_fetch_and)
SGN_SIM_FETCH(atomicAnd, unsigned int, __atomic_fetch_and)
SGN_SIM_FETCH(atomicAnd, long long, __atomic_fetch_and)
SGN_SIM_FETCH(atomicAnd, unsigned long long, __atomic_fetch_and)
SGN_SIM_FETCH(atomicOr, int, __atomic_fetch_or)
SGN_SIM_FETCH(atomicOr, unsigned int, __atomic_fetch_or)
SGN_SIM_FETCH(atomicOr, long long, __atomic_fetch_or)
SGN_SIM_FETCH(atomicOr, unsigned long long, __atomic_fetch_or)
SGN_SIM_FETCH(atomicXor, int, __atomic_fetch_xor)
SGN_SIM_FETCH(atomicXor, unsigned int, __atomic_fetch_xor)
SGN_SIM_FETCH(atomicXor, long long, __atomic_fetch_xor)
SGN_SIM_FETCH(atomicXor, unsigned long long, __atomic_fetch_xor)

// ---------------------------------------------------------------- launcher
namespace sgn_sim {

uint64_t splitmix(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

namespace {

struct State {
  std::mutex mu;
  Config config;
  uint64_t launches = 0;                    // launches so far: each gets its own order
  std::map<std::string, int64_t> sites;     // kernel -> launches
  std::string pending;                      // the launch error C10_CUDA_KERNEL_LAUNCH_CHECK raises next
  std::string sticky;                       // a trap: every later launch check raises it
};

State& state() {
  static State* s = new State();  // never destroyed: sites register from static initializers
  return *s;
}

// "const char* sgn_sim::kernel_signature() [with auto Kernel = sgn::{anonymous}::k<float>]"
// -> "sgn::k<float>"
std::string kernel_name(const char* signature) {
  std::string s(signature);
  const auto at = s.find("Kernel = ");
  if (at != std::string::npos) s = s.substr(at + 9, s.rfind(']') - at - 9);
  for (const char* anon : {"{anonymous}::", "(anonymous namespace)::"}) {
    for (auto p = s.find(anon); p != std::string::npos; p = s.find(anon)) s.erase(p, std::strlen(anon));
  }
  return s;
}

// CUDA's launch limits (compute capability 9.0): the error a real launch would report.
std::string config_error(dim3 grid, dim3 block, size_t shared_bytes) {
  const uint64_t threads = (uint64_t)block.x * block.y * block.z;
  if (block.x == 0 || block.y == 0 || block.z == 0 || block.x > 1024 || block.y > 1024 || block.z > 64 ||
      threads > 1024)
    return "invalid configuration argument (block " + std::to_string(block.x) + "x" + std::to_string(block.y) +
           "x" + std::to_string(block.z) + ")";
  if (grid.x == 0 || grid.y == 0 || grid.z == 0 || grid.x > 2147483647u || grid.y > 65535u || grid.z > 65535u)
    return "invalid configuration argument (grid " + std::to_string(grid.x) + "x" + std::to_string(grid.y) + "x" +
           std::to_string(grid.z) + ")";
  if (shared_bytes > 48 * 1024) return "invalid argument (dynamic shared memory " + std::to_string(shared_bytes) + ")";
  return "";
}

}  // namespace

bool register_site(const char* signature) {
  State& s = state();
  std::lock_guard<std::mutex> lock(s.mu);
  s.sites.emplace(kernel_name(signature), 0);
  return true;
}

[[noreturn]] void device_trap(const char* condition, const char* file, int line) {
  throw Fault{"device-side assert triggered: " + std::string(file) + ":" + std::to_string(line) + ": block [" +
              std::to_string(blockIdx.x) + ",0,0], thread [" + std::to_string(threadIdx.x) + ",0,0] Assertion `" +
              condition + "` failed."};
}

void launch_check() {
  State& s = state();
  std::string msg;
  {
    std::lock_guard<std::mutex> lock(s.mu);
    msg = !s.sticky.empty() ? s.sticky : s.pending;
    s.pending.clear();
  }
  TORCH_CHECK(msg.empty(), "CUDA error: ", msg, " (CUDA simulation)");
}

void run_grid(const char* signature, dim3 grid, dim3 block, size_t shared_bytes,
              const std::function<void()>& body) {
  State& s = state();
  const std::string name = kernel_name(signature);
  Config cfg;
  uint64_t launch_no;
  {
    std::lock_guard<std::mutex> lock(s.mu);
    if (!s.sticky.empty()) return;  // a context after a device-side assert runs nothing
    const std::string err = config_error(grid, block, shared_bytes);
    if (!err.empty()) {
      s.pending = err + " launching " + name;
      return;
    }
    ++s.sites[name];
    cfg = s.config;
    launch_no = s.launches++;
  }
  dim3 g = grid;
  if (cfg.grid_cap > 0) g.x = (unsigned int)std::min<int64_t>(g.x, cfg.grid_cap);
  const std::string failure = execute(cfg, launch_no, g, block, shared_bytes, body);
  if (!failure.empty()) {
    std::lock_guard<std::mutex> lock(s.mu);
    s.sticky = failure + " in " + name;
  }
}

}  // namespace sgn_sim

// ---------------------------------------------------------------- ops and module
// The CUDA kernels of csrc/**/*_cuda.cu register under sgn_sim, the CPU kernels of the same
// build under sgn_sim_cpu (shim/sim_prelude.h); both namespaces carry the sgn schemas.
TORCH_LIBRARY(sgn_sim, m) { sgn::define_op_schemas(m); }
TORCH_LIBRARY(sgn_sim_cpu, m) { sgn::define_op_schemas(m); }

namespace {

void configure(const std::string& order, int64_t seed, int64_t grid_cap, int64_t host_threads) {
  sgn_sim::Config cfg;
  if (order == "shuffled")
    cfg.order = sgn_sim::Order::kShuffled;
  else if (order == "in_order")
    cfg.order = sgn_sim::Order::kInOrder;
  else if (order == "reversed")
    cfg.order = sgn_sim::Order::kReversed;
  else
    TORCH_CHECK(false, "sgn CUDA simulation: order must be shuffled, in_order or reversed, got ", order);
  TORCH_CHECK(grid_cap >= 0, "sgn CUDA simulation: grid_cap must be >= 0, got ", grid_cap);
  TORCH_CHECK(host_threads >= 1 && host_threads <= 64, "sgn CUDA simulation: host_threads must be 1-64, got ",
              host_threads);
  cfg.seed = (uint64_t)seed, cfg.grid_cap = grid_cap, cfg.host_threads = (int)host_threads;
  auto& s = sgn_sim::state();
  std::lock_guard<std::mutex> lock(s.mu);
  s.config = cfg;
  s.launches = 0;  // the same configuration replays the same orders
}

// Every compiled launch site (kernel with its template arguments) and its launches since the
// last reset_counts().
std::tuple<std::vector<std::string>, std::vector<int64_t>> sites() {
  auto& s = sgn_sim::state();
  std::lock_guard<std::mutex> lock(s.mu);
  std::vector<std::string> names;
  std::vector<int64_t> counts;
  for (const auto& kv : s.sites) names.push_back(kv.first), counts.push_back(kv.second);
  return {names, counts};
}

void reset_counts() {
  auto& s = sgn_sim::state();
  std::lock_guard<std::mutex> lock(s.mu);
  for (auto& kv : s.sites) kv.second = 0;
}

// Clears a trap (as a new process would get a fresh CUDA context); returns what it was.
std::string reset_device() {
  auto& s = sgn_sim::state();
  std::lock_guard<std::mutex> lock(s.mu);
  std::string was = s.sticky;
  s.sticky.clear();
  s.pending.clear();
  return was;
}

bool sanitized() {
#if defined(__SANITIZE_ADDRESS__)
  return true;
#else
  return false;
#endif
}

// A tiny kernel for the runtime's own tests: out[i] += 1 at every grid-stride index, and the
// launch's builtins recorded per (block, thread).
__global__ void probe_kernel(int64_t* hits, int64_t n, int32_t* who, int64_t* order_pos, unsigned long long* clock) {
  for (int64_t i = (int64_t)blockIdx.x * blockDim.x + threadIdx.x; i < n; i += (int64_t)blockDim.x * gridDim.x) {
    atomicAdd(reinterpret_cast<unsigned long long*>(&hits[i]), 1ULL);
    who[2 * i] = (int32_t)blockIdx.x;
    who[2 * i + 1] = (int32_t)threadIdx.x;
  }
  if (order_pos) order_pos[(int64_t)blockIdx.x * blockDim.x + threadIdx.x] = (int64_t)atomicAdd(clock, 1ULL);
}

__global__ void trap_kernel(int64_t bad) { CUDA_KERNEL_ASSERT(bad < 0); }

// Every thread applies each atomic once; the test knows the final values.
__global__ void atomics_kernel(int* i32, unsigned int* u32, long long* i64, unsigned long long* u64, float* f32,
                               double* f64, unsigned short* u16, int64_t n) {
  const int64_t t = (int64_t)blockIdx.x * blockDim.x + threadIdx.x;
  if (t >= n) return;
  const unsigned int bit = 1u << (t % 32);
  atomicAdd(&i32[0], 1);
  atomicSub(&i32[1], 2);
  atomicMin(&i32[2], (int)(t - 3));
  atomicMax(&i32[3], (int)t);
  atomicCAS(&i32[4], 0, (int)t + 1);  // one thread wins
  atomicExch(&i32[5], (int)t);
  atomicAnd(&i32[6], ~(int)bit);
  atomicOr(&i32[7], (int)bit);
  atomicXor(&i32[8], (int)bit);
  atomicAdd(&u32[0], 3u);
  atomicSub(&u32[1], 1u);
  atomicInc(&u32[2], 6u);
  atomicDec(&u32[3], 6u);
  atomicMin(&u32[4], (unsigned int)t + 10u);
  atomicMax(&u32[5], (unsigned int)t);
  atomicCAS(&u32[6], 0u, (unsigned int)t + 1u);
  atomicExch(&u32[7], (unsigned int)t);
  atomicMin(&i64[0], (long long)t - 5);
  atomicMax(&i64[1], (long long)t << 33);
  atomicAnd(&i64[2], ~(long long)((unsigned long long)bit << 32));
  atomicOr(&i64[3], (long long)((unsigned long long)bit << 32));
  atomicXor(&i64[4], (long long)bit);
  atomicAdd(&u64[0], 1ULL << 33);
  atomicCAS(&u64[1], 0ULL, (unsigned long long)t + 1);
  atomicExch(&u64[2], (unsigned long long)t);
  atomicMin(&u64[3], (unsigned long long)t + 7);
  atomicMax(&u64[4], (unsigned long long)t);
  atomicAnd(&u64[5], ~(unsigned long long)bit);
  atomicOr(&u64[6], (unsigned long long)bit);
  atomicXor(&u64[7], (unsigned long long)bit);
  atomicAdd(&f32[0], 0.5f);
  atomicExch(&f32[1], 2.0f);
  atomicAdd(&f64[0], 0.25);
  atomicCAS(&u16[0], (unsigned short)0, (unsigned short)(t + 1));
}

// Launches probe_kernel<<<grid, block>>> over n elements: (hits [n], who [n, 2], order [grid * block]).
std::tuple<at::Tensor, at::Tensor, at::Tensor> probe(int64_t n, int64_t grid, int64_t block) {
  auto hits = at::zeros({n}, at::kLong);
  auto who = at::full({n, 2}, -1, at::kInt);
  auto order_pos = at::full({grid * block}, -1, at::kLong);
  auto clock = at::zeros({1}, at::kLong);
  SGN_KERNEL_CALL(probe_kernel, dim3((unsigned int)grid), dim3((unsigned int)block), 0, nullptr,
                  hits.data_ptr<int64_t>(), n, who.data_ptr<int32_t>(), order_pos.data_ptr<int64_t>(),
                  reinterpret_cast<unsigned long long*>(clock.data_ptr<int64_t>()));
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return {hits, who, order_pos};
}

// Runs atomics_kernel with n threads: (i32 [9], u32 [8], i64 [5], u64 [8], f32 [2], f64 [1], u16 [1]).
std::vector<at::Tensor> atomics(int64_t n) {
  auto i32 = at::tensor(std::vector<int32_t>{0, 0, 1 << 30, -1, 0, -1, -1, 0, 0}, at::kInt);
  auto u32 = at::zeros({8}, at::kInt);
  u32.index_put_({4}, -1);  // 0xffffffff
  auto i64 = at::tensor(std::vector<int64_t>{INT64_MAX, INT64_MIN, -1, 0, 0}, at::kLong);
  auto u64 = at::zeros({8}, at::kLong);
  u64.index_put_({3}, -1);  // all ones
  u64.index_put_({5}, -1);
  auto f32 = at::zeros({2}, at::kFloat);
  auto f64 = at::zeros({1}, at::kDouble);
  auto u16 = at::zeros({2}, at::kShort);  // [0] is the target, [1] padding
  const unsigned int blocks = (unsigned int)((n + 127) / 128);
  SGN_KERNEL_CALL(atomics_kernel, dim3(blocks), dim3(128), 0, nullptr, i32.data_ptr<int32_t>(),
                  reinterpret_cast<unsigned int*>(u32.data_ptr<int32_t>()),
                  reinterpret_cast<long long*>(i64.data_ptr<int64_t>()),
                  reinterpret_cast<unsigned long long*>(u64.data_ptr<int64_t>()), f32.data_ptr<float>(),
                  f64.data_ptr<double>(), reinterpret_cast<unsigned short*>(u16.data_ptr<int16_t>()), n);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return {i32, u32, i64, u64, f32, f64, u16};
}

void trap(int64_t value) {
  SGN_KERNEL_CALL(trap_kernel, dim3(1), dim3(32), 0, nullptr, value);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

// A launch with an explicit configuration (for the launch-limit tests); runs probe_kernel on
// nothing.
void launch_with(at::IntArrayRef grid, at::IntArrayRef block, int64_t shared_bytes) {
  TORCH_CHECK(grid.size() == 3 && block.size() == 3, "grid and block need 3 entries");
  auto order_pos = at::zeros({1}, at::kLong);
  auto clock = at::zeros({1}, at::kLong);
  const dim3 g((unsigned int)grid[0], (unsigned int)grid[1], (unsigned int)grid[2]);
  const dim3 b((unsigned int)block[0], (unsigned int)block[1], (unsigned int)block[2]);
  SGN_KERNEL_CALL(probe_kernel, g, b, (size_t)shared_bytes, nullptr, nullptr, 0, nullptr, nullptr, nullptr);
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

TORCH_LIBRARY(sgn_sim_rt, m) {
  m.def("configure(str order='shuffled', int seed=0, int grid_cap=0, int host_threads=1) -> ()", &configure);
  m.def("sites() -> (str[], int[])", &sites);
  m.def("reset_counts() -> ()", &reset_counts);
  m.def("reset_device() -> str", &reset_device);
  m.def("sanitized() -> bool", &sanitized);
  m.def("probe(int n, int grid, int block) -> (Tensor, Tensor, Tensor)", &probe);
  m.def("trap(int value) -> ()", &trap);
  m.def("atomics(int n) -> Tensor[]", &atomics);
  m.def("launch_with(int[] grid, int[] block, int shared_bytes) -> ()", &launch_with);
}
