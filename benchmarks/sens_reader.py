"""What reading a `.sens` scan costs: the header walk (index-scans, `open_scene`) and the
per-frame decode (sample-frames), and sample-frames' pool decode over 1 and N workers.

Writes a synthetic scan at ScanNet's sizes (1296 x 968 JPEG colour, 640 x 480 zlib depth,
a smooth image with noise so the JPEGs have a real-world size) of `--frames` frames, then
times, warm page cache, `index_sens` (best of `--repeats`), one colour JPEG decode and one
depth decode per frame, and `sample_scene` of every frame over 1 and `--workers` processes.

    python benchmarks/sens_reader.py                 # 200 frames, 4 workers
    python benchmarks/sens_reader.py --frames 2000 --workers 8
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.artifacts.scannet import open_scene
from pipeline.artifacts.sens import color_jpeg, depth_mm, index_sens, write_sens
from pipeline.stages.sample_frames import SampleFramesParams, frame_workers, sample_scene

COLOR, DEPTH = (1296, 968), (640, 480)
K = np.array([[1170.19, 0, 647.75, 0], [0, 1170.19, 483.75, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def synthetic(path: Path, frames: int) -> None:
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0 : COLOR[1], 0 : COLOR[0]]
    base = np.stack([x % 256, y % 256, (x + y) % 256], -1).astype(np.int16)
    buffer = io.BytesIO()
    noise = rng.integers(-12, 12, base.shape, dtype=np.int16)
    Image.fromarray(np.clip(base + noise, 0, 255).astype(np.uint8)).save(buffer, "JPEG", quality=90)
    jpeg = buffer.getvalue()
    dy, dx = np.mgrid[0 : DEPTH[1], 0 : DEPTH[0]]
    depth = (1000 + 3 * dx + 2 * dy).astype(np.uint16)
    poses = np.repeat(np.eye(4)[None], frames, 0)
    write_sens(path, [jpeg] * frames, [depth] * frames, poses, K, K, COLOR,
               imu=np.zeros((frames, 15)))  # fmt: skip


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "scene0000_00"
        folder.mkdir()
        path = folder / "scene0000_00.sens"
        synthetic(path, args.frames)
        n = args.frames
        print(f"{n} frames, {path.stat().st_size / 2**20:.1f} MiB")
        walk = best(lambda: index_sens(path), args.repeats)
        print(f"header walk: {walk * 1e6 / n:.1f} us/frame ({walk * 1e3:.1f} ms)")
        index = index_sens(path)
        colour = best(lambda: [color_jpeg(index, i) for i in range(n)], 1)
        print(f"colour JPEG decode: {colour * 1e3 / n:.2f} ms/frame")
        depth = best(lambda: [depth_mm(index, i) for i in range(n)], 1)
        print(f"depth zlib decode: {depth * 1e3 / n:.2f} ms/frame")
        scene = open_scene(folder)
        params = SampleFramesParams(count=min(100, n), pool=0)
        for workers in (1, args.workers):
            with frame_workers(workers) as decoders:
                sample_scene(scene, params, decoders)  # the workers started
                seconds = best(lambda: sample_scene(scene, params, decoders), 1)
            print(f"sample_scene, {workers} worker(s): {seconds * 1e3 / n:.2f} ms/frame")


if __name__ == "__main__":
    main()
