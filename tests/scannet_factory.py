"""Hand-made scenes in the ScanNet export layout, for the reader and sample-frames tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

COLOR_SIZE = (64, 48)  # (W, H), like ScanNet's colour at a small scale
DEPTH_SIZE = (32, 24)  # depth at a different resolution, as in ScanNet


def look_pose(i: int) -> np.ndarray:
    """A valid camera-to-world pose: yaw by 10 degrees per frame, camera 1.5 m up."""
    yaw = np.deg2rad(10 * i)
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    pose[:3, 3] = [0.1 * i, 0.0, 1.5]
    return pose


def write_pose(path: Path, pose: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{v:f}" for v in row) for row in pose) + "\n")


def make_scene(
    root: Path,
    n_frames: int = 6,
    depth: bool = True,
    color_size: tuple[int, int] = COLOR_SIZE,
    depth_size: tuple[int, int] = DEPTH_SIZE,
) -> Path:
    """Write a small scene whose colour frame i is filled with the grey level 10 * i."""
    for sub in ("color", "pose", "intrinsic") + (("depth",) if depth else ()):
        (root / sub).mkdir(parents=True, exist_ok=True)
    w, h = color_size
    K = np.array([[50.0, 0, w / 2, 0], [0, 50.0, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    write_pose(root / "intrinsic" / "intrinsic_color.txt", K)
    rng = np.random.default_rng(0)
    for i in range(n_frames):
        pixels = np.full((h, w, 3), 10 * i, dtype=np.uint8)
        pixels[: h // 2, : w // 2] = rng.integers(0, 255, (h // 2, w // 2, 3), dtype=np.uint8)
        Image.fromarray(pixels).save(root / "color" / f"{i}.jpg", quality=95)
        write_pose(root / "pose" / f"{i}.txt", look_pose(i))
        if depth:
            mm = np.full(depth_size[::-1], 1000 + 100 * i, dtype=np.uint16)
            mm[0, 0] = 0
            Image.fromarray(mm).save(root / "depth" / f"{i}.png")
    return root
