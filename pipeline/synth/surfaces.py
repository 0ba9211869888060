"""Distances from points to the surfaces of a synthetic room: which thing a 3D point lies on.

The ray caster answers "what does this pixel see"; this answers "what is at this point", for
points that are not on a ray, such as the centres of a 3D model's Gaussians. Distances are
Euclidean, in metres, to the closed surface of each primitive (a point inside an object is at
the distance of its nearest face), and to the room's six planes.
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.scene_graph import Scene, SceneObject

ROOM = -1  # the label of a point nearest the walls, floor or ceiling


def _box_distance(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """|distance| from points in the box's own frame to the surface of the box [-half, half]."""
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def _cylinder_distance(p: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """|distance| from points (relative to the centre) to a closed vertical cylinder."""
    q = np.stack([np.hypot(p[:, 0], p[:, 1]) - radius, np.abs(p[:, 2]) - half_height], axis=1)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def object_distance(obj: SceneObject, points: np.ndarray) -> np.ndarray:
    """float64 [N]: distance from each point [N, 3] to the object's surface."""
    p = np.asarray(points, np.float64) - np.asarray(obj.center, np.float64)
    size = np.asarray(obj.size, np.float64)
    if obj.shape == "box":
        c, s = np.cos(obj.yaw), np.sin(obj.yaw)
        local = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)
        return _box_distance(local, size / 2)
    if obj.shape == "cylinder":
        return _cylinder_distance(p, size[0] / 2, size[2] / 2)
    if obj.shape == "sphere":
        return np.abs(np.linalg.norm(p, axis=1) - size[0] / 2)
    raise ValueError(f"unknown shape {obj.shape!r}")


def room_distance(scene: Scene, points: np.ndarray) -> np.ndarray:
    """float64 [N]: distance from each point to the nearest of the room's six planes."""
    p = np.asarray(points, np.float64)
    size = np.asarray(scene.room, np.float64)
    return np.minimum(np.abs(p), np.abs(size - p)).min(axis=1)


def nearest_surface(scene: Scene, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner int64 [N], distance float64 [N]): the object id whose surface is nearest each
    point, or `ROOM` when the walls, floor or ceiling are nearer, and that distance."""
    distances = [room_distance(scene, points)]
    distances += [object_distance(obj, points) for obj in scene.objects]
    stacked = np.stack(distances, axis=1)
    nearest = stacked.argmin(axis=1)
    return nearest.astype(np.int64) - 1, stacked[np.arange(len(stacked)), nearest]
