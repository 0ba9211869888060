"""What a synthetic room may contain: object kinds with their shape and size ranges, and colours."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ObjectKind:
    """One label: its primitive, full extents (x, y, z) in metres, and how it may be placed."""

    label: str
    plural: str
    shape: str  # "box" (yaw-rotated), "cylinder" (vertical) or "sphere"
    size_min: tuple[float, float, float]
    size_max: tuple[float, float, float]
    weight: float  # relative frequency when drawing labels
    max_count: int
    support: bool = False  # a small object may stand on its top face
    small: bool = False  # may stand on a support instead of the floor
    pattern: str = "plain"  # surface pattern (render.PATTERNS): what tells kinds apart up close
    period: float = 0.1  # its period, metres


# Tallest stack: cabinet 1.0 m + lamp 0.45 m = 1.45 m, below SynthParams.camera_height_min.
KINDS: tuple[ObjectKind, ...] = (
    ObjectKind("bed", "beds", "box", (1.4, 1.9, 0.45), (1.8, 2.1, 0.6), 1.0, 1, pattern="bands",
               period=0.1),
    ObjectKind("sofa", "sofas", "box", (1.6, 0.8, 0.75), (2.1, 0.95, 0.9), 1.0, 1,
               pattern="checks", period=0.18),
    ObjectKind("table", "tables", "box", (0.9, 0.6, 0.7), (1.4, 0.9, 0.78), 2.0, 2, support=True,
               pattern="stripes", period=0.32),
    ObjectKind("desk", "desks", "box", (1.0, 0.5, 0.72), (1.4, 0.7, 0.78), 1.0, 2, support=True,
               pattern="bands", period=0.32),
    ObjectKind(
        "cabinet", "cabinets", "box", (0.5, 0.4, 0.8), (0.9, 0.55, 1.0), 1.0, 2, support=True,
        pattern="checks", period=0.32,
    ),
    ObjectKind("chair", "chairs", "box", (0.42, 0.42, 0.8), (0.5, 0.5, 0.95), 3.0, 6,
               pattern="stripes", period=0.1),
    ObjectKind(
        "trash can", "trash cans", "cylinder", (0.25, 0.25, 0.35), (0.35, 0.35, 0.55), 1.0, 2,
        pattern="bands", period=0.18,
    ),
    ObjectKind("box", "boxes", "box", (0.25, 0.25, 0.2), (0.4, 0.4, 0.35), 1.0, 3, small=True,
               pattern="checks", period=0.1),
    ObjectKind(
        "lamp", "lamps", "cylinder", (0.16, 0.16, 0.3), (0.24, 0.24, 0.45), 1.0, 2, small=True,
        pattern="stripes", period=0.18,
    ),
    ObjectKind("ball", "balls", "sphere", (0.18, 0.18, 0.18), (0.3, 0.3, 0.3), 1.0, 3, small=True),
)

KIND_BY_LABEL: dict[str, ObjectKind] = {kind.label: kind for kind in KINDS}

# Colour names as ScanQA answers spell them, with the albedo the renderer paints.
PALETTE: dict[str, tuple[int, int, int]] = {
    "red": (200, 40, 40),
    "green": (40, 160, 60),
    "blue": (40, 70, 200),
    "yellow": (230, 200, 40),
    "white": (235, 235, 235),
    "black": (30, 30, 30),
    "brown": (120, 75, 40),
    "orange": (235, 130, 30),
    "purple": (130, 50, 160),
    "gray": (128, 128, 128),
    "pink": (240, 150, 180),
}
