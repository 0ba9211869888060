"""benchmarks/gpu_check.sh end to end at its tiny size, interpreted on CPU: it runs the parity
tests and the benchmark and writes a report with a filled-in table."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[2] / "benchmarks" / "gpu_check.sh"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_gpu_check_tiny(tmp_path):
    report = tmp_path / "report.md"
    env = os.environ | {"GPU_CHECK_TINY": "1", "TRITON_INTERPRET": "1", "PYTHON": sys.executable}
    env.pop("WHEELS", None)
    command = ["bash", str(SCRIPT), str(report)]
    run = subprocess.run(command, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    text = report.read_text()
    assert "parity tests" in text and "2 passed" in text
    (row,) = [line for line in text.splitlines() if line.startswith("| 100 | 1x32 | 32 |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    triton_fwd, triton_both, _, tf32_fwd, tf32_both, _, torch_fwd, torch_both = cells[3:11]
    for cell in (triton_fwd, triton_both, tf32_fwd, tf32_both, torch_fwd, torch_both):
        assert float(cell) > 0
    (head,) = [line for line in text.splitlines() if line.startswith("| N | views |")]
    names = [c.strip() for c in head.strip("|").split("|")]
    assert cells[names.index("torch/triton")].endswith("x"), "torch/triton ratio"
