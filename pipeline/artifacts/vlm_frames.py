"""The VLM's input frames, decoded from the scan when a stage runs the VLM.

Views stores do not keep the 384 x 384 frames (0.4 MB each, over every frame of the pool):
extract-tokens (the token sample) and encode-targets (every pool frame) decode the frames
they feed the vision tower from the scan itself, in the scan manifest's layout (`.sens` or
the export), and squash-resize each whole frame to the tower's input with bicubic, as
LLaVA-OneVision's processor does. A views store records the digest of the scan it was
decoded from (`scan_digest`); a scan that changed since is an error, not a mismatched frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zarr
from PIL import Image

from pipeline.artifacts.scan_manifest import ScanManifest
from pipeline.artifacts.scannet import SceneIndex, read_color
from pipeline.core.errors import InputError


def vlm_frame(color: Image.Image, size: int) -> np.ndarray:
    """uint8 [size, size, 3]: the whole frame squash-resized (bicubic) to the tower's input."""
    return np.asarray(color.resize((size, size), Image.Resampling.BICUBIC))


def scan_of(manifest: ScanManifest, views: zarr.Group, views_path: Path) -> SceneIndex:
    """The scan a views store was sampled from, checked to be the same version of it."""
    scene = str(views.attrs.get("scene_id", views_path.stem.removesuffix(".zarr")))
    digest = manifest.entry(scene).digest
    if views.attrs.get("scan_digest") != digest:
        raise InputError(
            views_path,
            f"sampled from another version of scan {scene} than the manifest's; rerun "
            "sample-frames (`dvc repro`)",
        )
    return manifest.open(scene)


def frame_batches(
    scene: SceneIndex, frame_ids: np.ndarray, size: int, batch: int, workers: int = 4
) -> Iterator[tuple[int, np.ndarray]]:
    """(start, uint8 [b, size, size, 3]) batches of `frame_ids` of `scene`, decoded on
    `workers` threads (PIL decodes and resizes without the GIL), the next batch decoded
    while the caller uses the last."""

    def one(frame_id: int) -> np.ndarray:
        return vlm_frame(read_color(scene, frame_id), size)

    starts = list(range(0, len(frame_ids), batch))
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:

        def submit(start: int) -> list[Future]:
            return [pool.submit(one, int(i)) for i in frame_ids[start : start + batch]]

        pending = submit(starts[0]) if starts else []
        for k, start in enumerate(starts):
            frames = np.stack([f.result() for f in pending])
            pending = submit(starts[k + 1]) if k + 1 < len(starts) else []
            yield start, frames
