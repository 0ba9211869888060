"""How many of the entropy sampler's selected rows the ranking rule (ties by ascending row
index, `samplers.ranked`) changes against the order select-tokens used before it: `torch.topk`
on the CPU for `entropy_precision: released`, `np.argpartition` then by score for `fp32`.

    python benchmarks/tie_rule.py                        # data/gaussians, data/ae, 2 blocks
    python benchmarks/tie_rule.py --n-blocks 44 --gaussians DIR --ae DIR

Per scene and precision it prints K, the rows tied with the K-th score, the rows selected by
one order and not the other, and the ranks (positions handed to the LLM) whose row differs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import read_parquet
from pipeline.autoencoder.model import load_autoencoder
from pipeline.selection import samplers


def before(h: np.ndarray | torch.Tensor, k: int, precision: str) -> np.ndarray:
    """Positions of the top k of `h` in the order select-tokens gave them before the rule."""
    if precision == "released":
        return torch.topk(torch.as_tensor(h), k, largest=True, sorted=True).indices.numpy()
    h = np.asarray(h)
    top = np.argpartition(-h, k - 1)[:k] if k < len(h) else np.arange(len(h))
    return samplers.by_score(top, h[top])[0]


def scene_rows(codes: np.ndarray, decode: samplers.Decoder, n_blocks: int, precision: str):
    """(K, rows tied with the K-th score, rows only one order selects, ranks that differ)."""
    if precision == "released":
        h16, finite = samplers.released_entropies(codes, decode, 8192)
        h = h16[torch.from_numpy(np.flatnonzero(finite))]
    else:
        exact = samplers.entropies(codes, decode, 8192)
        h = torch.from_numpy(exact[np.isfinite(exact)])
    k = samplers.budget(len(h), n_blocks, "scene")
    old, new = before(h, k, precision), samplers.ranked(h)[:k]
    values = h.float().numpy()
    kth = values[new[-1]]
    tied = int(np.isnan(values).sum() if np.isnan(kth) else (values == kth).sum())
    return k, tied, len(np.setdiff1d(new, old)), int((old != new).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--gaussians", type=Path, default=Path("data/gaussians"))
    parser.add_argument("--ae", type=Path, default=Path("data/ae"))
    parser.add_argument("--n-blocks", type=int, default=2, help="select_tokens.n_blocks")
    args = parser.parse_args()
    files = sorted(args.gaussians.glob("*.parquet"))
    if not files:
        raise SystemExit(f"{args.gaussians}: no Gaussians files")
    model = load_autoencoder(args.ae)
    print("| scene | precision | K | tied with the K-th | rows changed | ranks changed |")
    print("|---|---|---|---|---|---|")
    totals = {p: np.zeros(3, np.int64) for p in samplers.PRECISIONS}  # K, rows, ranks
    for path in files:
        codes = read_parquet(path, ["codes"])["codes"]
        for precision in samplers.PRECISIONS:
            k, tied, rows, ranks = scene_rows(codes, model.decode, args.n_blocks, precision)
            totals[precision] += (k, rows, ranks)
            print(f"| {path.stem} | {precision} | {k} | {tied} | {rows} | {ranks} |")
    for precision, (k, rows, ranks) in totals.items():
        print(f"| all | {precision} | {k} | | {rows} | {ranks} |")


if __name__ == "__main__":
    with torch.inference_mode():
        main()
