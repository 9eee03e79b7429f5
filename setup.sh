#!/usr/bin/env bash
# Fresh-machine setup: a venv in .venv with the CPU build of torch, the dependencies, and the
# sgn package with its C++ extension built against that torch. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip setuptools wheel 2>&1 | grep -v "WARNING: Location" || true
# torch first, pinned: the extension must be built against the torch that runs it
.venv/bin/python -m pip install -q -r requirements.txt 2>&1 | grep -v "WARNING: Location" || true
.venv/bin/python -c "import torch, numpy, yaml, tqdm, cv2" # fail here if an install step failed
MAX_JOBS=${MAX_JOBS:-2} .venv/bin/python -m pip install -q --no-build-isolation -e . 2>&1 | grep -v "WARNING: Location" || true
.venv/bin/python -c "import sgn.sparse as sp; info = sp.backend_info(); assert info['extension'], info; print('sgn ready:', info)"
