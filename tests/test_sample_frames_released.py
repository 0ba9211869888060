"""`sample_frames.resize: released`: the official preprocessing of the splat images, against
a reimplementation from PIL calls in the documented order and K worked by hand."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scannet_factory import make_scene

from pipeline.artifacts.views import Views, read_views
from pipeline.core.params import fingerprint_values
from pipeline.stages.sample_frames import CropGeometry, SampleFramesParams, run

SOURCE = (1296, 968)  # ScanNet's colour size
K_SCANNET = np.array([[1170.19, 0, 647.75], [0, 1170.19, 483.75], [0, 0, 1]])


def pattern(w: int, h: int) -> np.ndarray:
    """Gradients in red and green, a checkerboard of 37 px squares in blue."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack(
        [x * 255 // (w - 1), y * 255 // (h - 1), ((x // 37 + y // 37) % 2) * 255], axis=-1
    ).astype(np.uint8)


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    root = make_scene(tmp_path / "scenes" / "scene0005_00", n_frames=1, color_size=SOURCE)
    Image.fromarray(pattern(*SOURCE)).save(root / "color" / "0.jpg", quality=100)
    return root


def sampled(scene: Path, out: Path, resize: str) -> Views:
    params = SampleFramesParams(count=1, resize=resize)  # 32 x 32 splat images
    run(params, scene.parent, out)
    return read_views(out / f"{scene.name}.zarr")


def test_released_geometry_by_hand():
    crop = CropGeometry.released(32, 32)
    # scale = max(1.015 * 32 / 480, 1.015 * 32 / 640) = 0.0676667: 640 x 480 -> 43.31 x 32.48
    assert (crop.rw, crop.rh, crop.x0, crop.y0, crop.frame) == (43, 32, 5, 0, (640, 480))
    assert crop.normalised_box() == (5 / 43, 0.0, 37 / 43, 1.0)
    K = crop.intrinsics(K_SCANNET, SOURCE)
    np.testing.assert_allclose(K[0], [1170.19 * 43 / 1296, 0, 647.75 / 1296 * 32])
    np.testing.assert_allclose(K[1], [0, 1170.19 * 32 / 968, 483.75 / 968 * 32])
    ours = CropGeometry.cover(SOURCE, 32, 32).intrinsics(K_SCANNET, SOURCE)
    assert ours[0, 2] - K[0, 2] == pytest.approx(0.498, abs=1e-3)  # the crop's shift of cx


def test_released_images_follow_the_official_order(scene: Path, tmp_path: Path):
    views = sampled(scene, tmp_path / "views", "released")
    frame = Image.open(scene / "color" / "0.jpg").convert("RGB")
    expected = (
        frame.resize((640, 480), Image.Resampling.BICUBIC)
        .resize((43, 32), Image.Resampling.LANCZOS)
        .crop((5, 0, 37, 32))
    )
    np.testing.assert_array_equal(views.rgb[0], np.asarray(expected))
    w, h = SOURCE  # make_scene's K: fx = fy = 50, principal point at the frame's centre
    np.testing.assert_allclose(
        views.K[0], [[50 * 43 / w, 0, 16.0], [0, 50 * 32 / h, 16.0], [0, 0, 1]]
    )
    assert views.crop == pytest.approx((5 / 43, 0.0, 37 / 43, 1.0))
    assert views.depth is not None and views.depth.shape == (1, 32, 32)


def test_ours_is_one_lanczos_resize_with_cx_shifted(scene: Path, tmp_path: Path):
    views = sampled(scene, tmp_path / "views", "ours")
    frame = Image.open(scene / "color" / "0.jpg").convert("RGB")
    expected = frame.resize((43, 32), Image.Resampling.LANCZOS).crop((5, 0, 37, 32))
    np.testing.assert_array_equal(views.rgb[0], np.asarray(expected))
    w, h = SOURCE
    np.testing.assert_allclose(
        views.K[0], [[50 * 43 / w, 0, 648 * 43 / w - 5], [0, 50 * 32 / h, 16.0], [0, 0, 1]]
    )
    released = sampled(scene, tmp_path / "released", "released")
    assert not np.array_equal(views.rgb, released.rgb)


def test_only_the_released_value_enters_the_fingerprint():
    ours = SampleFramesParams()
    assert fingerprint_values(ours) == {  # workers: no output depends on it
        k: v for k, v in dataclasses.asdict(ours).items() if k not in ("resize", "workers")
    }
    assert fingerprint_values(SampleFramesParams(resize="released"))["resize"] == "released"
