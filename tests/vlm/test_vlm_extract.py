"""The extract-tokens stage: the token sample decoded from the scans, zarr round trip,
byte-identical reruns, resume, sharding, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from sampled_scenes import sample_scenes

from pipeline.artifacts.scan_manifest import read_manifest
from pipeline.artifacts.scannet import read_color
from pipeline.artifacts.tokens import open_tokens
from pipeline.artifacts.vlm_frames import vlm_frame
from pipeline.core.distributed import Shard
from pipeline.core.errors import InputError
from pipeline.stages import extract_tokens as stage
from pipeline.vlm.extraction import ExtractTokensParams
from pipeline.vlm.model import VLM

SCENES = ["scene0000_00", "scene0001_00"]


def params(tiny_dir: Path, **changes) -> ExtractTokensParams:
    return dataclasses.replace(
        ExtractTokensParams(model=str(tiny_dir), batch_size=2, frames=0), **changes
    )


def run(params: ExtractTokensParams, views: Path, out: Path, **kwargs) -> list[Path]:
    """The stage on `views`, its frames decoded from the manifest beside it."""
    return stage.run(params, views, views.parent / "scans.json", out, device="cpu", **kwargs)


def files(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def mtimes(store: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}


def test_round_trip_matches_the_model(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    out = tmp_path / "tokens"
    written = run(params(tiny_dir), views_dir, out)
    assert [p.name for p in written] == [f"{s}.zarr" for s in SCENES]
    model = VLM.load(str(tiny_dir))
    manifest = read_manifest(views_dir.parent / "scans.json")
    for scene, n in zip(SCENES, (5, 3), strict=True):
        store = open_tokens(out / f"{scene}.zarr", dim=64, model=str(tiny_dir))
        assert store.tokens.shape == (n, 729, 64) and store.tokens.dtype == np.float16
        assert store.tokens.chunks == (1, 729, 64)
        views = zarr.open_group(views_dir / f"{scene}.zarr", mode="r")
        np.testing.assert_array_equal(store.frame_ids, views["frame_ids"][...])
        scan = manifest.open(scene)  # the frames as the processor would see them
        pixels = np.stack([vlm_frame(read_color(scan, int(i)), 384) for i in store.frame_ids])
        expected = model.image_tokens(pixels).to(torch.float16).numpy()
        np.testing.assert_array_equal(store.tokens[...], expected)
        attrs = store.attrs
        assert attrs["grid"] == [27, 27] and attrs["vision_feature_layer"] == -1
        assert attrs["model"] == str(tiny_dir) and attrs["revision"] is None
        assert attrs["scene_id"] == scene and attrs["dtype"] == "float16"
        assert attrs["compute_dtype"] == "float32"  # the CPU forward pass; stored as float16
    assert not list(out.glob(".*"))  # no temporaries left


def test_the_token_sample_is_spaced_over_the_pool(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    """`frames: 2` of a 5-frame pool: rows floor((i + 1/2) 5 / 2) = 1 and 3, and their
    tokens are the ones every frame would have."""
    run(params(tiny_dir), views_dir, tmp_path / "all")
    run(params(tiny_dir, frames=2), views_dir, tmp_path / "two")
    every = open_tokens(tmp_path / "all" / "scene0000_00.zarr")
    two = open_tokens(tmp_path / "two" / "scene0000_00.zarr")
    assert two.frame_ids.tolist() == every.frame_ids[[1, 3]].tolist()
    np.testing.assert_array_equal(two.tokens[...], every.tokens[[1, 3]])


def test_two_runs_are_byte_identical(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    run(params(tiny_dir), views_dir, tmp_path / "a")
    run(params(tiny_dir, batch_size=3, decode_workers=1), views_dir, tmp_path / "b")
    assert files(tmp_path / "a") == files(tmp_path / "b")


def test_resume_after_a_crash_mid_scene(
    tiny_dir: Path, views_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    out = tmp_path / "tokens"
    real = VLM.image_tokens
    calls = {"n": 0}

    def crash_on_fourth_batch(self, rgb):
        calls["n"] += 1
        if calls["n"] == 4:  # scene 0 takes batches 1-3; scene 1 dies in its first
            raise RuntimeError("simulated crash")
        return real(self, rgb)

    monkeypatch.setattr(VLM, "image_tokens", crash_on_fourth_batch)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(params(tiny_dir), views_dir, out)
    monkeypatch.setattr(VLM, "image_tokens", real)
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr"]
    # A SIGKILL leaves the temporary behind: the next run removes it and redoes the scene.
    leftover = out / ".scene0001_00.zarr.tmp-424242"
    (leftover / "tokens").mkdir(parents=True)
    (leftover / "zarr.json").write_text("{}")
    before = mtimes(out / "scene0000_00.zarr")
    written = run(params(tiny_dir), views_dir, out)
    assert [p.name for p in written] == ["scene0001_00.zarr"]
    assert mtimes(out / "scene0000_00.zarr") == before  # finished scene skipped
    assert not leftover.exists()
    fresh = tmp_path / "fresh"
    run(params(tiny_dir), views_dir, fresh)
    assert files(out) == files(fresh)
    # Same inputs again: nothing to do. Other params or other views: redone.
    assert run(params(tiny_dir), views_dir, out) == []
    assert len(run(params(tiny_dir, codec="none"), views_dir, out)) == 2
    sample_scenes(views_dir.parent, {"scene0001_00": 4})  # another scan: resampled, redone
    written = run(params(tiny_dir, codec="none"), views_dir, out)
    assert [p.name for p in written] == ["scene0001_00.zarr"]


def test_a_changed_model_redoes_every_scene(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    import shutil

    model = tmp_path / "model"
    shutil.copytree(tiny_dir, model)
    out = tmp_path / "tokens"
    run(params(model), views_dir, out)
    assert run(params(model), views_dir, out) == []
    (model / "generation_config.json").write_text('{"do_sample": false}')
    assert len(run(params(model), views_dir, out)) == 2


def test_scenes_are_sharded_by_rank(
    tiny_dir: Path, views_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    sample_scenes(views_dir.parent, {"scene0002_00": 2})
    out = tmp_path / "tokens"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert Shard.from_env() == Shard(1, 2)
    one = run(params(tiny_dir), views_dir, out)
    assert [p.stem for p in one] == ["scene0001_00"]
    zero = run(params(tiny_dir), views_dir, out, shard=Shard(0, 2))
    assert [p.stem for p in zero] == ["scene0000_00", "scene0002_00"]


def test_stale_stores_are_kept_unless_pruned(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    out = tmp_path / "tokens"
    run(params(tiny_dir), views_dir, out)
    import shutil

    shutil.rmtree(views_dir / "scene0001_00.zarr")
    assert run(params(tiny_dir), views_dir, out) == []
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr", "scene0001_00.zarr"]
    assert run(params(tiny_dir), views_dir, out, prune=True) == []
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr"]


def test_views_of_another_version_of_the_scan_are_refused(
    tiny_dir: Path, views_dir: Path, tmp_path: Path
):
    """A scan re-indexed after sample-frames ran (its views are stale): one line naming the
    views store, nothing written."""
    from typer.testing import CliRunner

    from pipeline.cli import app

    root = views_dir.parent
    (root / "scenes" / "scene0000_00" / "pose" / "0.txt").write_text(
        "1 0 0 0.5\n0 1 0 0\n0 0 1 1.5\n0 0 0 1\n"
    )
    args = ["index-scans", "--scenes-root", str(root / "scenes"), "--out", str(root / "scans.json")]
    assert CliRunner().invoke(app, [*args, "--params", str(root / "sample.yaml")]).exit_code == 0
    out = tmp_path / "tokens"
    with pytest.raises(InputError, match="sampled from another version of scan") as err:
        run(params(tiny_dir), views_dir, out)
    assert "scene0000_00.zarr" in str(err.value) and "\n" not in str(err.value)
    assert not out.exists() or not any(out.iterdir())


def test_missing_inputs_are_one_line_errors(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    with pytest.raises(InputError, match="folder of views stores not found"):
        run(params(tiny_dir), tmp_path / "nope", tmp_path / "t")
    with pytest.raises(InputError, match="model directory not found"):
        run(params(tmp_path / "no-model"), views_dir, tmp_path / "t")
    with pytest.raises(InputError, match="codec must be"):
        run(params(tiny_dir, codec="gzip"), views_dir, tmp_path / "t")


def test_downstream_checks_d_and_model(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    out = tmp_path / "tokens"
    run(params(tiny_dir), views_dir, out, only_scene="scene0000_00")
    store = out / "scene0000_00.zarr"
    with pytest.raises(InputError, match="D = 64 but 3584 is expected") as err:
        open_tokens(store, dim=3584)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="not 'llava-hf/llava-onevision-qwen2-7b-ov-hf'"):
        open_tokens(store, model="llava-hf/llava-onevision-qwen2-7b-ov-hf")
    with pytest.raises(InputError, match="not a token store"):
        open_tokens(views_dir / "missing.zarr")
    with pytest.raises(InputError, match="lacks the array 'tokens'"):
        open_tokens(views_dir / "scene0000_00.zarr")
