// How a launch runs in the CUDA simulation: every CUDA thread is a fiber (its own stack, switched
// to and from by hand), so that a thread can stop at a barrier or a warp-synchronous call and the
// others run on. One host thread runs the fibers of its blocks: it starts threads in the launch
// order (a seeded shuffle of the whole grid, in order, or reversed), resumes released ones in a
// shuffled order (or in order), and checks the block-level rules on the way:
//   - __syncthreads(): every thread of the block reaches the same barrier; a thread that exits
//     first, two different barriers, or a block whose threads all wait without a way on, end the
//     launch with the reason;
//   - warp-synchronous calls: the lanes of the mask meet at the same call with the same mask
//     (the last to arrive computes the result for all, as 32 lanes in lockstep would);
//   - shared memory: each 2-byte granule remembers its last writer and readers and the barrier
//     count then; a read of what another thread wrote, or a write over what another thread read
//     or wrote, with no barrier between (__syncthreads(), or a whole-warp __syncwarp() within a
//     warp) is a race and ends the launch, as do out-of-bounds and misaligned accesses and reads
//     of bytes no thread of the block wrote.
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>
#include <unordered_map>
#include <vector>

#include "sim_internal.h"

#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/asan_interface.h>
#include <sanitizer/common_interface_defs.h>
#define SGN_SIM_ASAN 1
#endif

#if !defined(__x86_64__)
#error "the CUDA simulation switches fiber stacks with x86-64 code (tests/cuda_sim/block.cpp)"
#endif

// ---------------------------------------------------------------- the stack switch (x86-64 System V)
// sgn_sim_switch(save, load): pushes the callee-saved registers on the current stack, stores its
// stack pointer in *save, loads `load` and pops the other context's. (The SSE / x87 control words
// are left alone: nothing the simulation runs changes the rounding mode, and reloading them was a
// tenth of a barrier's cost.) A new fiber's stack is laid out so that the first switch to it
// "returns" into sgn_sim_fiber_start, which calls rbx(r12).
extern "C" void sgn_sim_switch(void** save, void* load);
extern "C" void sgn_sim_fiber_start();
asm(R"(
  .text
  .globl sgn_sim_switch
  .hidden sgn_sim_switch
  .type sgn_sim_switch, @function
sgn_sim_switch:
  pushq %rbp
  pushq %rbx
  pushq %r12
  pushq %r13
  pushq %r14
  pushq %r15
  movq %rsp, (%rdi)
  movq %rsi, %rsp
  popq %r15
  popq %r14
  popq %r13
  popq %r12
  popq %rbx
  popq %rbp
  ret
  .size sgn_sim_switch, .-sgn_sim_switch
  .globl sgn_sim_fiber_start
  .hidden sgn_sim_fiber_start
  .type sgn_sim_fiber_start, @function
sgn_sim_fiber_start:
  .cfi_startproc
  .cfi_undefined rip
  movq %r12, %rdi
  callq *%rbx
  ud2
  .cfi_endproc
  .size sgn_sim_fiber_start, .-sgn_sim_fiber_start
)");

namespace sgn_sim {

struct BlockRun;

SGN_SIM_TLS int current_tid = -1;

constexpr int16_t kMany = -2;  // readers of more than one thread since the last barrier

namespace {

#ifdef SGN_SIM_ASAN
constexpr size_t kStackBytes = size_t(512) << 10;
#else
constexpr size_t kStackBytes = size_t(128) << 10;
#endif
constexpr long long kSharedLimit = 48 * 1024;  // static + dynamic shared memory of a block (CUDA's default)
constexpr size_t kMaxLive = 1024;  // started, unfinished fibers of a host thread before it starts only open blocks'

struct Stack {
  char* lo = nullptr;  // usable: [lo, lo + kStackBytes), a guard page below
  bool dirty = false;  // abandoned mid-kernel: its shadow may still hold poisoned frames
};

class StackPool {
 public:
  Stack get() {
    if (free_.empty()) return make();
    Stack s = free_.back();
    free_.pop_back();
#ifdef SGN_SIM_ASAN
    if (s.dirty) ASAN_UNPOISON_MEMORY_REGION(s.lo, kStackBytes);
#endif
    s.dirty = false;
    return s;
  }
  void put(Stack s) { free_.push_back(s); }
  // the most stacks mapped at once since the last call (the runtime's own tests bound it)
  static int64_t take_peak() { return (int64_t)peak().exchange(mapped()); }
  ~StackPool() {
    for (auto& s : free_) {
#ifdef SGN_SIM_ASAN
      // fiber_main's frame never returns (and an abandoned fiber's frames never unwind): their
      // redzones stay poisoned in the shadow, which a later mapping at the same addresses (a
      // large malloc, another stack) would inherit
      ASAN_UNPOISON_MEMORY_REGION(s.lo, kStackBytes);
#endif
      munmap(s.lo - page(), kStackBytes + page());
      --mapped();
    }
  }

 private:
  static size_t page() { return (size_t)sysconf(_SC_PAGESIZE); }
  static std::atomic<size_t>& mapped() {
    static std::atomic<size_t> n{0};
    return n;
  }
  static std::atomic<size_t>& peak() {
    static std::atomic<size_t> n{0};
    return n;
  }
  static Stack make() {
    const size_t now = ++mapped();
    for (size_t p = peak(); now > p && !peak().compare_exchange_weak(p, now);) {
    }
    void* m = mmap(nullptr, kStackBytes + page(), PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE,
                   -1, 0);
    if (m == MAP_FAILED)
      throw std::runtime_error(std::string("CUDA simulation: cannot map a fiber stack: ") + std::strerror(errno) +
                               " (" + std::to_string(mapped()) + " stacks mapped)");
    mprotect(m, page(), PROT_NONE);  // a stack overflow faults instead of writing over another stack
#ifdef SGN_SIM_ASAN
    // a new mapping can land where an earlier launch's stacks were, whose shadow still holds the
    // poisoned frames of fibers that never returned (their fiber_main): start clean
    ASAN_UNPOISON_MEMORY_REGION((char*)m + page(), kStackBytes);
#endif
    return Stack{(char*)m + page(), false};
  }
  std::vector<Stack> free_;
};

struct Fiber {
  void* sp = nullptr;
  Stack stack;
  BlockRun* block = nullptr;
  uint32_t tid = 0;
  enum State { kRunning, kBlocked, kReady, kDone } state = kRunning;
  const char* wait_what = "";
  const char* wait_file = "";
  int wait_line = 0;
  void* fake_stack = nullptr;
};

struct PendingCall {
  unsigned int mask = 0, arrived = 0;
  WarpCall* lanes[32] = {};
};

struct WarpState {
  unsigned int existing = 0, exited = 0;
  std::vector<PendingCall> pending;
};

// A shared-memory allocation and what it owns.
struct OwnedAlloc {
  SharedAlloc a;
  std::string name;
  std::vector<Granule> shadow;
  OwnedAlloc(void* block, const uint32_t* block_epoch, const uint32_t* warp_epoch, const void* key,
             const char* array, long long bytes)
      : name(array), shadow((size_t)(bytes + 1) / 2) {
    const size_t rounded = (size_t)std::max<long long>(128, (bytes + 127) / 128 * 128);
    a.data = static_cast<unsigned char*>(std::aligned_alloc(128, rounded));
    std::memset(a.data, 0xa5, rounded);  // what a fresh block's shared memory holds: not zeros
    a.bytes = bytes, a.shadow = shadow.data(), a.block_epoch = block_epoch, a.warp_epoch = warp_epoch;
    a.block = block, a.key = key, a.name = name.c_str();
  }
  ~OwnedAlloc() { std::free(a.data); }
};

}  // namespace

struct BlockRun {
  uint64_t index = 0;
  uint3 idx{};
  uint32_t n = 0;
  uint32_t started = 0, done = 0, blocked = 0, seq_seen = 0;
  std::vector<uint32_t> thread_order;
  std::vector<Fiber*> fibers;  // by thread, while it runs
  // the barrier in progress
  uint32_t waiting = 0;
  int pred_count = 0, last_count = 0;
  const char* bar_what = "";
  const char* bar_file = "";
  int bar_line = 0;
  uint32_t epoch = 0;  // barriers passed
  uint32_t first_exited = UINT32_MAX;
  std::vector<WarpState> warps;
  std::vector<uint32_t> warp_epochs;  // whole-warp __syncwarp()s so far, per warp
  std::vector<std::unique_ptr<OwnedAlloc>> shared;
  long long shared_bytes = 0;
  std::unique_ptr<OwnedAlloc> dynamic;
};

namespace {

std::string block_name(const BlockRun* b) {
  return "(" + std::to_string(b->idx.x) + "," + std::to_string(b->idx.y) + "," + std::to_string(b->idx.z) + ")";
}

std::string hex(unsigned int v) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%08x", v);
  return buf;
}

std::string site(const char* file, int line) {
  const char* slash = std::strrchr(file, '/');
  return std::string(slash ? slash + 1 : file) + ":" + std::to_string(line);
}

// The launch's start order: block indices, each once per thread of the block. Either a whole-grid
// shuffle (`entries`), or whole blocks in turn (`blocks` shuffled, or in order / reversed).
class Sequence {
 public:
  Sequence(const std::vector<uint32_t>* entries, const std::vector<uint64_t>* blocks, bool reversed,
           uint64_t n_blocks, uint32_t threads, int worker, int n_workers)
      : entries_(entries), blocks_(blocks), reversed_(reversed), n_blocks_(n_blocks), threads_(threads),
        worker_((uint64_t)worker), n_workers_((uint64_t)n_workers) {}
  bool next(uint64_t& b) {
    if (entries_) {
      while (pos_ < entries_->size()) {
        const uint64_t e = (*entries_)[pos_++];
        if (e % n_workers_ == worker_) return b = e, true;
      }
      return false;
    }
    while (true) {
      if (repeat_ > 0) return --repeat_, b = current_, true;
      if (pos_ >= n_blocks_) return false;
      const uint64_t i = pos_++;
      const uint64_t blk = blocks_ ? (*blocks_)[i] : (reversed_ ? n_blocks_ - 1 - i : i);
      if (blk % n_workers_ != worker_) continue;
      current_ = blk, repeat_ = threads_;
    }
  }

 private:
  const std::vector<uint32_t>* entries_;
  const std::vector<uint64_t>* blocks_;
  bool reversed_;
  uint64_t n_blocks_;
  uint32_t threads_;
  uint64_t worker_, n_workers_;
  uint64_t pos_ = 0, current_ = 0;
  uint32_t repeat_ = 0;
};

uint64_t fiber_key(const Fiber* f);

class ReadyQueue {
 public:
  explicit ReadyQueue(Order order) : order_(order) {}
  bool empty() const { return v_.empty(); }
  void push(Fiber* f) {
    v_.push_back(f);
    if (order_ != Order::kShuffled) std::push_heap(v_.begin(), v_.end(), [this](Fiber* a, Fiber* b) { return less(a, b); });
  }
  Fiber* pop(std::mt19937_64& rng) {
    if (order_ == Order::kShuffled) {
      std::swap(v_[rng() % v_.size()], v_.back());
    } else {
      std::pop_heap(v_.begin(), v_.end(), [this](Fiber* a, Fiber* b) { return less(a, b); });
    }
    Fiber* f = v_.back();
    v_.pop_back();
    return f;
  }

 private:
  // the heap's top is the next to run: the lowest (in order) or highest (reversed) thread
  bool less(Fiber* a, Fiber* b) const {
    return order_ == Order::kInOrder ? fiber_key(a) > fiber_key(b) : fiber_key(a) < fiber_key(b);
  }
  Order order_;
  std::vector<Fiber*> v_;
};

struct Worker {
  const Config& cfg;
  dim3 grid, block;
  size_t shared_bytes;
  const std::function<void()>* body;
  uint32_t threads;
  Sequence seq;
  std::mt19937_64 rng;
  ReadyQueue ready;
  StackPool pool;
  std::vector<std::unique_ptr<Fiber>> spare;
  void* sched_sp = nullptr;
  Fiber* current = nullptr;
  std::string failure;
  std::map<uint64_t, std::unique_ptr<BlockRun>> open;
  std::unordered_map<uint64_t, uint32_t> tomb;  // closed blocks' sequence entries still to come
  size_t live = 0;
  const void* sched_bottom = nullptr;
  size_t sched_size = 0;

  Worker(const Config& c, dim3 g, dim3 b, size_t shm, const std::function<void()>* fn, Sequence s, uint64_t seed)
      : cfg(c), grid(g), block(b), shared_bytes(shm), body(fn), threads(b.x * b.y * b.z), seq(s), rng(seed),
        ready(c.order) {}

  void run();
  void record(const std::string& why) {
    if (failure.empty()) failure = why;
  }

 private:
  BlockRun* open_block(uint64_t b);
  Fiber* start_thread(BlockRun* br);
  Fiber* start_in_open_block();
  void resume(Fiber* f);
  void settle(Fiber* f);
  void close(BlockRun* br);
  std::string deadlock(const BlockRun* br) const;
};

SGN_SIM_TLS Worker* tl_worker = nullptr;

uint64_t fiber_key(const Fiber* f) { return f->block->index << 10 | f->tid; }

Fiber& this_fiber() {
  if (tl_worker == nullptr || tl_worker->current == nullptr)
    throw std::logic_error("CUDA simulation: a device primitive called outside a simulated kernel");
  return *tl_worker->current;
}

std::string thread_name(const Fiber& f) {
  return "thread " + std::to_string(f.tid) + " of block " + block_name(f.block);
}

// The switch from a fiber back to its host thread's scheduler.
void yield() {
  Worker* w = tl_worker;
  Fiber* f = w->current;
#ifdef SGN_SIM_ASAN
  __sanitizer_start_switch_fiber(f->state == Fiber::kDone ? nullptr : &f->fake_stack, w->sched_bottom, w->sched_size);
#endif
  sgn_sim_switch(&f->sp, w->sched_sp);
#ifdef SGN_SIM_ASAN
  __sanitizer_finish_switch_fiber(f->fake_stack, &w->sched_bottom, &w->sched_size);
#endif
}

extern "C" void sgn_sim_fiber_main(void* arg) {
  Fiber* f = static_cast<Fiber*>(arg);
  Worker* w = tl_worker;
#ifdef SGN_SIM_ASAN
  __sanitizer_finish_switch_fiber(nullptr, &w->sched_bottom, &w->sched_size);
#endif
  try {
    (*w->body)();
  } catch (const Fault& e) {
    w->record(e.message);
  } catch (const std::exception& e) {
    w->record("unspecified launch failure: " + std::string(e.what()));
  } catch (...) {
    w->record("unspecified launch failure");
  }
  f->state = Fiber::kDone;
  yield();
  __builtin_trap();  // a finished fiber is never resumed
}

void* initial_stack(const Stack& s, Fiber* f) {
  const uintptr_t top = (uintptr_t)(s.lo + kStackBytes) & ~uintptr_t(15);
  uint64_t* sp = reinterpret_cast<uint64_t*>(top - 72);  // after the 7 pops, rsp % 16 == 0 at the call in fiber_start
  sp[0] = sp[1] = sp[2] = 0;                                      // r15 r14 r13
  sp[3] = (uint64_t)f;                                            // r12: the argument
  sp[4] = (uint64_t)(void (*)(void*))&sgn_sim_fiber_main;         // rbx: the function
  sp[5] = 0;                                                      // rbp: the end of the frame chain
  sp[6] = (uint64_t)(void (*)())&sgn_sim_fiber_start;             // the return address
  return sp;
}

BlockRun* Worker::open_block(uint64_t b) {
  auto it = open.find(b);
  if (it != open.end()) return it->second.get();
  auto br = std::make_unique<BlockRun>();
  br->index = b;
  br->idx = uint3{(unsigned int)(b % grid.x), (unsigned int)(b / grid.x % grid.y),
                  (unsigned int)(b / ((uint64_t)grid.x * grid.y))};
  br->n = threads;
  br->thread_order.resize(threads);
  for (uint32_t t = 0; t < threads; ++t) br->thread_order[t] = t;
  if (cfg.order == Order::kShuffled) std::shuffle(br->thread_order.begin(), br->thread_order.end(), rng);
  if (cfg.order == Order::kReversed) std::reverse(br->thread_order.begin(), br->thread_order.end());
  br->fibers.assign(threads, nullptr);
  br->warps.resize((threads + 31) / 32);
  br->warp_epochs.assign(br->warps.size(), 0);
  for (uint32_t wi = 0; wi < br->warps.size(); ++wi) {
    const uint32_t lanes = std::min<uint32_t>(32, threads - 32 * wi);
    br->warps[wi].existing = lanes == 32 ? 0xffffffffu : (1u << lanes) - 1;
  }
  BlockRun* raw = br.get();
  open.emplace(b, std::move(br));
  return raw;
}

Fiber* Worker::start_thread(BlockRun* br) {
  std::unique_ptr<Fiber> f;
  if (spare.empty()) {
    f = std::make_unique<Fiber>();
  } else {
    f = std::move(spare.back());
    spare.pop_back();
    *f = Fiber();
  }
  f->stack = pool.get();
  f->block = br;
  f->tid = br->thread_order[br->started++];
  f->sp = initial_stack(f->stack, f.get());
  br->fibers[f->tid] = f.get();
  ++live;
  return f.release();
}

Fiber* Worker::start_in_open_block() {
  for (auto& kv : open)
    if (kv.second->started < threads) return start_thread(kv.second.get());
  return nullptr;
}

void Worker::resume(Fiber* f) {
  const BlockRun* b = f->block;
  blockIdx = b->idx;
  threadIdx = uint3{f->tid % block.x, f->tid / block.x % block.y, f->tid / (block.x * block.y)};
  blockDim = block;
  gridDim = grid;
  current = f;
  current_tid = (int)f->tid;
  f->state = Fiber::kRunning;
#ifdef SGN_SIM_ASAN
  void* fake = nullptr;
  __sanitizer_start_switch_fiber(&fake, f->stack.lo, kStackBytes);
#endif
  sgn_sim_switch(&sched_sp, f->sp);
#ifdef SGN_SIM_ASAN
  __sanitizer_finish_switch_fiber(fake, nullptr, nullptr);
#endif
  current = nullptr;
  current_tid = -1;
}

std::string Worker::deadlock(const BlockRun* br) const {
  std::map<std::string, int> waits;
  for (const Fiber* f : br->fibers)
    if (f && f->state == Fiber::kBlocked) ++waits[std::string(f->wait_what) + " at " + site(f->wait_file, f->wait_line)];
  std::string s = "block " + block_name(br) + " cannot go on: ";
  bool first = true;
  for (const auto& kv : waits) {
    s += (first ? "" : ", ") + std::to_string(kv.second) + " threads wait at " + kv.first;
    first = false;
  }
  if (br->first_exited != UINT32_MAX)
    s += ", " + std::to_string(br->done) + " exited (thread " + std::to_string(br->first_exited) + " first)";
  return s + " (a barrier or warp-synchronous call not every thread gets to)";
}

void Worker::settle(Fiber* f) {
  BlockRun* br = f->block;
  if (f->state == Fiber::kDone) {
    ++br->done;
    --live;
    br->fibers[f->tid] = nullptr;
    pool.put(f->stack);
    spare.emplace_back(f);
    if (!failure.empty()) return;
    WarpState& ws = br->warps[f->tid / 32];
    const unsigned int bit = 1u << (f->tid % 32);
    ws.exited |= bit;
    for (const auto& p : ws.pending)
      if (p.mask & bit) {
        const WarpCall* any = nullptr;
        for (const WarpCall* c : p.lanes) any = any ? any : c;
        record("thread " + std::to_string(f->tid) + " of block " + block_name(br) + " exited, but lanes of its warp wait for it at " +
               any->what + " (" + site(any->file, any->line) + ", mask " + hex(p.mask) + ")");
        return;
      }
    if (br->waiting > 0) {
      record("thread " + std::to_string(f->tid) + " of block " + block_name(br) + " exited without reaching the " +
             br->bar_what + " at " + site(br->bar_file, br->bar_line) + " that " + std::to_string(br->waiting) +
             " threads of the block wait at: a barrier every thread of the block must reach");
      return;
    }
    if (br->first_exited == UINT32_MAX) br->first_exited = f->tid;
    if (br->done == br->n) {
      close(br);
      return;
    }
  }
  if (failure.empty() && br->started == br->n && br->blocked == br->started - br->done && br->blocked > 0)
    record(deadlock(br));
}

void Worker::close(BlockRun* br) {
  if (br->seq_seen < threads) tomb[br->index] = threads - br->seq_seen;
  open.erase(br->index);
}

void Worker::run() {
  tl_worker = this;
  while (failure.empty()) {
    Fiber* f = nullptr;
    uint64_t b;
    // Past kMaxLive live fibers, released threads run first and then the open blocks' unstarted
    // ones, so that blocks finish before others open (each open block holds its threads' stacks).
    const bool pressed = live >= kMaxLive;
    if (!ready.empty() && (pressed || cfg.order != Order::kShuffled || (rng() & 1))) {
      f = ready.pop(rng);
    } else if (pressed && (f = start_in_open_block()) != nullptr) {
    } else if (seq.next(b)) {
      auto t = tomb.find(b);
      if (t != tomb.end()) {
        if (--t->second == 0) tomb.erase(t);
        continue;
      }
      BlockRun* br = open_block(b);
      ++br->seq_seen;
      if (br->started == threads) continue;  // started ahead of its turn (kMaxLive)
      f = start_thread(br);
    } else if (!ready.empty()) {
      f = ready.pop(rng);
    } else {
      break;
    }
    resume(f);
    settle(f);
  }
  if (failure.empty() && !open.empty()) record(deadlock(open.begin()->second.get()));
  // A failed launch leaves fibers mid-kernel: their stacks go back unwound.
  for (auto& kv : open)
    for (Fiber* f : kv.second->fibers)
      if (f) {
        f->stack.dirty = true;
        pool.put(f->stack);
        delete f;
      }
  open.clear();
  tl_worker = nullptr;
}

void release(Worker* w, Fiber* f) {
  if (f->state == Fiber::kBlocked) --f->block->blocked;
  f->state = Fiber::kReady;
  w->ready.push(f);
}

void block_until_released(Fiber& f, const char* what, const char* file, int line) {
  f.state = Fiber::kBlocked;
  ++f.block->blocked;
  f.wait_what = what, f.wait_file = file, f.wait_line = line;
}

bool ordered(const BlockRun* b, int16_t u, uint32_t u_block, uint32_t u_warp, int tid) {
  return b->epoch > u_block || (u / 32 == tid / 32 && b->warp_epochs[tid / 32] > u_warp);
}

}  // namespace

[[noreturn]] void fail(const std::string& why) { throw Fault{why}; }

unsigned int linear_thread() { return this_fiber().tid; }

int block_barrier(const char* what, int predicate, const char* file, int line) {
  Worker* w = tl_worker;
  Fiber& f = this_fiber();
  BlockRun* b = f.block;
  if (b->done > 0)
    fail(std::string(what) + " at " + site(file, line) + " reached by " + thread_name(f) + ", but thread " +
         std::to_string(b->first_exited) + " of the block has exited: a barrier every thread of the block must reach");
  if (b->waiting == 0) {
    b->bar_what = what, b->bar_file = file, b->bar_line = line;
    b->pred_count = 0;
  } else if (b->bar_line != line || std::strcmp(b->bar_file, file) != 0 || std::strcmp(b->bar_what, what) != 0) {
    fail("threads of block " + block_name(b) + " wait at two different barriers: " + std::to_string(b->waiting) + " at " +
         b->bar_what + " (" + site(b->bar_file, b->bar_line) + "), thread " + std::to_string(f.tid) + " at " + what +
         " (" + site(file, line) + ")");
  }
  b->pred_count += predicate != 0;
  if (++b->waiting == b->n) {
    b->last_count = b->pred_count;
    b->waiting = 0;
    ++b->epoch;
    for (Fiber* o : b->fibers)
      if (o && o != &f) release(w, o);
    release(w, &f);
  } else {
    block_until_released(f, what, file, line);
  }
  yield();
  return b->last_count;
}

void warp_call(WarpCall& c) {
  Worker* w = tl_worker;
  Fiber& f = this_fiber();
  BlockRun* b = f.block;
  const unsigned int lane = f.tid % 32, wi = f.tid / 32, bit = 1u << lane;
  WarpState& ws = b->warps[wi];
  auto who = [&] { return std::string(c.what) + " (" + site(c.file, c.line) + ") of " + thread_name(f); };
  if (!(c.mask & bit)) fail(who() + ": its own lane " + std::to_string(lane) + " is not in the mask " + hex(c.mask));
  if (c.mask & ~ws.existing)
    fail(who() + ": the mask " + hex(c.mask) + " names lanes past the block's last thread (warp " + std::to_string(wi) +
         " has lanes " + hex(ws.existing) + ")");
  if (c.mask & ws.exited)
    fail(who() + ": the mask " + hex(c.mask) + " names lanes that have exited (" + hex(c.mask & ws.exited) + ")");
  PendingCall* p = nullptr;
  for (auto& q : ws.pending) {
    if (q.mask == c.mask) {
      p = &q;
      break;
    }
    if (q.mask & c.mask)
      fail(who() + ": its mask " + hex(c.mask) + " overlaps the mask " + hex(q.mask) + " of lanes waiting in the same warp");
  }
  if (p == nullptr) {
    ws.pending.emplace_back();
    p = &ws.pending.back();
    p->mask = c.mask;
  } else {
    const WarpCall* first = nullptr;
    for (const WarpCall* l : p->lanes) first = first ? first : l;
    if (first->complete != c.complete || std::strcmp(first->what, c.what) != 0 || first->key != c.key ||
        first->key2 != c.key2)
      fail("lanes of warp " + std::to_string(wi) + " of block " + block_name(b) +
           " meet at different warp-synchronous calls (or with different arguments): " + first->what + " (" +
           site(first->file, first->line) + ") and " + who());
  }
  p->lanes[lane] = &c;
  p->arrived |= bit;
  if (p->arrived == p->mask) {
    const PendingCall done = *p;
    ws.pending.erase(ws.pending.begin() + (p - ws.pending.data()));
    if (c.complete) c.complete(const_cast<WarpCall**>(done.lanes), done.mask);
    if (c.complete == nullptr && done.mask == ws.existing) ++b->warp_epochs[wi];  // __syncwarp of the whole warp
    for (unsigned int l = 0; l < 32; ++l)
      if ((done.mask >> l & 1) && l != lane) release(w, b->fibers[wi * 32 + l]);
    release(w, &f);
  } else {
    block_until_released(f, c.what, c.file, c.line);
  }
  yield();
}

void shuffle_complete(WarpCall** lanes, unsigned int mask) {
  for (unsigned int l = 0; l < 32; ++l) {
    if (!(mask >> l & 1)) continue;
    WarpCall& c = *lanes[l];
    const int kind = (int)(c.key2 / 64), size = (int)(c.key2 % 64);
    const int width = c.width;
    if (width <= 0 || width > 32 || (width & (width - 1)) != 0)
      fail(std::string(c.what) + " (" + site(c.file, c.line) + "): width " + std::to_string(width) +
           " is not a power of two up to 32");
    const int base = (int)l & ~(width - 1), pos = (int)l & (width - 1);
    int src = (int)l;
    switch (kind) {
      case 0: src = base + (c.arg & (width - 1)); break;                // __shfl_sync: a lane of the group
      case 1: src = pos >= c.arg ? (int)l - c.arg : (int)l; break;       // up: none below the group
      case 2: src = pos + c.arg < width ? (int)l + c.arg : (int)l; break;  // down: none past the group
      default: {                                                         // xor: within the group
        const int x = (int)l ^ c.arg;
        src = (x & ~(width - 1)) == base ? x : (int)l;
      }
    }
    if (!(mask >> src & 1))
      fail(std::string(c.what) + " (" + site(c.file, c.line) + "): lane " + std::to_string(l) + " reads lane " +
           std::to_string(src) + ", which is not in the mask " + hex(mask));
    std::memcpy(c.result, lanes[src]->value, (size_t)size);
  }
}

namespace {
void vote_complete(WarpCall** lanes, unsigned int mask) {
  unsigned int ballot = 0;
  for (unsigned int l = 0; l < 32; ++l)
    if ((mask >> l & 1) && lanes[l]->arg) ballot |= 1u << l;
  for (unsigned int l = 0; l < 32; ++l)
    if (mask >> l & 1) {
      const unsigned int any = ballot != 0, all = ballot == mask;
      const unsigned int out = lanes[l]->key2 == 0 ? ballot : lanes[l]->key2 == 1 ? any : all;
      std::memcpy(lanes[l]->result, &out, sizeof out);
    }
}

unsigned int vote(const char* what, long long kind, unsigned int mask, int predicate, const char* file, int line) {
  WarpCall c;
  c.what = what, c.mask = mask, c.complete = &vote_complete, c.key2 = kind, c.arg = predicate != 0;
  c.file = file, c.line = line;
  warp_call(c);
  unsigned int out;
  std::memcpy(&out, c.result, sizeof out);
  return out;
}
}  // namespace

// ---------------------------------------------------------------- shared memory

SharedAlloc* static_shared(const void* key, long long bytes, const char* name) {
  BlockRun* b = this_fiber().block;
  for (auto& o : b->shared)
    if (o->a.key == key) return &o->a;
  if (b->shared_bytes + bytes + (long long)tl_worker->shared_bytes > kSharedLimit)
    fail("shared memory of block " + block_name(b) + ": " + std::to_string(b->shared_bytes + bytes) + " static + " +
         std::to_string(tl_worker->shared_bytes) + " dynamic bytes, over CUDA's 48 KiB (at " + name + ")");
  b->shared.push_back(std::make_unique<OwnedAlloc>(b, &b->epoch, b->warp_epochs.data(), key, name, bytes));
  b->shared_bytes += bytes;
  return &b->shared.back()->a;
}

SharedAlloc* dynamic_shared(const char* name) {
  BlockRun* b = this_fiber().block;
  if (!b->dynamic)
    b->dynamic = std::make_unique<OwnedAlloc>(b, &b->epoch, b->warp_epochs.data(), nullptr, name,
                                              (long long)tl_worker->shared_bytes);
  return &b->dynamic->a;
}

unsigned char* shared_access_slow(SharedAlloc* a, long long byte, int size, bool write, int tid) {
  const BlockRun* b = static_cast<const BlockRun*>(a->block);
  const std::string who = "thread " + std::to_string(tid) + " of block " + block_name(b);
  const std::string element = std::string(a->name) + "[" + std::to_string(byte / size) + "]";
  if (byte < 0 || byte + size > a->bytes)
    fail("shared memory out of bounds: " + who + (write ? " writes " : " reads ") + a->name + " at byte " +
         std::to_string(byte) + " (" + std::to_string(size) + " bytes) of " + std::to_string(a->bytes));
  if ((reinterpret_cast<uintptr_t>(a->data) + (uintptr_t)byte) % (uintptr_t)std::min(size, 16) != 0)
    fail("misaligned shared memory access: " + who + " at byte " + std::to_string(byte) + " of " + a->name);
  const int warp = tid / 32;
  const uint32_t wep = b->warp_epochs[warp];
  const char* hint = " with no barrier between (a missing __syncthreads()?)";
  for (long long g = byte / 2; g <= (byte + size - 1) / 2; ++g) {
    const Granule& s = a->shadow[g];
    if (write) {
      if (s.writer >= 0 && s.writer != tid && !ordered(b, s.writer, s.w_block, s.w_warp, tid))
        fail("shared-memory race: " + who + " writes " + element + ", which thread " + std::to_string(s.writer) +
             " wrote" + hint);
      const bool read_by_other = !(s.reader == -1 || s.reader == tid || b->epoch > s.r_block ||
                                   (s.reader_warp == warp && wep > s.r_warp));
      if (read_by_other)
        fail("shared-memory race: " + who + " writes " + element + ", which " +
             (s.reader == kMany ? std::string("other threads") : "thread " + std::to_string(s.reader)) + " read" + hint);
    } else {
      if (s.writer < 0)
        fail("read of uninitialized shared memory: " + who + " reads " + element + ", which no thread of the block wrote");
      if (s.writer != tid && !ordered(b, s.writer, s.w_block, s.w_warp, tid))
        fail("shared-memory race: " + who + " reads " + element + ", which thread " + std::to_string(s.writer) +
             " wrote" + hint);
    }
  }
  fail("internal: shared_access_slow found nothing wrong");
}

// ---------------------------------------------------------------- the launch

std::string execute(const Config& cfg, uint64_t launch_no, dim3 g, dim3 block, size_t shared_bytes,
                    const std::function<void()>& body) {
  const uint32_t threads = block.x * block.y * block.z;
  const uint64_t n_blocks = (uint64_t)g.x * g.y * g.z;
  const uint64_t total = n_blocks * threads;
  std::mt19937_64 rng(splitmix(cfg.seed ^ splitmix(launch_no)));
  // The start order: for a grid of up to 2^24 threads, the whole grid shuffled as one list (the
  // threads of different blocks interleave); beyond, blocks shuffled, each block's threads in turn.
  constexpr uint64_t kWholeShuffle = uint64_t(1) << 24;
  std::vector<uint32_t> entries;
  std::vector<uint64_t> blocks;
  if (cfg.order == Order::kShuffled) {
    if (total <= kWholeShuffle) {
      entries.resize(total);
      for (uint64_t i = 0; i < total; ++i) entries[i] = (uint32_t)(i / threads);
      std::shuffle(entries.begin(), entries.end(), rng);
    } else {
      blocks.resize(n_blocks);
      for (uint64_t i = 0; i < n_blocks; ++i) blocks[i] = i;
      std::shuffle(blocks.begin(), blocks.end(), rng);
    }
  }
  const int n_workers = std::max(cfg.host_threads, 1);
  std::vector<std::unique_ptr<Worker>> workers;
  for (int w = 0; w < n_workers; ++w) {
    Sequence seq(entries.empty() ? nullptr : &entries, blocks.empty() ? nullptr : &blocks,
                 cfg.order == Order::kReversed, n_blocks, threads, w, n_workers);
    workers.push_back(std::make_unique<Worker>(cfg, g, block, shared_bytes, &body, seq, rng()));
  }
  if (n_workers == 1) {
    workers[0]->run();
  } else {
    std::vector<std::thread> pool;
    for (auto& w : workers) pool.emplace_back([&w] { w->run(); });
    for (auto& t : pool) t.join();
  }
  for (auto& w : workers)
    if (!w->failure.empty()) return w->failure;
  return "";
}

}  // namespace sgn_sim

TORCH_LIBRARY_FRAGMENT(sgn_sim_rt, m) {
  m.def("peak_fiber_stacks() -> int", [] { return sgn_sim::StackPool::take_peak(); });
}

void __syncwarp(unsigned int mask, const char* file, int line) {
  sgn_sim::WarpCall c;
  c.what = "__syncwarp()", c.mask = mask, c.file = file, c.line = line;
  sgn_sim::warp_call(c);
}

unsigned int __ballot_sync(unsigned int mask, int predicate, const char* file, int line) {
  return sgn_sim::vote("__ballot_sync", 0, mask, predicate, file, line);
}
int __any_sync(unsigned int mask, int predicate, const char* file, int line) {
  return (int)sgn_sim::vote("__any_sync", 1, mask, predicate, file, line);
}
int __all_sync(unsigned int mask, int predicate, const char* file, int line) {
  return (int)sgn_sim::vote("__all_sync", 2, mask, predicate, file, line);
}
