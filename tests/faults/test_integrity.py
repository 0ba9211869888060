"""Damaged stores and files, stale resumes and a full disk: one-line errors, rebuilt scenes.

The chain is the real one on small inputs: two hand-made ScanNet scenes -> sample-frames ->
extract-tokens (the tiny VLM) -> encode-targets (a random autoencoder); export-gaussians on
the wall scenes with a random splat model. Each fault is made by hand on a copy of a
finished output, then the command that reads it (or the one that made it) is run.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from cli_harness import digest, error_line
from freesplat.wall import tiny_params, write_scene
from PIL import Image
from scannet_factory import make_scene

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.scan_manifest import build_manifest, read_manifest, write_manifest
from pipeline.artifacts.views import read_views
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, save_autoencoder
from pipeline.core.errors import InputError
from pipeline.core.params import SECTIONS
from pipeline.freesplat.data import open_scene
from pipeline.freesplat.model import FreeSplat, save_model
from pipeline.stages import encode_targets, export_gaussians, extract_tokens, sample_frames
from pipeline.stages import make_tiny_vlm as tiny_vlm
from pipeline.vlm.extraction import ExtractTokensParams

SCENES = ("scene0000_00", "scene0001_00")
SAMPLE = sample_frames.SampleFramesParams(count=3)
CORPUS = "What colour is the chair? red\nHow many tables are there? two\n" * 20


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """scenes/, models/tiny (VLM), views/, tokens/, ae/ and targets/ of two scenes."""
    root = tmp_path_factory.mktemp("chain")
    for scene in SCENES:
        make_scene(root / "scenes" / scene, n_frames=6)
    corpus = root / "qa.txt"
    corpus.write_text(CORPUS)
    vlm = tiny_vlm.run(tiny_vlm.TinyVLMParams(), corpus, root / "models" / "tiny")
    scans = root / "scans.json"
    write_manifest(scans, build_manifest(root / "scenes", sorted((root / "scenes").iterdir())))
    sample_frames.run(SAMPLE, read_manifest(scans), root / "views")
    params = ExtractTokensParams(model=str(vlm), batch_size=2)
    extract_tokens.run(params, root / "views", scans, root / "tokens", device="cpu")
    torch.manual_seed(0)
    config = AutoencoderConfig(in_dim=64, encoder_dims=(32, 8), decoder_dims=(32,))
    save_autoencoder(Autoencoder(config).eval(), root / "ae")
    encode(root, root / "targets")
    (root / "params.yaml").write_text(
        f"sample_frames:\n  count: 3\nextract_tokens:\n  batch_size: 2\n  model: {vlm}\n"
        "encode_targets: {}\nscenes: {}\nreleased: {}\ndistributed: {}\n"
        "train_ae:\n  encoder_dims: [32, 8]\n  decoder_dims: [32]\n  epochs: 1\n"
    )
    return root


def encode(root: Path, out: Path) -> list[Path]:
    """encode-targets on `root`'s views, scans and autoencoder, with the tiny VLM."""
    model, params = str(root / "models" / "tiny"), encode_targets.EncodeTargetsParams()
    scans = root / "scans.json"
    return encode_targets.run(params, root / "views", scans, model, None, "auto", root / "ae",
                              out, "cpu")  # fmt: skip


def copy(chain: Path, tmp_path: Path, *names: str) -> Path:
    """`names` of the chain copied into `tmp_path`, with its params, scans and scenes."""
    for name in (*names, "scenes"):
        shutil.copytree(chain / name, tmp_path / name, dirs_exist_ok=name == "scenes")
    scans = build_manifest(tmp_path / "scenes", sorted((tmp_path / "scenes").iterdir()))
    write_manifest(tmp_path / "scans.json", scans)
    shutil.copy(chain / "params.yaml", tmp_path / "params.yaml")
    return tmp_path


def flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def extract_args(root: Path) -> list[str]:
    return ["extract-tokens", "--views", str(root / "views"), "--scans", str(root / "scans.json"),
            "--out", str(root / "tokens2"),
            "--model", str(root / "models" / "tiny"), "--params", str(root / "params.yaml"),
            "--device", "cpu"]  # fmt: skip


def train_ae_args(root: Path) -> list[str]:
    """train-ae: what reads the token stores."""
    return ["train-ae", "--tokens", str(root / "tokens"), "--out", str(root / "ae2"),
            "--live", str(root / "live"), "--params", str(root / "params.yaml"),
            "--device", "cpu"]  # fmt: skip


def encode_args(root: Path) -> list[str]:
    """encode-targets: what reads the autoencoder (and the views and scans)."""
    return ["encode-targets", "--views", str(root / "views"), "--scans", str(root / "scans.json"),
            "--ae", str(root / "ae"), "--out", str(root / "targets2"),
            "--params", str(root / "params.yaml"), "--device", "cpu"]  # fmt: skip


# ------------------------------------------------------------------------------------------
# a deleted shard: an error naming the array and shard, and a rerun rebuilds that scene


def test_deleted_views_shard_is_named_and_rebuilt(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "models")
    store = root / "views" / f"{SCENES[1]}.zarr"
    (store / "rgb" / "c" / "0" / "0" / "0" / "0").unlink()  # all its frames: one shard
    assert error_line(extract_args(root)) == (
        f"{store}: damaged views store: array 'rgb' shard c/0/0/0/0 is missing "
        "(deleted or never written)"
    )
    assert [p.name for p in (root / "tokens2").iterdir()] == [f"{SCENES[0]}.zarr"]  # finished
    written = sample_frames.run(SAMPLE, chain / "scenes", root / "views")
    assert written == [store]
    assert digest(root / "views") == digest(chain / "views")


def test_deleted_token_shard_is_named_and_rebuilt(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "tokens", "ae")
    store = root / "tokens" / f"{SCENES[0]}.zarr"
    (store / "tokens" / "c" / "2" / "0" / "0").unlink()  # a shard of one frame
    assert error_line(train_ae_args(root)) == (
        f"{store}: damaged token store: array 'tokens' shard c/2/0/0 is missing "
        "(deleted or never written)"
    )
    params = ExtractTokensParams(model=str(chain / "models/tiny"), batch_size=2)
    written = extract_tokens.run(params, root / "views", root / "scans.json", root / "tokens",
                                 device="cpu")  # fmt: skip
    assert written == [store]
    assert digest(root / "tokens") == digest(chain / "tokens")


def test_deleted_targets_shard_is_named_and_rebuilt(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "tokens", "ae", "targets", "models")
    store = root / "targets" / f"{SCENES[1]}.zarr"
    (store / "codes" / "c" / "0" / "0" / "0" / "0").unlink()
    with pytest.raises(InputError) as err:
        open_scene(root / "views" / f"{SCENES[1]}.zarr", store)
    assert str(err.value) == (
        f"{store}: damaged targets store: array 'codes' shard c/0/0/0/0 is missing "
        "(deleted or never written)"
    )
    written = encode(root, root / "targets")
    assert written == [store]
    assert digest(root / "targets") == digest(chain / "targets")


def test_a_deleted_array_is_not_done(chain: Path, tmp_path: Path):
    """The fault of a store left without its arrays but with a valid stamp: rebuilt."""
    root = copy(chain, tmp_path, "views")
    store = root / "views" / f"{SCENES[0]}.zarr"
    shutil.rmtree(store / "depth")
    assert sample_frames.run(SAMPLE, chain / "scenes", root / "views") == [store]
    assert digest(root / "views") == digest(chain / "views")


# ------------------------------------------------------------------------------------------
# flipped bytes


def test_flipped_bytes_in_a_views_chunk_fail_their_checksum(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "models")
    store = root / "views" / f"{SCENES[0]}.zarr"
    flip(store / "rgb" / "c" / "0" / "0" / "0" / "0", 40)  # in the shard's first frame
    where = "array 'rgb' shard c/0/0/0/0 inner chunk 0"
    with pytest.raises(InputError) as err:  # what train-splat and export-gaussians read
        read_views(store)
    assert str(err.value) == f"{store}: {where} fails its CRC32C checksum (damaged)"
    assert sample_frames.run(SAMPLE, chain / "scenes", root / "views") == [store]  # not done
    assert digest(root / "views") == digest(chain / "views")


def test_flipped_bytes_in_a_token_chunk_fail_their_checksum(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "tokens", "ae")
    store = root / "tokens" / f"{SCENES[1]}.zarr"
    flip(store / "tokens" / "c" / "1" / "0" / "0", 100)  # a shard of one frame
    line = error_line(train_ae_args(root))
    where = "array 'tokens' shard c/1/0/0 inner chunk 0"
    assert line == f"{store}: {where} fails its CRC32C checksum (damaged)"
    assert not (root / "ae2").exists()


# ------------------------------------------------------------------------------------------
# the Gaussians Parquet


@pytest.fixture(scope="module")
def walls(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """views/ of two wall scenes, a random splat model in splat/, and their export."""
    root = tmp_path_factory.mktemp("walls")
    for name in ("wall0000_00", "wall0001_00"):
        write_scene(root, name, frames=4, code_dim=8)
    torch.manual_seed(0)
    model = FreeSplat(dataclasses.replace(tiny_params().model, code_dim=8))
    save_model(model.eval(), root / "splat")
    export(root, root)
    return root


def export(root: Path, out: Path) -> list[Path]:
    return export_gaussians.run(
        export_gaussians.ExportGaussiansParams(preview_views=1, preview_scale=1),
        root / "views", root / "splat", out / "gaussians", out / "previews", device="cpu",
    )  # fmt: skip


def defaults_file(folder: Path) -> Path:
    """A params file with every section empty (`{}`), so every stage runs on its defaults;
    beside `folder`, not in it (the tests compare the folder's files before and after)."""
    path = folder.parent / f"{folder.name}-defaults.yaml"
    path.write_text("".join(f"{section}: {{}}\n" for section in sorted(SECTIONS)))
    return path


def export_args(root: Path, out: Path) -> list[str]:
    return ["export-gaussians", "--views", str(root / "views"), "--splat", str(root / "splat"),
            "--out", str(out / "gaussians"), "--previews", str(out / "previews"),
            "--params", str(defaults_file(out)), "--device", "cpu"]  # fmt: skip


def test_changed_codes_with_the_old_metadata_are_caught(walls: Path, tmp_path: Path):
    """Three rows' codes changed, the metadata kept (what a flip that still decodes does)."""
    path = tmp_path / "g.parquet"
    table = pq.read_table(walls / "gaussians" / "wall0000_00.parquet")
    codes = read_parquet(walls / "gaussians" / "wall0000_00.parquet", ["codes"])["codes"].copy()
    codes[[3, 50, 99]] += 0.25
    column = pa.FixedSizeListArray.from_arrays(pa.array(codes.reshape(-1)), codes.shape[1])
    pq.write_table(table.set_column(table.schema.get_field_index("code"), "code", column), path)
    np.testing.assert_array_equal(read_parquet(path, ["means"])["means"],
                                  table.select(["x", "y", "z"]).to_pandas().to_numpy())  # fmt: skip
    with pytest.raises(InputError) as err:
        read_parquet(path, ["codes"])
    assert str(err.value) == f"{path}: column code does not match its content hash (damaged)"


def test_flipped_bytes_in_a_gaussians_file_are_one_line_and_rebuilt(walls: Path, tmp_path: Path):
    root = tmp_path
    shutil.copytree(walls / "gaussians", root / "gaussians")
    shutil.copytree(walls / "previews", root / "previews")
    path = root / "gaussians" / "wall0001_00.parquet"
    column = pq.ParquetFile(path).metadata.row_group(0).column(1)  # x: the fps sampler reads it
    assert column.path_in_schema == "x"  # after gaussian_id
    flip(path, column.data_page_offset + column.total_compressed_size // 2)
    line = error_line(["select-tokens", "--gaussians", str(root / "gaussians"), "--out",
                       str(root / "selected"), "--sampler", "fps", "--params",
                       str(defaults_file(root))])  # fmt: skip
    assert line.startswith(f"{path}: ") and "damaged" in line
    assert [p.name for p in (root / "selected").iterdir()] == ["wall0000_00.parquet"]
    assert export(walls, root) == [path]
    assert digest(root / "gaussians") == digest(walls / "gaussians")


# ------------------------------------------------------------------------------------------
# a changed frame of the same size


def test_a_frame_changed_to_the_same_size_is_resampled(chain: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "scenes")
    scene = root / "scenes" / SCENES[0]
    frame = int(read_views(root / "views" / f"{SCENES[0]}.zarr").frame_ids[0])
    color = scene / "color" / f"{frame}.jpg"
    size = color.stat().st_size
    buffer = io.BytesIO()
    Image.new("RGB", Image.open(color).size, (200, 30, 30)).save(buffer, "JPEG", quality=90)
    assert len(buffer.getvalue()) < size
    color.write_bytes(buffer.getvalue().ljust(size, b"\0"))  # bytes after the JPEG's end
    assert color.stat().st_size == size
    store = root / "views" / f"{SCENES[0]}.zarr"
    assert sample_frames.run(SAMPLE, root / "scenes", root / "views") == [store]
    rgb = read_views(store).rgb[0]
    assert np.abs(rgb.astype(int) - [200, 30, 30]).max() < 8
    assert sample_frames.run(SAMPLE, root / "scenes", root / "views") == []


# ------------------------------------------------------------------------------------------
# a full disk in export-gaussians


@pytest.mark.parametrize("writer", ["write_parquet", "write_ply", "write_preview"])
def test_a_full_disk_leaves_no_lone_file(walls: Path, tmp_path: Path, monkeypatch, writer: str):
    def full(path, *args, **kwargs):
        Path(path).write_bytes(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export_gaussians, writer, full)
    suffix = {"write_parquet": ".parquet", "write_ply": ".ply", "write_preview": ".png"}[writer]
    folder = "previews" if writer == "write_preview" else "gaussians"
    line = error_line(export_args(walls, tmp_path))
    assert line == f"{tmp_path / folder / ('wall0000_00' + suffix)}: cannot write it " \
        "(No space left on device)"  # fmt: skip
    assert digest(tmp_path) == {}


def test_a_full_disk_keeps_the_finished_export(walls: Path, tmp_path: Path, monkeypatch):
    """A rerun for a new model that fails midway leaves the old, matching files in place."""
    shutil.copytree(walls / "gaussians", tmp_path / "gaussians")
    shutil.copytree(walls / "previews", tmp_path / "previews")
    before = digest(tmp_path)
    splat = tmp_path / "splat"
    torch.manual_seed(1)
    save_model(FreeSplat(dataclasses.replace(tiny_params().model, code_dim=8)).eval(), splat)

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export_gaussians, "write_parquet", full)
    args = export_args(walls, tmp_path)
    args[args.index("--splat") + 1] = str(splat)
    assert error_line(args).endswith("cannot write it (No space left on device)")
    assert digest(tmp_path).items() >= before.items()
    assert {p.name for p in tmp_path.rglob(".*")} == set()


# ------------------------------------------------------------------------------------------
# damaged weights, configs and zarr metadata


def test_truncated_or_garbled_weights_and_configs(chain: Path, walls: Path, tmp_path: Path):
    root = copy(chain, tmp_path, "views", "tokens", "ae", "models")
    cases = [
        (root / "ae" / "model.safetensors", encode_args(root)),
        (root / "models" / "tiny" / "model.safetensors", extract_args(root)),
    ]
    shutil.copytree(walls / "splat", root / "splat")
    cases.append((root / "splat" / "model.safetensors", export_args(walls, root)))
    cases[-1][1][cases[-1][1].index("--splat") + 1] = str(root / "splat")
    for weights, args in cases:
        good = weights.read_bytes()
        weights.write_bytes(good[: len(good) - 100])
        line = error_line(args)
        assert line.startswith(f"{weights}: not a readable safetensors file ("), line
        weights.write_bytes(good)
        config = weights.with_name("config.json")
        kept = config.read_text()
        config.write_text('{"format": ')
        assert error_line(args).startswith(f"{config}: not valid JSON ("), args[0]
        config.write_text("[1, 2]")
        assert error_line(args) == f"{config}: expected a JSON object, found list"
        config.write_text(kept)
    assert not (root / "tokens2").exists() and not (root / "targets2").exists()


@pytest.mark.parametrize("member", ["", "tokens"])
def test_garbled_zarr_json_is_one_line(chain: Path, tmp_path: Path, member: str):
    root = copy(chain, tmp_path, "views", "tokens", "ae", "models")
    meta = root / "tokens" / f"{SCENES[0]}.zarr" / member / "zarr.json"
    meta.write_text("{not json")
    line = error_line(train_ae_args(root))
    assert line.startswith(f"{meta}: not valid zarr metadata ("), line
    views_meta = root / "views" / f"{SCENES[1]}.zarr" / "zarr.json"
    views_meta.write_bytes(b"\x00\xff garbage")
    assert error_line(extract_args(root)).startswith(f"{views_meta}: not valid zarr metadata (")
