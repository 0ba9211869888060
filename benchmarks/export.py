"""Export time per scene and Parquet bytes per million Gaussians, on the demo's artifacts.

    make demo && python benchmarks/export.py [--views data/views] [--splat data/splat]

Runs the `export-gaussians` stage into a temporary folder once per torch thread count and
prints seconds per scene, Gaussians per scene and Parquet / PLY bytes per million Gaussians,
with the time relative to the first thread count (measured in the same run).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq
import torch

from pipeline.stages.export_gaussians import ExportGaussiansParams, run


def measure(views: Path, splat: Path, device: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out, previews = Path(tmp) / "gaussians", Path(tmp) / "previews"
        start = time.perf_counter()
        run(ExportGaussiansParams(), views, splat, out, previews, device=device)
        seconds = time.perf_counter() - start
        tables = sorted(out.glob("*.parquet"))
        rows = sum(pq.read_metadata(t).num_rows for t in tables)
        return {
            "scenes": len(tables),
            "seconds_per_scene": seconds / len(tables),
            "gaussians_per_scene": rows / len(tables),
            "parquet_mib_per_million": sum(t.stat().st_size for t in tables) / rows * 1e6 / 2**20,
            "ply_mib_per_million": sum(p.stat().st_size for p in out.glob("*.ply"))
            / rows
            * 1e6
            / 2**20,
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=Path, default=Path("data/views"))
    parser.add_argument("--splat", type=Path, default=Path("data/splat"))
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        rows.append((threads, measure(args.views, args.splat, args.device)))
    base = rows[0][1]["seconds_per_scene"]
    print(
        "| torch threads | scenes | s / scene | ratio | Gaussians / scene | Parquet MiB / 1M "
        "| PLY MiB / 1M |"
    )
    print("|---|---|---|---|---|---|---|")
    for threads, r in rows:
        print(
            f"| {threads} | {r['scenes']} | {r['seconds_per_scene']:.2f} | "
            f"{r['seconds_per_scene'] / base:.2f} | {r['gaussians_per_scene']:.0f} | "
            f"{r['parquet_mib_per_million']:.1f} | {r['ply_mib_per_million']:.1f} |"
        )


if __name__ == "__main__":
    main()
