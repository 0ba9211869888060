"""What opening a scene costs train-splat: a chunk file per frame against shard files.

Writes one views + targets scene of `--frames` frames in each layout and `--copies` copies
of it: `per-frame chunks` (every per-frame array, K and c2w too, a chunk file a frame: the
layout before issue 28's "a few files per scene") and `shards` (what the writers write now:
K, c2w, frame_ids and context one chunk each, the images a chunk a frame inside a few shard
files). Then times `open_scenes` on each pool (its checks: every chunk file's presence, or
every shard's index; K, c2w, frame_ids and context read), warm page cache, and prints the
files per scene, the ms per frame and the ratio, measured in the same run.

    python benchmarks/store_open.py                  # 200 copies of a 600-frame scene
    python benchmarks/store_open.py --copies 20 --frames 5000
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from pipeline.artifacts.views import Views, write_views
from pipeline.artifacts.zarr_groups import create_array, create_frames
from pipeline.core.fingerprint import stamp_store
from pipeline.freesplat.data import open_scenes

NAME = "pool0000_00"


def views_of(frames: int) -> Views:
    rng = np.random.default_rng(0)
    return Views(
        scene_id=NAME, frame_ids=np.arange(frames, dtype=np.int64),
        c2w=np.repeat(np.eye(4)[None], frames, 0),
        K=np.repeat(np.array([[30.0, 0, 16], [0, 30, 16], [0, 0, 1]])[None], frames, 0),
        rgb=rng.integers(0, 256, (frames, 32, 32, 3), dtype=np.uint8),
        source_size=(40, 32), crop=(0.1, 0.0, 0.9, 1.0),
        depth=rng.uniform(0.5, 5, (frames, 32, 32)).astype(np.float32),
        context=np.linspace(0, frames - 1, 100).astype(np.int64),
    )  # fmt: skip


def per_frame_views(path: Path, views: Views) -> None:
    """The views store as written before: every array of rank 3 or more a chunk a frame."""
    group = zarr.open_group(path, mode="w", zarr_format=3)
    for name in ("frame_ids", "c2w", "K", "rgb", "depth", "context"):
        data = getattr(views, name)
        chunks = (1, *data.shape[1:]) if data.ndim > 2 else data.shape
        create_array(group, name, data.shape, data.dtype, chunks)[...] = data
    group.attrs.update({"scene_id": NAME, "source_size": [40, 32], "crop": list(views.crop)})


def write_scene(root: Path, frames: int, sharded: bool, code_dim: int) -> None:
    """One views and one targets store of `frames` frames, stamped, in either layout."""
    views = views_of(frames)
    if sharded:
        write_views(root / "views" / f"{NAME}.zarr", views, {})
    else:
        per_frame_views(root / "views" / f"{NAME}.zarr", views)
    path = root / "targets" / f"{NAME}.zarr"
    group = zarr.open_group(path, mode="w", zarr_format=3)
    shape = (frames, 27, 27, code_dim)
    codes = np.random.default_rng(1).standard_normal(shape).astype(np.float16)
    if sharded:
        writer = create_frames(group, "codes", shape, "float16", 16)
        for start in range(0, frames, 16):
            writer[start : start + 16] = codes[start : start + 16]
    else:
        create_array(group, "codes", shape, "float16", (1, *shape[1:]))[...] = codes
    create_array(group, "frame_ids", (frames,), "int64")[...] = views.frame_ids
    for store in (root / "views" / f"{NAME}.zarr", path):
        stamp_store(store, "bench")


def pool(root: Path, frames: int, copies: int, sharded: bool, code_dim: int) -> int:
    """`copies` copies of one scene under `root`; the files of one scene (both stores)."""
    write_scene(root, frames, sharded, code_dim)
    for kind in ("views", "targets"):
        for i in range(1, copies):
            shutil.copytree(root / kind / f"{NAME}.zarr", root / kind / f"pool{i:04d}_00.zarr")
    return sum(1 for kind in ("views", "targets")
               for p in (root / kind / f"{NAME}.zarr").rglob("*") if p.is_file())  # fmt: skip


def open_seconds(root: Path, repeats: int) -> float:
    """The fastest of `repeats` openings of the whole pool (the first warms the cache)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        open_scenes(root / "views", root / "targets")
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--copies", type=int, default=200)
    parser.add_argument("--code-dim", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    frames = args.frames * args.copies
    print(f"open_scenes on {args.copies} copies of a {args.frames}-frame scene (views + "
          f"targets), warm page cache, best of {args.repeats}\n")  # fmt: skip
    print("| layout | files per scene | open (s) | ms per frame |\n|---|---|---|---|")
    results = {}
    for label, sharded in (("per-frame chunks", False), ("shards", True)):
        with tempfile.TemporaryDirectory(prefix="store-open-") as tmp:
            files = pool(Path(tmp), args.frames, args.copies, sharded, args.code_dim)
            seconds = open_seconds(Path(tmp), args.repeats)
            results[label] = seconds / frames * 1e3  # printed before the (slow) clean-up
            print(f"| {label} | {files} | {seconds:.2f} | {results[label]:.4f} |", flush=True)
    ratio = results["per-frame chunks"] / results["shards"]
    print(f"\nshards open {ratio:.0f}x faster per frame")


if __name__ == "__main__":
    main()
