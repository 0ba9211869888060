"""Procedural rooms: a z-up box of floor, walls and ceiling holding labelled, coloured primitives.

Objects stand on the floor without overlapping; some small ones stand on a table, desk or
cabinet so that "on top of" has ground truth. Every number is rounded to the millimetre (and
yaw to 1e-4 rad) when drawn, so that `scene_graph.json` describes exactly what is rendered.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from pipeline.synth.catalog import KIND_BY_LABEL, KINDS, PALETTE, ObjectKind

WALL_MARGIN = 0.1  # metres kept free between objects and walls
GAP = 0.1  # metres kept free between footprints of floor objects
PLACEMENT_TRIES = 200


@dataclass(frozen=True)
class SceneObject:
    """One labelled primitive; `size` is its full extent along its own axes (x, y, z)."""

    id: int
    label: str
    color: str
    rgb: tuple[int, int, int]
    shape: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float  # rotation about +z, radians (boxes only; 0 for cylinders and spheres)
    on_top_of: int | None  # id of the object it stands on, None when on the floor

    def footprint_half(self) -> tuple[float, float]:
        """Half extents of the world-axis-aligned rectangle around the object's floor footprint."""
        c, s = abs(math.cos(self.yaw)), abs(math.sin(self.yaw))
        hx, hy = self.size[0] / 2, self.size[1] / 2
        return c * hx + s * hy, s * hx + c * hy

    @property
    def top(self) -> float:
        return self.center[2] + self.size[2] / 2


@dataclass(frozen=True)
class Scene:
    """A room spanning [0, W] x [0, D] x [0, H] (z up, metres) and its objects, ids 0..n-1."""

    scene_id: str
    room: tuple[float, float, float]
    objects: tuple[SceneObject, ...]

    @classmethod
    def from_json(cls, doc: dict) -> Scene:
        """The scene `to_json` wrote (`synth`'s `scene_graph.json`)."""
        objects = tuple(SceneObject(**{**o, "rgb": tuple(o["rgb"]), "center": tuple(o["center"]),
                                       "size": tuple(o["size"])}) for o in doc["objects"])
        return cls(doc["scene_id"], tuple(doc["room"]["size"]), objects)

    def to_json(self) -> dict:
        return {
            "scene_id": self.scene_id,
            "room": {"size": list(self.room), "min": [0.0, 0.0, 0.0], "up": "+z", "unit": "m"},
            "objects": [asdict(obj) for obj in self.objects],
        }


def _mm(value: float) -> float:
    return round(float(value), 3)


def _draw_labels(rng: np.random.Generator, n: int) -> list[ObjectKind]:
    """`n` kinds drawn by weight, none more often than its `max_count`."""
    counts = dict.fromkeys(KIND_BY_LABEL, 0)
    kinds = []
    for _ in range(n):
        allowed = [kind for kind in KINDS if counts[kind.label] < kind.max_count]
        weights = np.array([kind.weight for kind in allowed])
        kind = allowed[rng.choice(len(allowed), p=weights / weights.sum())]
        counts[kind.label] += 1
        kinds.append(kind)
    return kinds


def _draw_size(rng: np.random.Generator, kind: ObjectKind) -> tuple[float, float, float]:
    sx, sy, sz = (rng.uniform(lo, hi) for lo, hi in zip(kind.size_min, kind.size_max, strict=True))
    if kind.shape == "cylinder":
        sy = sx
    elif kind.shape == "sphere":
        sy = sz = sx
    return _mm(sx), _mm(sy), _mm(sz)


def _overlaps(a: SceneObject, b: SceneObject) -> bool:
    (ahx, ahy), (bhx, bhy) = a.footprint_half(), b.footprint_half()
    return (
        abs(a.center[0] - b.center[0]) < ahx + bhx + GAP
        and abs(a.center[1] - b.center[1]) < ahy + bhy + GAP
    )


def _on_floor(
    rng: np.random.Generator,
    kind: ObjectKind,
    base: dict,
    room: tuple[float, float, float],
    placed: list[SceneObject],
) -> SceneObject | None:
    """A floor placement of `kind` clear of walls and `placed`, or None if none was found."""
    yaw = 0.0
    if kind.shape == "box":  # mostly wall-aligned, as furniture is
        yaw = round(float(rng.choice([0.0, math.pi / 2]) + rng.uniform(-0.3, 0.3)), 4)
    for _ in range(PLACEMENT_TRIES):
        probe = SceneObject(**base, center=(0.0, 0.0, 0.0), yaw=yaw, on_top_of=None)
        hx, hy = probe.footprint_half()
        lo_x, hi_x = WALL_MARGIN + hx, room[0] - WALL_MARGIN - hx
        lo_y, hi_y = WALL_MARGIN + hy, room[1] - WALL_MARGIN - hy
        if lo_x >= hi_x or lo_y >= hi_y:
            return None
        center = (
            _mm(rng.uniform(lo_x, hi_x)),
            _mm(rng.uniform(lo_y, hi_y)),
            _mm(base["size"][2] / 2),
        )
        candidate = SceneObject(**base, center=center, yaw=yaw, on_top_of=None)
        if not any(_overlaps(candidate, other) for other in placed):
            return candidate
    return None


def _on_support(rng: np.random.Generator, base: dict, support: SceneObject) -> SceneObject | None:
    """`base` standing on the top face of `support` (offset within it), or None if it won't fit."""
    half = max(base["size"][0], base["size"][1]) / 2
    free_x, free_y = support.size[0] / 2 - half, support.size[1] / 2 - half
    if free_x <= 0 or free_y <= 0:
        return None
    u, v = rng.uniform(-0.6, 0.6) * free_x, rng.uniform(-0.6, 0.6) * free_y
    c, s = math.cos(support.yaw), math.sin(support.yaw)
    center = (
        _mm(support.center[0] + c * u - s * v),
        _mm(support.center[1] + s * u + c * v),
        _mm(support.top + base["size"][2] / 2),
    )
    return SceneObject(**base, center=center, yaw=0.0, on_top_of=support.id)


def generate_scene(
    scene_id: str,
    rng: np.random.Generator,
    room_size: tuple[float, float],
    room_height: tuple[float, float],
    n_objects: tuple[int, int],
    stack_probability: float,
) -> Scene:
    """A room and `n_objects[0]..n_objects[1]` objects drawn from `rng` (large ones first)."""
    room = (
        _mm(rng.uniform(*room_size)),
        _mm(rng.uniform(*room_size)),
        _mm(rng.uniform(*room_height)),
    )
    n = int(rng.integers(n_objects[0], n_objects[1] + 1))
    kinds = sorted(_draw_labels(rng, n), key=lambda k: (k.small, -k.size_max[0] * k.size_max[1]))
    colors = list(PALETTE)
    placed: list[SceneObject] = []
    for kind in kinds:
        color = colors[int(rng.integers(len(colors)))]
        base = {
            "id": len(placed),
            "label": kind.label,
            "color": color,
            "rgb": PALETTE[color],
            "shape": kind.shape,
            "size": _draw_size(rng, kind),
        }
        obj = None
        carrying = {o.on_top_of for o in placed}
        supports = [o for o in placed if KIND_BY_LABEL[o.label].support and o.id not in carrying]
        if kind.small and supports and rng.random() < stack_probability:
            obj = _on_support(rng, base, supports[int(rng.integers(len(supports)))])
        if obj is None:
            obj = _on_floor(rng, kind, base, room, [o for o in placed if o.on_top_of is None])
        if obj is not None:
            placed.append(obj)
    return Scene(scene_id=scene_id, room=room, objects=tuple(placed))
