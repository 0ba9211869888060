"""The `sample-frames` stage: a pool of frames per scene, uniform over the frames with a
finite pose, and the `count` context views among them.

The pool is every usable frame (`pool: 0`, what the released training draws its views from)
or `pool` frames; the context views are `count` of the pool's rows, uniform from a seeded
random start (with `pool: 0` they are the frames a `pool: count` store holds). For each
frame it writes the splat-model input: resized so that it covers the splat size,
centre-cropped, with the intrinsics moved along (`resize: released`: the official
preprocessing instead, `CropGeometry.released`). The VLM's 384 x 384 input is not stored:
the stages that run the VLM decode it from the scan (`pipeline.artifacts.vlm_frames`).

The scans come from the manifest `index-scans` wrote (`artifacts.scan_manifest`): a store's
fingerprint is its scan's digest there (also its `scan_digest` attribute), the params and
the frames chosen, so a rerun reads no image. Only the pool's frames are decoded, over
`workers` processes, and put together in frame order.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import zlib
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from itertools import repeat
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.artifacts.scan_manifest import ScanEntry, ScanManifest, build_manifest
from pipeline.artifacts.scannet import SceneIndex, read_color, read_depth
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.views import Views, write_views
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import fingerprint, is_done, stamp_store
from pipeline.core.ownership import STORE
from pipeline.core.params import check, fingerprint_values, param, seed_param
from pipeline.core.progress import StageTimer, console, track

STORE_VERSION = 4  # 4: image arrays in shard files
RESIZES = ("ours", "released")
RELEASED_FRAME = (640, 480)  # the official first resizes every colour frame to this (bicubic)
RELEASED_MARGIN = 1.015  # the official crop shim's over-scale before its centre crop


@dataclasses.dataclass
class SampleFramesParams:
    """`sample_frames` section of params.yaml."""

    count: int = param(100, ge=1)  # context views per scene (the paper: 100)
    # frames kept, uniform: 0 = every usable frame (as released)
    pool: int = param(0, ge=0, released=0)
    seed: int = seed_param()  # random start of the uniform grids, per scene
    splat_height: int = param(32, ge=1)  # the splat model's input (32 x 32 in the paper)
    splat_width: int = param(32, ge=1)
    # splat images: ours (one LANCZOS resize, cx shifted by the crop) or the official's
    resize: str = param("ours", choices=RESIZES, released="released", quiet_default=True)
    # processes decoding a scene's frames (the store is the same for any number)
    workers: int = param(1, ge=1, affects_output=False)

    def relations(self) -> list[tuple[bool, str]]:
        return [
            (
                self.pool == 0 or self.pool >= self.count,
                f"pool must be 0 (every frame) or >= count ({self.count}), not {self.pool}",
            )
        ]


@dataclasses.dataclass(frozen=True)
class CropGeometry:
    """Resize a (W, H) frame to (rw, rh), then keep the box (x0, y0) + (w, h).

    With `frame` (the official's geometry) a colour frame is first resized to `frame` with
    PIL bicubic, and the principal point stays where it is in the full frame, normalised."""

    rw: int
    rh: int
    x0: int
    y0: int
    w: int
    h: int
    frame: tuple[int, int] | None = None

    @classmethod
    def cover(cls, source: tuple[int, int], w: int, h: int) -> CropGeometry:
        """The smallest resize of `source` that covers w x h, and its centred w x h box."""
        sw, sh = source
        scale = max(w / sw, h / sh)
        rw, rh = max(w, round(sw * scale)), max(h, round(sh * scale))
        return cls(rw, rh, (rw - w) // 2, (rh - h) // 2, w, h)

    @classmethod
    def released(cls, w: int, h: int) -> CropGeometry:
        """The official crop shim: `RELEASED_FRAME` scaled by 1.015 times the cover scale,
        sizes rounded, and its centred w x h box (whatever the source size)."""
        fw, fh = RELEASED_FRAME
        scale = max(RELEASED_MARGIN * h / fh, RELEASED_MARGIN * w / fw)
        rw, rh = round(fw * scale), round(fh * scale)
        return cls(rw, rh, (rw - w) // 2, (rh - h) // 2, w, h, RELEASED_FRAME)

    @classmethod
    def for_resize(cls, resize: str, source: tuple[int, int], w: int, h: int) -> CropGeometry:
        """The geometry `sample_frames.resize` names."""
        return cls.released(w, h) if resize == "released" else cls.cover(source, w, h)

    def intrinsics(self, K: np.ndarray, source: tuple[int, int]) -> np.ndarray:
        """Pixel intrinsics of the cropped image (continuous pixel coordinates, centres at +0.5)."""
        sx, sy = self.rw / source[0], self.rh / source[1]
        out = K.copy()
        out[0] *= sx
        out[1] *= sy
        if self.frame is None:
            out[0, 2] -= self.x0
            out[1, 2] -= self.y0
        else:  # the official keeps cx / W and cy / H, of the full frame, for the crop
            out[0, 2] = K[0, 2] / source[0] * self.w
            out[1, 2] = K[1, 2] / source[1] * self.h
        return out

    def normalised_box(self) -> tuple[float, float, float, float]:
        return (
            self.x0 / self.rw,
            self.y0 / self.rh,
            (self.x0 + self.w) / self.rw,
            (self.y0 + self.h) / self.rh,
        )

    def apply(self, img: Image.Image, resample: Image.Resampling) -> Image.Image:
        resized = img.resize((self.rw, self.rh), resample)
        return resized.crop((self.x0, self.y0, self.x0 + self.w, self.y0 + self.h))

    def apply_color(self, img: Image.Image) -> Image.Image:
        """The splat image of a colour frame: through `frame` (bicubic) first, if set, then
        LANCZOS (uint8 throughout, as the official's PIL round trip: 255 * (v / 255) is v)."""
        if self.frame is not None:
            img = img.resize(self.frame, Image.Resampling.BICUBIC)
        return self.apply(img, Image.Resampling.LANCZOS)


def choose_frames(n_usable: int, count: int, seed: int, scene_id: str) -> np.ndarray:
    """`count` sorted positions uniform over `n_usable` frames, with a seeded random start."""
    rng = np.random.default_rng([seed, zlib.crc32(scene_id.encode())])
    step = n_usable / count
    start = rng.uniform(0, step)
    return np.floor(start + step * np.arange(count)).astype(np.int64)


def choose_pool(n_usable: int, params: SampleFramesParams, scene_id: str):
    """(pool, context): the positions among the usable frames that the store keeps, and the
    rows of the pool that are the context views. With `pool: 0` the pool is every frame and
    the context the `count` frames of `choose_frames`; otherwise the pool is `pool` frames of
    `choose_frames` and the context `count` of its rows, chosen the same way."""
    size = n_usable if params.pool == 0 else min(params.pool, n_usable)
    pool = choose_frames(n_usable, size, params.seed, scene_id)
    return pool, choose_frames(size, params.count, params.seed, scene_id)


def decode_frames(
    scene: SceneIndex, frame_ids: np.ndarray, crop: CropGeometry
) -> tuple[np.ndarray, np.ndarray | None]:
    """The splat images (uint8 [n, h, w, 3]) and depth (float32 [n, h, w], None without
    depth) of `frame_ids`, in their order; a worker's task."""
    rgb, depth = [], []
    for frame_id in frame_ids:
        color = read_color(scene, int(frame_id))
        rgb.append(np.asarray(crop.apply_color(color)))
        if scene.has_depth:
            metres = Image.fromarray(read_depth(scene, int(frame_id)))
            depth.append(np.asarray(crop.apply(metres, Image.Resampling.NEAREST)))
    return np.stack(rgb), np.stack(depth).astype(np.float32) if depth else None


@dataclasses.dataclass(frozen=True)
class FrameWorkers:
    """Where frames are decoded: here (`pool` None, one worker) or over a process pool."""

    count: int
    pool: Executor | None = None


@contextmanager
def frame_workers(count: int) -> Iterator[FrameWorkers]:
    """`count` decoding processes (spawned: the parent may hold zarr's I/O threads); with
    1, frames are decoded in this process."""
    if count < 1:
        raise InputError("--workers", f"must be at least 1, not {count}")
    if count == 1:
        yield FrameWorkers(1)
        return
    with ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield FrameWorkers(count, pool)


def decode_pool(
    scene: SceneIndex, frame_ids: np.ndarray, crop: CropGeometry, workers: FrameWorkers
) -> tuple[np.ndarray, np.ndarray | None]:
    """`decode_frames` of `frame_ids`, in chunks over the workers and put back in frame
    order, so that the arrays are the same for any number of workers."""
    if workers.pool is None:
        return decode_frames(scene, frame_ids, crop)
    chunks = np.array_split(frame_ids, min(len(frame_ids), 4 * workers.count))
    parts = list(workers.pool.map(decode_frames, repeat(scene), chunks, repeat(crop)))
    depth = None if parts[0][1] is None else np.concatenate([d for _, d in parts])
    return np.concatenate([rgb for rgb, _ in parts]), depth


def sample_scene(
    scene: SceneIndex, params: SampleFramesParams, workers: FrameWorkers = FrameWorkers(1)
) -> Views:
    """Decode the pool of `scene` (indexed with `min_frames=params.count`)."""
    picks, context = choose_pool(len(scene.frame_ids), params, scene.scene_id)
    crop = CropGeometry.for_resize(
        params.resize, scene.color_size, params.splat_width, params.splat_height
    )
    rgb, depth = decode_pool(scene, scene.frame_ids[picks], crop, workers)
    K = crop.intrinsics(scene.K_color, scene.color_size)
    return Views(
        scene_id=scene.scene_id,
        frame_ids=scene.frame_ids[picks],
        c2w=scene.c2w[picks],
        K=np.repeat(K[None], len(picks), axis=0),
        rgb=rgb,
        source_size=scene.color_size,
        crop=crop.normalised_box(),
        depth=depth,
        context=context,
    )


def scene_fingerprint(scene: SceneIndex, entry: ScanEntry, params: SampleFramesParams) -> str:
    """Identity of a store: its scan's manifest digest (of content: a `.sens`'s headers, an
    export's files), the params and the frames they choose; no image is read for it."""
    picks = scene.frame_ids[choose_pool(len(scene.frame_ids), params, scene.scene_id)[0]]
    return fingerprint(
        STORE_VERSION, fingerprint_values(params), scene.scene_id, entry.digest, picks
    )


def scans_in_memory(scenes_root: Path, only_scene: str | None = None) -> ScanManifest:
    """The manifest of every scene folder of `scenes_root` (or only `only_scene`), built
    here and not written: a run over a folder without `index-scans`."""
    folders = scene_paths(scenes_root, "", "scene folder", only_scene).values()
    return build_manifest(scenes_root, folders)


def run(
    params: SampleFramesParams,
    scans: ScanManifest | Path,
    out: Path,
    only_scene: str | None = None,
    prune: bool = False,
    workers: int = 1,
) -> list[Path]:
    """Write `<out>/<scene>.zarr` for every scan of the manifest `scans`, or only
    `only_scene`; `scans` a folder of scene folders instead: its scans indexed here
    (`scans_in_memory`). Stores of scenes not processed now are kept, and counted, unless
    `prune` (and never with `only_scene`). Frames are decoded over `workers` processes."""
    check(params, "sample_frames params")
    timer = StageTimer("sample-frames", "scenes")
    if not isinstance(scans, ScanManifest):
        scans = scans_in_memory(Path(scans), only_scene)
    scene_ids = scans.scene_ids if only_scene is None else [only_scene]
    entries = [scans.entry(s) for s in scene_ids]
    written, skipped, frames = [], 0, 0
    with output_root(out), frame_workers(workers) as decoders:
        if only_scene is None:
            prune_stale([out], set(scene_ids), (".zarr",), "views stores", prune)
        for scene_id, entry in track(list(zip(scene_ids, entries, strict=True)), "sampling frames"):
            scene = scans.open(scene_id, min_frames=params.count)  # one scene's index at a time
            if scene.dropped_nonfinite:
                console.print(
                    f"{scene_id}: dropped {scene.dropped_nonfinite} frames with a non-finite pose",
                    highlight=False,
                )
            store = Path(out) / f"{scene_id}.zarr"
            expected = scene_fingerprint(scene, entry, params)
            if is_done(store, expected):
                skipped += 1
                continue
            views = sample_scene(scene, params, decoders)
            with atomic_path(store, STORE) as tmp:
                attrs = {"version": STORE_VERSION, "scan_digest": entry.digest}
                write_views(tmp, views, attrs)
                stamp_store(tmp, expected)
            written.append(store)
            frames += len(views.frame_ids)
    timer.summary(len(scene_ids), f"{frames} frames written, {skipped} scenes already done")
    return written
