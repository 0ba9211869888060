"""Outputs never replace what they did not make, and "done" means the bytes were checked.

Each command that writes is pointed at a user's folder or file: a one-line error, exit 2,
and the tree byte-identical. Each output kind is damaged by hand (a flipped byte, a
truncation, a removed manifest): `is_done` says no, the reader or the rerun says what.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_harness import digest, runner
from cli_harness import error_line as one_line_error
from freesplat.test_released import small_ae_checkpoint
from released_weights import lightning_checkpoint, rule_state, small_encoder_keys

from pipeline.artifacts.gaussians import GaussianTable, write_ply
from pipeline.cli import app
from pipeline.core import integrity
from pipeline.core.atomic import atomic_path, prune_stale
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import damage, is_done, stamp_store, write_sidecar
from pipeline.core.ownership import FRESH, OutputKind, distinct_outputs, json_with
from pipeline.stages import import_checkpoint


def error_line(args: list[str]) -> str:
    return one_line_error(args, only_line=True)


def users_folder(path: Path) -> Path:
    """A folder of the user's with a file in it."""
    path.mkdir(parents=True)
    (path / "thesis.tex").write_text("months of work\n")
    return path


# ------------------------------------------------------------------------------------------
# atomic_path and the kinds


SCORES = json_with("a scores file", "dataset", "n")


@pytest.mark.parametrize("what", ["folder", "file", "other kind"])
def test_atomic_path_refuses_what_is_not_its_kind(tmp_path: Path, what: str):
    final = tmp_path / "out.json"
    if what == "folder":
        users_folder(final)
    elif what == "file":
        final.write_text("my notes\n")
    else:
        final.write_text('{"format": "splattalk-autoencoder"}\n')
    before = digest(tmp_path)
    with pytest.raises(InputError) as err, atomic_path(final, SCORES) as tmp:
        tmp.write_text("{}")
    assert str(err.value).startswith(f"{final}: a ")
    assert "not a scores file made by splattalk" in str(err.value)
    assert digest(tmp_path) == before


def test_atomic_path_replaces_its_own_kind_and_empty_paths(tmp_path: Path):
    final = tmp_path / "out.json"
    final.write_text('{"dataset": "scanqa", "n": 3}\n')
    with atomic_path(final, SCORES) as tmp:
        tmp.write_text('{"dataset": "scanqa", "n": 4}\n')
    assert json.loads(final.read_text())["n"] == 4
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_path(empty, FRESH) as tmp:  # an empty folder holds nothing to lose
        tmp.mkdir()
        (tmp / "a").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "out.json"]


def test_a_symlink_is_never_followed_or_replaced(tmp_path: Path):
    target = users_folder(tmp_path / "real")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    with pytest.raises(InputError), atomic_path(link, SCORES) as tmp:
        tmp.write_text("{}")
    assert link.is_symlink() and (target / "thesis.tex").is_file()


def test_backups_are_numbered_and_never_overwritten(tmp_path: Path):
    kind = OutputKind("a note", lambda p: p.is_file())
    final = tmp_path / "note.txt"
    final.write_text("v0")
    for version in ("v1", "v2"):
        backups: list[Path] = []
        with atomic_path(final, kind, backups) as tmp:
            tmp.write_text(version)
        assert len(backups) == 1
    assert final.read_text() == "v2"
    assert (tmp_path / "note.txt.bak1").read_text() == "v0"
    assert (tmp_path / "note.txt.bak2").read_text() == "v1"


def test_outputs_of_one_command_may_not_be_one_path_or_nest(tmp_path: Path):
    distinct_outputs(tmp_path / "a", tmp_path / "b", None)
    for other in (tmp_path / "a", tmp_path / "a" / "b", tmp_path):
        with pytest.raises(InputError, match="nested with, the output"):
            distinct_outputs(tmp_path / "a", other)


def test_prune_removes_only_stamped_outputs(tmp_path: Path):
    out = tmp_path / "selected"
    out.mkdir()
    mine = out / "gone_00.ply"
    write_ply(mine, tiny_gaussians(), stamp="abc")
    theirs = out / "notes.ply"
    theirs.write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    assert prune_stale([out], set(), (".ply",), "test outputs", prune=True) == ["gone_00"]
    assert not mine.exists() and theirs.is_file()


# ------------------------------------------------------------------------------------------
# commands pointed at what the user made


def predictions_and_annotations(tmp_path: Path) -> tuple[Path, Path]:
    predictions = tmp_path / "predictions.jsonl"
    predictions.write_text('{"question_id": "q1", "answer": "red"}\n')
    annotations = tmp_path / "annotations.json"
    record = {"question_id": "q1", "scene_id": "scene0000_00", "question": "What colour?",
              "answers": ["red"]}  # fmt: skip
    annotations.write_text(json.dumps([record]))
    return predictions, annotations


@pytest.mark.parametrize("what", ["folder", "file"])
def test_score_out_that_is_the_users_is_refused(tmp_path: Path, what: str):
    predictions, annotations = predictions_and_annotations(tmp_path)
    out = users_folder(tmp_path / "scratch") if what == "folder" else tmp_path / "mine.json"
    if what == "file":
        out.write_text('{"my": "results"}\n')
    before = digest(tmp_path)
    line = error_line(["score", "--dataset", "scanqa", "--predictions", str(predictions),
                       "--annotations", str(annotations), "--out", str(out)])  # fmt: skip
    assert line.startswith(f"{out}: a {what} that is not a scores file made by splattalk")
    assert digest(tmp_path) == before


@pytest.fixture(scope="module")
def released(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A small released-layout Lightning checkpoint and autoencoder that import together."""
    root = tmp_path_factory.mktemp("released")
    ckpt = root / "splattalk.ckpt"
    torch.save(lightning_checkpoint(rule_state(small_encoder_keys(2))), ckpt)
    return ckpt, small_ae_checkpoint(root / "best_ckpt.pth")


def import_args(released: tuple[Path, Path], splat: Path, ae: Path, *extra: str) -> list[str]:
    ckpt, ae_ckpt = released
    return ["import-checkpoint", "--splattalk", str(ckpt), "--autoencoder", str(ae_ckpt),
            "--out-splat", str(splat), "--out-ae", str(ae), "--num-views", "2",
            "--params", str(empty_params(splat.parent)), *extra]  # fmt: skip


def empty_params(folder: Path) -> Path:
    path = folder.parent / f"{folder.name}-params.yaml"
    path.write_text("import_checkpoint:\n  depth_multiplier: 0.06\n")
    return path


def test_import_checkpoint_never_replaces_silently(released, tmp_path: Path):
    splat, ae = tmp_path / "splat", tmp_path / "ae"
    assert runner.invoke(app, import_args(released, splat, ae)).exit_code == 0
    (ae / "metrics.json").write_text('{"heldout_by": "scene"}\n')  # train-ae's, kept by git
    before = digest(tmp_path)
    line = error_line(import_args(released, splat, ae))
    assert line == f"{splat}: holds a model already; --force replaces it (keeping a backup)"
    assert digest(tmp_path) == before
    for n in (1, 2):
        result = runner.invoke(app, import_args(released, splat, ae, "--force"))
        assert result.exit_code == 0, result.output
        assert f"{splat}.bak{n}" in result.output and f"{ae}.bak{n}" in result.output
    kept = {k.removeprefix("ae/"): v for k, v in before.items() if k.startswith("ae/")}
    assert digest(tmp_path / "ae.bak1") == kept  # metrics.json too, which git tracks
    assert digest(tmp_path / "splat.bak1") == digest(tmp_path / "splat")


def test_import_checkpoint_outputs_users_paths_and_one_path(released, tmp_path: Path):
    mine = tmp_path / "notes.txt"
    mine.write_text("mine\n")
    scratch = users_folder(tmp_path / "scratch")
    before = digest(tmp_path)
    for splat, ae in ((mine, tmp_path / "ae"), (tmp_path / "splat", scratch)):
        assert "made by splattalk is there" in error_line(import_args(released, splat, ae))
    same = tmp_path / "x"
    assert "nested with, the output" in error_line(import_args(released, same, same))
    assert digest(tmp_path) == before and not (tmp_path / "x").exists()


def test_import_checkpoint_writes_both_or_neither(released, tmp_path: Path, monkeypatch):
    def full_disk(*args, **kwargs):
        raise InputError(tmp_path / "ae", "cannot write it (No space left on device)")

    monkeypatch.setattr(import_checkpoint, "save_autoencoder", full_disk)
    with pytest.raises(InputError):
        import_checkpoint.run(import_checkpoint.ImportCheckpointParams(2, depth_multiplier=0.06),
                              *released, tmp_path / "splat", tmp_path / "ae")  # fmt: skip
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------
# done means verified: every output kind, damaged by hand


def tiny_gaussians(n: int = 5) -> GaussianTable:
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(n, 4)).astype(np.float32)
    return GaussianTable(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.01, 0.1, (n, 3)).astype(np.float32),
        opacities=rng.uniform(0.1, 0.9, n).astype(np.float32),
        colors=rng.uniform(0, 1, (n, 3)).astype(np.float32),
        codes=rng.normal(size=(n, 4)).astype(np.float32),
    )


def flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def truncate(path: Path, size: int) -> None:
    path.write_bytes(path.read_bytes()[:size])


def test_a_ply_flipped_or_truncated_is_not_done(tmp_path: Path):
    path = tmp_path / "s.ply"
    write_ply(path, tiny_gaussians(), stamp="abc")
    assert is_done(path, "abc")
    good = path.read_bytes()
    flip(path, len(good) - 3)
    assert not is_done(path, "abc")
    assert damage(path) == "its vertex data does not match its content hash (damaged)"
    path.write_bytes(good)
    truncate(path, len(good) - 8)
    assert "bytes after the header" in damage(path) and not is_done(path, "abc")


def test_a_png_flipped_or_truncated_is_not_done(tmp_path: Path):
    from PIL import Image, PngImagePlugin

    path = tmp_path / "p.png"
    info = PngImagePlugin.PngInfo()
    info.add_text("fingerprint", "abc")
    pixels = np.random.default_rng(0).integers(0, 255, (64, 64, 3), np.uint8)
    Image.fromarray(pixels).save(path, pnginfo=info)
    assert is_done(path, "abc")
    good = path.read_bytes()
    flip(path, len(good) // 2)
    assert not is_done(path, "abc")
    path.write_bytes(good)
    truncate(path, len(good) // 2)
    assert not is_done(path, "abc")


def test_a_truncated_answers_file_is_not_done(tmp_path: Path):
    path = tmp_path / "scanqa.jsonl"
    path.write_text("".join(f'{{"question_id": "q{i}", "answer": "red"}}\n' for i in range(24)))
    write_sidecar(path, "abc")
    assert is_done(path, "abc")
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:10]))
    assert damage(path) == "10 lines, its sidecar records 24, or other bytes (damaged)"
    assert not is_done(path, "abc")


def zarr_store(path: Path) -> Path:
    import zarr

    from pipeline.artifacts.zarr_groups import create_array

    group = zarr.open_group(path, mode="w", zarr_format=3)
    array = create_array(group, "codes", (4, 8), "f4", chunks=(1, 8))
    array[...] = np.arange(32, dtype="f4").reshape(4, 8)
    stamp_store(path, "abc")
    return path


def test_a_store_with_a_flipped_chunk_or_no_manifest_is_not_done(tmp_path: Path):
    import zarr

    store = zarr_store(tmp_path / "s.zarr")
    assert is_done(store, "abc")
    chunk = store / "codes" / "c" / "2" / "0"
    good = chunk.read_bytes()
    flip(chunk, 1)
    assert damage(store) == "array 'codes' chunk c/2/0 fails its CRC32C checksum (damaged)"
    assert not is_done(store, "abc")
    assert integrity.zarr_problem(store) is None  # presence alone: what opening an input checks
    chunk.write_bytes(good)
    group = zarr.open_group(store, mode="r+")
    del group.attrs[integrity.MANIFEST_KEY]
    assert "no manifest" in damage(store) and not is_done(store, "abc")



def params_copy(tmp_path: Path) -> Path:
    """The demo's params file (every section), beside the tree the test compares."""
    path = tmp_path.parent / f"{tmp_path.name}-params.yaml"
    shutil.copy(Path(__file__).parents[2] / "params.yaml", path)
    return path


# Each command that writes, its output options pointed at `{mine}` (a folder of the user's,
# with a file in it) or `{note}` (a file of the user's): refused before any input is read.
WRITERS = {
    "synth": ["--out", "{mine}"],
    "make-tiny-vlm": ["--corpus", "{absent}", "--out", "{mine}"],
    "pretrain-tiny-vlm": ["--out", "{mine}", "--metrics", "{other}/m.json"],
    "pretrain-tiny-vlm metrics": ["--out", "{other}/vlm", "--metrics", "{note}"],
    "train-ae": ["--tokens", "{absent}", "--out", "{note}", "--live", "{other}/live"],
    "train-ae config": ["--tokens", "{absent}", "--out", "{mine_config}", "--live", "{other}/l"],
    "train-splat": ["--views", "{absent}", "--targets", "{absent}", "--out", "{mine}",
                    "--checkpoints", "{other}/c", "--metrics", "{other}/m.json",
                    "--live", "{other}/live"],
    "train-splat metrics": ["--views", "{absent}", "--targets", "{absent}", "--out",
                            "{other}/s", "--checkpoints", "{other}/c", "--metrics", "{note}",
                            "--live", "{other}/live"],
    "finetune": ["--qa", "{absent}", "--out", "{mine}"],
    "evaluate": ["--qa", "{absent}", "--metrics", "{mine}", "--tables", "{other}/t.md"],
    "evaluate tables": ["--qa", "{absent}", "--metrics", "{other}/m", "--tables", "{note}"],
    "ablate": ["--repo", "{absent}", "--markdown", "{note}", "--chart", "{other}/c.png"],
    "ablate chart": ["--repo", "{absent}", "--markdown", "{other}/a.md", "--chart", "{note}"],
    "profile": ["demo", "--params", "{mine}"],
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(WRITERS))
def test_no_command_replaces_what_the_user_made(tmp_path: Path, case: str):
    tree = tmp_path / "tree"
    mine = users_folder(tree / "mine")
    mine_config = users_folder(tree / "mine_config")
    (mine_config / "config.json").write_text('{"my": "settings"}\n')
    note = tree / "note.json"
    note.write_text('{"my": "notes"}\n')
    other = tmp_path / "other"
    values = {"mine": mine, "mine_config": mine_config, "note": note, "other": other,
              "absent": tmp_path / "absent"}  # fmt: skip
    command, *_ = case.split()
    args = [command, *(a.format(**values) for a in WRITERS[case])]
    if command != "profile":
        args += ["--params", str(params_copy(tmp_path))]
    before = digest(tree)
    line = error_line(args)
    assert "made by splattalk is there; it is left as it is" in line or "is a f" in line, line
    assert digest(tree) == before
    assert not other.exists() or not any(other.rglob("*"))
