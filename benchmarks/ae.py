"""Autoencoder training throughput, and the token loader against raw Zarr reads.

    python -m benchmarks.ae                                   # demo widths, D = 64, on CPU
    python -m benchmarks.ae --widths paper --dim 3584 --frames 32 --steps 20   # paper scale

Writes random float16 token stores (`--scenes` x `--frames` x 729 x D) with the
extract-tokens writer into a temporary folder, then times, in tokens per second:
- `zarr read`: the same frames read one by one in random order, on one thread (the raw
  speed of the store);
- `loader`: `TokenLoader` over them (random frames, whole-chunk reads on reader threads,
  in-buffer shuffle), float16 batches moved to the device;
- `train step`: forward + backward + AdamW on batches already on the device;
- `train epoch`: the stage's own `train_epoch`, loader included.
The loader is not the bottleneck when `loader` is well above `train step`. Prints a
Markdown table; `--json` saves the row.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.tokens import create_tokens, open_token_stores
from pipeline.autoencoder.batches import TokenLoader
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, reconstruction_loss
from pipeline.core.distributed import resolve_device
from pipeline.stages.train_ae import train_epoch

WIDTHS = {
    "paper": ((2048, 1024, 512, 256), (512, 1024, 2048)),
    "demo": ((128, 64, 32), (64, 128)),
}
ATTRS = {"model": "benchmark", "revision": None, "vision_feature_layer": -1, "grid": [27, 27]}


def write_stores(root: Path, scenes: int, frames: int, dim: int, codec: str) -> None:
    rng = np.random.default_rng(0)
    for scene in range(scenes):
        ids = np.arange(frames, dtype=np.int64)
        tokens = create_tokens(root / f"s{scene:04d}.zarr", frames, 729, dim, ids, ATTRS, codec, 1)
        for frame in range(frames):
            tokens[frame] = rng.standard_normal((729, dim), dtype=np.float32).astype(np.float16)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def rate(tokens: int, start: float) -> float:
    return tokens / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--widths", choices=sorted(WIDTHS), default="demo")
    parser.add_argument("--dim", type=int, default=64, help="D (3584 for LLaVA-OV-7B)")
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=32, help="frames per scene")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--steps", type=int, default=100, help="timed training steps")
    parser.add_argument("--workers", type=int, default=2, help="loader reader threads")
    parser.add_argument("--buffer-frames", type=int, default=8)
    parser.add_argument("--codec", default="zstd", help="token-store codec (artifacts.tokens)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--json", type=Path, help="write the row here")
    args = parser.parse_args()
    device = resolve_device(args.device)
    encoder, decoder = WIDTHS[args.widths]
    config = AutoencoderConfig(in_dim=args.dim, encoder_dims=encoder, decoder_dims=decoder)
    with tempfile.TemporaryDirectory() as tmp:
        write_stores(Path(tmp), args.scenes, args.frames, args.dim, args.codec)
        stores = open_token_stores(Path(tmp))
        pairs = np.array([(s, f) for s in range(args.scenes) for f in range(args.frames)])
        order = pairs[np.random.default_rng(1).permutation(len(pairs))]
        total = len(pairs) * 729

        start = time.perf_counter()
        for s, f in order:
            np.asarray(stores[s].tokens[int(f)])
        zarr_read = rate(total, start)

        loader = TokenLoader(
            stores, pairs, args.batch, shuffle=True, equal_shards=True,
            buffer_frames=args.buffer_frames, workers=args.workers,
        )  # fmt: skip
        start = time.perf_counter()
        for batch in loader.batches(0):
            batch.to(device)  # the float32 cast is the training step's (on the GPU there)
        sync(device)
        loader_rate = rate(total, start)

        torch.manual_seed(0)
        model = Autoencoder(config).to(device)
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, foreach=True)
        batches = [torch.randn(args.batch, args.dim, device=device) for _ in range(4)]
        for i in range(args.steps + 5):
            if i == 5:  # warm-up steps (kernels, allocator) are not timed
                sync(device)
                start = time.perf_counter()
            x = batches[i % len(batches)]
            loss = reconstruction_loss(model(x)[1], x)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        sync(device)
        step_rate = rate(args.steps * args.batch, start)

        start = time.perf_counter()
        train_epoch(model, optimizer, loader, 1, device)
        sync(device)
        epoch_rate = rate(total, start)
    row = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "threads": torch.get_num_threads(),
        "widths": args.widths,
        "D": args.dim,
        "batch": args.batch,
        "codec": args.codec,
        "zarr read tok/s": round(zarr_read),
        "loader tok/s": round(loader_rate),
        "train step tok/s": round(step_rate),
        "train epoch tok/s": round(epoch_rate),
        "loader / train step": round(loader_rate / step_rate, 2),
    }
    print("| " + " | ".join(row) + " |")
    print("|" + "---|" * len(row))
    print("| " + " | ".join(str(v) for v in row.values()) + " |")
    if args.json:
        args.json.write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
