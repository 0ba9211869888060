"""benchmarks/gpu_paper_0p5b.py's code path on a CPU (`--small`): every DAG stage timed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("synth", "index-scans", "sample-frames", "extract-tokens", "train-ae",
          "encode-targets", "train-splat", "export-gaussians", "select-tokens", "finetune",
          "answer", "evaluate")  # fmt: skip


@pytest.mark.slow
def test_the_gpu_script_times_every_stage_in_small_mode(tmp_path: Path):
    report = tmp_path / "report.md"
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    args = [sys.executable, str(ROOT / "benchmarks" / "gpu_paper_0p5b.py"), "--small",
            "--scenes", "2", "--ae-epochs", "1", "--splat-steps", "2",
            "--work", str(tmp_path / "work"), "--report", str(report)]  # fmt: skip
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    rows = [line.split("|")[1].strip() for line in report.read_text().splitlines()[6:]]
    assert rows[1:-1] == list(STAGES) and rows[-1] == "**total**"
    assert "| 2 files in data/selected |" in report.read_text()
    assert (tmp_path / "work" / "reports" / "metrics" / "scanqa.json").is_file()
