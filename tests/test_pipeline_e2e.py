"""The tiny-scene pipeline CI reruns: `dvc repro` in a temporary git clone of the project."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "DVC_NO_ANALYTICS": "1",
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "GIT_AUTHOR_NAME": "ci",
        "GIT_AUTHOR_EMAIL": "ci@localhost",
        "GIT_COMMITTER_NAME": "ci",
        "GIT_COMMITTER_EMAIL": "ci@localhost",
    }
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)


def sh(args: list[str], cwd: Path) -> str:
    done = run(args, cwd)
    assert done.returncode == 0, f"{' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout + done.stderr


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's tracked and untracked-but-not-ignored files, committed in a fresh repo."""
    files = sh(["git", "ls-files", "-co", "--exclude-standard", "-z"], REPO).split("\0")
    dest = tmp_path_factory.mktemp("clone") / "splattalk"
    for name in filter(None, files):
        if (REPO / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, dest / name)
    sh(["git", "init", "-q"], dest)
    sh(["git", "add", "-A"], dest)
    sh(["git", "commit", "-q", "-m", "clone"], dest)
    return dest


def reproduce_once(clone: Path) -> None:
    """`dvc repro` unless an earlier test ran it (dvc.lock is tracked, so check an output)."""
    if not (clone / "data" / "answers").is_dir():
        sh(["dvc", "repro"], clone)


def stages_ran(dvc_output: str) -> set[str]:
    """The stage names of dvc's "Running stage 'name':" lines."""
    return {
        line.split("'")[1] for line in dvc_output.splitlines() if line.startswith("Running stage")
    }


@pytest.mark.slow
def test_dvc_repro_runs_the_dag_then_is_up_to_date(clone: Path):
    sh(["dvc", "repro"], clone)
    # Same code and params give the same outputs as the committed dvc.lock, and nothing
    # volatile (a timing, a path) lands in a tracked or cached file.
    assert sh(["git", "status", "--porcelain"], clone) == ""
    data = clone / "data"
    scenes = sorted(p.name for p in (data / "synth" / "scenes").iterdir() if p.is_dir())
    assert scenes
    for per_scene in ("views", "tokens", "targets"):
        assert sorted(v.stem for v in (data / per_scene).glob("*.zarr")) == scenes, per_scene
    for per_scene in ("gaussians", "selected"):
        assert sorted(v.stem for v in (data / per_scene).glob("*.parquet")) == scenes, per_scene
    for dataset in ("scanqa", "sqa3d", "msqa"):
        assert (data / "answers" / f"{dataset}.jsonl").stat().st_size > 0, dataset
    assert (clone / "dvc.lock").is_file()
    metrics = sh(["dvc", "metrics", "show"], clone)
    assert "heldout_cosine" in metrics and "abs_rel" in metrics, metrics
    for dataset in ("scanqa", "sqa3d", "msqa"):
        assert f"reports/metrics/{dataset}.json" in metrics, metrics
    assert "LLM-Match.Overall" in metrics and "CIDEr" in metrics, metrics
    tables = (clone / "reports" / "tables.md").read_text()
    assert "## Table 1: ScanQA and SQA3D" in tables and "## Table 2: MSR3D" in tables
    assert "**this run**: entropy, 2 blocks, zero-shot" in tables
    start = time.perf_counter()
    out = sh(["dvc", "repro"], clone)
    seconds = time.perf_counter() - start
    assert "up to date" in out, out
    assert sh(["git", "status", "--porcelain"], clone) == ""
    print(f"cached dvc repro: {seconds:.2f} s")


@pytest.mark.slow
def test_a_sampler_experiment_reruns_only_selection_and_after(clone: Path):
    reproduce_once(clone)
    out = sh(["dvc", "exp", "run", "-S", "sampler=fps"], clone)
    ran = stages_ran(out)
    assert ran == {"select-tokens", "finetune", "answer", "evaluate"}, out


@pytest.mark.slow
def test_lora_enabled_trains_the_adapter_and_answers_with_it(clone: Path):
    reproduce_once(clone)
    out = sh(["dvc", "exp", "run", "-S", "lora.enabled=true"], clone)
    ran = stages_ran(out)
    assert ran == {"finetune", "answer", "evaluate"}, out
    assert (clone / "data" / "lora" / "adapter_model.safetensors").stat().st_size > 0
    tables = (clone / "reports" / "tables.md").read_text()
    this_run = next(line for line in tables.splitlines() if line.startswith("| **this run**"))
    assert ", LoRA, " in this_run, this_run


@pytest.mark.slow
def test_ablate_runs_queued_experiments_and_writes_the_tables(clone: Path):
    reproduce_once(clone)
    params = clone / "params.yaml"
    text = params.read_text()  # `dvc exp run -S` may have rewritten its layout: edit the YAML
    values = yaml.safe_load(text)
    values["ablate"] |= {"samplers": ["fps"], "blocks": [1]}
    params.write_text(yaml.safe_dump(values, sort_keys=False))
    try:
        out = sh(["splattalk", "ablate"], clone)
    finally:
        params.write_text(text)
    assert "queued ablate-sampler-fps" in out and "queued ablate-blocks-1" in out, out
    names = sh(["dvc", "exp", "list", "--name-only"], clone).split()
    assert {"ablate-sampler-fps", "ablate-blocks-1"} <= set(names), names
    report = (clone / "reports" / "ablations.md").read_text()
    assert "`ablate-sampler-fps`: fps" in report and "`ablate-blocks-1`: 1 block" in report
    assert (clone / "reports" / "ablations.png").stat().st_size > 0


@pytest.mark.slow
def test_a_bad_sampler_experiment_fails_without_losing_the_selection(clone: Path):
    reproduce_once(clone)
    selected = clone / "data" / "selected"
    before = {p.name: p.read_bytes() for p in selected.glob("*.parquet")}
    params = clone / "params.yaml"
    text = params.read_text()
    try:
        failed = run(["dvc", "exp", "run", "-S", "sampler=nope"], clone)
    finally:
        params.write_text(text)  # DVC leaves the failed experiment's params in the workspace
    assert failed.returncode != 0
    message = "sampler must be one of entropy, fps, random, density, frames"
    assert message in failed.stdout + failed.stderr
    assert before and {p.name: p.read_bytes() for p in selected.glob("*.parquet")} == before
