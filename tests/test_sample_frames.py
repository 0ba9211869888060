"""The `sample-frames` stage: frame choice, resize/crop geometry, the store contract, resume."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scannet_factory import make_scene

from pipeline.artifacts.views import open_views, read_views
from pipeline.core.errors import InputError
from pipeline.core.params import check
from pipeline.stages.sample_frames import CropGeometry, SampleFramesParams, choose_frames, run

PARAMS = SampleFramesParams(count=4, pool=4, seed=3, splat_height=8, splat_width=8)


def tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    make_scene(tmp_path / "scenes" / "scene0001_00", n_frames=9)
    make_scene(tmp_path / "scenes" / "scene0002_00", n_frames=5, depth=False)
    return tmp_path / "scenes"


def test_frames_are_uniform_sorted_distinct_and_seeded():
    picks = choose_frames(100, 10, seed=0, scene_id="a")
    assert np.all(np.diff(picks) == 10) and 0 <= picks[0] < 10
    assert picks.tolist() == choose_frames(100, 10, seed=0, scene_id="a").tolist()
    assert len(set(choose_frames(7, 7, 1, "b").tolist())) == 7
    starts = {int(choose_frames(1000, 10, s, "a")[0]) for s in range(10)}
    assert len(starts) > 1


def test_store_follows_the_contract(scenes: Path, tmp_path: Path):
    run(PARAMS, scenes, tmp_path / "views")
    group = open_views(tmp_path / "views" / "scene0001_00.zarr")
    views = read_views(tmp_path / "views" / "scene0001_00.zarr")
    assert views.scene_id == "scene0001_00" and group.attrs["source_size"] == [64, 48]
    assert views.rgb.shape == (4, 8, 8, 3) and "rgb_vlm" not in group  # the VLM reads the scan
    assert views.depth is not None and views.depth.shape == (4, 8, 8)
    assert views.frame_ids.dtype == np.int64 and views.c2w.shape == (4, 4, 4)
    # frame i is grey 10*i outside its top-left quarter; depth is 1 m + 0.1 m * i
    for k, frame_id in enumerate(views.frame_ids):
        assert abs(int(views.rgb[k, -1, -1, 0]) - 10 * frame_id) <= 2
        np.testing.assert_allclose(views.depth[k, -1, -1], 1.0 + 0.1 * frame_id, rtol=1e-6)
    # a 64x48 frame covering 8x8: resized to 11x8 and cropped at x0 = 1
    assert views.crop == pytest.approx((1 / 11, 0.0, 9 / 11, 1.0))
    assert read_views(tmp_path / "views" / "scene0002_00.zarr").depth is None


def test_intrinsics_follow_the_crop(tmp_path: Path):
    """A bright dot at a 3D point's projection in the frame lands where the new K projects it."""
    scene = make_scene(tmp_path / "scenes" / "scene0003_00", n_frames=1, color_size=(200, 100))
    K = np.array([[50.0, 0, 100], [0, 50.0, 50], [0, 0, 1]])
    point = np.array([0.9, 0.3, 1.0])  # camera coordinates
    u, v = (K @ point)[:2] / point[2]
    pixels = np.zeros((100, 200, 3), np.uint8)
    pixels[int(v) - 6 : int(v) + 6, int(u) - 6 : int(u) + 6] = 255
    Image.fromarray(pixels).save(scene / "color" / "0.jpg", quality=100)
    params = SampleFramesParams(count=1, splat_height=40, splat_width=40)
    run(params, scene.parent, tmp_path / "views")
    views = read_views(tmp_path / "views" / "scene0003_00.zarr")
    u2, v2 = (views.K[0] @ point)[:2] / point[2]
    bright = np.argwhere(views.rgb[0, :, :, 0] > 128)
    centre = bright.mean(axis=0)[::-1] + 0.5  # (x, y) in continuous pixel coordinates
    np.testing.assert_allclose(centre, [u2, v2], atol=0.5)


def test_crop_geometry_by_hand():
    crop = CropGeometry.cover((1296, 968), 32, 32)
    assert (crop.rw, crop.rh, crop.x0, crop.y0) == (43, 32, 5, 0)
    K = crop.intrinsics(
        np.array([[1170.19, 0, 647.75], [0, 1170.19, 483.75], [0, 0, 1]]), (1296, 968)
    )
    np.testing.assert_allclose(K[0], [1170.19 * 43 / 1296, 0, 647.75 * 43 / 1296 - 5])
    np.testing.assert_allclose(K[1], [0, 1170.19 * 32 / 968, 483.75 * 32 / 968])


def test_two_runs_are_byte_identical_and_a_rerun_skips(scenes: Path, tmp_path: Path):
    run(PARAMS, scenes, tmp_path / "a")
    run(PARAMS, scenes, tmp_path / "b")
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")
    assert run(PARAMS, scenes, tmp_path / "a") == []  # finished scenes are skipped
    changed = SampleFramesParams(**{**PARAMS.__dict__, "seed": 4})
    assert len(run(changed, scenes, tmp_path / "a")) == 2


def test_one_scene_only(scenes: Path, tmp_path: Path):
    written = run(PARAMS, scenes, tmp_path / "views", only_scene="scene0002_00")
    assert [p.name for p in written] == ["scene0002_00.zarr"]


def test_the_pool_keeps_every_usable_frame_and_marks_the_context(scenes: Path, tmp_path: Path):
    """`pool: 0` keeps all 9 frames; its context rows are the frames a `pool: count` store
    holds, which export-gaussians takes as the model's context."""
    run(PARAMS, scenes, tmp_path / "small")
    pooled = SampleFramesParams(**{**PARAMS.__dict__, "pool": 0})
    run(pooled, scenes, tmp_path / "all")
    small = read_views(tmp_path / "small" / "scene0001_00.zarr")
    full = read_views(tmp_path / "all" / "scene0001_00.zarr")
    assert full.frame_ids.tolist() == list(range(9))
    assert small.context.tolist() == [0, 1, 2, 3]
    context = full.context_views()
    assert context.frame_ids.tolist() == small.frame_ids.tolist()
    assert np.array_equal(context.rgb, small.rgb) and np.array_equal(context.c2w, small.c2w)
    assert np.array_equal(context.depth, small.depth)
    # a pool between count and every frame: uniform frames, the context among them
    six = SampleFramesParams(**{**PARAMS.__dict__, "pool": 6})
    run(six, scenes, tmp_path / "six")
    views = read_views(tmp_path / "six" / "scene0001_00.zarr")
    assert len(views.frame_ids) == 6 and len(views.context) == 4
    assert set(np.diff(views.frame_ids).tolist()) <= {1, 2}


def test_a_pool_smaller_than_count_is_refused():
    with pytest.raises(InputError, match="pool must be 0 .* or >= count"):
        check(SampleFramesParams(count=4, pool=3), "sample_frames params")
    check(SampleFramesParams(count=4, pool=4), "sample_frames params")
