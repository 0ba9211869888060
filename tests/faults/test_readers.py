"""Faults of the readers of user files and artifacts: bad bytes and byte-order marks, JSON
nested too deep, 5 million references, codes wider than their metadata, garbled or
duplicated selections, a NaN radius, NaN or integer weights, 8-bit depth, a flipped zarr
chunk and a read-only output. Each is one line naming the file (exit 2 from the CLI),
never a traceback or a hang, and leaves the files as they were."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from freesplat.test_released import small_ae_checkpoint
from PIL import Image
from released_weights import lightning_checkpoint, rule_state, small_encoder_keys
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.artifacts import qa
from pipeline.artifacts.gaussians import GaussianTable, write_parquet
from pipeline.artifacts.scannet import open_scene
from pipeline.artifacts.selected import read_selected, selection_table
from pipeline.artifacts.tables import write_table
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.artifacts.views import read_views
from pipeline.artifacts.zarr_groups import open_store
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, save_autoencoder
from pipeline.cli import app
from pipeline.core import atomic
from pipeline.core.errors import InputError
from pipeline.core.weights import read_json_object
from pipeline.metrics.readers import MAX_REFERENCES
from pipeline.stages import answer, ask, evaluate, make_tiny_vlm, sample_frames

runner = CliRunner()
SCENE = "scene0000_00"
DEEP = "[" * 200_000 + "]" * 200_000
RECORD = {"question_id": "q1", "scene_id": SCENE, "question": "What colour?", "answers": ["red"]}
PREDICTION = {"question_id": "q1", "prediction": "red"}


def digest(root: Path) -> dict[str, str]:
    """Every file under `root`, hidden ones too, by relative path -> SHA-256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def error_line(args: list[str], root: Path) -> str:
    """Exit 2, no traceback, one stderr line, nothing under `root` changed; that line
    without its `splattalk <cmd>: error: `."""
    before = digest(root)
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"splattalk {args[0]}: error: "), result.stderr
    assert digest(root) == before
    return lines[0].removeprefix(f"splattalk {args[0]}: error: ")


def params(root: Path, text: str) -> Path:
    path = root / "params.yaml"
    path.write_text(text)
    return path


def score_args(root: Path, predictions: Path, annotations: Path) -> list[str]:
    return ["score", "--dataset", "scanqa", "--predictions", str(predictions),
            "--annotations", str(annotations), "--out", str(root / "out" / "m.json"),
            "--params", str(params(root, "score: {}\n"))]  # fmt: skip


def jsonl(path: Path, *records: object) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


# ------------------------------------------------------------------------------------------
# 1. bad bytes and byte-order marks in every text reader


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scenes")
    make_scene(root / SCENE, n_frames=3)
    return root


def index_args(scenes: Path, root: Path, *extra: str) -> list[str]:
    text = "scenes:\n  splits: [val]\n"
    return ["index-scans", "--scenes-root", str(scenes), "--out", str(root / "scans.json"),
            "--params", str(params(root, text)), *extra]  # fmt: skip


def test_a_split_file_of_bad_bytes_is_one_line(scenes: Path, tmp_path: Path):
    split = tmp_path / "splits" / "scannetv2_val.txt"
    split.parent.mkdir()
    data = f"{SCENE}\nscene\xff0001_00\n".encode("latin-1")
    split.write_bytes(data)
    args = index_args(scenes, tmp_path, "--splits-root", str(split.parent))
    assert error_line(args, tmp_path) == f"{split}: not valid UTF-8 (byte {data.index(0xFF) + 1})"


def test_a_split_file_with_a_bom_finds_its_first_scene(scenes: Path, tmp_path: Path):
    split = tmp_path / "splits" / "scannetv2_val.txt"
    split.parent.mkdir()
    split.write_bytes(b"\xef\xbb\xbf" + f"{SCENE}\n".encode())
    result = runner.invoke(app, index_args(scenes, tmp_path, "--splits-root", str(split.parent)))
    assert result.exit_code == 0, result.output
    assert SCENE in (tmp_path / "scans.json").read_text()


@pytest.mark.parametrize("reader", ["scanqa", "msqa", "sqa3d questions", "sqa3d annotations"])
def test_benchmark_files_of_bad_bytes_are_one_line(tmp_path: Path, reader: str):
    bad = tmp_path / "bad.json"
    data = b'[{"question": "caf\xe9"}]'
    bad.write_bytes(data)
    good = tmp_path / "annotations.json"
    good.write_text('{"annotations": []}')
    read = {
        "scanqa": lambda: qa.read_scanqa(bad),
        "msqa": lambda: qa.read_msqa(bad),
        "sqa3d questions": lambda: qa.read_sqa3d(bad, good),
        "sqa3d annotations": lambda: qa.read_sqa3d_annotations(bad),
    }[reader]
    with pytest.raises(InputError) as err:
        read()
    assert str(err.value) == f"{bad}: not valid UTF-8 (byte {data.index(0xE9) + 1})"


def test_annotations_and_predictions_with_a_bom_are_scored(tmp_path: Path):
    bom = b"\xef\xbb\xbf"
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_bytes(bom + json.dumps([RECORD]).encode())
    predictions = tmp_path / "p.jsonl"
    predictions.write_bytes(bom + json.dumps(PREDICTION).encode() + b"\n")
    result = runner.invoke(app, score_args(tmp_path, predictions, annotations))
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "out" / "m.json").read_text())["EM@1"] == 100.0


def test_bad_bytes_in_annotations_through_score_are_one_line(tmp_path: Path):
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_bytes(json.dumps([RECORD]).encode().replace(b"red", b"r\xffd"))
    predictions = jsonl(tmp_path / "p.jsonl", PREDICTION)
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert line == f"{annotations}: not valid UTF-8 (byte {json.dumps([RECORD]).index('red') + 2})"


def test_other_text_readers_decode_utf8_with_one_line(tmp_path: Path):
    """The answers file evaluate reads, a model's config.json, the tokenizer corpus, a
    ScanNet pose file and a Parquet file's metadata."""
    bad = b'{"scene_id": "caf\xe9"}\n'
    answers, config, corpus = (tmp_path / n for n in ("a.jsonl", "config.json", "c.jsonl"))
    for path in (answers, config, corpus):
        path.write_bytes(bad)
    readers = [
        lambda: evaluate.answered_scenes(answers),
        lambda: read_json_object(config),
        lambda: make_tiny_vlm.corpus_texts(corpus),
    ]
    for read in readers:
        with pytest.raises(InputError, match=r": not valid UTF-8 \(byte 18\)$"):
            read()
    pose = make_scene(tmp_path / SCENE, n_frames=1) / "pose" / "0.txt"
    pose.write_bytes(pose.read_bytes().replace(b" ", b"\xa0", 1))
    with pytest.raises(InputError) as err:
        open_scene(pose.parent.parent)
    byte = pose.read_bytes().index(0xA0) + 1
    assert str(err.value) == f"{pose}: not valid UTF-8 (byte {byte})"
    selected = selection(tmp_path / "s.parquet", np.arange(TOKENS_PER_BLOCK), "1")
    table = pq.read_table(selected)
    pq.write_table(table.replace_schema_metadata({b"n_blocks": b"\xff1"}), selected)
    with pytest.raises(InputError) as err:
        read_selected(selected)
    assert str(err.value) == f"{selected}: its metadata is not valid UTF-8 (byte 1)"


def test_an_answer_holding_a_line_separator_is_one_answers_line(tmp_path: Path):
    """U+2028 is written raw (`ensure_ascii=False`); it does not end a JSONL line."""
    answers = tmp_path / "a.jsonl"
    line = json.dumps({"scene_id": SCENE, "answer": "a\u2028b"}, ensure_ascii=False)
    answers.write_text(line + "\n", encoding="utf-8")
    assert evaluate.answered_scenes(answers) == {SCENE}


def test_a_part_file_torn_inside_a_character_resumes(tmp_path: Path):
    part = tmp_path / ".scanqa.jsonl.part-0-of-1"
    done = json.dumps({"question_id": "q1", "answer": "café"}, ensure_ascii=False)
    torn = json.dumps({"question_id": "q2", "answer": "café"}, ensure_ascii=False).encode()
    head = json.dumps({"fingerprint": "f"})
    part.write_bytes(f"{head}\n{done}\n".encode() + torn[: torn.index(b"\xc3") + 1])
    assert answer._done_lines(part, "f") == [done]


# ------------------------------------------------------------------------------------------
# 2. JSON nested 200,000 deep


def test_json_nested_too_deep_is_one_line_in_score(tmp_path: Path):
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_text(json.dumps([RECORD]))
    predictions = tmp_path / "p.jsonl"
    predictions.write_text(DEEP + "\n")
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert line == (
        f"{predictions}:1: not valid JSON (nested too deep to parse); "
        "--skip-bad-lines skips such lines"
    )
    annotations.write_text(DEEP)
    jsonl(predictions, PREDICTION)
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert line == f"{annotations}: not valid JSON (nested too deep to parse)"


def test_json_nested_too_deep_is_one_line_in_other_readers(tmp_path: Path):
    path = tmp_path / "deep.jsonl"
    path.write_text(DEEP + "\n")
    readers = [
        (lambda: evaluate.answered_scenes(path), f"{path}:1"),
        (lambda: read_json_object(path), f"{path}"),
        (lambda: make_tiny_vlm.corpus_texts(path), f"{path}:1"),
    ]
    for read, where in readers:
        with pytest.raises(InputError) as err:
            read()
        assert str(err.value) == f"{where}: not valid JSON (nested too deep to parse)"


def test_a_zarr_json_nested_too_deep_is_one_line(tmp_path: Path, scenes: Path):
    sample_frames.run(sample_frames.SampleFramesParams(count=2), scenes, tmp_path)
    meta = tmp_path / f"{SCENE}.zarr" / "zarr.json"
    meta.write_text('{"zarr_format": 3, "node_type": "group", "attributes": ' + DEEP + "}")
    with pytest.raises(InputError) as err:
        open_store(meta.parent, "views store", ())
    assert str(err.value) == f"{meta}: not valid zarr metadata (nested too deep to parse)"


# ------------------------------------------------------------------------------------------
# 3. references are capped as predictions are


def test_five_million_references_are_one_line_and_fast(tmp_path: Path):
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_text(json.dumps([{**RECORD, "answers": ["red"] * 5_000_000}]))
    predictions = jsonl(tmp_path / "p.jsonl", PREDICTION)
    start = time.monotonic()
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert time.monotonic() - start < 30  # uncapped, it never returned
    assert line == f"{annotations}[0]: 5000000 answers (at most {MAX_REFERENCES})"


def test_a_10_mb_reference_is_one_line(tmp_path: Path):
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_text(json.dumps([{**RECORD, "answers": ["red", "r" * 10_000_000]}]))
    predictions = jsonl(tmp_path / "p.jsonl", PREDICTION)
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert line == f"{annotations}[0]: an answer of 10000000 characters (at most 1000)"


# ------------------------------------------------------------------------------------------
# 4-7. Gaussians, selections and the ask region


def gaussians(n: int, code_dim: int) -> GaussianTable:
    rng = np.random.default_rng(0)
    return GaussianTable(
        means=rng.uniform(0, 5, (n, 3)),
        quats=np.tile([1.0, 0, 0, 0], (n, 1)),
        scales=np.full((n, 3), 0.05),
        opacities=rng.uniform(0.1, 1, n),
        colors=rng.uniform(0, 1, (n, 3)),
        codes=rng.standard_normal((n, code_dim)),
    )


def test_codes_wider_than_their_metadata_are_one_line(tmp_path: Path):
    """A file whose code column is 8 wide and whose `code_dim` says 4 (what the 4-d
    autoencoder decodes): the entropy sampler's matmul failed with a traceback."""
    path = tmp_path / "gaussians" / f"{SCENE}.parquet"
    write_parquet(path, gaussians(TOKENS_PER_BLOCK + 10, 8), SCENE, "x")
    table = pq.read_table(path)
    write_table(path, table.replace_schema_metadata({**table.schema.metadata, b"code_dim": b"4"}))
    config = AutoencoderConfig(in_dim=16, encoder_dims=(8, 4), decoder_dims=(8,))
    save_autoencoder(Autoencoder(config).eval(), tmp_path / "ae")
    args = ["select-tokens", "--gaussians", str(path.parent), "--out", str(tmp_path / "sel"),
            "--ae", str(tmp_path / "ae"), "--sampler", "entropy", "--device", "cpu",
            "--params", str(params(tmp_path, "select_tokens:\n  n_blocks: 1\n"))]  # fmt: skip
    assert error_line(args, tmp_path) == f"{path}: column code is 8 wide, its code_dim metadata 4"


def selection(path: Path, ids: np.ndarray, n_blocks: str) -> Path:
    meta = {"sampler": "entropy", "n_blocks": n_blocks, "k": str(len(ids))}
    write_table(path, selection_table(ids, np.zeros(len(ids), np.float32), meta))
    return path


@pytest.mark.parametrize("n_blocks", ["banana", "-1", "0", "1.5", "١"])
def test_n_blocks_that_is_not_a_positive_integer_is_one_line(tmp_path: Path, n_blocks: str):
    path = selection(tmp_path / f"{SCENE}.parquet", np.arange(TOKENS_PER_BLOCK), n_blocks)
    expected = f"{path}: selected-tokens metadata n_blocks {n_blocks!r} is not an integer > 0"
    with pytest.raises(InputError) as err:
        read_selected(path)
    assert str(err.value) == expected
    with pytest.raises(InputError) as err:  # evaluate's visual_blocks reads it too
        evaluate.visual_blocks(tmp_path, {SCENE})
    assert str(err.value) == expected


def test_a_selection_with_duplicate_ids_is_one_line(tmp_path: Path):
    ids = np.full(2 * TOKENS_PER_BLOCK, 7)  # two blocks of one Gaussian, as the probe's file
    path = selection(tmp_path / f"{SCENE}.parquet", ids, "2")
    with pytest.raises(InputError) as err:
        read_selected(path)
    assert str(err.value) == f"{path}: gaussian_id 7 is selected 1458 times (ids must differ)"


@pytest.mark.parametrize("radius", ["nan", "inf", "-inf", "0", "-1"])
def test_a_radius_that_is_not_positive_and_finite_is_one_line(tmp_path: Path, radius: str):
    args = ["ask", "What is here?", "--scene", SCENE, "--near", "1,1,1", "--radius", radius,
            "--params", str(params(tmp_path, "answer: {}\nlora: {}\n"))]  # fmt: skip
    line = error_line(args, tmp_path)
    assert line == "--radius: --near needs a positive, finite --radius (metres)"
    with pytest.raises(InputError):
        ask.parse_region(near="1,1,1", radius=float(radius))


# ------------------------------------------------------------------------------------------
# 8. import-checkpoint: NaN, inf and integer weights


@pytest.fixture(scope="module")
def released(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    """A small released-layout Lightning checkpoint's state and an autoencoder for it."""
    root = tmp_path_factory.mktemp("released")
    return rule_state(small_encoder_keys(2)), small_ae_checkpoint(root / "best_ckpt.pth")


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        (float("nan"), "holds 1 non-finite values (NaN or inf)"),
        (float("inf"), "holds 1 non-finite values (NaN or inf)"),
        (None, "is int64, not floating point"),
    ],
)
def test_non_finite_or_integer_weights_are_one_line(
    released: tuple[dict, Path], tmp_path: Path, value: float | None, problem: str
):
    state, ae = released
    key = "encoder.to_gaussians.1.weight"
    state = dict(state)
    state[key] = state[key].clone()
    if value is None:
        state[key] = state[key].round().to(torch.int64)
    else:
        state[key][0, 0] = value
    ckpt = tmp_path / "in" / "splattalk.ckpt"
    ckpt.parent.mkdir()
    torch.save(lightning_checkpoint(state), ckpt)
    settings = params(tmp_path / "in", "import_checkpoint:\n  depth_multiplier: 0.06\n")
    args = ["import-checkpoint", "--splattalk", str(ckpt), "--autoencoder", str(ae),
            "--out-splat", str(tmp_path / "splat"), "--out-ae", str(tmp_path / "ae"),
            "--num-views", "2", "--params", str(settings)]  # fmt: skip
    line = error_line(args, tmp_path)
    assert line == f"{ckpt}: tensor {key.removeprefix('encoder.')} {problem}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_an_integer_autoencoder_weight_is_one_line(tmp_path: Path):
    from pipeline.autoencoder.released import convert_autoencoder

    ae = small_ae_checkpoint(tmp_path / "best_ckpt.pth")
    state = torch.load(ae, weights_only=True)
    state["module.decoder.0.weight"] = torch.ones_like(state["module.decoder.0.weight"]).int()
    with pytest.raises(InputError) as err:
        convert_autoencoder(ae, state)
    assert str(err.value) == f"{ae}: tensor decoder.0.weight is int32, not floating point"


# ------------------------------------------------------------------------------------------
# 9. 8-bit depth


def test_an_8_bit_depth_png_is_one_line(tmp_path: Path):
    scene = make_scene(tmp_path / "scenes" / SCENE, n_frames=3)
    for png in (scene / "depth").iterdir():
        Image.fromarray(np.full((24, 32), 200, np.uint8)).save(png)  # 0.2 m if read as mm
    settings = params(tmp_path, "sample_frames:\n  count: 2\nscenes: {}\n")
    args = ["sample-frames", "--scenes-root", str(scene.parent), "--out",
            str(tmp_path / "views"), "--params", str(settings)]  # fmt: skip
    line = error_line(args, tmp_path)
    path, problem = line.split(": ", 1)
    assert Path(path).parent == scene / "depth"
    assert problem == "depth must be a 16-bit single-channel PNG, found mode L"
    assert not (tmp_path / "views").exists()


# ------------------------------------------------------------------------------------------
# 10. a chunk failing its checksum names the store, the array and the chunk


def test_a_flipped_chunk_names_store_array_and_chunk(tmp_path: Path, scenes: Path):
    sample_frames.run(sample_frames.SampleFramesParams(count=2), scenes, tmp_path)
    store = tmp_path / f"{SCENE}.zarr"
    shard = store / "rgb" / "c" / "0" / "0" / "0" / "0"  # every frame's chunk, one file
    data = bytearray(shard.read_bytes())
    data[20] ^= 0xFF  # inside the first frame's chunk
    shard.write_bytes(bytes(data))
    with pytest.raises(InputError) as err:
        read_views(store)
    problem = "array 'rgb' shard c/0/0/0/0 inner chunk 0 fails its CRC32C checksum (damaged)"
    assert str(err.value) == f"{store}: {problem}"


# ------------------------------------------------------------------------------------------
# 11. a read-only output is named, not its hidden lock


def test_a_read_only_mount_names_the_output_not_its_lock(tmp_path: Path, monkeypatch):
    real_open = os.open

    def read_only(path, flags, *args):
        if str(path).endswith(".lock"):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(atomic.os, "open", read_only)
    annotations = tmp_path / "ScanQA_v1.0_val.json"
    annotations.write_text(json.dumps([RECORD]))
    predictions = jsonl(tmp_path / "p.jsonl", PREDICTION)
    line = error_line(score_args(tmp_path, predictions, annotations), tmp_path)
    assert line == f"{tmp_path / 'out' / 'm.json'}: read-only file system"
