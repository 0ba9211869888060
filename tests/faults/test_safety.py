"""Faults of writing outputs and of user input: concurrent runs into one folder, pruning,
unwritable or full output folders, bad predictions files, `--scene` paths, NaN codes and
out-of-range selections. Each gives one line and exit 2 (or is handled as documented), with
nothing partial left and nothing finished deleted."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.artifacts.gaussians import GaussianTable, write_parquet, write_table
from pipeline.artifacts.selected import selection_table
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.artifacts.views import read_views
from pipeline.cli import app
from pipeline.core.atomic import LOCK_WAIT_ENV, atomic_path, output_lock
from pipeline.core.errors import InputError
from pipeline.core.ownership import FRESH
from pipeline.metrics import captions
from pipeline.metrics.score import MAX_PREDICTION_CHARS, score
from pipeline.stages import ask
from pipeline.vlm.prompting import VisualSources, gaussians_path

REPO = Path(__file__).parents[2]
FIXTURES = REPO / "tests" / "fixtures"
SQA3D = FIXTURES / "sqa3d_v1_balanced_sqa_annotations_test_scannetv2.json"
SCANQA = FIXTURES / "scanqa_v1.0_val.json"
SCENES = [f"scene{i:04d}_00" for i in range(3)]
FRAMES = 12


def splattalk(*args: str, prefix: tuple[str, ...] = ()) -> list[str]:
    return [*prefix, sys.executable, "-m", "pipeline.cli", *args]


def cli_env(**extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), **extra}


def run_cli(*args: str, prefix: tuple[str, ...] = (), **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        splattalk(*args, prefix=prefix), env=cli_env(**extra), capture_output=True, text=True
    )


def one_line_error(stderr: str, command: str) -> str:
    """The single stderr line of a failed command, without a traceback."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert lines[0].startswith(f"splattalk {command}: error: "), stderr
    return lines[0].removeprefix(f"splattalk {command}: error: ")


def tree(root: Path) -> dict[str, bytes]:
    """Every file under `root` (hidden ones included) -> its bytes."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def scenes_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three scenes of 12 frames: big enough that each store takes a while to write."""
    root = tmp_path_factory.mktemp("scenes")
    for scene in SCENES:
        make_scene(root / scene, n_frames=FRAMES, color_size=(640, 480))
    return root


@pytest.fixture(scope="module")
def params_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("params") / "params.yaml"
    path.write_text(f"sample_frames:\n  count: {FRAMES}\nscenes: {{}}\n")
    return path


@pytest.fixture(scope="module")
def reference(scenes_root: Path, params_file: Path, tmp_path_factory) -> dict[str, bytes]:
    """The views of an undisturbed run."""
    out = tmp_path_factory.mktemp("reference") / "views"
    done = CliRunner().invoke(app, sample_frames_args(scenes_root, params_file, out))
    assert done.exit_code == 0, done.stderr
    return tree(out)


def sample_frames_args(scenes_root: Path, params_file: Path, out: Path) -> list[str]:
    args = ["--scenes-root", str(scenes_root), "--out", str(out), "--params", str(params_file)]
    return ["sample-frames", *args]


def sample_frames(scenes_root: Path, params_file: Path, out: Path, **env: str) -> subprocess.Popen:
    """`splattalk sample-frames` in a process of its own."""
    return subprocess.Popen(
        splattalk(*sample_frames_args(scenes_root, params_file, out)),
        env=cli_env(**env),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def is_held(lock: Path) -> bool:
    """Another process holds the flock of `lock` now."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def wait_stopped(pid: int, timeout: float = 5.0) -> None:
    """Until the process is in state T (stopped), as /proc/<pid>/stat reports it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        stat = Path(f"/proc/{pid}/stat").read_text()
        if stat.rsplit(")", 1)[1].split()[0] in ("T", "t"):
            return
        time.sleep(0.001)
    raise AssertionError(f"process {pid} did not stop")


def stop_while_writing(proc: subprocess.Popen, out: Path) -> Path:
    """Freeze `proc` (SIGSTOP) at a moment it holds the lock of one of its outputs and has
    begun its temporary path; that output's path. Checked again after the process stopped."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        for lock in out.glob(".*.lock") if out.is_dir() else ():
            os.kill(proc.pid, signal.SIGSTOP)
            wait_stopped(proc.pid)  # kill() returns before the process has stopped
            final = lock.with_name(lock.name[1:].removesuffix(".lock"))
            with contextlib.suppress(OSError):
                temps = list(out.glob(f".{final.name}.tmp-{proc.pid}-*"))
                if lock.read_text().strip() == str(proc.pid) and is_held(lock) and temps:
                    return final
            os.kill(proc.pid, signal.SIGCONT)
        time.sleep(0.002)
    raise AssertionError(f"never caught the run writing (exit {proc.poll()})")


def assert_complete(out: Path, reference: dict[str, bytes]) -> None:
    """Every store finished and readable, no temporary or lock left, bytes as the reference."""
    assert sorted(p.name for p in out.iterdir()) == [f"{s}.zarr" for s in SCENES]
    for scene in SCENES:
        assert len(read_views(out / f"{scene}.zarr").frame_ids) == FRAMES
    assert tree(out) == reference


def test_a_second_run_into_the_same_folder_fails_at_once(
    scenes_root: Path, params_file: Path, reference: dict[str, bytes], tmp_path: Path
):
    out = tmp_path / "views"
    first = sample_frames(scenes_root, params_file, out)
    try:
        busy = stop_while_writing(first, out)
        temps = sorted(p.name for p in out.glob(f".{busy.name}.tmp-{first.pid}-*"))
        assert len(temps) == 1  # the live run's temporary path, named after its owner
        second = run_cli(*sample_frames_args(scenes_root, params_file, out))
        assert second.returncode == 2
        message = one_line_error(second.stderr, "sample-frames")
        assert message == f"{busy}: another run is writing it (pid {first.pid})"
        assert sorted(p.name for p in out.glob(f".{busy.name}.tmp-*")) == temps  # untouched
    finally:
        os.kill(first.pid, signal.SIGCONT)
    _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    assert_complete(out, reference)
    rerun = CliRunner().invoke(app, sample_frames_args(scenes_root, params_file, out))
    assert rerun.exit_code == 0 and f"{len(SCENES)} scenes already done" in rerun.stderr
    assert tree(out) == reference


@pytest.mark.slow  # ~20 s on a busy 2-core machine: three processes
def test_with_a_lock_wait_the_second_run_waits_for_the_first(
    scenes_root: Path, params_file: Path, reference: dict[str, bytes], tmp_path: Path
):
    out = tmp_path / "views"
    wait = {LOCK_WAIT_ENV: "300"}
    first = sample_frames(scenes_root, params_file, out, **wait)
    try:
        stop_while_writing(first, out)
        second = sample_frames(scenes_root, params_file, out, **wait)
        time.sleep(3)  # it reaches the frozen run's output and waits there
        assert second.poll() is None
    finally:
        os.kill(first.pid, signal.SIGCONT)
    for proc in (first, second):
        _, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr
    assert_complete(out, reference)


def test_a_killed_runs_temporary_is_removed_a_live_ones_kept(tmp_path: Path):
    final = tmp_path / "out" / "a.txt"
    final.parent.mkdir()
    dead = final.with_name(".a.txt.tmp-999999-deadbeef")
    dead.write_text("left by a killed run")
    with output_lock(final):  # this process is a live writer of a.txt
        live = final.with_name(f".a.txt.tmp-{os.getpid()}-0badf00d")
        live.write_text("being written")
        other = run_python(
            "from pipeline.core.atomic import atomic_path\n"
            "from pipeline.core.ownership import FRESH\n"
            f"with atomic_path({str(final)!r}, FRESH) as tmp:\n"
            "    tmp.write_text('x')\n"
        )
        assert other.returncode == 1
        assert f"{final}: another run is writing it (pid {os.getpid()})" in other.stderr
        assert dead.exists() and live.exists() and not final.exists()
    live.unlink()  # our "write" ends without a rename
    with atomic_path(final, FRESH) as tmp:  # the lock is free: what is left is stale
        tmp.write_text("done")
    assert sorted(p.name for p in final.parent.iterdir()) == ["a.txt"]
    assert final.read_text() == "done"


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], env=cli_env(), capture_output=True, text=True
    )


def test_zarr_chunk_writes_are_settled_before_the_temporary_is_removed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """A chunk write that fails (ENOSPC) raises while its siblings are still writing: they
    must not recreate the removed temporary folder; the error names the output."""
    import zarr
    from zarr.storage import _local

    put = _local._put

    def full_disk(path: Path, value, exclusive: bool = False):
        if path.parts[-2:] == ("3", "0"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        time.sleep(0.02)  # the other chunks are still in flight when chunk 3 fails
        return put(path, value, exclusive)

    monkeypatch.setattr(_local, "_put", full_disk)
    final = tmp_path / "out" / "x.zarr"
    with pytest.raises(OSError) as err, atomic_path(final, FRESH) as tmp:
        group = zarr.open_group(tmp, mode="w", zarr_format=3)
        array = group.create_array("a", shape=(32, 4), chunks=(1, 4), dtype="f4")
        array[...] = np.ones((32, 4), "f4")
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(final)
    time.sleep(1)
    assert list(final.parent.iterdir()) == []


def test_a_full_disk_is_one_line(scenes_root: Path, tmp_path: Path, monkeypatch):
    from zarr.storage import _local

    def full_disk(path: Path, value, exclusive: bool = False):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(_local, "_put", full_disk)
    out = tmp_path / "views"
    params = tmp_path / "params.yaml"
    params.write_text("sample_frames:\n  count: 2\nscenes: {}\n")
    args = ["--scenes-root", str(scenes_root), "--scene", SCENES[0], "--out", str(out)]
    result = CliRunner().invoke(app, ["sample-frames", *args, "--params", str(params)])
    assert result.exit_code == 2
    message = one_line_error(result.stderr, "sample-frames")
    assert message == f"{out / SCENES[0]}.zarr: no space left on device"
    assert not out.exists()


def test_a_read_only_output_folder_is_one_line(scenes_root: Path, tmp_path: Path):
    out = tmp_path / "views"
    out.mkdir()
    out.chmod(0o555)
    prefix: tuple[str, ...] = ()
    if os.geteuid() == 0:  # root ignores the mode bits unless it drops DAC override
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: a read-only folder is writable")
        prefix = ("setpriv", "--bounding-set=-dac_override,-dac_read_search")
    params = tmp_path / "params.yaml"
    params.write_text("sample_frames:\n  count: 2\nscenes: {}\n")
    try:
        result = run_cli(
            "sample-frames",
            *("--scenes-root", str(scenes_root), "--out", str(out), "--params", str(params)),
            prefix=prefix,
        )
    finally:
        out.chmod(0o755)
    assert result.returncode == 2
    message = one_line_error(result.stderr, "sample-frames")
    assert message == f"{out / SCENES[0]}.zarr: permission denied"  # the output, not its lock
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("scene", ["../scene0000_00", "/etc", "a/b", ".."])
def test_scene_must_be_a_name_inside_its_root(scenes_root: Path, tmp_path: Path, scene: str):
    out = tmp_path / "views"
    result = CliRunner().invoke(
        app,
        ["sample-frames", "--scenes-root", str(scenes_root), "--scene", scene, "--out", str(out)],
    )
    assert result.exit_code == 2
    message = one_line_error(result.stderr, "sample-frames")
    assert message == f"scene {scene!r}: not a scene of {scenes_root} (a name, not a path)"
    assert not out.exists()
    with pytest.raises(InputError, match="a name, not a path"):
        gaussians_path(tmp_path, scene)  # ask --scene and the answer stage


# ------------------------------------------------------------------------------------------
# score: bad bytes and huge predictions


def write_lines(path: Path, lines: list[bytes]) -> Path:
    path.write_bytes(b"".join(line + b"\n" for line in lines))
    return path


def test_invalid_utf8_predictions_are_one_line(tmp_path: Path):
    good = json.dumps({"question_id": 220602000002, "prediction": "piano"}).encode()
    bad = b'{"question_id": 220602000017, "prediction": "caf\xe9"}'
    preds = write_lines(tmp_path / "p.jsonl", [good, bad])
    out = tmp_path / "m.json"
    result = run_cli(
        "score", "--dataset", "sqa3d", "--predictions", str(preds),
        "--annotations", str(SQA3D), "--out", str(out),
    )  # fmt: skip
    assert result.returncode == 2
    message = one_line_error(result.stderr, "score")
    byte = bad.index(b"\xe9") + 1
    assert message == f"{preds}:2: not valid UTF-8 (byte {byte}); --skip-bad-lines skips such lines"
    assert not out.exists()
    skipped = score("sqa3d", preds, SQA3D, skip_bad_lines=True)
    assert skipped["n"] == 1 and skipped["bad_line_numbers"] == [2]


def long_predictions(path: Path, dataset_ids: list, size: int) -> Path:
    """One prediction of `size` characters (words that match the answers), the others short."""
    huge = ("brown " * (size // 6 + 1))[:size]
    records = [{"question_id": dataset_ids[0], "prediction": huge}]
    records += [{"question_id": q, "prediction": "brown"} for q in dataset_ids[1:]]
    return write_lines(path, [json.dumps(r).encode() for r in records])


def test_a_10_mb_prediction_is_capped_and_fast(tmp_path: Path):
    preds = long_predictions(tmp_path / "p.jsonl", [220602000002, 220602000017], 10_000_000)
    start = time.monotonic()
    metrics = score("sqa3d", preds, SQA3D)
    assert time.monotonic() - start < 5  # uncapped, LEO's cleaning alone takes ~30 s
    assert metrics["capped_predictions"] == 1 and metrics["n"] == 2


@pytest.mark.slow  # METEOR's JVM takes ~30 s to load its tables on a busy machine
def test_a_10_mb_prediction_through_meteor_returns(tmp_path: Path):
    ids = ["val-scene0011-0", "val-scene0011-1", "val-scene0011-2"]
    preds = long_predictions(tmp_path / "p.jsonl", ids, 10_000_000)
    captions.meteor().compute_score({0: ["brown"]}, {0: ["brown"]})  # the load, not timed
    start = time.monotonic()
    metrics = score("scanqa", preds, SCANQA)
    assert time.monotonic() - start < 20
    assert metrics["capped_predictions"] == 1 and np.isfinite(metrics["METEOR"])
    same = long_predictions(tmp_path / "same.jsonl", ids, MAX_PREDICTION_CHARS)
    assert score("scanqa", same, SCANQA)["METEOR"] == metrics["METEOR"]  # sees the cut text


# ------------------------------------------------------------------------------------------
# ask: NaN codes and selections that do not fit the Gaussians


def ask_artifacts(root: Path, codes: np.ndarray, ids: np.ndarray) -> VisualSources:
    """A Gaussians file with `codes` in a 5 m room and a one-block selection of `ids`."""
    n = len(codes)
    rng = np.random.default_rng(0)
    table = GaussianTable(
        means=rng.uniform(0, 5, (n, 3)),
        quats=np.tile([1.0, 0, 0, 0], (n, 1)),
        scales=np.full((n, 3), 0.05),
        opacities=rng.uniform(0.1, 1, n),
        colors=rng.uniform(0, 1, (n, 3)),
        codes=codes,
    )
    write_parquet(root / "gaussians" / "s.parquet", table, "s", "x")
    meta = {"sampler": "entropy", "n_blocks": "1", "k": str(len(ids))}
    scores = np.zeros(len(ids), np.float32)
    write_table(root / "selected" / "s.parquet", selection_table(ids, scores, meta))
    return VisualSources(root / "selected", root / "gaussians", root / "tokens", lambda c: c, 4)


def test_ask_over_nan_codes_is_one_line(tmp_path: Path):
    n = 2 * TOKENS_PER_BLOCK
    sources = ask_artifacts(tmp_path, np.full((n, 4), np.nan), np.arange(TOKENS_PER_BLOCK))
    path = tmp_path / "gaussians" / "s.parquet"
    for region in (None, ask.parse_region(near="2.5,2.5,2.5", radius=10.0)):
        with pytest.raises(InputError) as err:
            ask.scene_blocks(sources, "s", region, torch.device("cpu"))
        assert str(err.value) == f"{path}: 729 of the 729 codes used are not finite (NaN or inf)"


def test_ask_near_with_a_selection_beyond_the_gaussians_is_one_line(tmp_path: Path):
    n = TOKENS_PER_BLOCK + 10
    codes = np.random.default_rng(1).standard_normal((n, 4))
    ids = np.arange(TOKENS_PER_BLOCK) + 100  # reaches row 828 of 739
    sources = ask_artifacts(tmp_path, codes, ids)
    region = ask.parse_region(near="2.5,2.5,2.5", radius=1.0)
    with pytest.raises(InputError) as err:
        ask.scene_blocks(sources, "s", region, torch.device("cpu"))
    selected = tmp_path / "selected" / "s.parquet"
    assert str(err.value) == f"{selected}: selected ids reach row {ids.max()} of {n} Gaussians"
