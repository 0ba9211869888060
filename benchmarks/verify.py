"""What "done means verified" costs: `is_done`'s content checks against the hashing DVC does.

Builds a token-like zarr store (float16 [F, 729, D] chunks of one frame in shard files, Zstd
+ CRC32C, as extract-tokens writes them), a PLY and an answers file, and times, per output
kind: `presence` (what opening an input checks: each shard's index), `verify`
(`fingerprint.damage`: every chunk's CRC32C read back, the PLY's and answers' SHA-256) and
`dvc-md5` (the MD5 of the same files, what `dvc add`/`dvc commit` computes for an output it
has not hashed yet).
Prints MB/s and the ratio verify/dvc-md5 measured in the same run, then the time one
verification of all of ScanNet's tokens would take at that speed (the sizes of issue 28's
measurements: 12.05 TB at pool 0, 1.0 TB at pool 100).

    python benchmarks/verify.py                # about 1 GB of tokens, a minute on 2 cores
    python benchmarks/verify.py --frames 16 --dim 896
"""

import argparse
import hashlib
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zarr

from pipeline.artifacts.gaussians import GaussianTable, write_ply
from pipeline.artifacts.zarr_groups import create_frames
from pipeline.core import integrity
from pipeline.core.fingerprint import damage, stamp_store, write_sidecar

PAPER_TOKENS_TB = {"pool 0": 12.05, "pool 100": 1.0}  # measured on a full-size scan, issue 28


def token_store(path: Path, frames: int, dim: int) -> Path:
    group = zarr.open_group(path, mode="w", zarr_format=3)
    array = create_frames(group, "tokens", (frames, 729, dim), "f2")
    rng = np.random.default_rng(0)
    for f in range(frames):  # LLM hidden states: normal-ish values, which Zstd barely shrinks
        array[f] = rng.normal(size=(729, dim)).astype("f2")
    stamp_store(path, "bench")
    return path


def ply_file(path: Path, n: int) -> Path:
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(n, 4)).astype(np.float32)
    table = GaussianTable(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.01, 0.1, (n, 3)).astype(np.float32),
        opacities=rng.uniform(0.1, 0.9, n).astype(np.float32),
        colors=rng.uniform(0, 1, (n, 3)).astype(np.float32),
        codes=np.zeros((n, 1), np.float32),
    )
    write_ply(path, table, stamp="bench")
    return path


def answers_file(path: Path, lines: int) -> Path:
    path.write_text("".join(f'{{"question_id": "q{i}", "answer": "a red chair"}}\n'
                            for i in range(lines)))  # fmt: skip
    write_sidecar(path, "bench")
    return path


def files_of(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def dvc_md5(path: Path) -> None:
    for file in files_of(path):
        with file.open("rb") as stream:
            hashlib.file_digest(stream, "md5")


def seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--dim", type=int, default=3584, help="D: 3584 for LLaVA-OV-7B")
    parser.add_argument("--gaussians", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        outputs = {
            "token store": token_store(root / "t.zarr", args.frames, args.dim),
            "PLY": ply_file(root / "g.ply", args.gaussians),
            "answers": answers_file(root / "a.jsonl", 100_000),
        }
        print("| output | MB | presence s | verify s | dvc-md5 s | verify MB/s | "
              "verify / dvc-md5 |\n|---|---|---|---|---|---|---|")  # fmt: skip
        speeds = {}
        for name, path in outputs.items():
            mb = sum(f.stat().st_size for f in files_of(path)) / 1e6
            presence = seconds(lambda p=path: integrity.zarr_problem(p), args.repeats) \
                if path.is_dir() else float("nan")  # fmt: skip
            assert damage(path) is None
            verify = seconds(lambda p=path: damage(p), args.repeats)
            md5 = seconds(lambda p=path: dvc_md5(p), args.repeats)
            speeds[name] = mb / verify
            print(f"| {name} | {mb:.1f} | {presence:.3f} | {verify:.3f} | {md5:.3f} | "
                  f"{mb / verify:.0f} | {verify / md5:.2f} |")  # fmt: skip
        rate = speeds["token store"] * 1e6  # bytes per second, one core
        print("\nOne verification of all of ScanNet's token stores at that speed, one core (the "
              "files are in the page cache here; from disk it runs at the disk's read speed):")
        for pool, tb in PAPER_TOKENS_TB.items():
            hours = tb * 1e12 / rate / 3600
            print(f"- {pool}: {tb} TB -> {hours:.1f} core-hours")


if __name__ == "__main__":
    main()
