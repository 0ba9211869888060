"""Exact ray casting against the room and its primitives, vectorised over all rays of a frame.

Rays are `origins [N, 3]` (or one shared origin `[1, 3]`) + t * `dirs [N, 3]`. Every `hit_*`
returns `t [N]` (inf on a miss; only hits with t > EPS count) and the unit outward surface
normal `[N, 3]` at the hit.
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.scene_graph import Scene, SceneObject

EPS = 1e-6


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products `[N]` of `[N, 3]` arrays (einsum: faster than (a * b).sum(1))."""
    return np.einsum("ij,ij->i", a, b)


def _slabs(
    origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis entry and exit t `[N, 3]` of the rays through the slabs lo <= x <= hi."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1, t2 = (lo - origins) * inv, (hi - origins) * inv
    # fmin/fmax skip the nan of 0 * inf (origin on a slab plane, direction parallel to it)
    return np.fmin(t1, t2), np.fmax(t1, t2)


def _axis_normals(dirs: np.ndarray, axis: np.ndarray, sign: float) -> np.ndarray:
    """Normals along `axis` per ray: `sign` times the sign of the ray's direction on that axis."""
    rows = np.arange(len(dirs))
    normals = np.zeros_like(dirs)
    normals[rows, axis] = sign * np.sign(dirs[rows, axis])
    return normals


def hit_room(
    origins: np.ndarray, dirs: np.ndarray, room: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Rays from inside the room [0, W] x [0, D] x [0, H] leaving it; normals point inwards."""
    _, t_out = _slabs(origins, dirs, np.zeros(3, dirs.dtype), np.asarray(room, dirs.dtype))
    axis = t_out.argmin(axis=1)
    t = np.take_along_axis(t_out, axis[:, None], axis=1)[:, 0]
    return np.where(t > EPS, t, np.inf), _axis_normals(dirs, axis, -1.0)


def _yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation about +z taking object axes to world axes."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def hit_box(
    origins: np.ndarray, dirs: np.ndarray, center: np.ndarray, size: np.ndarray, yaw: float
) -> tuple[np.ndarray, np.ndarray]:
    """Box of full extents `size` centred at `center`, rotated by `yaw` about +z."""
    rot = _yaw_matrix(yaw).astype(dirs.dtype)
    local_o, local_d = (origins - center) @ rot, dirs @ rot  # v @ rot == rot.T @ v: world -> box
    t_in, t_out = _slabs(local_o, local_d, -size / 2, size / 2)
    axis = t_in.argmax(axis=1)
    near, far = t_in.max(axis=1), t_out.min(axis=1)
    t = np.where((near <= far) & (near > EPS), near, np.inf)
    return t, _axis_normals(local_d, axis, -1.0) @ np.ascontiguousarray(rot.T)


def hit_cylinder(
    origins: np.ndarray, dirs: np.ndarray, center: np.ndarray, radius: float, height: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vertical closed cylinder: side wall plus top and bottom caps."""
    p = origins - center
    a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
    b = 2.0 * (p[:, 0] * dirs[:, 0] + p[:, 1] * dirs[:, 1])
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - radius**2
    disc = b**2 - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
        t_side = np.where(
            (disc >= 0)
            & (a > 0)
            & (t_side > EPS)
            & (np.abs(p[:, 2] + t_side * dirs[:, 2]) <= height / 2),
            t_side,
            np.inf,
        )
        caps = [(height / 2 - p[:, 2]) / dirs[:, 2], (-height / 2 - p[:, 2]) / dirs[:, 2]]
    t_caps = []
    for t_cap in caps:
        ok = np.isfinite(t_cap) & (t_cap > EPS)  # finite: not parallel to the cap
        xy = p[:, :2] + np.where(ok, t_cap, 0.0)[:, None] * dirs[:, :2]
        t_caps.append(np.where(ok & ((xy**2).sum(axis=1) <= radius**2), t_cap, np.inf))
    t_cap = np.minimum(*t_caps)
    t = np.minimum(t_side, t_cap)
    side_normal = p + np.where(np.isfinite(t_side), t_side, 0.0)[:, None] * dirs
    side_normal[:, 2] = 0.0
    side_normal /= radius
    cap_normal = np.zeros_like(dirs)
    cap_normal[:, 2] = np.where(t_caps[0] <= t_caps[1], 1.0, -1.0)
    normals = np.where((t_side <= t_cap)[:, None], side_normal, cap_normal)
    return t, normals


def hit_sphere(
    origins: np.ndarray, dirs: np.ndarray, center: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sphere of `radius` at `center`: the nearer root of |o + t d - c| = r."""
    p = origins - center
    a = rowdot(dirs, dirs)
    p = np.broadcast_to(p, dirs.shape)
    b = rowdot(p, dirs)
    disc = b**2 - a * (rowdot(p, p) - radius**2)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    t = np.where((disc >= 0) & (t > EPS), t, np.inf)
    normals = (p + np.where(np.isfinite(t), t, 0.0)[:, None] * dirs) / radius
    return t, normals


def hit_object(
    origins: np.ndarray, dirs: np.ndarray, obj: SceneObject
) -> tuple[np.ndarray, np.ndarray]:
    """Dispatch on the object's shape (sizes are full extents, so radius = size[0] / 2)."""
    center, size = np.asarray(obj.center, dirs.dtype), np.asarray(obj.size, dirs.dtype)
    if obj.shape == "box":
        return hit_box(origins, dirs, center, size, obj.yaw)
    if obj.shape == "cylinder":
        return hit_cylinder(origins, dirs, center, size[0] / 2, size[2])
    if obj.shape == "sphere":
        return hit_sphere(origins, dirs, center, size[0] / 2)
    raise ValueError(f"unknown shape {obj.shape!r}")


def _may_hit(
    origin: np.ndarray, dirs: np.ndarray, dirs_sq: np.ndarray, obj: SceneObject
) -> np.ndarray:
    """Rays `[N]` that meet the object's bounding sphere ahead of `origin`: a cheap pre-test."""
    p = origin - np.asarray(obj.center, dirs.dtype)
    radius = float(np.linalg.norm(obj.size)) / 2
    b = dirs @ p
    disc = b**2 - dirs_sq * (p @ p - radius**2)
    return (disc >= 0) & (np.sqrt(np.maximum(disc, 0.0)) > b)  # far root -b + sqrt(disc) > 0


def cast(
    scene: Scene, origin: np.ndarray, dirs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of rays from one `origin [3]`: t [N], normal [N, 3], object index [N] (-1: room).

    Each object is tested exactly only on the rays that pass its bounding sphere.
    """
    origins = origin[None, :]
    t, normals = hit_room(origins, dirs, scene.room)
    index = np.full(len(dirs), -1)
    dirs_sq = rowdot(dirs, dirs)
    for i, obj in enumerate(scene.objects):
        rows = np.flatnonzero(_may_hit(origin, dirs, dirs_sq, obj))
        t_obj, n_obj = hit_object(origins, dirs[rows], obj)
        closer = t_obj < t[rows]
        rows = rows[closer]
        t[rows] = t_obj[closer]
        normals[rows] = n_obj[closer]
        index[rows] = i
    return t, normals, index
