"""Patch and point labels on a hand-built room: a red box in front of a camera facing a wall."""

from __future__ import annotations

import json

import numpy as np

from pipeline.synth.files import json_text
from pipeline.synth.labels import (
    COLOUR_CLASSES,
    KIND_CLASSES,
    UNLABELLED,
    patch_labels,
    point_labels,
)
from pipeline.synth.scene_graph import Scene, SceneObject
from pipeline.synth.trajectory import intrinsics, look_at

BOX = SceneObject(id=0, label="cabinet", color="red", rgb=(200, 40, 40), shape="box",
                  center=(2.0, 3.0, 1.0), size=(1.0, 0.5, 0.6), yaw=0.0, on_top_of=None)
SCENE = Scene("s", (4.0, 5.0, 3.0), (BOX,))


def test_patches_name_the_box_in_the_middle_and_the_room_at_the_edges():
    c2w = look_at(np.array([2.0, 1.0, 1.0]), np.array([2.0, 5.0, 1.0]))  # facing +y
    K = intrinsics(65.0, 320, 240)
    kind, colour = patch_labels(SCENE, c2w, K, 320, 240, 384, 14)
    grid_kind, grid_colour = kind.reshape(27, 27), colour.reshape(27, 27)
    assert grid_kind[13, 13] == KIND_CLASSES.index("cabinet")
    assert grid_colour[13, 13] == COLOUR_CLASSES.index("red")
    assert grid_kind[0, 0] == KIND_CLASSES.index("room") and grid_colour[0, 0] == UNLABELLED
    # the box spans 1.0 of the 4 m wide view at 1.75 m: a band of columns, mixed at its edges
    box_columns = np.flatnonzero(grid_kind[13] == KIND_CLASSES.index("cabinet"))
    assert 9 <= len(box_columns) <= 12  # 45% of 27, less a mixed column at each edge
    assert np.array_equal(box_columns, np.arange(box_columns[0], box_columns[-1] + 1))
    assert abs(box_columns.mean() - 13) <= 0.5


def test_points_take_the_surface_they_lie_near_within_the_tolerance():
    points = np.array([[2.0, 2.76, 1.0],  # 1 cm in front of the box's face
                       [2.0, 4.95, 1.0],  # 5 cm from the far wall
                       [1.0, 1.5, 1.5]])  # in the open, > 0.9 m from everything
    kind, colour = point_labels(SCENE, points, tolerance=0.15)
    assert list(kind) == [KIND_CLASSES.index("cabinet"), KIND_CLASSES.index("room"), UNLABELLED]
    assert list(colour) == [COLOUR_CLASSES.index("red"), UNLABELLED, UNLABELLED]


def test_a_scene_graph_reads_back_as_the_scene_synth_wrote(small_run):
    for folder in sorted((small_run / "scenes").iterdir()):
        text = (folder / "scene_graph.json").read_text()
        assert json_text(Scene.from_json(json.loads(text)).to_json()) == text
