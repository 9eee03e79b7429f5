#!/usr/bin/env bash
# The GPU check, one script for a machine with one NVIDIA GPU (an H100 with PyTorch + CUDA and
# nvcc in the system Python, no network, no venv of ours), in about 9 minutes:
#   1. build sgn._C in place against that torch (CUDA kernels for the visible GPU's arch)
#   2. the CUDA tests (every test with "cuda" in its name or parameters)
#   3. the sparse benchmark on CUDA: ours vs our torch backend on the same GPU vs dense cuDNN
#   4. training steps (time, peak memory) of SGN-S / SGN-L / SGN-T at batch 1 and 4
#   5. inference latency of SGN-S / SGN-L / SGN-T at batch 1, float32 and bf16 autocast
#   6. deploy on CUDA: sgn_tiny eager / torch.compile / AOTInductor package (export on the GPU;
#      outputs checked against eager, latency side by side)
#   7. every CUDA conv path (implicit GEMM, fused, im2col + cuBLAS) on the layer shapes of the GPU
#      model (SGN-L / SGN-S, SECOND-, CenterPoint-, U-Net-style backbones, spconv's benchmark net;
#      fp32, tf32, bf16, fp16), measured against benchmarks/results/gpu_model.json's predictions,
#      and the SGN-L training step with each path forced under fp32, bf16 and fp16 autocast
# JSON, logs and a summary table go to $OUT (default benchmarks/results/device). Exits non-zero
# when the build or a test fails (the benchmarks still run, so one call gives every number).
#   bash benchmarks/device_check.sh            PYTHON=python3 MAX_JOBS=16 by default
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/device}
mkdir -p "$OUT"
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export CUBLAS_WORKSPACE_CONFIG=${CUBLAS_WORKSPACE_CONFIG:-:4096:8}  # deterministic cuBLAS for the tests
export SGN_CUDA_SIM=0  # a real GPU: the CUDA simulation's cases (CI runs them) stay out of "-k cuda"
MODELS="sgn_s_semantickitti sgn_l_semantickitti sgn_t_semantickitti"
status=0
t0=$(date +%s)
step() { echo; echo "== $1 (+$(( $(date +%s) - t0 )) s)"; }

step "machine"
nvidia-smi -L || true
"$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.get_device_name(0))" \
  || { echo "device_check: torch sees no GPU" >&2; exit 1; }

step "build (in place)"
rm -rf build/temp.* sgn/_C*.so
if ! MAX_JOBS=${MAX_JOBS:-16} timeout 300 "$PY" setup.py build_ext --inplace > "$OUT/build.log" 2>&1; then
  grep -E "error|Error" "$OUT/build.log" | head -40; echo "device_check: build failed" >&2; exit 1
fi
"$PY" - <<'PYEOF' || exit 1
import sgn.sparse as sp
from sgn.sparse import ops
info = sp.backend_info()
assert info["extension_cuda"] and info["torch_cuda_available"], info
assert not ops.missing_kernels("cuda"), ops.missing_kernels("cuda")
print("sgn._C with CUDA kernels for every op:", info)
PYEOF

step "CUDA tests"
timeout 240 "$PY" -m pytest -q -rs -k cuda tests/sparse tests/models/test_cuda.py tests/models/test_autocast.py \
  tests/engine/test_cuda.py 2>&1 | tee "$OUT/cuda_tests.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { status=1; echo "device_check: CUDA tests FAILED"; }

step "sparse benchmark (CUDA)"
timeout 150 "$PY" benchmarks/bench_sparse_conv.py --device cuda --repeats 9 --out "$OUT/sparse_conv_cuda.json" \
  2>&1 | tee "$OUT/sparse_conv_cuda.txt" | grep -v "^running"

step "training steps (CUDA, fp32, batch 1 and 4)"
timeout 200 "$PY" benchmarks/bench_train.py --device cuda --batch 1 4 --models $MODELS --json "$OUT/train_cuda.json"

step "inference latency (CUDA, batch 1, fp32 and bf16)"
for amp in fp32 bf16; do
  timeout 120 "$PY" benchmarks/bench_model.py --device cuda --amp $amp --no-dense --repeats 10 --warmup 3 \
    --models $MODELS --json "$OUT/model_cuda_$amp.json"
done

step "deploy (CUDA): eager / torch.compile / AOTInductor package"
timeout 150 "$PY" benchmarks/bench_deploy.py --device cuda --config sgn_tiny --repeats 10 \
  --json "$OUT/deploy_cuda_sgn_tiny.json" 2>&1 | tail -12
[ "${PIPESTATUS[0]}" -eq 0 ] || { status=1; echo "device_check: deploy (sgn_tiny) FAILED"; }

step "CUDA conv paths on the model's layers; the SGN-L step per path (fp32, bf16, fp16)"
timeout 360 "$PY" benchmarks/bench_conv_paths.py --repeats 3 --out "$OUT/conv_paths.json" 2>&1 | tee "$OUT/conv_paths.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || { status=1; echo "device_check: conv paths FAILED (or the implicit GEMM differs)"; }

step "summary"
"$PY" benchmarks/device_summary.py "$OUT" | tee "$OUT/summary.txt"
echo "device_check: done in $(( $(date +%s) - t0 )) s, status $status"
exit $status
