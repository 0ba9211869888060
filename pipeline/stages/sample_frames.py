"""The `sample-frames` stage: a pool of frames per scene, uniform over the frames with a
finite pose, and the `count` context views among them.

The pool is every usable frame (`pool: 0`, what the released training draws its views from)
or `pool` frames; the context views are `count` of the pool's rows, uniform from a seeded
random start (with `pool: 0` they are the frames a `pool: count` store holds). For each
frame it writes the splat-model input: resized so that it covers the splat size,
centre-cropped, with the intrinsics moved along (`resize: released`: the official
preprocessing instead, `CropGeometry.released`). The VLM's 384 x 384 input is not stored:
the stages that run the VLM decode it from the scan (`pipeline.artifacts.vlm_frames`).
"""

from __future__ import annotations

import dataclasses
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.artifacts.scannet import SceneIndex, open_scene, read_color, read_depth
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.user_data import SceneSelection, selected_scenes
from pipeline.artifacts.views import Views, write_views
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.fingerprint import file_sha256, fingerprint, is_done, stamp_store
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


def sample_scene(scene: SceneIndex, params: SampleFramesParams) -> Views:
    """Decode the pool of `scene` (indexed with `min_frames=params.count`)."""
    picks, context = choose_pool(len(scene.frame_ids), params, scene.scene_id)
    crop = CropGeometry.for_resize(
        params.resize, scene.color_size, params.splat_width, params.splat_height
    )
    rgb, depth = [], []
    for frame_id in scene.frame_ids[picks]:
        color = read_color(scene, int(frame_id))
        rgb.append(np.asarray(crop.apply_color(color)))
        if scene.has_depth:
            metres = Image.fromarray(read_depth(scene, int(frame_id)))
            depth.append(np.asarray(crop.apply(metres, Image.Resampling.NEAREST)))
    K = crop.intrinsics(scene.K_color, scene.color_size)
    return Views(
        scene_id=scene.scene_id,
        frame_ids=scene.frame_ids[picks],
        c2w=scene.c2w[picks],
        K=np.repeat(K[None], len(picks), axis=0),
        rgb=np.stack(rgb),
        source_size=scene.color_size,
        crop=crop.normalised_box(),
        depth=np.stack(depth).astype(np.float32) if depth else None,
        context=context,
    )


def scene_fingerprint(scene: SceneIndex, params: SampleFramesParams) -> str:
    """Identity of a scene's inputs and the params: the SHA-256 of the pool's colour (and
    depth) files, which are all a store is decoded from, with every frame id and pose (they
    decide the choice) and the intrinsics. Content, not sizes: a frame edited in place to the
    same size changes it."""
    picks = scene.frame_ids[choose_pool(len(scene.frame_ids), params, scene.scene_id)[0]]
    files = [scene.color_path(int(i)) for i in picks]
    if scene.has_depth:
        files += [scene.depth_path(int(i)) for i in picks]
    return fingerprint(
        STORE_VERSION,
        fingerprint_values(params),
        scene.scene_id,
        scene.frame_ids,
        scene.c2w,
        scene.K_color,
        [file_sha256(path) for path in files],
    )


def run(
    params: SampleFramesParams,
    scenes_root: Path,
    out: Path,
    only_scene: str | None = None,
    selection: SceneSelection | None = None,
    splits_root: Path | None = None,
    prune: bool = False,
) -> list[Path]:
    """Write `<out>/<scene>.zarr` for every scene under `scenes_root`, or only `only_scene`,
    or those the split files of `selection` in `splits_root` list. Stores of scenes not
    processed now are kept, and counted, unless `prune` (and never with `only_scene`)."""
    check(params, "sample_frames params")
    timer = StageTimer("sample-frames", "scenes")
    if only_scene is not None or selection is None:
        folders = scene_paths(scenes_root, "", "scene folder", only_scene)
    else:
        check(selection, "scenes params")
        folders, absent = selected_scenes(selection, scenes_root, splits_root)
        if absent:
            shown = ", ".join(absent[:5]) + (" ..." if len(absent) > 5 else "")
            console.print(f"sample-frames: skipped {len(absent)} listed scene(s) not in "
                          f"{scenes_root} (scenes.missing: skip): {shown}", highlight=False)
    scenes = [open_scene(folder, min_frames=params.count) for folder in folders.values()]
    written, skipped, frames = [], 0, 0
    with output_root(out):
        if only_scene is None:
            prune_stale([out], {s.scene_id for s in scenes}, (".zarr",), "views stores", prune)
        for scene in track(scenes, "sampling frames"):
            if scene.dropped_nonfinite:
                console.print(
                    f"{scene.scene_id}: dropped {scene.dropped_nonfinite} frames with a "
                    "non-finite pose",
                    highlight=False,
                )
            store = Path(out) / f"{scene.scene_id}.zarr"
            expected = scene_fingerprint(scene, params)
            if is_done(store, expected):
                skipped += 1
                continue
            views = sample_scene(scene, params)
            with atomic_path(store, STORE) as tmp:
                write_views(tmp, views, {"version": STORE_VERSION})
                stamp_store(tmp, expected)
            written.append(store)
            frames += len(views.frame_ids)
    timer.summary(len(scenes), f"{frames} frames written, {skipped} scenes already done")
    return written
