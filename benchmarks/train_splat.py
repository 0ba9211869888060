"""Seconds per train-splat step and peak memory, split into encoder / fusion / rendering / loss.

`encoder` is backbone + cost volume + depth network (forward), `fusion` the per-pixel triplets,
PTF and the Gaussian head, `rendering` the rasterizer calls, `loss` the loss terms, and
`backward` the backward pass and Adam step of the whole graph. On CPU it times the demo model
(params.yaml's train_splat section); on a GPU also the paper's setting (100 context and 100
target views at 32x32, tf_efficientnetv2_s, 128 planes, 256-d codes).

    python benchmarks/train_splat.py                  # demo model on CPU (+ paper on a GPU)
    python benchmarks/train_splat.py --steps 5
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
from pathlib import Path

import torch

from pipeline.core.params import load_section
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.cost_volume import select_sources
from pipeline.freesplat.fusion import view_triplets
from pipeline.freesplat.geometry import scale_intrinsics
from pipeline.freesplat.losses import SplatLoss
from pipeline.freesplat.model import FreeSplat
from pipeline.freesplat.render import render
from pipeline.stages.train_splat import TrainSplatParams
from splatcore.cameras import orbit

PARTS = ("encoder", "fusion", "rendering", "loss", "backward")


def paper_params() -> TrainSplatParams:
    model = FreeSplatConfig(pretrained=False)  # same network, no weight download
    return TrainSplatParams(context_views=100, target_views=100, model=model)


def views(n: int, code_dim: int, device: torch.device) -> dict[str, torch.Tensor]:
    """n random 32x32 views on an orbit round the origin, with random codes."""
    gen = torch.Generator().manual_seed(0)
    viewmats, K = orbit(n, radius=3.0, height=0.5, width=32, image_height=32)
    return {
        "rgb": torch.rand(n, 3, 32, 32, generator=gen).to(device),
        "K": K.to(device),
        "c2w": torch.linalg.inv(viewmats).to(device),
        "codes": torch.nn.functional.normalize(torch.randn(n, 32, 32, code_dim, generator=gen),
                                               dim=-1).to(device),  # fmt: skip
    }


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def step(model: FreeSplat, loss_fn: SplatLoss, opt, data, n_ctx: int, n_tgt: int, device):
    """One training step with a timer around each part; returns seconds per part."""
    times, last = {}, time.perf_counter()

    def mark(part: str) -> None:
        nonlocal last
        sync(device)
        now = time.perf_counter()
        times[part] = now - last
        last = now

    rgb, K, c2w = data["rgb"][:n_ctx], data["K"][:n_ctx], data["c2w"][:n_ctx]
    feats, skip = model.encoder(rgb)
    K4 = scale_intrinsics(K, feats[1].shape[-1] / 32, feats[1].shape[-2] / 32)
    cost = model.cost_volume(feats[1], K4, c2w, select_sources(c2w, model.cfg.num_views))
    depth = model.depth(cost, feats, (32, 32))
    mark("encoder")
    gaussians = model.head(model.fusion(view_triplets(depth, skip, K, c2w, rgb), K, c2w, (32, 32)))
    mark("fusion")
    tgt = torch.arange(n_tgt, device=device) % data["rgb"].shape[0]
    out = render(gaussians, data["c2w"][tgt], data["K"][tgt], (32, 32))
    mark("rendering")
    loss, _ = loss_fn(out.rgb, data["rgb"][tgt].permute(0, 2, 3, 1), out.codes, data["codes"][tgt])
    mark("loss")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    mark("backward")
    return times, len(gaussians.means)


def bench(name: str, params: TrainSplatParams, code_dim: int, device: torch.device, steps: int):
    cfg = dataclasses.replace(params.model, code_dim=code_dim)
    model = FreeSplat(cfg).to(device)
    loss_fn = SplatLoss(params.loss, params.lpips_net).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=params.lr)
    data = views(max(params.context_views, params.target_views), code_dim, device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    step(model, loss_fn, opt, data, params.context_views, params.target_views, device)  # warm-up
    totals = dict.fromkeys(PARTS, 0.0)
    for _ in range(steps):
        times, n_gauss = step(model, loss_fn, opt, data, params.context_views,
                              params.target_views, device)  # fmt: skip
        for part in PARTS:
            totals[part] += times[part] / steps
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**30
    else:  # the process's peak resident set (Linux reports KiB)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    cells = " | ".join(f"{totals[p]:.3f}" for p in PARTS)
    views_cell = f"{params.context_views}/{params.target_views}"
    row = f"| {name} | {device.type} | {views_cell} | {n_gauss} | {cells} | "
    print(row + f"{sum(totals.values()):.3f} | {peak:.2f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--demo-code-dim", type=int, default=16)
    args = parser.parse_args()
    print("| setting | device | context/target views | Gaussians | "
          + " | ".join(f"{p} s" for p in PARTS) + " | step s | peak GiB |")  # fmt: skip
    print("|" + "---|" * (len(PARTS) + 6))
    demo = load_section(TrainSplatParams, "train_splat", args.params)
    bench("demo", demo, args.demo_code_dim, torch.device("cpu"), args.steps)
    if torch.cuda.is_available():
        cuda = torch.device("cuda")
        bench("demo", demo, args.demo_code_dim, cuda, args.steps)
        bench("paper", paper_params(), 256, cuda, args.steps)


if __name__ == "__main__":
    main()
