"""Rendered depth equals analytic depth (ray-plane, ray-sphere) in hand-built scenes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.synth.scannet_writer import Camera, write_scene
from pipeline.synth.scene_graph import Scene, SceneObject
from pipeline.synth.trajectory import intrinsics

ROOM = (4.0, 5.0, 3.0)
TOL = 0.0006  # metres: half a millimetre of PNG quantisation plus `%f` pose rounding


def _object(i: int, shape: str, center, size, yaw: float = 0.0) -> SceneObject:
    return SceneObject(id=i, label="box", color="red", rgb=(200, 40, 40), shape=shape,
                       center=center, size=size, yaw=yaw, on_top_of=None)


def _facing_plus_x(eye) -> np.ndarray:
    """c2w looking along world +x with image-down = world -z (OpenCV axes built by hand)."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c2w[:3, 3] = eye
    return c2w


def _render(tmp_path: Path, objects: list[SceneObject], eye, read_frame) -> dict:
    """Write one frame at 61x45 (odd: pixel (30, 22) is the optical axis) and read it back."""
    scene = Scene("synthtest_00", ROOM, tuple(objects))
    camera = Camera(intrinsics(60.0, 61, 45), 61, 45)
    write_scene(tmp_path / "scene", scene, _facing_plus_x(eye)[None], camera, camera, 95)
    return read_frame(tmp_path / "scene", 0)


def _rays(frame: dict) -> tuple[np.ndarray, np.ndarray]:
    """World origin and per-pixel directions [H, W, 3] scaled so camera-space z is 1."""
    K, c2w = frame["K_depth"], frame["c2w"]
    h, w = frame["depth"].shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5  # pixel centres
    cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return c2w[:3, 3], cam @ c2w[:3, :3].T


def _plane_depth(origin, dirs, point, normal, half_extents, axes) -> np.ndarray:
    """Ray-plane distance to a rectangle (point, normal, 2 in-plane axes), inf outside it."""
    normal = np.asarray(normal, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((np.asarray(point) - origin) @ normal) / (dirs @ normal)
        hit = origin + t[..., None] * dirs
        inside = np.ones(t.shape, dtype=bool)
        for axis, half in zip(axes, half_extents, strict=True):
            inside &= np.abs((hit - point) @ np.asarray(axis)) <= half
    return np.where(inside & (t > 0), t, np.inf)


def _far_wall(origin, dirs) -> np.ndarray:
    """Depth to the wall x = 4 (the camera faces it squarely, so depth is constant)."""
    return _plane_depth(origin, dirs, (4.0, 2.5, 1.5), (1, 0, 0), (2.5, 1.5),
                        ((0, 1, 0), (0, 0, 1)))


def test_wall_depth_is_its_distance_along_the_axis(tmp_path: Path, read_frame) -> None:
    frame = _render(tmp_path, [], (1.0, 2.0, 1.5), read_frame)
    origin, dirs = _rays(frame)
    expected = _far_wall(origin, dirs)
    assert np.isfinite(expected).all()
    np.testing.assert_allclose(expected, 3.0, atol=1e-9)
    np.testing.assert_allclose(frame["depth"], expected, atol=TOL)


def test_axis_aligned_box_face(tmp_path: Path, read_frame) -> None:
    box = _object(0, "box", (2.5, 2.0, 1.5), (0.4, 1.0, 1.0))
    frame = _render(tmp_path, [box], (1.0, 2.0, 1.5), read_frame)
    origin, dirs = _rays(frame)
    face = _plane_depth(origin, dirs, (2.3, 2.0, 1.5), (1, 0, 0), (0.5, 0.5),
                        ((0, 1, 0), (0, 0, 1)))
    expected = np.minimum(face, _far_wall(origin, dirs))
    assert np.isfinite(face).sum() > 50  # the face covers a good part of the image
    assert abs(frame["depth"][22, 30] - 1.3) <= TOL
    np.testing.assert_allclose(frame["depth"], expected, atol=TOL)


def test_yaw_rotated_box_faces(tmp_path: Path, read_frame) -> None:
    yaw = 0.5
    center, half = np.array([2.5, 2.2, 1.2]), np.array([0.3, 0.4, 1.2])
    box = _object(0, "box", tuple(center), tuple(2 * half), yaw)
    frame = _render(tmp_path, [box], (0.8, 2.2, 1.5), read_frame)
    origin, dirs = _rays(frame)
    ax = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # the box's own x and y axes
    ay = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    faces = [  # the -x and +y faces look towards the camera; the top is above it
        _plane_depth(origin, dirs, center - half[0] * ax, -ax, (half[1], half[2]), (ay, up)),
        _plane_depth(origin, dirs, center + half[1] * ay, ay, (half[0], half[2]), (ax, up)),
        _plane_depth(origin, dirs, center + half[2] * up, up, (half[0], half[1]), (ax, ay)),
    ]
    expected = np.minimum.reduce([*faces, _far_wall(origin, dirs)])
    assert all(np.isfinite(f).sum() > 20 for f in faces[:2])
    np.testing.assert_allclose(frame["depth"], expected, atol=TOL)


def test_sphere_and_cylinder_on_the_optical_axis(tmp_path: Path, read_frame) -> None:
    sphere = _object(0, "sphere", (2.5, 2.5, 1.5), (0.6, 0.6, 0.6))
    frame = _render(tmp_path, [sphere], (1.0, 2.5, 1.5), read_frame)
    assert abs(frame["depth"][22, 30] - 1.2) <= TOL  # 1.5 m to the centre minus r = 0.3
    origin, dirs = _rays(frame)
    # Exact ray-sphere distance for every pixel, from |o + t d - c| = r.
    p = origin - np.array(sphere.center)
    a, b, c = (dirs**2).sum(-1), (dirs @ p), p @ p - 0.09
    disc = b**2 - a * c
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    np.testing.assert_allclose(frame["depth"], np.minimum(t, _far_wall(origin, dirs)), atol=TOL)

    cylinder = _object(0, "cylinder", (3.0, 2.5, 1.0), (0.5, 0.5, 2.0))
    frame = _render(tmp_path / "cyl", [cylinder], (1.0, 2.5, 1.5), read_frame)
    assert abs(frame["depth"][22, 30] - 1.75) <= TOL  # 2.0 m to the axis minus r = 0.25
