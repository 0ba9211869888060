"""The extract-tokens stage: zarr round trip, byte-identical reruns, resume, sharding, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from pipeline.artifacts.tokens import open_tokens
from pipeline.core.distributed import Shard
from pipeline.core.errors import InputError
from pipeline.stages import extract_tokens as stage
from pipeline.vlm.model import VLM

SCENES = ["scene0000_00", "scene0001_00"]


def params(tiny_dir: Path, **changes) -> stage.ExtractTokensParams:
    return dataclasses.replace(
        stage.ExtractTokensParams(model=str(tiny_dir), batch_size=2), **changes
    )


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
    written = stage.run(params(tiny_dir), views_dir, out, device="cpu")
    assert [p.name for p in written] == [f"{s}.zarr" for s in SCENES]
    model = VLM.load(str(tiny_dir))
    for scene, n in zip(SCENES, (5, 3), strict=True):
        store = open_tokens(out / f"{scene}.zarr", dim=64, model=str(tiny_dir))
        assert store.tokens.shape == (n, 729, 64) and store.tokens.dtype == np.float16
        assert store.tokens.chunks == (1, 729, 64)
        views = zarr.open_group(views_dir / f"{scene}.zarr", mode="r")
        np.testing.assert_array_equal(store.frame_ids, views["frame_ids"][...])
        expected = model.image_tokens(views["rgb_vlm"][...]).to(torch.float16).numpy()
        np.testing.assert_array_equal(store.tokens[...], expected)
        attrs = store.attrs
        assert attrs["grid"] == [27, 27] and attrs["vision_feature_layer"] == -1
        assert attrs["model"] == str(tiny_dir) and attrs["revision"] is None
        assert attrs["scene_id"] == scene and attrs["dtype"] == "float16"
        assert attrs["compute_dtype"] == "float32"  # the CPU forward pass; stored as float16
    assert not list(out.glob(".*"))  # no temporaries left


def test_two_runs_are_byte_identical(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    stage.run(params(tiny_dir), views_dir, tmp_path / "a", device="cpu")
    stage.run(params(tiny_dir, batch_size=3), views_dir, tmp_path / "b", device="cpu")
    assert files(tmp_path / "a") == files(tmp_path / "b")


def test_resume_after_a_crash_mid_scene(
    make_views, tiny_dir: Path, views_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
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
        stage.run(params(tiny_dir), views_dir, out, device="cpu")
    monkeypatch.setattr(VLM, "image_tokens", real)
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr"]
    # A SIGKILL leaves the temporary behind: the next run removes it and redoes the scene.
    leftover = out / ".scene0001_00.zarr.tmp-424242"
    (leftover / "tokens").mkdir(parents=True)
    (leftover / "zarr.json").write_text("{}")
    before = mtimes(out / "scene0000_00.zarr")
    written = stage.run(params(tiny_dir), views_dir, out, device="cpu")
    assert [p.name for p in written] == ["scene0001_00.zarr"]
    assert mtimes(out / "scene0000_00.zarr") == before  # finished scene skipped
    assert not leftover.exists()
    fresh = tmp_path / "fresh"
    stage.run(params(tiny_dir), views_dir, fresh, device="cpu")
    assert files(out) == files(fresh)
    # Same inputs again: nothing to do. Other params or other views: redone.
    assert stage.run(params(tiny_dir), views_dir, out, device="cpu") == []
    assert len(stage.run(params(tiny_dir, codec="none"), views_dir, out, device="cpu")) == 2
    make_views(views_dir / "scene0001_00.zarr", 3, seed=7)
    written = stage.run(params(tiny_dir, codec="none"), views_dir, out, device="cpu")
    assert [p.name for p in written] == ["scene0001_00.zarr"]


def test_a_changed_model_redoes_every_scene(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    import shutil

    model = tmp_path / "model"
    shutil.copytree(tiny_dir, model)
    out = tmp_path / "tokens"
    stage.run(params(model), views_dir, out, device="cpu")
    assert stage.run(params(model), views_dir, out, device="cpu") == []
    (model / "generation_config.json").write_text('{"do_sample": false}')
    assert len(stage.run(params(model), views_dir, out, device="cpu")) == 2


def test_scenes_are_sharded_by_rank(
    make_views, tiny_dir: Path, views_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    make_views(views_dir / "scene0002_00.zarr", 2, seed=3)
    out = tmp_path / "tokens"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert Shard.from_env() == Shard(1, 2)
    one = stage.run(params(tiny_dir), views_dir, out, device="cpu")
    assert [p.stem for p in one] == ["scene0001_00"]
    zero = stage.run(params(tiny_dir), views_dir, out, device="cpu", shard=Shard(0, 2))
    assert [p.stem for p in zero] == ["scene0000_00", "scene0002_00"]


def test_stale_stores_are_kept_unless_pruned(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    out = tmp_path / "tokens"
    stage.run(params(tiny_dir), views_dir, out, device="cpu")
    import shutil

    shutil.rmtree(views_dir / "scene0001_00.zarr")
    assert stage.run(params(tiny_dir), views_dir, out, device="cpu") == []
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr", "scene0001_00.zarr"]
    assert stage.run(params(tiny_dir), views_dir, out, device="cpu", prune=True) == []
    assert sorted(p.name for p in out.iterdir()) == ["scene0000_00.zarr"]


@pytest.mark.parametrize(
    ("size", "dtype", "problem"),
    [
        (64, "uint8", "frames are 64x64 but the model's vision tower takes 384x384"),
        (384, "float32", "expected uint8"),
    ],
)
def test_bad_views_are_one_line_errors(
    make_views, tiny_dir: Path, tmp_path: Path, size: int, dtype: str, problem: str
):
    views = tmp_path / "views"
    make_views(views / "scene0000_00.zarr", 2, seed=0, size=size, rgb_vlm_dtype=dtype)
    out = tmp_path / "tokens"
    with pytest.raises(InputError, match=problem) as err:
        stage.run(params(tiny_dir), views, out, device="cpu")
    assert "scene0000_00.zarr" in str(err.value) and "\n" not in str(err.value)
    assert not out.exists() or not any(out.iterdir())


def test_missing_inputs_are_one_line_errors(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    with pytest.raises(InputError, match="folder of views stores not found"):
        stage.run(params(tiny_dir), tmp_path / "nope", tmp_path / "t", device="cpu")
    with pytest.raises(InputError, match="model directory not found"):
        stage.run(params(tmp_path / "no-model"), views_dir, tmp_path / "t", device="cpu")
    with pytest.raises(InputError, match="codec must be"):
        stage.run(params(tiny_dir, codec="gzip"), views_dir, tmp_path / "t", device="cpu")


def test_downstream_checks_d_and_model(tiny_dir: Path, views_dir: Path, tmp_path: Path):
    out = tmp_path / "tokens"
    stage.run(params(tiny_dir), views_dir, out, device="cpu", only_scene="scene0000_00")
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
