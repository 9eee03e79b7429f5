#!/usr/bin/env bash
# The CUDA build check, for machines without a GPU (CI): builds sgn._C with its CUDA kernels
# against the CUDA build of torch, in its own venv (.venv-cuda) and a copy of the tree
# (build/cuda-tree), so the CPU build is left alone. Fails when a .cu file does not compile,
# when the module does not load, or when any op lacks a CUDA kernel; then a smoke test of that
# build's CPU ops (the op schemas and fake kernels, convs, maps and scatters against their oracles)
# and the CUDA tests (which skip without a GPU, but must import and collect against it).
#   SGN_CUDA_TORCH        the torch to build against (default torch==2.14.1, a CUDA 13.0 build)
#   CUDA_HOME             the CUDA toolkit (default: where `nvcc` says it lives)
#   TORCH_CUDA_ARCH_LIST  default here 8.0;9.0: the tensor-core kernels of the implicit GEMM
#                         (WMMA for float16 / bfloat16 / tf32) compiled for Ampere and Hopper (a
#                         user's build defaults to 8.0;8.6;9.0); 9.0 alone took 238-249 s on CI's 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv-cuda
TREE=$ROOT/build/cuda-tree
PY=${PYTHON:-python3}
command -v nvcc >/dev/null || { echo "cuda_build: nvcc is not on PATH" >&2; exit 1; }
# the nvcc on PATH may be a wrapper script, so torch's guess from PATH is wrong: ask nvcc
if [ -z "${CUDA_HOME:-}" ]; then
  top=$(nvcc -dryrun -c -x cu /dev/null 2>&1 | sed -n 's/^#\$ TOP=//p' | head -1)
  CUDA_HOME=$(cd "$top" && pwd)
fi
export CUDA_HOME
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-8.0;9.0}
echo "cuda_build: CUDA_HOME=$CUDA_HOME ($(nvcc --version | tail -1)), archs $TORCH_CUDA_ARCH_LIST"

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip setuptools wheel 2>&1 | grep -v "WARNING: Location" || true
mkdir -p build
grep -v '^torch==' requirements.txt > build/requirements-cuda.txt
"$VENV/bin/python" -m pip install -q "${SGN_CUDA_TORCH:-torch==2.14.1}" -r build/requirements-cuda.txt 2>&1 \
  | grep -v "WARNING: Location" || true
"$VENV/bin/python" -c "import torch; assert torch.version.cuda, 'torch ' + torch.__version__ + ' is not a CUDA build'"
# the CUDA headers and libraries torch's headers need come with its wheels (nvidia/cu*/)
NV=$("$VENV/bin/python" -c "import glob, os, torch; print(sorted(glob.glob(os.path.join(os.path.dirname(os.path.dirname(torch.__file__)), 'nvidia', 'cu[0-9]*')))[-1])")
export CPATH="$NV/include${CPATH:+:$CPATH}" LIBRARY_PATH="$NV/lib${LIBRARY_PATH:+:$LIBRARY_PATH}"

rm -rf "$TREE" && mkdir -p "$TREE"
tar --exclude=./.venv --exclude=./.venv-cuda --exclude=./build --exclude=./.git --exclude='*.so' \
    --exclude=__pycache__ --exclude='*.egg-info' -cf - . | tar -xf - -C "$TREE"
cd "$TREE"
start=$(date +%s)
MAX_JOBS=${MAX_JOBS:-2} "$VENV/bin/python" -m pip install --no-build-isolation -e . > build-cuda.log 2>&1 || {
  grep -E "error|Error" build-cuda.log | head -40 >&2; echo "cuda_build: the CUDA build failed (log: $TREE/build-cuda.log)" >&2; exit 1; }
echo "cuda_build: built in $(( $(date +%s) - start )) s"
"$VENV/bin/python" - <<'PYEOF'
import torch

import sgn.sparse as sp
from sgn.sparse import ops

info = sp.backend_info()
assert info["extension"], f"sgn._C did not load: {info}"
assert info["extension_cuda"], f"sgn._C was built without its CUDA kernels: {info}"
missing = ops.missing_kernels("cuda")
assert not missing, f"ops without a CUDA kernel: {missing}"
print(f"cuda_build: sgn._C loads with CUDA kernels for all {len(ops.OPS)} ops (torch {torch.__version__})")
PYEOF
# what this build changes is the extension (torch 2.14.1, C++20, the .cu files beside the .cpp):
# a smoke test of its CPU ops (every op's schema and fake kernel; convs, maps, scatters against
# their oracles) and the CUDA tests, which skip without a GPU; the whole op suite ran against the
# CPU build of the same sources already, and the CUDA kernels in the simulation (SGN_CUDA_SIM=0)
start=$(date +%s)
SGN_CUDA_SIM=0 "$VENV/bin/python" -m pytest -q tests/sparse/test_op_schemas.py tests/sparse/test_conv.py \
  tests/sparse/test_hash_and_maps.py tests/sparse/test_scatter.py tests/sparse/test_cuda.py \
  tests/models/test_cuda.py tests/engine/test_cuda.py -k "not torch"
echo "cuda_build: tests in $(( $(date +%s) - start )) s"
