"""Reading a ScanNet scene: the download layout (`<scene>/<scene>.sens`) or the export
layout (SensReader's `color/ depth/ pose/ intrinsic/`).

    <scene>/<scene>.sens                   every frame, JPEG + zlib depth (`artifacts.sens`)
    <scene>/color/<i>.jpg                  8-bit RGB, one size for the whole scene
    <scene>/depth/<i>.png                  16-bit, millimetres, 0 = invalid (optional)
    <scene>/pose/<i>.txt                   4x4 camera-to-world (OpenCV camera axes)
    <scene>/intrinsic/intrinsic_color.txt  4x4 (or 3x3) pixel intrinsics of the colour images

A folder holding `<scene>.sens` is read from it. Indexing (`open_scene`) reads only headers
and text files; pixels are decoded per frame by `read_color` / `read_depth`, the one place
raw images are decoded, the same way for both layouts. Every problem is an `InputError`
naming the file. Frames whose pose holds inf/NaN (real ScanNet has them where tracking
failed) are dropped and counted, not silently.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from pipeline.artifacts.sens import SensIndex, color_jpeg, depth_mm, index_sens
from pipeline.core.errors import InputError
from pipeline.core.text import read_text

ROTATION_TOLERANCE = 1e-3  # |R^T R - I| and |det R - 1|: ScanNet poses are written with %f
DEPTH_MODES = ("I;16", "I;16B", "I")  # Pillow's modes of a 16-bit greyscale PNG
EXPORT_DEPTH_SHIFT = 1000.0  # the export's PNGs hold millimetres


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """The usable frames of one scene, in frame-id order, with their poses and intrinsics."""

    root: Path
    scene_id: str
    frame_ids: np.ndarray  # int64 [F], ascending, only frames with a finite pose
    c2w: np.ndarray  # float64 [F, 4, 4]
    K_color: np.ndarray  # float64 [3, 3] pixel intrinsics of the colour images
    color_size: tuple[int, int]  # (W, H) of every colour image
    depth_size: tuple[int, int] | None  # (W, H) of every depth image, None without depth
    dropped_nonfinite: int  # frames dropped for an inf/NaN pose
    sens: SensIndex | None = None  # the download layout's file; None: the export layout

    @property
    def layout(self) -> str:
        return "export" if self.sens is None else "sens"

    def color_path(self, frame_id: int) -> Path:
        return self.root / "color" / f"{frame_id}.jpg"

    def depth_path(self, frame_id: int) -> Path:
        return self.root / "depth" / f"{frame_id}.png"

    @property
    def has_depth(self) -> bool:
        return self.depth_size is not None


def _frame_files(folder: Path, suffix: str) -> dict[int, Path]:
    """Frame id -> file for the `<int><suffix>` files of `folder` (other names are ignored)."""
    if not folder.is_dir():
        raise InputError(folder, "missing folder")
    files = {}
    for path in folder.iterdir():
        if path.suffix.lower() == suffix and path.stem.isdigit():
            files[int(path.stem)] = path
    return files


def _read_numbers(path: Path) -> np.ndarray:
    try:
        text = read_text(path)
    except OSError as err:
        raise InputError(path, f"unreadable ({err.__class__.__name__})") from err
    try:
        return np.array([float(tok) for tok in text.split()], dtype=np.float64)
    except ValueError as err:
        raise InputError(path, "holds a token that is not a number") from err


def checked_pose(pose: np.ndarray, path: Path, where: str = "") -> np.ndarray:
    """A 4x4 camera-to-world matrix, rigid; non-finite ones are returned as they are (the
    caller drops them). `where` prefixes the problem (`frame 7: ` of a .sens file)."""
    if not np.isfinite(pose).all():
        return pose
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=ROTATION_TOLERANCE):
        raise InputError(path, f"{where}last row must be 0 0 0 1, found {pose[3].tolist()}")
    rot = pose[:3, :3]
    orth_err = np.abs(rot.T @ rot - np.eye(3)).max()
    det = np.linalg.det(rot)
    if orth_err > ROTATION_TOLERANCE or abs(det - 1) > ROTATION_TOLERANCE:
        raise InputError(path, f"{where}rotation is not orthonormal (|R^T R - I| = "
                               f"{orth_err:.3g}, det = {det:.4f})")  # fmt: skip
    return pose


def read_pose(path: Path) -> np.ndarray:
    """A 4x4 camera-to-world matrix; non-finite entries are returned as they are (caller drops)."""
    values = _read_numbers(path)
    if values.size != 16:
        raise InputError(path, f"a pose must be 16 numbers (4x4), found {values.size}")
    return checked_pose(values.reshape(4, 4), path)


def pinhole(
    matrix: np.ndarray, image_size: tuple[int, int], path: Path, where: str = ""
) -> np.ndarray:
    """The 3x3 pixel intrinsics of a 3x3 or 4x4 matrix, checked against the image size."""
    K = matrix[:3, :3].astype(np.float64)
    width, height = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not np.isfinite(K).all() or fx <= 0 or fy <= 0:
        raise InputError(path, f"{where}focal lengths must be finite and positive")
    if not (0 < cx < width and 0 < cy < height):
        raise InputError(path, f"{where}principal point ({cx:g}, {cy:g}) lies outside the "
                               f"{width}x{height} colour images")  # fmt: skip
    if abs(K[0, 1]) > 1e-9 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9 or abs(K[1, 0]) > 1e-9:
        raise InputError(
            path, f"{where}not pinhole intrinsics (expected fx 0 cx / 0 fy cy / 0 0 1)"
        )
    return K


def read_intrinsics(path: Path, image_size: tuple[int, int]) -> np.ndarray:
    """The 3x3 pixel intrinsics from a 4x4 (ScanNet) or 3x3 file, checked against the image."""
    if not path.is_file():
        raise InputError(path, "missing intrinsics file")
    values = _read_numbers(path)
    if values.size not in (9, 16):
        raise InputError(path, f"intrinsics must be 3x3 or 4x4 numbers, found {values.size}")
    side = 3 if values.size == 9 else 4
    return pinhole(values.reshape(side, side), image_size, path)


def _image_size(path: Path) -> tuple[int, int]:
    try:
        with Image.open(path) as img:
            return img.size
    except (OSError, UnidentifiedImageError) as err:
        raise InputError(path, "not a readable image") from err


def _common_size(paths: list[Path], kind: str) -> tuple[int, int]:
    sizes = {}
    for path in paths:
        sizes.setdefault(_image_size(path), path)
    if len(sizes) > 1:
        (size_a, path_a), (size_b, path_b) = list(sizes.items())[:2]
        raise InputError(
            path_b,
            f"{kind} images of mixed sizes in one scene: {size_b[0]}x{size_b[1]} here, "
            f"{size_a[0]}x{size_a[1]} in {path_a.name}",
        )
    return next(iter(sizes))


def sens_file(root: Path) -> Path:
    """Where the download layout keeps a scene's frames: `<scene>/<scene>.sens`."""
    return root / f"{root.name}.sens"


def _usable(poses: np.ndarray, min_frames: int, where: Path) -> np.ndarray:
    """The mask of finite poses; fewer than `min_frames` of them is an error at `where`."""
    finite = np.isfinite(poses).all(axis=(1, 2))
    usable = int(finite.sum())
    if usable < min_frames:
        raise InputError(
            where,
            f"only {usable} frames with a finite pose ({len(poses) - usable} dropped), "
            f"need at least {min_frames}",
        )
    return finite


def open_scene(root: Path | str, min_frames: int = 1) -> SceneIndex:
    """Index a scene folder: frame ids, finite poses, intrinsics and image sizes."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "scene folder not found")
    if sens_file(root).is_file():
        return _open_sens(root, min_frames)
    colors = _frame_files(root / "color", ".jpg")
    if not colors:
        raise InputError(root / "color", "no <i>.jpg colour frames")
    poses = _frame_files(root / "pose", ".txt")
    missing = sorted(set(colors) - set(poses))
    if missing:
        raise InputError(root / "pose" / f"{missing[0]}.txt", "missing pose of a colour frame")
    depth_dir = root / "depth"
    depths = _frame_files(depth_dir, ".png") if depth_dir.exists() else {}
    if depth_dir.exists():
        missing = sorted(set(colors) - set(depths))
        if missing:
            raise InputError(depth_dir / f"{missing[0]}.png", "missing depth of a colour frame")

    frame_ids = np.array(sorted(colors), dtype=np.int64)
    all_poses = np.stack([read_pose(poses[int(i)]) for i in frame_ids])
    finite = _usable(all_poses, min_frames, root / "pose")
    color_size = _common_size([colors[int(i)] for i in frame_ids], "colour")
    depth_size = _common_size([depths[int(i)] for i in frame_ids], "depth") if depths else None
    K = read_intrinsics(root / "intrinsic" / "intrinsic_color.txt", color_size)
    return SceneIndex(
        root=root,
        scene_id=root.name,
        frame_ids=frame_ids[finite],
        c2w=all_poses[finite],
        K_color=K,
        color_size=color_size,
        depth_size=depth_size,
        dropped_nonfinite=int((~finite).sum()),
    )


def _open_sens(root: Path, min_frames: int) -> SceneIndex:
    """Index `<scene>/<scene>.sens` from its headers (frame ids are positions in the file)."""
    index = index_sens(sens_file(root))
    for i, pose in enumerate(index.c2w):
        checked_pose(pose, index.path, f"frame {i}: ")
    finite = _usable(index.c2w, min_frames, index.path)
    return SceneIndex(
        root=root,
        scene_id=root.name,
        frame_ids=np.flatnonzero(finite).astype(np.int64),
        c2w=index.c2w[finite],
        K_color=pinhole(index.intrinsic_color, index.color_size, index.path, "intrinsic_color: "),
        color_size=index.color_size,
        depth_size=index.depth_size,
        dropped_nonfinite=int((~finite).sum()),
        sens=index,
    )


def _decode(path: Path) -> Image.Image:
    """Fully decode an image so that truncated files fail here, with the file named."""
    try:
        with Image.open(path) as img:
            img.load()
            return img.copy()
    except (OSError, UnidentifiedImageError, SyntaxError) as err:
        raise InputError(path, f"unreadable or truncated image ({err})") from err


def read_color(scene: SceneIndex, frame_id: int) -> Image.Image:
    """The colour frame as an RGB PIL image of the scene's colour size."""
    if scene.sens is not None:
        return color_jpeg(scene.sens, frame_id).convert("RGB")
    path = scene.color_path(frame_id)
    img = _decode(path)
    if img.size != scene.color_size:
        raise InputError(path, f"size {img.size} differs from the scene's {scene.color_size}")
    return img.convert("RGB")


def depth_metres(raw: np.ndarray, shift: float) -> np.ndarray:
    """Raw depth (`shift` units a metre) in metres, float32: one conversion for both
    layouts, so the same raw values give the same bits."""
    return np.asarray(raw, dtype=np.float32) / np.float32(shift)


def read_depth(scene: SceneIndex, frame_id: int) -> np.ndarray:
    """The depth frame in metres, float32 [H, W]; 0 where the sensor had no reading."""
    if scene.sens is not None:
        return depth_metres(depth_mm(scene.sens, frame_id), scene.sens.depth_shift)
    path = scene.depth_path(frame_id)
    img = _decode(path)
    if img.mode not in DEPTH_MODES:  # an 8-bit one read as millimetres would be <= 0.255 m
        raise InputError(path, f"depth must be a 16-bit single-channel PNG, found mode {img.mode}")
    if img.size != scene.depth_size:
        raise InputError(path, f"size {img.size} differs from the scene's {scene.depth_size}")
    return depth_metres(np.asarray(img), EXPORT_DEPTH_SHIFT)
