"""An object's centre, projected with the written pose and colour intrinsics, shows its colour.

Visibility is checked from the written depth alone: the 3x3 depth pixels around the projection,
back-projected to world points, must all lie on the object's surface.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

AMBIENT_MIN = 0.2  # the darkest shade: 0.45 (ambient) x 0.5 (a dark pattern cell) x albedo


def _inside(obj: dict, points: np.ndarray, pad: float = 0.01) -> np.ndarray:
    """Which world points `[N, 3]` lie within the object (slightly inflated)."""
    d = points - np.array(obj["center"])
    half = np.array(obj["size"]) / 2 + pad
    if obj["shape"] == "sphere":
        return np.linalg.norm(d, axis=1) <= half[0]
    if obj["shape"] == "cylinder":
        return (np.hypot(d[:, 0], d[:, 1]) <= half[0]) & (np.abs(d[:, 2]) <= half[2])
    c, s = math.cos(obj["yaw"]), math.sin(obj["yaw"])
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    return (np.abs(local) <= half).all(axis=1)


def _visible_center_pixels(scene_dir: Path, graph: dict, frame: dict):
    """(object, colour pixel) for objects whose projected centre is seen unoccluded."""
    w2c = np.linalg.inv(frame["c2w"])
    K, Kd = frame["K_color"], frame["K_depth"]
    hc, wc = frame["rgb"].shape[:2]
    hd, wd = frame["depth"].shape
    for obj in graph["objects"]:
        cam = w2c[:3, :3] @ np.array(obj["center"]) + w2c[:3, 3]
        if cam[2] <= 0.1:
            continue
        u, v = K[0, 0] * cam[0] / cam[2] + K[0, 2], K[1, 1] * cam[1] / cam[2] + K[1, 2]
        # The same viewing ray in depth pixels (the two images cover the same field of view).
        # Continuous pixel coordinates (centres at +0.5): the pixel holding (u, v) is floor(u, v).
        ud = math.floor(Kd[0, 0] * cam[0] / cam[2] + Kd[0, 2])
        vd = math.floor(Kd[1, 1] * cam[1] / cam[2] + Kd[1, 2])
        if not (2 <= u < wc - 2 and 2 <= v < hc - 2 and 1 <= ud < wd - 1 and 1 <= vd < hd - 1):
            continue
        rows, cols = np.mgrid[vd - 1:vd + 2, ud - 1:ud + 2].reshape(2, -1)
        z = frame["depth"][rows, cols]
        ray = np.stack([(cols + 0.5 - Kd[0, 2]) / Kd[0, 0], (rows + 0.5 - Kd[1, 2]) / Kd[1, 1],
                        np.ones_like(z)], 1) * z[:, None]
        points = ray @ frame["c2w"][:3, :3].T + frame["c2w"][:3, 3]
        if (z > 0).all() and _inside(obj, points).all():
            yield obj, frame["rgb"][math.floor(v), math.floor(u)].astype(np.float64)


def test_projected_centres_show_the_object_colour(small_run: Path, read_frame, read_json) -> None:
    checked = 0
    for scene_dir in sorted((small_run / "scenes").iterdir()):
        graph = read_json(scene_dir / "scene_graph.json")
        n_frames = len(list((scene_dir / "pose").iterdir()))
        for i in range(n_frames):
            frame = read_frame(scene_dir, i)
            for obj, pixel in _visible_center_pixels(scene_dir, graph, frame):
                albedo = np.array(obj["rgb"], dtype=np.float64)
                shade = pixel @ albedo / (albedo @ albedo)  # least-squares pixel = shade x albedo
                residual = np.abs(pixel - shade * albedo).max()
                assert AMBIENT_MIN <= shade <= 1.06 and residual <= 30, (
                    f"{scene_dir.name} frame {i}: {obj['color']} {obj['label']} shows {pixel}")
                checked += 1
    assert checked >= 10, checked
