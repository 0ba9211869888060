"""Token extraction speed and token-store codecs.

    python benchmarks/extract.py                       # tiny + 0.5B config on this device
    python benchmarks/extract.py --models tiny,0.5b,7b --frames 64 --batch 16   # on a GPU
    python benchmarks/extract.py --codecs --codec-frames 32                     # the codecs

Models are randomly initialised (`tiny` as make-tiny-vlm builds it, `0.5b` / `7b` from the
real configs written out in `pipeline.vlm.model`): speed does not depend on the weights. The
timed path is the stage's own, `VLM.image_tokens` on uint8 frames plus the float16 copy
to host, in float32 on CPU and bf16 on CUDA. The floor is the SigLIP tower + projector's
FLOPs at the device's dense peak. Prints Markdown tables; `--json` saves the rows.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.tokens import create_tokens
from pipeline.vlm import tiny
from pipeline.vlm.checkpoints import quiet
from pipeline.vlm.configs import SIGLIP_MEAN_STD, known_config, random_model, vision_flops
from pipeline.vlm.model import VLM, Normalisation

# Dense bf16 tensor-core peaks (vendor datasheets, SXM parts): the floor's denominator.
PEAK_BF16 = {"H100": 989e12, "H200": 989e12, "A100": 312e12}
CORPUS = ["What color is the chair?", "brown", "How many pillows are on the bed?", "two"]


def build(name: str, device: torch.device) -> tuple[VLM, float]:
    """A random model of `name` on `device` (bf16 on CUDA) and the seconds it took."""
    start = time.perf_counter()
    dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
    if name == "tiny":
        model, processor = tiny.build(tiny.TinyVLMParams(), CORPUS)
        model = model.to(device, dtype)
        tokenizer = processor.tokenizer
    else:
        model = random_model(known_config(name), seed=0, dtype=dtype, device=device)
        tokenizer = None
    norm = Normalisation(1 / 255, SIGLIP_MEAN_STD, SIGLIP_MEAN_STD)
    return VLM(model, tokenizer, norm, name=name), time.perf_counter() - start


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_extraction(model: VLM, frames: int, batch: int) -> dict:
    device = model.device
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.integers(0, 256, (batch, 384, 384, 3), dtype=np.uint8))
    if device.type == "cuda":
        rgb = rgb.pin_memory()
    model.image_tokens(rgb).to(torch.float16).cpu()  # warm-up (kernels, allocator)
    sync(device)
    n_batches = max(1, frames // batch)
    start = time.perf_counter()
    for _ in range(n_batches):
        model.image_tokens(rgb).to(torch.float16).cpu()
    sync(device)
    seconds = time.perf_counter() - start
    fps = n_batches * batch / seconds
    flops = vision_flops(model.model.config)
    row = {
        "model": model.name,
        "device": device_name(device),
        "dtype": str(model.dtype)[6:],
        "D": model.hidden_size,
        "batch": batch,
        "frames": n_batches * batch,
        "frames/s": fps,
        "GFLOP/frame": flops / 1e9,
        "TFLOP/s": fps * flops / 1e12,
    }
    peak = peak_flops(device)
    if peak:
        row["floor frames/s"] = peak / flops
        row["% of floor"] = 100 * fps * flops / peak
    if device.type == "cuda":
        row["peak GiB"] = torch.cuda.max_memory_allocated(device) / 2**30
    return row


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu x{torch.get_num_threads()}"


def peak_flops(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    name = torch.cuda.get_device_name(device)
    return next((v for k, v in PEAK_BF16.items() if k in name), None)


def codec_rows(frames: int, dim: int, batch: int) -> list[dict]:
    """Write / read figures of each codec on float16 [frames, 729, dim] activation-like data."""
    rng = np.random.default_rng(0)
    kinds = {
        "randn": rng.standard_normal((frames, 729, dim), dtype=np.float32),
        # heavy-tailed with per-channel scales and offsets, like projector outputs
        "student-t, per-channel": (
            rng.standard_t(4, (frames, 729, dim)).astype(np.float32)
            * rng.lognormal(0, 1, dim).astype(np.float32)
            + rng.normal(0, 2, dim).astype(np.float32)
        ),
    }
    settings = [
        ("none", 0),
        ("zstd", 1),
        ("zstd", 3),
        ("blosc-lz4", 5),
        ("blosc-zstd", 1),
        ("blosc-zstd", 5),
    ]
    rows = []
    ids = np.arange(frames, dtype=np.int64)
    for kind, data in kinds.items():
        data16 = data.astype(np.float16)
        raw = data16.nbytes
        for codec, level in settings:
            root = Path(tempfile.mkdtemp(prefix="codec-"))
            try:
                start = time.perf_counter()
                tokens = create_tokens(root / "s.zarr", frames, 729, dim, ids, {}, codec, level)
                for i in range(0, frames, batch):
                    tokens[i : i + batch] = data16[i : i + batch]
                write = time.perf_counter() - start
                disk = sum(p.stat().st_size for p in (root / "s.zarr").rglob("*") if p.is_file())
                start = time.perf_counter()
                back = tokens[...]
                read = time.perf_counter() - start
                assert np.array_equal(back, data16)
                start = time.perf_counter()
                for i in range(0, frames, max(1, frames // 8)):
                    tokens[i]
                one = (time.perf_counter() - start) / len(range(0, frames, max(1, frames // 8)))
            finally:
                shutil.rmtree(root)
            name = codec if codec == "none" else f"{codec}({level})"
            rows.append(
                {
                    "data": kind,
                    "codec": name,
                    "ratio": raw / disk,
                    "write MB/s": raw / write / 1e6,
                    "read MB/s": raw / read / 1e6,
                    "1 frame ms": one * 1e3,
                }
            )
    return rows


def table(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for row in rows for k in row))
    fmt = [
        " | ".join(
            f"{row.get(k, ''):.3g}" if isinstance(row.get(k), float) else str(row.get(k, ""))
            for k in keys
        )
        for row in rows
    ]
    return "\n".join(
        [
            "| " + " | ".join(keys) + " |",
            "|" + "---|" * len(keys),
            *("| " + line + " |" for line in fmt),
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--models", default="tiny,0.5b", help="comma list of tiny, 0.5b, 7b")
    parser.add_argument("--frames", type=int, default=8, help="timed frames per model")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--codecs", action="store_true", help="measure the store codecs")
    parser.add_argument("--codec-frames", type=int, default=32)
    parser.add_argument("--codec-dim", type=int, default=3584)
    parser.add_argument("--json", type=Path, help="write the rows here")
    args = parser.parse_args()
    device = torch.device(
        "cuda"
        if args.device == "auto" and torch.cuda.is_available()
        else "cpu"
        if args.device == "auto"
        else args.device
    )
    quiet()
    results: dict[str, list[dict]] = {"extract": [], "codecs": []}
    for name in filter(None, args.models.split(",")):
        model, built = build(name, device)
        row = time_extraction(model, args.frames, args.batch)
        row["build s"] = built
        results["extract"].append(row)
        print(table([row]), flush=True)
        del model
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
    if results["extract"]:
        print("\n## extraction\n\n" + table(results["extract"]))
    if args.codecs:
        results["codecs"] = codec_rows(args.codec_frames, args.codec_dim, args.batch)
        print(
            f"\n## codecs: float16 [{args.codec_frames}, 729, {args.codec_dim}], chunks "
            f"(1, 729, {args.codec_dim}), {args.batch} frames per write\n"
        )
        print(table(results["codecs"]))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
