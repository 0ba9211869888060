"""train-splat's on-demand frame reader against holding every frame in memory.

1. Data time per step on the demo's stores (views + targets): `read_batch` from the stores
   (on demand) against indexing frames read whole beforehand (in memory, what train-splat
   did before), for the demo's views per step and the paper's 100 + 100, with the ratio.
2. Peak RSS of each, each in a fresh process, on a larger synthetic pool (default 20 scenes
   x 400 frames, 32 x 32 splat images, 27 x 27 codes of `--code-dim`): opening the stores
   and `--steps` paper-size steps (on demand) or reading every frame (in memory).

    python benchmarks/train_splat_reader.py --views data/views --targets data/targets
    python benchmarks/train_splat_reader.py --views ... --targets ... --scenes 20 --frames 400
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import zarr

from pipeline.artifacts.views import Views, write_views
from pipeline.artifacts.zarr_groups import create_array, create_frames
from pipeline.core.params import load_section
from pipeline.freesplat.data import Batch, Frames, SceneStore, open_scenes, read_batch, sample_batch
from pipeline.freesplat.losses import SplatLoss
from pipeline.freesplat.model import build_model
from pipeline.stages.train_splat import TrainSplatParams, make_optimizer, step_loss

PAPER_VIEWS = (100, 100)


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rss_mib() -> float:
    """This process's resident set now (Linux)."""
    status = Path("/proc/self/status").read_text()
    return int(next(x for x in status.splitlines() if x.startswith("VmRSS:")).split()[1]) / 1024


def whole(scenes: list[SceneStore]) -> list[Frames]:
    """Every frame of every scene read into memory (train-splat before the reader)."""
    return [s.frames(np.arange(s.n_frames)) for s in scenes]


def from_memory(frames: list[Frames], batch: Batch) -> tuple[Frames, Frames]:
    scene = frames[batch.scene]

    def pick(rows: np.ndarray, codes: bool) -> Frames:
        index = torch.from_numpy(rows)
        return Frames(scene.rgb[index], scene.K[index], scene.c2w[index],
                      scene.codes[index] if codes else None, None)  # fmt: skip

    return pick(batch.context, False), pick(batch.targets, True)


def data_time(scenes: list[SceneStore], views: tuple[int, int], steps: int, memory: bool):
    """Mean seconds per step of drawing and reading a batch."""
    pools = [(s.n_frames, s.context) for s in scenes]
    frames = whole(scenes) if memory else None
    start = time.perf_counter()
    for step in range(steps):
        batch = sample_batch(pools, *views, seed=0, step=step, rank=0)
        from_memory(frames, batch) if memory else read_batch(scenes, batch)
    return (time.perf_counter() - start) / steps


def train_time(scenes: list[SceneStore], params: TrainSplatParams, steps: int) -> float:
    """Mean seconds of the model's part of a step (forward, backward, Adam) on the CPU."""
    cfg = dataclasses.replace(params.model, code_dim=scenes[0].code_dim)
    model, loss_fn = build_model(cfg), SplatLoss(params.loss, params.lpips_net, cfg.mode)
    optimizer, _ = make_optimizer(model, params)
    pools = [(s.n_frames, s.context) for s in scenes]
    views = (params.context_views, params.target_views)
    batches = [read_batch(scenes, sample_batch(pools, *views, 0, step, 0)) for step in range(steps)]
    start = time.perf_counter()
    for context, targets in batches:
        loss, _ = step_loss(model, loss_fn, context, targets)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return (time.perf_counter() - start) / steps


def timing_table(views_dir: Path, targets_dir: Path, params: Path, steps: int) -> None:
    scenes = open_scenes(views_dir, targets_dir)
    demo = load_section(TrainSplatParams, "train_splat", params)
    model = train_time(scenes, demo, 5)
    frames = sum(s.n_frames for s in scenes)
    print(f"\n{len(scenes)} scenes, {frames} frames, codes C = {scenes[0].code_dim} "
          f"({views_dir}); {steps} steps each; the demo model's own step (forward, backward, "
          f"Adam; 1 CPU thread): {model * 1e3:.0f} ms\n")  # fmt: skip
    print(
        "| views per step (context + target) | in memory (ms/step) | on demand (ms/step) | ratio |"
    )
    print("|---|---|---|---|")
    for views in ((demo.context_views, demo.target_views), PAPER_VIEWS):
        data_time(scenes, views, 3, memory=False)  # warm the page cache
        memory = data_time(scenes, views, steps, memory=True)
        lazy = data_time(scenes, views, steps, memory=False)
        print(f"| {views[0]} + {views[1]} | {memory * 1e3:.2f} | {lazy * 1e3:.2f} | "
              f"{lazy / memory:.0f}x |", flush=True)  # fmt: skip


def write_pool(root: Path, scenes: int, frames: int, code_dim: int) -> None:
    """`scenes` synthetic views + targets stores of `frames` frames (random images and codes)."""
    rng = np.random.default_rng(0)
    for s in range(scenes):
        name = f"pool{s:04d}_00"
        c2w = np.repeat(np.eye(4)[None], frames, 0)
        c2w[:, 2, 3] = -np.linspace(0, 3, frames)
        K = np.repeat(np.array([[30.0, 0, 16], [0, 30, 16], [0, 0, 1]])[None], frames, 0)
        views = Views(
            scene_id=name, frame_ids=np.arange(frames, dtype=np.int64), c2w=c2w, K=K,
            rgb=rng.integers(0, 256, (frames, 32, 32, 3), dtype=np.uint8),
            source_size=(40, 32), crop=(0.1, 0.0, 0.9, 1.0),
            depth=rng.uniform(0.5, 5, (frames, 32, 32)).astype(np.float32),
            context=np.linspace(0, frames - 1, 100).astype(np.int64),
        )  # fmt: skip
        write_views(root / "views" / f"{name}.zarr", views, {})
        group = zarr.open_group(root / "targets" / f"{name}.zarr", mode="w", zarr_format=3)
        shape = (frames, 27, 27, code_dim)
        codes = create_frames(group, "codes", shape, "float16", 50)
        for start in range(0, frames, 50):
            stop = min(start + 50, frames)
            codes[start:stop] = rng.standard_normal((stop - start, *shape[1:]), np.float32)
        create_array(group, "frame_ids", (frames,), "int64")[...] = views.frame_ids


def measure_rss(root: Path, mode: str, steps: int) -> None:
    """In this process: open the pool, then read it whole or `steps` paper-size batches."""
    torch.set_num_threads(1)
    base = rss_mib()
    start = time.perf_counter()
    scenes = open_scenes(root / "views", root / "targets")
    opened = time.perf_counter() - start
    if mode == "memory":
        held = whole(scenes)
        size = sum(f.rgb.nbytes + f.codes.nbytes for f in held) / 2**20
    else:
        pools = [(s.n_frames, s.context) for s in scenes]
        for step in range(steps):
            read_batch(scenes, sample_batch(pools, *PAPER_VIEWS, seed=0, step=step, rank=0))
        size = 0.0
    total = time.perf_counter() - start
    print(f"{mode} {base:.0f} {rss_mib():.0f} {peak_rss_mib():.0f} {opened:.1f} {total:.1f} "
          f"{size:.0f}")  # fmt: skip


def rss_table(scenes: int, frames: int, code_dim: int, steps: int) -> None:
    root = Path(tempfile.mkdtemp(prefix="reader-pool-"))
    try:
        start = time.perf_counter()
        write_pool(root, scenes, frames, code_dim)
        print(f"\npool: {scenes} scenes x {frames} frames, C = {code_dim} "
              f"(written in {time.perf_counter() - start:.0f} s)\n")  # fmt: skip
        print("| reader | RSS after imports (MiB) | RSS at the end | peak RSS | frames held | "
              "open (s) | total (s) |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for mode in ("memory", "demand"):
            out = subprocess.run(
                [sys.executable, __file__, "--rss-child", mode, str(root), "--steps", str(steps)],
                check=True, capture_output=True, text=True,
            ).stdout.split()  # fmt: skip
            label = "in memory" if mode == "memory" else f"on demand ({steps} steps of 100 + 100)"
            base, end, peak, opened, total, held = out[1:]
            print(f"| {label} | {base} | {end} | {peak} | {held} | {opened} | {total} |",
                  flush=True)  # fmt: skip
    finally:
        shutil.rmtree(root)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=Path, default=Path("data/views"))
    parser.add_argument("--targets", type=Path, default=Path("data/targets"))
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--code-dim", type=int, default=64)
    parser.add_argument("--rss-child", nargs=2, metavar=("MODE", "ROOT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rss_child:
        measure_rss(Path(args.rss_child[1]), args.rss_child[0], args.steps)
        return
    torch.set_num_threads(1)
    timing_table(args.views, args.targets, args.params, args.steps)
    if args.scenes:
        rss_table(args.scenes, args.frames, args.code_dim, args.steps)


if __name__ == "__main__":
    sys.exit(main())
