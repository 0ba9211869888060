"""Writes one rendered scene in the ScanNet SensReader export layout.

`color/<i>.jpg` (8-bit RGB), `depth/<i>.png` (16-bit, millimetres, 0 = no hit), `pose/<i>.txt`
(camera-to-world, `%f` rows), `intrinsic/{intrinsic,extrinsic}_{color,depth}.txt` (4x4), plus
`scene_graph.json`, the ground truth the questions are asked from.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.synth.files import json_text
from pipeline.synth.render import render_color, render_depth
from pipeline.synth.scene_graph import Scene

DEPTH_SHIFT = 1000.0  # ScanNet's m_depthShift: PNG value = metres x 1000
MAX_DEPTH_MM = 65535


@dataclass(frozen=True)
class Camera:
    """Pixel intrinsics `K` (3x3) of an image `width` x `height`."""

    K: np.ndarray
    width: int
    height: int


def _write_matrix(path: Path, matrix: np.ndarray) -> None:
    np.savetxt(path, matrix, fmt="%f", delimiter=" ")


def _homogeneous(K: np.ndarray) -> np.ndarray:
    """ScanNet's 4x4 intrinsic layout: fx 0 cx 0 / 0 fy cy 0 / 0 0 1 0 / 0 0 0 1."""
    out = np.eye(4)
    out[:3, :3] = K
    return out


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres; no hit (inf) and out-of-range depths become 0 (invalid)."""
    mm = np.round(np.where(np.isfinite(depth), depth, 0.0) * DEPTH_SHIFT)
    return np.where(mm <= MAX_DEPTH_MM, mm, 0).astype(np.uint16)


def write_scene(
    folder: Path, scene: Scene, c2ws: np.ndarray, color: Camera, depth: Camera, jpeg_quality: int
) -> None:
    """Render every pose in `c2ws [F, 4, 4]` and write the scene folder (which must not exist)."""
    for sub in ("color", "depth", "pose", "intrinsic"):
        (folder / sub).mkdir(parents=True)
    _write_matrix(folder / "intrinsic" / "intrinsic_color.txt", _homogeneous(color.K))
    _write_matrix(folder / "intrinsic" / "intrinsic_depth.txt", _homogeneous(depth.K))
    # Colour and depth share the pose, as after ScanNet's registration: identity extrinsics.
    _write_matrix(folder / "intrinsic" / "extrinsic_color.txt", np.eye(4))
    _write_matrix(folder / "intrinsic" / "extrinsic_depth.txt", np.eye(4))
    for i, c2w in enumerate(c2ws):
        rgb = render_color(scene, c2w, color.K, color.width, color.height)
        Image.fromarray(rgb).save(folder / "color" / f"{i}.jpg", quality=jpeg_quality)
        metres = render_depth(scene, c2w, depth.K, depth.width, depth.height)
        Image.fromarray(depth_to_png(metres)).save(folder / "depth" / f"{i}.png")
        _write_matrix(folder / "pose" / f"{i}.txt", c2w)
    (folder / "scene_graph.json").write_text(json_text(scene.to_json()))
