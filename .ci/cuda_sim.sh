#!/usr/bin/env bash
# The CUDA simulation under AddressSanitizer + UBSan: every csrc/**/*_cuda.cu built as host C++
# against the shim (tests/cuda_sim), with the CPU kernels of the same build, instrumented; then
# the simulation's tests (every CUDA op against the CPU op in the launch modes, kernel coverage,
# the simulator itself: launches, and the block level's barriers, shared-memory race check, warp
# intrinsics and WMMA) and the sparse tests' simulated cases (`cpp-cuda-sim`) run on it. Any
# sanitizer report ends the run with a failure. (CI's CPU suite leaves the simulation to this
# phase: SGN_CUDA_SIM=0.) Needs the venv of ./setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
start=$(date +%s)
"$PY" -m tests.cuda_sim.build --sanitize > build/cuda-sim-sanitized.log 2>&1 || {
  tail -40 build/cuda-sim-sanitized.log >&2; echo "cuda_sim: the sanitized build failed" >&2; exit 1; }
echo "cuda_sim: sanitized build in $(( $(date +%s) - start )) s"
CXX=${CXX:-c++}
RUNTIME="$("$CXX" -print-file-name=libasan.so) $("$CXX" -print-file-name=libubsan.so)"
# leaks: CPython and torch keep allocations to exit by design; new/delete mismatches inside
# torch's own libraries are not ours (they are not instrumented)
export ASAN_OPTIONS=detect_leaks=0:alloc_dealloc_mismatch=0:abort_on_error=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
export SGN_CUDA_SIM_SANITIZE=1
LD_PRELOAD="$RUNTIME" "$PY" -m pytest -q -p no:cacheprovider tests/cuda_sim
LD_PRELOAD="$RUNTIME" "$PY" -m pytest -q -p no:cacheprovider tests/sparse -k "cuda-sim or cpu-sim"
echo "cuda_sim: done in $(( $(date +%s) - start )) s"
