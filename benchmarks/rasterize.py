"""Rasterizer speed and memory: splatcore's triton (ieee and tf32) and torch backends against
gsplat.

Times `rasterize` forward and forward+backward over a grid of Gaussian counts, view layouts
and channel counts (RGB, RGB + 256 features), and prints one table with the ratios.
`torch-ckpt` is the torch backend with every compositing step checkpointed (what it does
above `composite_torch.CHECKPOINT_ABOVE_BYTES`), beside `torch`, which checkpoints only
above that budget: their ratio is what the budget saves on small images. `torch-16` is the
torch backend at gsplat's 16 x 16 tiles instead of its own 8 x 8 (`rasterize.TILE_SIZES`):
`torch-16/torch` is what the small tiles save. On CPU
only the torch backend runs, and triton too where TRITON_INTERPRET=1 (interpreted, for
testing the benchmark, not its speed); gsplat needs CUDA.

    python benchmarks/rasterize.py            # the full grid, meant for a GPU
    python benchmarks/rasterize.py --quick    # a few minutes on 2 CPU cores
    python benchmarks/rasterize.py --n 100000 --layouts 1x256 --features 256 --out t.md
"""

import argparse
import os
import threading
import time
from collections.abc import Callable

import torch

import splatcore
from splatcore import composite_torch
from splatcore.cameras import orbit

# name: (views, width, height); 100 views at 32x32 is the paper's training step.
LAYOUTS = {"100x32": (100, 32, 32), "10x32": (10, 32, 32), "1x32": (1, 32, 32),
           "1x256": (1, 256, 256), "1x512": (1, 512, 512)}  # fmt: skip
BACKENDS = ("triton", "triton-tf32", "torch", "torch-ckpt", "torch-16", "gsplat")
RATIOS = (("torch", "triton"), ("gsplat", "triton"), ("gsplat", "triton-tf32"),
          ("torch-ckpt", "torch"), ("torch-16", "torch"))


def make_scene(n: int, layout: str, n_features: int, device: torch.device) -> dict:
    """n random Gaussians in [-1, 1]^3 seen by the layout's orbit of cameras."""
    gen = torch.Generator().manual_seed(0)
    n_views, width, height = LAYOUTS[layout]
    viewmats, Ks = orbit(n_views, radius=3.0, height=0.5, width=width, image_height=height)
    scene = {
        "means": torch.rand(n, 3, generator=gen) * 2 - 1,
        "quats": torch.randn(n, 4, generator=gen),
        "scales": 0.005 + 0.025 * torch.rand(n, 3, generator=gen),
        "opacities": 0.05 + 0.9 * torch.rand(n, generator=gen),
        "colors": torch.rand(n, 3, generator=gen),
        "features": torch.randn(n, n_features, generator=gen) if n_features else None,
        "viewmats": viewmats,
        "Ks": Ks,
    }
    scene = {k: v if v is None else v.to(device) for k, v in scene.items()}
    return scene | {"width": width, "height": height}


def renderer(backend: str, scene: dict) -> Callable[[], torch.Tensor]:
    """A call rendering every channel, returning them as one [C, H, W, D] tensor."""
    if backend == "gsplat":
        from gsplat import rasterization

        values = torch.cat([v for v in (scene["colors"], scene["features"]) if v is not None], 1)
        args = [scene[k] for k in ("means", "quats", "scales", "opacities")]
        cams = [scene[k] for k in ("viewmats", "Ks", "width", "height")]
        return lambda: rasterization(*args, values, *cams, packed=False)[0]

    name, precision = ("triton", "tf32") if backend == "triton-tf32" else (backend, "ieee")
    budget, tile_size = composite_torch.CHECKPOINT_ABOVE_BYTES, None
    if backend == "torch-ckpt":
        name, budget = "torch", 0
    if backend == "torch-16":
        name, tile_size = "torch", 16

    def render() -> torch.Tensor:
        default = composite_torch.CHECKPOINT_ABOVE_BYTES
        composite_torch.CHECKPOINT_ABOVE_BYTES = budget
        try:
            out = splatcore.rasterize(**scene, backend=name, precision=precision,
                                      tile_size=tile_size)
        finally:
            composite_torch.CHECKPOINT_ABOVE_BYTES = default
        return torch.cat([v for v in (out.rgb, out.features) if v is not None], -1)

    return render


class PeakMemory:
    """Peak memory above the starting level in MiB: CUDA allocator stats, or sampled RSS."""

    def __init__(self, device: torch.device) -> None:
        self.device, self.peak_mib = device, 0.0

    @staticmethod
    def _rss_mib() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20

    def _sample(self, start: float) -> None:
        while not self._stop.is_set():
            self.peak_mib = max(self.peak_mib, self._rss_mib() - start)
            time.sleep(0.002)

    def __enter__(self) -> "PeakMemory":
        if self.device.type == "cuda":
            torch.cuda.synchronize()
            self._start = torch.cuda.memory_allocated()
            torch.cuda.reset_peak_memory_stats()
        else:
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._sample, args=(self._rss_mib(),))
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize()
            self.peak_mib = (torch.cuda.max_memory_allocated() - self._start) / 2**20
        else:
            self._stop.set()
            self._thread.join()


def measure(step: Callable[[], None], device: torch.device, repeats: int, warmup: int):
    """Median seconds of `step` and its peak memory (MiB)."""
    for _ in range(warmup):
        step()
    times = []
    with PeakMemory(device) as memory:
        for _ in range(repeats):
            if device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            step()
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2], memory.peak_mib


def available(backend: str, device: torch.device) -> bool:
    if backend.startswith("torch"):
        return True
    if device.type != "cuda":
        return backend.startswith("triton") and os.environ.get("TRITON_INTERPRET") == "1"
    if backend == "gsplat":
        try:
            import gsplat  # noqa: F401
        except ImportError:
            return False
    return True


def bench_case(backend: str, scene: dict, device, repeats: int, warmup: int) -> tuple:
    """(forward s, forward MiB, forward+backward s, forward+backward MiB)."""
    render = renderer(backend, scene)
    grads = [scene[k] for k in ("means", "quats", "scales", "opacities", "colors", "features")]
    grads = [t.requires_grad_() for t in grads if t is not None]

    def forward() -> None:
        with torch.no_grad():
            render()

    def forward_backward() -> None:
        image = render()
        image.backward(torch.ones_like(image))
        for t in grads:
            t.grad = None

    return *measure(forward, device, repeats, warmup), *measure(
        forward_backward, device, repeats, warmup
    )


def fmt(value: float | str | None, spec: str = ".1f", unit: str = "") -> str:
    if value is None or isinstance(value, str):
        return value or "-"
    return f"{value:{spec}}{unit}"


def bench_or_oom(backend: str, scene: dict, device, repeats: int, warmup: int) -> tuple:
    """`bench_case`, with "oom" cells when the case does not fit in GPU memory."""
    try:
        return bench_case(backend, scene, device, repeats, warmup)
    except torch.OutOfMemoryError:
        torch.cuda.empty_cache()
        return ("oom",) * 4


def ms(seconds: float | str | None) -> float | str | None:
    return 1e3 * seconds if isinstance(seconds, float) else seconds


def table_row(n: int, layout: str, n_features: int, args, device: torch.device) -> str:
    """One markdown row: per backend fwd ms, f+b ms, f+b MiB; then the f+b time ratios."""
    scene = make_scene(n, layout, n_features, device)
    results = {
        backend: bench_or_oom(backend, scene, device, args.repeats, 0 if args.quick else 2)
        for backend in args.backends
        if available(backend, device)
    }
    cells = [str(n), layout, str(3 + n_features)]
    for backend in BACKENDS:
        fwd, _, both, both_mib = results.get(backend, (None,) * 4)
        cells += [fmt(ms(fwd)), fmt(ms(both)), fmt(both_mib, ".0f")]
    for slow, fast in RATIOS:
        slow_s, fast_s = (results.get(b, (None,) * 4)[2] for b in (slow, fast))
        timed = all(isinstance(t, float) for t in (slow_s, fast_s))
        cells.append(fmt(slow_s / fast_s, ".2f", "x") if timed else "-")
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small grid for 2 CPU cores")
    parser.add_argument("--n", type=int, nargs="+", help="Gaussian counts")
    parser.add_argument("--layouts", nargs="+", choices=LAYOUTS, help="view layouts")
    parser.add_argument("--features", type=int, nargs="+", help="feature channels beside RGB")
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS))
    parser.add_argument("--repeats", type=int, help="timed runs per case (median reported)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", help="also write the table (Markdown) to this file")
    args = parser.parse_args()
    quick = {"n": [2_000], "layouts": ["10x32", "1x256"], "features": [0, 256], "repeats": 1}
    full = {"n": [10_000, 100_000, 1_000_000], "layouts": ["100x32", "1x256", "1x512"],
            "features": [0, 256], "repeats": 10}  # fmt: skip
    for key, value in (quick if args.quick else full).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    device = torch.device(args.device)

    cols = [f"{b} {what}" for b in BACKENDS for what in ("fwd", "f+b", "MiB")]
    header = ["N", "views", "D", *cols, *(f"{slow}/{fast}" for slow, fast in RATIOS)]
    memory = "CUDA allocator peak" if device.type == "cuda" else "sampled RSS growth"
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    lines = [
        f"device: {name}; ms, median of {args.repeats}; MiB: f+b {memory}; ratios: f+b",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    print("\n".join(lines), flush=True)
    for n in args.n:
        for layout in args.layouts:
            for n_features in args.features:
                lines.append(table_row(n, layout, n_features, args, device))
                print(lines[-1], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
