#!/usr/bin/env bash
# splatcore's GPU check, one script for when a GPU is lent (under 8 minutes on one H100):
#   1. the triton-vs-torch parity tests and the tf32 error-model tests on CUDA tensors,
#   2. benchmarks/rasterize.py at the goal's size (100k Gaussians, 256x256, 3 and 3+256
#      channels; triton ieee and tf32, torch, and gsplat 1.5.3 when it can be imported),
#      with forward+backward peak memory,
# and writes one Markdown report (the parity results and the benchmark table) to $1.
#
#   benchmarks/gpu_check.sh [REPORT.md]                    # on the GPU machine
#   GPU_CHECK_TINY=1 TRITON_INTERPRET=1 benchmarks/gpu_check.sh report.md   # CPU smoke run
#
# The GPU machine has no network. It needs python with torch==2.14.1 (CUDA), triton==3.8.0,
# numpy, pytest and pytest-timeout; set PYTHON to it. To add gsplat, bring its wheels in a
# folder and set WHEELS to it: gsplat-1.5.3-py3-none-any.whl and its dependencies (ninja,
# jaxtyping, rich), e.g. `pip download gsplat==1.5.3 -d WHEELS` for the device's Python.
# gsplat's wheel is source: it compiles its CUDA code at first import, which needs nvcc and the
# CUDA headers (CUDA_HOME, or the nvidia-cuda-nvcc wheel) and ninja. That build gets
# GSPLAT_BUILD_S seconds (default 240); if it fails or runs out, the benchmark runs without
# gsplat and the report says why.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
PYTHON=${PYTHON:-python}
REPORT=${1:-gpu_check.md}
LOG=$(mktemp -d)
trap 'rm -rf "$LOG"' EXIT

if [[ -n "${GPU_CHECK_TINY:-}" ]]; then  # a few seconds per case, interpreted on CPU
    TESTS=("tests/test_splatcore/test_triton_backend.py::test_matches_torch_single_input[colors]"
           "tests/test_splatcore/test_precision.py::test_triton_tf32_within_error_model[0]")
    BENCH=(--n 100 --layouts 1x32 --features 29 --repeats 1 --quick)
else
    TESTS=(tests/test_splatcore/test_triton_backend.py tests/test_splatcore/test_precision.py)
    BENCH=(--n 100000 --layouts 1x256 --features 0 256 --repeats 10)
fi

echo "== parity tests"
status=0
"$PYTHON" -m pytest -q -p no:cacheprovider "${TESTS[@]}" 2>&1 | tee "$LOG/tests" || status=$?

backends=(triton triton-tf32 torch)
gsplat_note="gsplat: not installed"
if [[ -n "${WHEELS:-}" ]]; then
    echo "== installing gsplat from $WHEELS"
    "$PYTHON" -m pip install --no-index --find-links "$WHEELS" gsplat==1.5.3 >"$LOG/pip" 2>&1 ||
        gsplat_note="gsplat: pip install from $WHEELS failed ($(tail -n 1 "$LOG/pip"))"
fi
if "$PYTHON" -c "import gsplat" 2>/dev/null; then
    echo "== building gsplat's CUDA extension (first import)"
    if timeout "${GSPLAT_BUILD_S:-240}" "$PYTHON" -c "from gsplat.cuda._backend import _C; assert _C" \
        >"$LOG/gsplat" 2>&1; then
        backends+=(gsplat)
        gsplat_note="gsplat: $("$PYTHON" -c "import gsplat; print(gsplat.__version__)")"
    else
        gsplat_note="gsplat: CUDA extension not built ($(tail -n 1 "$LOG/gsplat"))"
    fi
fi

echo "== benchmark"
"$PYTHON" benchmarks/rasterize.py "${BENCH[@]}" --backends "${backends[@]}" --out "$LOG/table"

{
    echo "# splatcore GPU check ($(date -u +%Y-%m-%dT%H:%MZ))"
    echo
    echo "- $("$PYTHON" -c "import torch, triton; print(f'torch {torch.__version__}, triton {triton.__version__}')")"
    echo "- parity tests (${TESTS[*]}): $(grep -E "passed|failed|error" "$LOG/tests" | tail -n 1)"
    echo "- $gsplat_note"
    echo
    cat "$LOG/table"
} >"$REPORT"
echo "== wrote $REPORT"
exit "$status"
