"""Pinhole rendering of a scene: colour (textured room, Lambertian objects) and metric depth.

Each object kind carries a surface pattern (`ObjectKind.pattern`, `period`) that darkens
alternate cells of its albedo by `PATTERN_DEPTH`: horizontal bands, vertical stripes or
checks, in world coordinates. Up close, as for real furniture, the surface tells a chair
from a cabinet of the same colour; without it a 14-pixel patch could not.

Pixel (u, v) looks through its centre ((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1) in OpenCV
camera axes (x right, y down, z forward), so the ray parameter of a hit equals its camera z.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.synth.catalog import KIND_BY_LABEL
from pipeline.synth.raycast import cast, rowdot
from pipeline.synth.scene_graph import Scene

# float32 rays: twice the throughput of float64, and 1e-7 relative error is micrometres here.
RAY_DTYPE = np.float32
AMBIENT = 0.45  # share of the albedo lit regardless of orientation; the rest is Lambertian
CHECKER = 0.5  # floor tile side, metres
STRIPE = 0.25  # wall stripe width, metres
PATTERN_DEPTH = 0.5  # dark cells of an object's pattern keep half its albedo
PATTERNS = ("plain", "bands", "stripes", "checks")
# Room albedo table (0-255): light / dark oak floor tiles, light / dark wall stripes, ceiling.
ROOM_RGB = np.array(
    [[176.0, 146, 108], [140, 112, 80], [214, 208, 196], [196, 190, 178], [232, 232, 228]]
)


@functools.lru_cache(maxsize=8)
def _pixel_dirs(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    """Camera-frame ray directions `[H*W, 3]` (row-major pixels), shared by a camera's frames."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    u, v = u + 0.5, v + 0.5  # pixel centres
    cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    cam = cam.astype(RAY_DTYPE)
    cam.flags.writeable = False
    return cam


def camera_rays(
    c2w: np.ndarray, K: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """The camera centre `[3]` and world ray directions `[H*W, 3]` (row-major), camera-z 1."""
    cam = _pixel_dirs(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)
    # A contiguous right operand keeps matmul on its fast path (a transposed view is ~6x slower).
    rotation = np.ascontiguousarray(c2w[:3, :3].T, dtype=RAY_DTYPE)
    return c2w[:3, 3].astype(RAY_DTYPE), cam @ rotation


def render_depth(
    scene: Scene, c2w: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """Camera-space depth in metres `[H, W]`; inf where a ray leaves the room (camera outside)."""
    t, _, _ = cast(scene, *camera_rays(c2w, K, width, height))
    return t.reshape(height, width)


def _room_albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Checkered floor, vertically striped walls, plain ceiling; `[N, 3]` in 0-255."""
    checker = (np.floor(points[:, 0] / CHECKER) + np.floor(points[:, 1] / CHECKER)) % 2
    along = np.where(np.abs(normals[:, 0]) > 0.5, points[:, 1], points[:, 0])  # wall's own axis
    stripe = np.floor(along / STRIPE) % 2
    row = np.where(normals[:, 2] > 0.5, checker, np.where(normals[:, 2] < -0.5, 4, 2 + stripe))
    return ROOM_RGB[row.astype(np.intp)]


def pattern_cells(points: np.ndarray, pattern: str, period: float) -> np.ndarray:
    """1 on the dark cells of `pattern` at world points [N, 3], else 0: bands alternate with
    height, stripes along x + y (vertical on every wall-facing side), checks both."""
    bands = np.floor(points[:, 2] / period)
    stripes = np.floor((points[:, 0] + points[:, 1]) / period)
    cells = {"plain": np.zeros(len(points)), "bands": bands, "stripes": stripes,
             "checks": bands + stripes}[pattern]
    return cells % 2


def object_albedo(scene: Scene, points: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Albedo [N, 3] (0-255) of object hits (`index` >= 0): colour times its kind's pattern."""
    albedo = np.zeros((len(points), 3))
    for k, obj in enumerate(scene.objects):
        rows = np.flatnonzero(index == k)
        kind = KIND_BY_LABEL[obj.label]
        dark = pattern_cells(points[rows], kind.pattern, kind.period)
        albedo[rows] = np.asarray(obj.rgb, dtype=np.float64) * (1 - PATTERN_DEPTH * dark)[:, None]
    return albedo


def render_color(
    scene: Scene, c2w: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """8-bit RGB `[H, W, 3]` lit by one point light just below the ceiling centre."""
    origin, dirs = camera_rays(c2w, K, width, height)
    t, normals, index = cast(scene, origin, dirs)
    t = np.where(np.isfinite(t), t, 0.0)
    points = origin + t[:, None] * dirs
    albedo = object_albedo(scene, points, index)
    room = index < 0
    albedo[room] = _room_albedo(points[room], normals[room])
    light = np.array([scene.room[0] / 2, scene.room[1] / 2, scene.room[2] - 0.1], RAY_DTYPE)
    to_light = light - points
    lambert = np.clip(rowdot(normals, to_light) / np.sqrt(rowdot(to_light, to_light)), 0.0, 1.0)
    shade = AMBIENT + (1.0 - AMBIENT) * lambert
    rgb = np.clip(np.round(albedo * shade[:, None]), 0, 255).astype(np.uint8)
    return rgb.reshape(height, width, 3)
