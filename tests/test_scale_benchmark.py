"""benchmarks/scale.py at a tiny size: `.sens` scans, the paper path under DVC, the tables."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("synth", "index-scans", "sample-frames", "extract-tokens",
          "train-ae", "encode-targets", "train-splat", "export-gaussians")  # fmt: skip


@pytest.mark.slow
def test_the_scale_benchmark_runs_the_paper_path_on_sens_scans(tmp_path: Path):
    env = {**os.environ, "DVC_NO_ANALYTICS": "1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}  # fmt: skip
    args = [sys.executable, str(ROOT / "benchmarks" / "scale.py"), "--scans", "3",
            "--frames", "104", "--workers", "1", "--status-files", "200",
            "--open-repeats", "2", "--work", str(tmp_path / "work"), "--keep"]  # fmt: skip
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    rows = [line.split("|")[1].strip() for line in out.splitlines() if line.startswith("| ")]
    assert [r for r in rows if r in STAGES] == list(STAGES), out
    assert "scans.json the same bytes" in out, out
    assert "| disk: outputs + DVC's cache |" in out and "| dvc status (DAG here" in out, out
    work = tmp_path / "work"
    assert sorted(p.name for p in (work / "data" / "targets").glob("*.zarr")) == [
        f"scene000{i}_00.zarr" for i in range(3)
    ]
    assert (work / "user" / "scans" / "scene0000_00" / "scene0000_00.sens").stat().st_size > 0
