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


def assert_up_to_date(repo: Path) -> None:
    """`dvc status` names only index-scans (run every time: it stats the scans itself) and
    `dvc repro` runs only it."""
    assert sh(["dvc", "status"], repo).split() == ["index-scans:", "always", "changed"]
    assert stages_ran(sh(["dvc", "repro"], repo)) == {"index-scans"}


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
    assert "**this run**: entropy, 2 blocks, zero-shot" in tables and "smoke test" in tables
    start = time.perf_counter()
    assert_up_to_date(clone)
    seconds = time.perf_counter() - start
    assert sh(["git", "status", "--porcelain"], clone) == ""
    print(f"cached dvc repro: {seconds:.2f} s")


@pytest.mark.slow
def test_a_sampler_experiment_reruns_only_selection_and_after(clone: Path):
    reproduce_once(clone)
    out = sh(["dvc", "exp", "run", "-S", "sampler=fps"], clone)
    ran = stages_ran(out)
    assert ran == {"index-scans", "select-tokens", "finetune", "answer", "evaluate"}, out


@pytest.mark.slow
def test_lora_enabled_trains_the_adapter_and_answers_with_it(clone: Path):
    reproduce_once(clone)
    out = sh(["dvc", "exp", "run", "-S", "lora.enabled=true"], clone)
    ran = stages_ran(out)
    assert ran == {"index-scans", "finetune", "answer", "evaluate"}, out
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
def test_the_docs_shell_blocks_run_on_the_demo(clone: Path):
    """Every ```bash block of README.md and docs/ not marked `no-run` (after the ablate
    test, so that there are experiments to read)."""
    from test_docs import SHELL_BLOCKS

    reproduce_once(clone)
    runnable = [b for b in SHELL_BLOCKS if not b.marker]
    assert runnable
    for block in runnable:
        done = run(["bash", "-e", "-o", "pipefail", "-c", block.code], clone)
        assert done.returncode == 0, f"{block.where}:\n{done.stdout}\n{done.stderr}"


# One bad value per stage's params (the stage DVC runs first for it), and what it says.
BAD_VALUES = [
    ("synth.n_train_scenes=abc", "n_train_scenes must be an integer"),
    ("sample_frames.count=abc", "count must be an integer"),
    ("extract_tokens.batch_size=0", "batch_size must be an integer >= 1"),
    ("train_ae.lr=abc", "lr must be a number"),
    ("encode_targets.batch_frames=0", "batch_frames must be an integer >= 1"),
    ("train_splat.steps=abc", "steps must be an integer"),
    ("export_gaussians.preview_views=0", "preview_views must be an integer >= 1"),
    ("sampler=nope", "sampler must be one of entropy, fps, random, density, frames"),
    ("lora.r=0", "r must be an integer >= 1"),
    ("answer.max_new_tokens=0", "max_new_tokens must be an integer >= 1"),
    ("score.protocol=nope", "protocol must be one of"),
]


def outputs_digest(clone: Path) -> dict[str, str]:
    """Every file of the DAG's outputs (data/, reports/, models/) -> its bytes' SHA-256."""
    import hashlib

    return {
        str(p.relative_to(clone)): hashlib.sha256(p.read_bytes()).hexdigest()
        for top in ("data", "reports", "models")
        for p in sorted((clone / top).rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
@pytest.mark.parametrize(("setting", "message"), BAD_VALUES, ids=[s for s, _ in BAD_VALUES])
def test_a_bad_experiment_fails_and_every_output_is_kept(clone: Path, setting: str, message: str):
    """DVC deletes a stage's outputs before its command runs unless they are `persist`: a
    value the params check refuses must leave every output byte-identical."""
    reproduce_once(clone)
    before = outputs_digest(clone)
    params = clone / "params.yaml"
    text = params.read_text()
    try:
        failed = run(["dvc", "exp", "run", "-S", setting], clone)
    finally:
        params.write_text(text)  # DVC leaves the failed experiment's params in the workspace
    assert failed.returncode != 0
    assert message in failed.stdout + failed.stderr, failed.stdout + failed.stderr
    assert outputs_digest(clone) == before


@pytest.mark.slow
def test_damaged_outputs_are_rebuilt_by_dvc_repro(clone: Path):
    """A flipped byte in a targets chunk and in a PLY, and an answers file cut to 10 lines:
    `dvc repro` reruns the three stages, which rebuild exactly what was damaged, so the
    outputs equal the committed `dvc.lock` again and nothing downstream reruns."""
    reproduce_once(clone)
    before, lock = outputs_digest(clone), (clone / "dvc.lock").read_text()
    chunk = next(p for p in sorted((clone / "data" / "targets").rglob("c/*/*/*/*")) if p.is_file())
    ply = sorted((clone / "data" / "gaussians").glob("*.ply"))[0]
    answers = clone / "data" / "answers" / "scanqa.jsonl"
    for path in (chunk, ply):
        data = bytearray(path.read_bytes())
        data[len(data) - 5] ^= 0xFF
        path.write_bytes(bytes(data))
    answers.write_text("".join(answers.read_text().splitlines(keepends=True)[:10]))
    out = sh(["dvc", "repro"], clone)
    assert stages_ran(out) == {"index-scans", "encode-targets", "export-gaussians", "answer"}, out
    assert outputs_digest(clone) == before
    assert (clone / "dvc.lock").read_text() == lock  # it records the rebuilt, undamaged bytes
