// What the simulation's two runtime files share (runtime.cpp: atomics, launches, the Python
// controls; block.cpp: how a launch's threads run, barriers, warps, shared memory).
#pragma once

#include <cstdint>
#include <functional>
#include <string>

namespace sgn_sim {

enum class Order { kShuffled, kInOrder, kReversed };

struct Config {
  Order order = Order::kShuffled;
  uint64_t seed = 0;
  int64_t grid_cap = 0;  // > 0: at most this many blocks along x (grid-stride loops wrap)
  int host_threads = 1;
};

// A failure inside a simulated thread (a device-side assert, a race, a barrier not every thread
// reaches): it ends the launch, and the launch's error is this message.
struct Fault {
  std::string message;
};

uint64_t splitmix(uint64_t x);

// Runs every (block, thread) of the launch as fibers, blocks one host thread each (or the grid's
// blocks shared by cfg.host_threads host threads); returns the launch's failure, "" if none.
std::string execute(const Config& cfg, uint64_t launch_no, dim3 grid, dim3 block, size_t shared_bytes,
                    const std::function<void()>& body);

}  // namespace sgn_sim
