"""ScanNet's `.sens` files: written from the format, indexed from headers, decoded per frame,
and read behind `open_scene` / `read_color` / `read_depth` exactly as their export is."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from cli_harness import error_line
from PIL import Image
from scannet_factory import export_to_sens, float32_texts, look_pose, make_scene, write_pose

from pipeline.artifacts.scan_manifest import build_manifest
from pipeline.artifacts.scannet import open_scene, read_color, read_depth
from pipeline.artifacts.sens import color_jpeg, depth_mm, index_sens, write_sens
from pipeline.artifacts.views import open_views, read_views
from pipeline.core.errors import InputError
from pipeline.stages.sample_frames import SampleFramesParams, run

N = 5
COLOR, DEPTH = (40, 30), (20, 15)
K = np.array([[30.0, 0, 20, 0], [0, 30.0, 15, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def jpeg(i: int) -> bytes:
    rng = np.random.default_rng(i)
    buffer = io.BytesIO()
    pixels = rng.integers(0, 255, (COLOR[1], COLOR[0], 3), dtype=np.uint8)
    Image.fromarray(pixels).save(buffer, format="JPEG", quality=90)
    return buffer.getvalue()


def depth(i: int) -> np.ndarray:
    return (np.arange(DEPTH[0] * DEPTH[1], dtype=np.uint16).reshape(DEPTH[::-1]) + 7 * i) * 3


def poses() -> np.ndarray:
    out = np.stack([look_pose(i) for i in range(N)]).astype(np.float32).astype(np.float64)
    out[2] = -np.inf  # tracking failed
    return out


@pytest.fixture
def sens_path(tmp_path: Path) -> Path:
    path = tmp_path / "scene0007_00" / "scene0007_00.sens"
    path.parent.mkdir()
    imu = np.linspace(0, 1, 4 * 15).reshape(4, 15)
    write_sens(path, [jpeg(i) for i in range(N)], [depth(i) for i in range(N)], poses(), K,
               K, COLOR, imu=imu)  # fmt: skip
    return path


def test_index_and_decode_round_trip(sens_path: Path):
    index = index_sens(sens_path)
    assert index.n_frames == N and index.color_size == COLOR and index.depth_size == DEPTH
    assert index.depth_shift == 1000.0 and index.sensor_name == "StructureSensor"
    np.testing.assert_array_equal(index.c2w, poses())
    np.testing.assert_array_equal(index.intrinsic_color, K)
    assert index.color_bytes.tolist() == [len(jpeg(i)) for i in range(N)]
    for i in range(N):
        expected = np.asarray(Image.open(io.BytesIO(jpeg(i))))
        np.testing.assert_array_equal(np.asarray(color_jpeg(index, i)), expected)
        np.testing.assert_array_equal(depth_mm(index, i), depth(i))


def test_open_scene_reads_a_sens_folder(sens_path: Path):
    scene = open_scene(sens_path.parent, min_frames=4)
    assert scene.layout == "sens" and scene.dropped_nonfinite == 1
    assert scene.frame_ids.tolist() == [0, 1, 3, 4]
    np.testing.assert_array_equal(scene.K_color, K[:3, :3])
    assert scene.color_size == COLOR and scene.depth_size == DEPTH and scene.has_depth
    assert read_color(scene, 3).mode == "RGB"
    np.testing.assert_array_equal(read_depth(scene, 3), depth(3).astype(np.float32) / 1000)
    with pytest.raises(InputError, match="only 4 frames with a finite pose"):
        open_scene(sens_path.parent, min_frames=5)


def both_layouts(tmp_path: Path, n_frames: int, lost: int) -> tuple[Path, Path]:
    """(export, .sens) scene folders of the same frames, frame `lost` without a pose."""
    export = make_scene(tmp_path / "export" / "scene0001_00", n_frames=n_frames)
    pose = look_pose(lost)
    pose[0, 0] = -np.inf
    write_pose(export / "pose" / f"{lost}.txt", pose)
    float32_texts(export)
    return export, export_to_sens(export, tmp_path / "sens")


def test_both_layouts_give_the_same_index_pixels_and_depth(tmp_path: Path):
    a, b = (open_scene(folder) for folder in both_layouts(tmp_path, 4, lost=1))
    assert (a.layout, b.layout) == ("export", "sens")
    assert a.frame_ids.tolist() == b.frame_ids.tolist() == [0, 2, 3]
    assert a.dropped_nonfinite == b.dropped_nonfinite == 1
    np.testing.assert_array_equal(a.c2w, b.c2w)
    np.testing.assert_array_equal(a.K_color, b.K_color)
    assert (a.color_size, a.depth_size) == (b.color_size, b.depth_size)
    for i in a.frame_ids.tolist():
        assert read_color(a, i).tobytes() == read_color(b, i).tobytes()
        assert read_depth(a, i).tobytes() == read_depth(b, i).tobytes()


def _cut(path: Path, keep: int) -> None:
    path.write_bytes(path.read_bytes()[:keep])


def _patch(path: Path, offset: int, data: bytes) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset : offset + len(data)] = data
    path.write_bytes(bytes(raw))


def _frame0(path: Path) -> int:
    return int(index_sens(path).color_offset[0]) - 96


BAD = {
    "empty": (lambda p: _cut(p, 0), "version past the end"),
    "wrong version": (lambda p: _patch(p, 0, struct.pack("<I", 3)), "version 4 (found 3)"),
    "png colour": (
        lambda p: _patch(p, 12 + 15 + 256, struct.pack("<i", 1)),
        "colour compression 1 not supported",
    ),
    "raw depth": (
        lambda p: _patch(p, 12 + 15 + 260, struct.pack("<i", 0)),
        "depth compression 0 not supported",
    ),
    "header cut": (lambda p: _cut(p, 100), "header past the end"),
    "frames cut": (lambda p: _cut(p, _frame0(p) + 96 + 10), f"{N} frames cannot fit"),
    "mid frame cut": (
        lambda p: _cut(p, int(index_sens(p).color_offset[2]) + 5),
        "frame 2: image data past the end",
    ),
    "last frame cut": (
        lambda p: _cut(p, int(index_sens(p).depth_offset[-1]) + 3),
        f"frame {N - 1}: image data past the end",
    ),
    "trailer cut": (lambda p: _cut(p, p.stat().st_size - 5), "not an IMU trailer of 4 frames"),
    "byte count wrong": (
        lambda p: _patch(p, _frame0(p) + 80, struct.pack("<Q", 10)),
        "frame 1: image data past the end",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_damaged_file_is_a_one_line_error_naming_it(sens_path: Path, case: str):
    damage, problem = BAD[case]
    damage(sens_path)
    with pytest.raises(InputError) as caught:
        open_scene(sens_path.parent)
    message = str(caught.value)
    assert message.startswith(f"{sens_path}: ") and problem in message, message
    assert "\n" not in message


def test_a_bad_frame_payload_is_an_error_naming_file_and_frame(sens_path: Path):
    index = index_sens(sens_path)
    scene = open_scene(sens_path.parent)
    _patch(sens_path, int(index.color_offset[3]), b"\x00" * 8)  # JPEG magic gone
    with pytest.raises(InputError, match=r"scene0007_00\.sens: frame 3: unreadable or trunc"):
        read_color(scene, 3)
    _patch(sens_path, int(index.depth_offset[4]), b"\xff" * 4)
    with pytest.raises(InputError, match=r"scene0007_00\.sens: frame 4: depth is not zlib"):
        read_depth(scene, 4)
    np.testing.assert_array_equal(depth_mm(index, 1), depth(1))  # the others still read


def test_a_non_rigid_pose_names_the_frame(tmp_path: Path):
    bad = poses()
    bad[1, :3, :3] *= 1.1
    path = tmp_path / "scene0008_00" / "scene0008_00.sens"
    path.parent.mkdir()
    write_sens(path, [jpeg(i) for i in range(N)], [depth(i) for i in range(N)], bad, K, K,
               COLOR)  # fmt: skip
    with pytest.raises(InputError, match=r"scene0008_00\.sens: frame 1: rotation is not"):
        open_scene(path.parent)


def test_intrinsics_outside_the_image_are_refused(tmp_path: Path):
    path = tmp_path / "scene0009_00" / "scene0009_00.sens"
    path.parent.mkdir()
    wide = K.copy()
    wide[0, 2] = 400
    write_sens(path, [jpeg(0)], [depth(0)], poses()[:1], wide, K, COLOR)
    with pytest.raises(InputError, match="intrinsic_color: principal point .* outside"):
        open_scene(path.parent)


def store_files(store: Path) -> dict[str, bytes]:
    """Every file of a zarr store but the group's own metadata (which holds the stamps)."""
    return {
        str(p.relative_to(store)): p.read_bytes()
        for p in sorted(store.rglob("*"))
        if p.is_file() and p != store / "zarr.json"
    }


def stamps_aside(store: Path) -> dict:
    attrs = dict(open_views(store).attrs)
    return {k: v for k, v in attrs.items() if k not in ("fingerprint", "scan_digest")}


def test_a_sens_scene_gives_the_views_store_of_its_export(tmp_path: Path):
    export, sens_scene = both_layouts(tmp_path, 7, lost=2)
    params = SampleFramesParams(count=3, pool=5, seed=1, splat_height=8, splat_width=8)
    run(params, export.parent, tmp_path / "a")
    run(params, sens_scene.parent, tmp_path / "b")
    a, b = tmp_path / "a" / "scene0001_00.zarr", tmp_path / "b" / "scene0001_00.zarr"
    va, vb = read_views(a), read_views(b)
    for name in ("frame_ids", "c2w", "K", "rgb", "depth", "context"):
        assert getattr(va, name).tobytes() == getattr(vb, name).tobytes(), name
    assert 2 not in va.frame_ids.tolist()
    assert stamps_aside(a) == stamps_aside(b)
    assert store_files(a) == store_files(b)
    digests = {open_views(s).attrs["scan_digest"] for s in (a, b)}
    assert len(digests) == 2  # each store records the digest of the scan it came from


def test_two_workers_write_the_store_one_writes(tmp_path: Path):
    export = make_scene(tmp_path / "export" / "scene0001_00", n_frames=9)
    sens_root = tmp_path / "sens"
    export_to_sens(export, sens_root)
    params = SampleFramesParams(count=4, pool=0, seed=2, splat_height=8, splat_width=8)
    manifest = build_manifest(sens_root, [sens_root / "scene0001_00"])
    run(params, manifest, tmp_path / "one", workers=1)
    run(params, manifest, tmp_path / "two", workers=2)
    one, two = tmp_path / "one" / "scene0001_00.zarr", tmp_path / "two" / "scene0001_00.zarr"
    assert store_files(one) == store_files(two)
    assert dict(open_views(one).attrs) == dict(open_views(two).attrs)
    assert run(params, manifest, tmp_path / "two", workers=2) == []  # done: nothing decoded


def test_a_bad_frame_in_a_worker_is_the_one_line_error(tmp_path: Path):
    export = make_scene(tmp_path / "export" / "scene0001_00", n_frames=6)
    sens_scene = export_to_sens(export, tmp_path / "sens")
    sens_path = sens_scene / "scene0001_00.sens"
    index = index_sens(sens_path)
    _patch(sens_path, int(index.color_offset[4]), b"\x00" * 8)
    params = tmp_path / "params.yaml"
    params.write_text("sample_frames:\n  count: 3\n  splat_height: 8\n  splat_width: 8\n")
    args = ["sample-frames", "--scenes-root", str(sens_scene.parent), "--workers", "2",
            "--out", str(tmp_path / "views"), "--params", str(params)]  # fmt: skip
    line = error_line(args, only_line=True)
    assert line.startswith(f"{sens_path}: frame 4: unreadable or truncated JPEG"), line
    assert not (tmp_path / "views").exists()
