// The CUDA simulation's runtime shim: what a .cu file of csrc/ needs from the CUDA toolkit to
// compile as host C++ and run on the CPU. A block's threads run as cooperative fibers on one host
// thread (tests/cuda_sim/block.cpp): each runs until it exits or reaches a barrier or a
// warp-synchronous call, in a seeded order (or the grid's blocks on two host threads), with the
// builtins (threadIdx, blockIdx, blockDim, gridDim) set as on a GPU.
//
// What it stands for: the CUDA keywords, the builtin index variables, CUDA's atomic overloads
// with exactly CUDA's signatures (so a call nvcc rejects fails here too), kernel launches with
// CUDA's launch-configuration limits, device-side asserts (sticky, as a device-side assert
// poisons a CUDA context), __syncthreads() and its _count / _and / _or forms, the warp
// intrinsics (__shfl*_sync, __ballot_sync, __any_sync, __all_sync, __syncwarp: the lanes of a
// mask meet, 32-lane lockstep), shared memory declared through csrc/common/cuda_block.cuh (static
// and dynamic; every access checked for races, bounds and reads of unwritten memory), and WMMA
// (shim/mma.h). What it cannot stand for: the GPU memory model beyond barriers, separate host /
// device memory spaces, speed, cuBLAS numerics and nvcc's FMA contraction.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>
#include <functional>
#include <tuple>
#include <utility>

// ---------------------------------------------------------------- keywords and types
#define __global__
#define __device__
#define __host__
#define __forceinline__ inline __attribute__((always_inline))
#define __launch_bounds__(...)
// Shared memory goes through SGN_SHARED_ARRAY / SGN_DYNAMIC_SHARED (csrc/common/cuda_block.cuh),
// whose accesses the simulation checks; a plain __shared__ would escape the check.
#define __shared__ static_assert(false, "plain __shared__: declare shared memory with SGN_SHARED_ARRAY / SGN_DYNAMIC_SHARED (csrc/common/cuda_block.cuh), whose accesses the CUDA simulation checks");

struct uint3 {
  unsigned int x, y, z;
};
struct dim3 {
  unsigned int x, y, z;
  constexpr dim3(unsigned int vx = 1, unsigned int vy = 1, unsigned int vz = 1) : x(vx), y(vy), z(vz) {}
  constexpr dim3(uint3 v) : x(v.x), y(v.y), z(v.z) {}
};

struct CUstream_st;
typedef CUstream_st* cudaStream_t;
enum cudaError_t { cudaSuccess = 0, cudaErrorInvalidValue = 1, cudaErrorInvalidConfiguration = 9,
                   cudaErrorAssert = 710, cudaErrorLaunchFailure = 719 };

// The builtins, per host thread (a launch on two host threads runs two CUDA threads at once).
// Kernels read them at every index computation: the initial-exec model reads them without the
// __tls_get_addr call a shared library's thread_locals cost otherwise (these few bytes fit the
// static TLS a dlopen'ed library may take).
#define SGN_SIM_TLS thread_local __attribute__((tls_model("initial-exec")))
extern SGN_SIM_TLS uint3 threadIdx;
extern SGN_SIM_TLS uint3 blockIdx;
extern SGN_SIM_TLS dim3 blockDim;
extern SGN_SIM_TLS dim3 gridDim;

// ---------------------------------------------------------------- barriers and warps (block.cpp)
namespace sgn_sim {

// A barrier of the block: every thread of the block must reach the same one (a thread that exits
// first, or threads at two different __syncthreads(), end the launch with the reason). Returns
// the number of threads whose predicate was non-zero.
int block_barrier(const char* what, int predicate, const char* file, int line);

// One lane's part in a warp-synchronous call. The lanes named in mask meet (each must name the
// same mask and call, and every lane of the mask must get there: one that exits first, or waits
// at a barrier instead, ends the launch); the last to arrive runs complete() once for all of
// them, then they go on. `key` / `key2` are arguments every lane must pass equally.
struct WarpCall {
  const char* what = "";
  unsigned int mask = 0;
  void (*complete)(WarpCall** lanes, unsigned int mask) = nullptr;
  const void* key = nullptr;
  long long key2 = 0;
  int arg = 0, width = 32;
  unsigned char value[16] = {};
  unsigned char result[16] = {};
  void* data = nullptr;  // the call's own operand (a WMMA fragment)
  const char* file = "";
  int line = 0;
};
void warp_call(WarpCall& call);
// The calling simulated thread's index in its block (x fastest), for the warp collectives.
unsigned int linear_thread();
[[noreturn]] void fail(const std::string& why);

template <typename T>
T shuffle(const char* what, int kind, unsigned int mask, T var, int arg, int width, const char* file, int line);

}  // namespace sgn_sim

inline void __syncthreads(const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  ::sgn_sim::block_barrier("__syncthreads()", 0, file, line);
}
inline int __syncthreads_count(int p, const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  return ::sgn_sim::block_barrier("__syncthreads_count()", p, file, line);
}
inline int __syncthreads_and(int p, const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  return ::sgn_sim::block_barrier("__syncthreads_and()", p, file, line) == (int)(blockDim.x * blockDim.y * blockDim.z);
}
inline int __syncthreads_or(int p, const char* file = __builtin_FILE(), int line = __builtin_LINE()) {
  return ::sgn_sim::block_barrier("__syncthreads_or()", p, file, line) > 0;
}
void __syncwarp(unsigned int mask = 0xffffffffu, const char* file = __builtin_FILE(), int line = __builtin_LINE());
unsigned int __ballot_sync(unsigned int mask, int predicate, const char* file = __builtin_FILE(),
                           int line = __builtin_LINE());
int __any_sync(unsigned int mask, int predicate, const char* file = __builtin_FILE(), int line = __builtin_LINE());
int __all_sync(unsigned int mask, int predicate, const char* file = __builtin_FILE(), int line = __builtin_LINE());
// kind: 0 __shfl_sync (arg = source lane), 1 up (delta), 2 down (delta), 3 xor (lane mask)
template <typename T>
T __shfl_sync(unsigned int mask, T var, int src, int width = 32, const char* f = __builtin_FILE(), int l = __builtin_LINE()) {
  return ::sgn_sim::shuffle("__shfl_sync", 0, mask, var, src, width, f, l);
}
template <typename T>
T __shfl_up_sync(unsigned int mask, T var, unsigned int d, int width = 32, const char* f = __builtin_FILE(),
                 int l = __builtin_LINE()) {
  return ::sgn_sim::shuffle("__shfl_up_sync", 1, mask, var, (int)d, width, f, l);
}
template <typename T>
T __shfl_down_sync(unsigned int mask, T var, unsigned int d, int width = 32, const char* f = __builtin_FILE(),
                   int l = __builtin_LINE()) {
  return ::sgn_sim::shuffle("__shfl_down_sync", 2, mask, var, (int)d, width, f, l);
}
template <typename T>
T __shfl_xor_sync(unsigned int mask, T var, int lane_mask, int width = 32, const char* f = __builtin_FILE(),
                  int l = __builtin_LINE()) {
  return ::sgn_sim::shuffle("__shfl_xor_sync", 3, mask, var, lane_mask, width, f, l);
}
inline int __popc(unsigned int v) { return __builtin_popcount(v); }
inline int __popcll(unsigned long long v) { return __builtin_popcountll(v); }
inline int __ffs(int v) { return __builtin_ffs(v); }
inline int __ffsll(long long v) { return __builtin_ffsll(v); }
inline int __clz(int v) { return v == 0 ? 32 : __builtin_clz((unsigned int)v); }
inline int __clzll(long long v) { return v == 0 ? 64 : __builtin_clzll((unsigned long long)v); }

namespace sgn_sim {

void shuffle_complete(WarpCall** lanes, unsigned int mask);

template <typename T>
T shuffle(const char* what, int kind, unsigned int mask, T var, int arg, int width, const char* file, int line) {
  static_assert(sizeof(T) <= 16 && std::is_trivially_copyable_v<T>, "a shuffled value is at most 16 bytes");
  WarpCall c;
  c.what = what, c.mask = mask, c.complete = &shuffle_complete, c.arg = arg, c.width = width;
  c.key2 = (long long)kind * 64 + (long long)sizeof(T);
  c.file = file, c.line = line;
  std::memcpy(c.value, &var, sizeof(T));
  warp_call(c);
  T out;
  std::memcpy(&out, c.result, sizeof(T));
  return out;
}

// ---------------------------------------------------------------- shared memory
// One shared-memory allocation of a block (a static array, or the launch's dynamic shared
// memory): its bytes and a shadow of 2-byte granules that records, per granule, the last writer
// and reader and the block's barrier count (and the warp's __syncwarp count) then, so that every
// access can be checked. (block.cpp owns them; the check's fast path is inline here.)
struct Granule {
  int16_t writer = -1, reader = -1, reader_warp = -1;  // reader -2: more than one thread
  uint32_t w_block = 0, w_warp = 0, r_block = 0, r_warp = 0;
};
struct SharedAlloc {
  unsigned char* data = nullptr;
  long long bytes = 0;
  Granule* shadow = nullptr;
  const uint32_t* block_epoch = nullptr;  // barriers the block has passed
  const uint32_t* warp_epoch = nullptr;   // whole-warp __syncwarp()s, per warp
  void* block = nullptr;
  const void* key = nullptr;
  const char* name = "";
};
// The running simulated thread's index in its block (x fastest).
extern SGN_SIM_TLS int current_tid;
// The slow path of shared_access: says what is wrong with the access and ends the launch, or
// (for a read by another thread than the last reader) records it.
unsigned char* shared_access_slow(SharedAlloc* a, long long byte, int size, bool write, int tid);

// Checks an access of `size` bytes at `byte` by simulated thread `tid` (-1: the calling one) and
// returns its address; a race, an access out of bounds or misaligned, or a read of bytes no
// thread of the block wrote ends the launch naming the array, the element and the threads.
inline __attribute__((always_inline)) unsigned char* shared_access(SharedAlloc* a, long long byte, int size, bool write,
                                                                int tid = -1) {
  if (tid < 0) tid = current_tid;
  const int align = size < 16 ? size : 16;
  if (byte < 0 || byte + size > a->bytes || (reinterpret_cast<uintptr_t>(a->data + byte) & (uintptr_t)(align - 1)))
    return shared_access_slow(a, byte, size, write, tid);
  const uint32_t be = *a->block_epoch;
  const int warp = tid >> 5;
  const uint32_t we = a->warp_epoch[warp];
  for (long long g = byte >> 1, end = (byte + size - 1) >> 1; g <= end; ++g) {
    Granule& s = a->shadow[g];
    // the last writer's access is ordered before this one: the same thread, a barrier since, or
    // a whole-warp __syncwarp() since within the same warp
    const bool w_ok = s.writer == tid || be > s.w_block || ((s.writer >> 5) == warp && we > s.w_warp);
    if (write) {
      const bool r_ok = s.reader == -1 || s.reader == tid || be > s.r_block ||
                        (s.reader_warp == warp && we > s.r_warp);
      if ((s.writer >= 0 && !w_ok) || !r_ok) return shared_access_slow(a, byte, size, write, tid);
      s.writer = (int16_t)tid, s.w_block = be, s.w_warp = we, s.reader = -1;
    } else {
      if (s.writer < 0 || !w_ok) return shared_access_slow(a, byte, size, write, tid);
      if (s.reader == -1 || s.reader == tid || be > s.r_block) {
        s.reader = (int16_t)tid, s.reader_warp = (int16_t)warp;
      } else {
        if (s.reader_warp != warp) s.reader_warp = -1;
        s.reader = -2;
      }
      s.r_block = be, s.r_warp = we;
    }
  }
  return a->data + byte;
}
// The block's allocation of the array declared at `key` (allocated by the first thread to get there).
SharedAlloc* static_shared(const void* key, long long bytes, const char* name);
SharedAlloc* dynamic_shared(const char* name);
inline unsigned char* shared_base(SharedAlloc* a) { return a->data; }

template <typename T>
class SharedRef {
 public:
  SharedRef(SharedAlloc* a, long long byte) : a_(a), byte_(byte) {}
  __attribute__((always_inline)) operator std::remove_const_t<T>() const {
    std::remove_const_t<T> v;
    std::memcpy(&v, shared_access(a_, byte_, (int)sizeof(T), false), sizeof(T));
    return v;
  }
  __attribute__((always_inline)) const SharedRef& operator=(const std::remove_const_t<T>& v) const {
    static_assert(!std::is_const_v<T>, "a write through a pointer to const shared memory");
    std::memcpy(shared_access(a_, byte_, (int)sizeof(T), true), &v, sizeof(T));
    return *this;
  }
  const SharedRef& operator=(const SharedRef& o) const { return *this = static_cast<std::remove_const_t<T>>(o); }
  template <typename U>
  const SharedRef& operator+=(const U& v) const { return *this = static_cast<std::remove_const_t<T>>(static_cast<std::remove_const_t<T>>(*this) + v); }
  template <typename U>
  const SharedRef& operator-=(const U& v) const { return *this = static_cast<std::remove_const_t<T>>(static_cast<std::remove_const_t<T>>(*this) - v); }
  template <typename U>
  const SharedRef& operator|=(const U& v) const { return *this = static_cast<std::remove_const_t<T>>(static_cast<std::remove_const_t<T>>(*this) | v); }

 private:
  SharedAlloc* a_;
  long long byte_;
};

// A pointer into shared memory: what `T*` is on the GPU, with every access checked.
template <typename T>
class SharedPtr {
 public:
  SharedPtr() = default;
  SharedPtr(SharedAlloc* a, long long byte) : a_(a), byte_(byte) {}
  operator SharedPtr<const T>() const { return SharedPtr<const T>(a_, byte_); }
  SharedRef<T> operator[](long long i) const {
    static_assert(sizeof(T) >= 2, "shared memory is tracked in 2-byte granules");
    return SharedRef<T>(a_, byte_ + i * (long long)sizeof(T));
  }
  SharedRef<T> operator*() const { return (*this)[0]; }
  SharedPtr operator+(long long i) const { return SharedPtr(a_, byte_ + i * (long long)sizeof(T)); }
  SharedPtr operator-(long long i) const { return SharedPtr(a_, byte_ - i * (long long)sizeof(T)); }
  SharedPtr& operator+=(long long i) { byte_ += i * (long long)sizeof(T); return *this; }
  SharedAlloc* alloc() const { return a_; }
  long long byte() const { return byte_; }
  const void* address() const { return shared_base(a_) + byte_; }

 private:
  SharedAlloc* a_ = nullptr;
  long long byte_ = 0;
};

}  // namespace sgn_sim

// ---------------------------------------------------------------- atomics (CUDA's overloads)
int atomicAdd(int* address, int val);
unsigned int atomicAdd(unsigned int* address, unsigned int val);
unsigned long long int atomicAdd(unsigned long long int* address, unsigned long long int val);
float atomicAdd(float* address, float val);
double atomicAdd(double* address, double val);
int atomicSub(int* address, int val);
unsigned int atomicSub(unsigned int* address, unsigned int val);
int atomicExch(int* address, int val);
unsigned int atomicExch(unsigned int* address, unsigned int val);
unsigned long long int atomicExch(unsigned long long int* address, unsigned long long int val);
float atomicExch(float* address, float val);
int atomicMin(int* address, int val);
unsigned int atomicMin(unsigned int* address, unsigned int val);
long long atomicMin(long long* address, long long val);
unsigned long long atomicMin(unsigned long long* address, unsigned long long val);
int atomicMax(int* address, int val);
unsigned int atomicMax(unsigned int* address, unsigned int val);
long long atomicMax(long long* address, long long val);
unsigned long long atomicMax(unsigned long long* address, unsigned long long val);
unsigned int atomicInc(unsigned int* address, unsigned int val);
unsigned int atomicDec(unsigned int* address, unsigned int val);
int atomicCAS(int* address, int compare, int val);
unsigned int atomicCAS(unsigned int* address, unsigned int compare, unsigned int val);
unsigned long long int atomicCAS(unsigned long long int* address, unsigned long long int compare,
                                 unsigned long long int val);
unsigned short int atomicCAS(unsigned short int* address, unsigned short int compare, unsigned short int val);
// the bitwise ones: int, unsigned int, long long, unsigned long long
#define SGN_SIM_BITWISE_ATOMIC(name)                        \
  int name(int* address, int val);                          \
  unsigned int name(unsigned int* address, unsigned int val); \
  long long name(long long* address, long long val);        \
  unsigned long long name(unsigned long long* address, unsigned long long val);
SGN_SIM_BITWISE_ATOMIC(atomicAnd)
SGN_SIM_BITWISE_ATOMIC(atomicOr)
SGN_SIM_BITWISE_ATOMIC(atomicXor)
#undef SGN_SIM_BITWISE_ATOMIC

// ---------------------------------------------------------------- launches
namespace sgn_sim {

// A kernel's identity: the instantiated kernel (name and template arguments), from the
// launcher's signature.
template <auto Kernel>
const char* kernel_signature() {
  return __PRETTY_FUNCTION__;
}

// Every launch site of the build registers its kernel when the library loads (a static
// member of the instantiated Site), so a test can ask which compiled kernels never ran.
bool register_site(const char* signature);
template <auto Kernel>
struct Site {
  static const bool registered;
};
template <auto Kernel>
const bool Site<Kernel>::registered = register_site(kernel_signature<Kernel>());

// Runs body once per (block, thread) of grid x block in the configured order, with the
// builtins set; checks the launch configuration as CUDA does; a device-side trap inside a
// body ends the launch and sticks (launch_check() raises it from then on).
void run_grid(const char* signature, dim3 grid, dim3 block, size_t shared_bytes,
              const std::function<void()>& body);
// What C10_CUDA_KERNEL_LAUNCH_CHECK() checks: the pending launch error, or the sticky trap.
void launch_check();
// A failed CUDA_KERNEL_ASSERT: records the trap and unwinds the simulated thread.
[[noreturn]] void device_trap(const char* condition, const char* file, int line);

template <auto Kernel, typename... KArgs, typename... Args>
void launch_impl(void (*)(KArgs...), dim3 grid, dim3 block, size_t shared_bytes, Args&&... args) {
  (void)Site<Kernel>::registered;
  // As a CUDA launch: the arguments are converted to the kernel's parameter types and copied
  // once; every thread sees the same copies.
  std::tuple<KArgs...> params(std::forward<Args>(args)...);
  run_grid(kernel_signature<Kernel>(), grid, block, shared_bytes, [&params] { std::apply(Kernel, params); });
}

}  // namespace sgn_sim

// kernel<<<grid, block, shared, stream>>>(args...), as csrc/common/cuda_launch.cuh spells it.
#define SGN_KERNEL_CALL(kernel, grid, block, shared, stream, ...) \
  ((void)(stream), ::sgn_sim::launch_impl<kernel>(kernel, grid, block, shared, __VA_ARGS__))
