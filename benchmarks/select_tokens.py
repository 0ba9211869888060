"""Token samplers and the Gaussians Parquet file at scene scale.

    python benchmarks/select_tokens.py          # N = 100k and 1M, K = 44 x 729 = 32,076
    python benchmarks/select_tokens.py --quick  # N = 20k and 100k (entropy on CPU is the slow one)

Random centres in a 6 x 6 x 3 m room and random unit codes (C = 256). Times, in seconds:
- each sampler of `pipeline.selection.samplers` at each N; entropy decodes with a random decoder of
  the paper's widths (256 -> 512 -> 1024 -> 2048 -> D = 3584, GELU between), on CPU only
  up to `--entropy-max-n` (100k: about 20 MFLOP a Gaussian);
- FPS ours (fpsample's bucket method) against a plain torch FPS loop at a smaller N;
- `write_parquet` / `read_parquet` (all fields, and the centres alone) and the file's
  bytes per million Gaussians.
Prints Markdown tables; `--json` saves the rows.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import GaussianTable, read_parquet, write_parquet
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig
from pipeline.core.distributed import resolve_device
from pipeline.selection import samplers

N_BLOCKS = 44  # K = 32,076


def room(n: int, code_dim: int, seed: int = 0) -> GaussianTable:
    rng = np.random.default_rng(seed)
    codes = rng.standard_normal((n, code_dim), dtype=np.float32)
    quats = rng.standard_normal((n, 4), dtype=np.float32)
    return GaussianTable(
        means=rng.uniform([0, 0, 0], [6, 6, 3], (n, 3)),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.005, 0.05, (n, 3)),
        opacities=rng.uniform(0, 1, n),
        colors=rng.uniform(0, 1, (n, 3)),
        codes=codes / np.linalg.norm(codes, axis=1, keepdims=True),
    )


def seconds(fn: Callable[[], object], device: torch.device) -> float:
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - start


def torch_fps(points: torch.Tensor, k: int) -> torch.Tensor:
    """Plain farthest point sampling: k steps, each updating every point's nearest distance."""
    picked = torch.empty(k, dtype=torch.long, device=points.device)
    nearest = torch.full((len(points),), float("inf"), device=points.device)
    current = 0
    for step in range(k):
        picked[step] = current
        nearest = torch.minimum(nearest, ((points - points[current]) ** 2).sum(dim=1))
        current = int(nearest.argmax())
    return picked


def table(rows: list[dict[str, object]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(str(v) for v in row.values()) + " |" for row in rows]
    return "\n".join(lines)


def sampler_runs(
    gaussians: GaussianTable, decode: samplers.Decoder, chunk: int
) -> dict[str, Callable[[], object]]:
    """The samplers on one scene, each a call with its own seeded generator."""
    g, rng = gaussians, np.random.default_rng

    def spatial() -> object:
        return samplers.spatial_order(samplers.random(len(g), N_BLOCKS, rng(0), "b"), g.means)

    return {
        "entropy": lambda: samplers.entropy(g.codes, decode, N_BLOCKS, "b", chunk),
        "fps": lambda: samplers.fps(g.means, N_BLOCKS, rng(0), "b"),
        "random": lambda: samplers.random(len(g), N_BLOCKS, rng(0), "b"),
        "density": lambda: samplers.density(g.means, N_BLOCKS, rng(0), "b"),
        "random + spatial order": spatial,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="N = 20k and 100k")
    parser.add_argument("--sizes", type=int, nargs="+", help="Gaussians per scene (overrides)")
    parser.add_argument("--dim", type=int, default=3584, help="D (3584 for LLaVA-OV-7B)")
    parser.add_argument("--chunk", type=int, default=8192, help="entropy decode chunk")
    parser.add_argument(
        "--entropy-max-n", type=int, help="time entropy only up to this N (CPU default: 100k)"
    )
    parser.add_argument("--reference-n", type=int, help="N of the torch FPS loop reference")
    parser.add_argument("--device", default="auto", help="where entropy decodes")
    parser.add_argument("--json", type=Path, help="write the rows here")
    args = parser.parse_args()
    sizes = args.sizes or ([20_000, 100_000] if args.quick else [100_000, 1_000_000])
    reference_n = args.reference_n or (10_000 if args.quick else 50_000)
    device = resolve_device(args.device)
    entropy_max_n = args.entropy_max_n or (10**12 if device.type == "cuda" else 100_000)
    torch.manual_seed(0)
    decoder = Autoencoder(AutoencoderConfig(in_dim=args.dim)).to(device).eval()

    def decode(codes: torch.Tensor) -> torch.Tensor:
        return decoder.decode(codes.to(device))

    sampler_rows, file_rows = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            gaussians = room(n, 256)
            runs = sampler_runs(gaussians, decode, args.chunk)
            row: dict[str, object] = {"N": n, "K": samplers.budget(n, N_BLOCKS, "bench")}
            for name, fn in runs.items():
                skip = name == "entropy" and n > entropy_max_n  # minutes at 1M on a CPU
                row[f"{name} s"] = "not run" if skip else round(seconds(fn, device), 3)
            sampler_rows.append(row)

            path = Path(tmp) / f"{n}.parquet"
            write_s = seconds(lambda g=gaussians, p=path: write_parquet(p, g, "b", "m"), device)
            read_s = seconds(lambda p=path: read_parquet(p), device)
            means_s = seconds(lambda p=path: read_parquet(p, ["means"]), device)
            file_rows.append(
                {
                    "N": n,
                    "MiB per 1M Gaussians": round(path.stat().st_size / n * 1e6 / 2**20, 1),
                    "raw float32 MiB per 1M": round((14 + 256) * 4 * 1e6 / 2**20, 1),
                    "write s": round(write_s, 3),
                    "read all s": round(read_s, 3),
                    "read x y z s": round(means_s, 3),
                }
            )
            path.unlink()

    means = room(reference_n, 1).means
    k = samplers.budget(reference_n, N_BLOCKS, "bench")
    ours = seconds(lambda: samplers.fps(means, N_BLOCKS, np.random.default_rng(0), "b"), device)
    reference = seconds(lambda: torch_fps(torch.from_numpy(means), k), torch.device("cpu"))
    fps_row = {
        "N": reference_n,
        "K": k,
        "fpsample bucket s": round(ours, 3),
        "torch loop s": round(reference, 3),
        "speed-up": round(reference / ours, 1),
    }
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"device {name}, {torch.get_num_threads()} threads, D = {args.dim}\n")
    print(table(sampler_rows) + "\n\n" + table([fps_row]) + "\n\n" + table(file_rows))
    if args.json:
        rows = {"samplers": sampler_rows, "fps": fps_row, "parquet": file_rows, "device": name}
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
