"""Camera intrinsics and a sweep of camera-to-world poses around the inside of a room.

Poses follow OpenCV (x right, y down, z forward) in the z-up world, as ScanNet's do.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.synth.scene_graph import Scene

WALL_CLEARANCE = 0.5  # metres between the camera path and the walls
TARGET_HEIGHT = 0.5  # cameras look slightly down, at this height
# The look-at point leans this far from the room centre towards the objects' centroid; small
# enough that it stays well away (horizontally) from every camera on the loop.
FOCUS_PULL = 0.35


def intrinsics(fov_deg: float, width: int, height: int) -> np.ndarray:
    """3x3 pinhole K with square pixels and the principal point at the image centre.

    Continuous pixel coordinates with pixel centres at +0.5 (gsplat's convention, kept by the
    whole project), so the centred principal point is (W / 2, H / 2).
    """
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world 4x4 at `eye` with +z towards `target` and image "up" along world +z."""
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, down, forward], axis=1)
    c2w[:3, 3] = eye
    return c2w


def sweep(
    scene: Scene, rng: np.random.Generator, n_frames: int, height_range: tuple[float, float]
) -> np.ndarray:
    """`[n_frames, 4, 4]` c2w poses on a jittered loop near the walls, facing the objects."""
    width, depth, _ = scene.room
    centers = np.array([obj.center for obj in scene.objects] or [[width / 2, depth / 2, 0.0]])
    middle = np.array([width / 2, depth / 2])
    lean = FOCUS_PULL * (centers[:, :2].mean(axis=0) - middle)
    focus = np.array([*(middle + lean), TARGET_HEIGHT])
    start = rng.uniform(0.0, 2 * math.pi)
    poses = []
    for i in range(n_frames):
        angle = start + 2 * math.pi * i / n_frames + rng.uniform(-0.1, 0.1)
        radius = rng.uniform(0.85, 1.0)
        eye = np.array(
            [
                middle[0] + radius * (width / 2 - WALL_CLEARANCE) * math.cos(angle),
                middle[1] + radius * (depth / 2 - WALL_CLEARANCE) * math.sin(angle),
                rng.uniform(*height_range),
            ]
        )
        target = focus + np.array([*rng.uniform(-0.3, 0.3, size=2), 0.0])
        poses.append(look_at(eye, target))
    return np.stack(poses)
