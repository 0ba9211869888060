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


def float32_texts(root: Path) -> None:
    """Rewrite an export's pose and intrinsic texts with their values rounded to float32
    (written exactly), the precision a `.sens` file stores them in."""
    for path in [*(root / "pose").glob("*.txt"), root / "intrinsic" / "intrinsic_color.txt"]:
        values = np.loadtxt(path).astype(np.float32).astype(np.float64)
        path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in values) + "\n")


def export_to_sens(root: Path, out: Path, imu_frames: int = 3) -> Path:
    """The export scene at `root` as `<out>/<scene>/<scene>.sens`: the same JPEG bytes, depth
    values, poses and intrinsics (call `float32_texts` first for equal poses); returns the
    new scene folder."""
    from pipeline.artifacts.sens import write_sens

    ids = sorted(int(p.stem) for p in (root / "color").glob("*.jpg"))
    jpegs = [(root / "color" / f"{i}.jpg").read_bytes() for i in ids]
    depths = [np.asarray(Image.open(root / "depth" / f"{i}.png"), np.uint16) for i in ids]
    poses = np.stack([np.loadtxt(root / "pose" / f"{i}.txt") for i in ids])
    K = np.loadtxt(root / "intrinsic" / "intrinsic_color.txt")
    with Image.open(root / "color" / f"{ids[0]}.jpg") as first:
        size = first.size
    imu = np.arange(imu_frames * 15, dtype=np.float64).reshape(imu_frames, 15)
    scene = out / root.name
    scene.mkdir(parents=True, exist_ok=True)
    write_sens(scene / f"{root.name}.sens", jpegs, depths, poses, K, K, size, imu=imu)
    return scene
