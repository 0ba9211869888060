"""What a synthetic room holds where: class labels for the patches of a frame and for 3D points,
the ground truth of a probe that asks whether tokens carry an object's kind and colour.

Kind classes are `room` (walls, floor, ceiling) and the catalogue's labels; colour classes are
the palette's names and only objects have one. A patch is labelled when one thing covers at
least `PURE` of its ray samples; a point when it lies within `tolerance` of a surface, which
then names it. Everything else is unlabelled (-1).
"""

from __future__ import annotations

import numpy as np

from pipeline.synth.catalog import KINDS, PALETTE
from pipeline.synth.frames2d import patch_coverage
from pipeline.synth.scene_graph import Scene
from pipeline.synth.surfaces import ROOM, nearest_surface

KIND_CLASSES: tuple[str, ...] = ("room", *(kind.label for kind in KINDS))
COLOUR_CLASSES: tuple[str, ...] = tuple(PALETTE)
PURE = 0.9  # share of a patch's ray samples one thing must cover (all 9 of 3 x 3)
UNLABELLED = -1


def _object_classes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Per object id, its kind class and colour class."""
    kinds = np.array([KIND_CLASSES.index(o.label) for o in scene.objects], np.int64)
    colours = np.array([COLOUR_CLASSES.index(o.color) for o in scene.objects], np.int64)
    return kinds, colours


def _classes_of(scene: Scene, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kind, colour) int64 per item from its owner (an object id, `ROOM`, or -2: nobody)."""
    kinds, colours = _object_classes(scene)
    kind = np.full(len(owner), UNLABELLED, np.int64)
    colour = np.full(len(owner), UNLABELLED, np.int64)
    is_object = owner >= 0
    kind[owner == ROOM] = KIND_CLASSES.index("room")
    kind[is_object] = kinds[owner[is_object]]
    colour[is_object] = colours[owner[is_object]]
    return kind, colour


def patch_labels(scene: Scene, c2w: np.ndarray, K: np.ndarray, width: int, height: int,
                 size: int, patch: int) -> tuple[np.ndarray, np.ndarray]:
    """(kind, colour) int64 [side * side]: the classes of each patch of the VLM's grid for
    a frame of `width x height` pixels at pose `c2w` (OpenCV axes), squash-resized to `size`."""
    coverage = patch_coverage(scene, c2w, K, width, height, size, patch)
    coverage = coverage.reshape(-1, coverage.shape[-1])
    room_share = 1.0 - coverage.sum(axis=1)
    owner = np.full(len(coverage), -2, np.int64)
    if coverage.shape[1]:
        best = coverage.argmax(axis=1)
        pure_object = coverage[np.arange(len(coverage)), best] >= PURE
        owner[pure_object] = best[pure_object]
    owner[room_share >= PURE] = ROOM
    return _classes_of(scene, owner)


def point_labels(scene: Scene, points: np.ndarray, tolerance: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(kind, colour) int64 [N]: the classes of the surface nearest each point, for points
    within `tolerance` metres of it."""
    owner, distance = nearest_surface(scene, points)
    owner = np.where(distance <= tolerance, owner, -2)
    return _classes_of(scene, owner)
