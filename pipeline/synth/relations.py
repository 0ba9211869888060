"""Spatial facts read off a scene graph, each computed only where its answer is unambiguous.

Directions are in the floor plane (x, y). An agent's bearing to a point is measured clockwise
from its facing direction in degrees, in (-180, 180]: +90 is its right, -90 its left.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from pipeline.synth.scene_graph import Scene, SceneObject

NEXT_TO_RATIO = 0.7  # the nearest label must be this much closer than any other label
AGENT_CLEARANCE = 0.25  # metres between an agent and any footprint or wall
SIDE_MIN, SIDE_MAX = 35.0, 145.0  # bearings that count as clearly left / right
BOUNDARY_MARGIN = 20.0  # degrees an object must keep from the 90-degree "behind" boundary


def label_counts(scene: Scene) -> Counter[str]:
    return Counter(obj.label for obj in scene.objects)


def has_unique_label(scene: Scene, obj: SceneObject) -> bool:
    """True when "the <label>" alone picks out `obj`."""
    return label_counts(scene)[obj.label] == 1


def name(scene: Scene, obj: SceneObject) -> str | None:
    """The shortest unambiguous noun phrase ("table", "red chair"), None when colour can't tell."""
    if has_unique_label(scene, obj):
        return obj.label
    same = [o for o in scene.objects if o.label == obj.label and o.color == obj.color]
    return f"{obj.color} {obj.label}" if len(same) == 1 else None


def stacked_on(scene: Scene, support: SceneObject) -> SceneObject | None:
    """The object standing on `support` (the generator puts at most one on each)."""
    return next((o for o in scene.objects if o.on_top_of == support.id), None)


def support_of(scene: Scene, obj: SceneObject) -> SceneObject | None:
    return None if obj.on_top_of is None else scene.objects[obj.on_top_of]


def floor_distance(a: SceneObject, b: SceneObject) -> float:
    return math.dist(a.center[:2], b.center[:2])


def next_to_label(scene: Scene, obj: SceneObject) -> str | None:
    """Label of the nearest object by floor-plane centre distance (stacks excluded).

    Only when every object of any other label is clearly farther (NEXT_TO_RATIO).
    """
    best: dict[str, float] = {}
    for other in scene.objects:
        if obj.id in (other.id, other.on_top_of) or other.id == obj.on_top_of:
            continue
        d = floor_distance(obj, other)
        best[other.label] = min(d, best.get(other.label, math.inf))
    if not best:
        return None
    ranked = sorted(best.items(), key=lambda item: item[1])
    if len(ranked) > 1 and ranked[0][1] >= NEXT_TO_RATIO * ranked[1][1]:
        return None
    return ranked[0][0]


@dataclass(frozen=True)
class Situation:
    """An agent standing by `anchor` and facing `target` (both nameable objects)."""

    position: tuple[float, float]
    facing: tuple[float, float]  # unit vector in the floor plane
    anchor: SceneObject
    target: SceneObject

    def bearing(self, point: tuple[float, ...]) -> float:
        dx, dy = point[0] - self.position[0], point[1] - self.position[1]
        fx, fy = self.facing
        ahead, right = dx * fx + dy * fy, dx * fy - dy * fx  # right of (fx, fy) is (fy, -fx)
        return math.degrees(math.atan2(right, ahead))

    def distance(self, obj: SceneObject) -> float:
        return math.dist(self.position, obj.center[:2])

    @property
    def yaw(self) -> float:
        """Angle of the facing direction from +x, counter-clockwise about +z (radians)."""
        return math.atan2(self.facing[1], self.facing[0])


def side(situation: Situation, obj: SceneObject) -> str | None:
    """ "left" / "right" when the object is clearly to one side of the agent."""
    bearing = situation.bearing(obj.center)
    if SIDE_MIN <= abs(bearing) <= SIDE_MAX:
        return "right" if bearing > 0 else "left"
    return None


def count_behind(scene: Scene, situation: Situation, label: str) -> int | None:
    """How many `label` objects are behind the agent, None if one is too near the boundary."""
    bearings = [abs(situation.bearing(o.center)) for o in scene.objects if o.label == label]
    if any(abs(b - 90.0) < BOUNDARY_MARGIN for b in bearings):
        return None
    return sum(b > 90.0 for b in bearings)


def _free(scene: Scene, point: tuple[float, float]) -> bool:
    """Point is inside the room and clear of every footprint by AGENT_CLEARANCE."""
    x, y = point
    room_w, room_d, _ = scene.room
    if not (
        AGENT_CLEARANCE <= x <= room_w - AGENT_CLEARANCE
        and AGENT_CLEARANCE <= y <= room_d - AGENT_CLEARANCE
    ):
        return False
    for obj in scene.objects:
        hx, hy = obj.footprint_half()
        if (
            abs(x - obj.center[0]) < hx + AGENT_CLEARANCE
            and abs(y - obj.center[1]) < hy + AGENT_CLEARANCE
        ):
            return False
    return True


def situations(scene: Scene, rng: np.random.Generator, n: int) -> list[Situation]:
    """Up to `n` agents, each beside a different nameable floor object, facing another one."""
    anchors = [o for o in scene.objects if o.on_top_of is None and name(scene, o)]
    rng.shuffle(anchors)
    found: list[Situation] = []
    for anchor in anchors[:n]:
        reach = max(anchor.footprint_half()) + AGENT_CLEARANCE + 0.15
        spots = []
        for k in range(8):
            angle = k * math.pi / 4
            spot = (
                round(anchor.center[0] + reach * math.cos(angle), 3),
                round(anchor.center[1] + reach * math.sin(angle), 3),
            )
            if _free(scene, spot):
                spots.append(spot)
        targets = [
            o
            for o in scene.objects
            if o.id != anchor.id and o.on_top_of != anchor.id and name(scene, o)
        ]
        if not spots or not targets:
            continue
        spot = spots[int(rng.integers(len(spots)))]
        target = targets[int(rng.integers(len(targets)))]
        dx, dy = target.center[0] - spot[0], target.center[1] - spot[1]
        norm = math.hypot(dx, dy)
        if norm < 0.8:  # too close to say what one faces
            continue
        facing = (round(dx / norm, 6), round(dy / norm, 6))
        found.append(Situation(position=spot, facing=facing, anchor=anchor, target=target))
    return found


def clock(bearing: float) -> int:
    """Clock direction 1..12 of a bearing (12 = straight ahead, 3 = right)."""
    hour = round(bearing / 30.0) % 12
    return hour or 12


def only_object_at(
    scene: Scene, situation: Situation, hour: int, width: float = 10.0, clearance: float = 25.0
) -> SceneObject | None:
    """The one object within `width` degrees of the hour's direction, no other in `clearance`."""
    aim = (hour % 12) * 30.0
    offsets = [
        (abs((situation.bearing(o.center) - aim + 180.0) % 360.0 - 180.0), o) for o in scene.objects
    ]
    near = [o for off, o in offsets if off < clearance]
    if len(near) == 1 and min(off for off, o in offsets if o is near[0]) <= width:
        return near[0]
    return None


def room_type(scene: Scene) -> str:
    """Fixed rule: bed -> bedroom, else sofa -> living room, desk -> office, table -> dining."""
    labels = label_counts(scene)
    for label, kind in (
        ("bed", "bedroom"),
        ("sofa", "living room"),
        ("desk", "office"),
        ("table", "dining room"),
    ):
        if labels[label]:
            return kind
    return "storage room"
