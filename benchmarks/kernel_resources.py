"""Compiled resources of splatcore's fused kernels, optionally beside gsplat's, without a GPU.

Prints one Markdown table: registers, stack (spills), shared memory per block, resident blocks
and warps per SM and tensor-core instructions, for every kernel at every launch configuration
the triton backend uses (splatcore/launch.py), for sm_80 and sm_90.

    python benchmarks/kernel_resources.py                    # splatcore, sm_80 and sm_90
    python benchmarks/kernel_resources.py --arch 90 --json   # machine-readable rows
    python benchmarks/kernel_resources.py --gsplat DIR       # + gsplat's rasterize_to_pixels

--gsplat takes a gsplat 1.5.3 package folder (its wheel ships the CUDA sources, e.g.
`pip download gsplat==1.5.3 --no-deps` and unzip) and compiles its forward and backward
rasterize_to_pixels kernels for sm_90 with nvcc (on PATH or --nvcc; the nvidia-cuda-nvcc wheel
has one) against the installed torch's headers, as gsplat's JIT build does (-O3, fast math).
"""

import argparse
import json
import re
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from splatcore.kernel_resources import (
    SM_LIMITS,
    Resources,
    cuobjdump,
    read_resource_usage,
    resource_table,
)

# gsplat 1.5.3: one block of tile_size^2 threads per tile (tile_size 16), dynamic shared memory
# per thread of id (4 B) + xy/opacity (12 B) + conic (12 B), and in the backward CDIM floats more.
GSPLAT_TILE = 16
GSPLAT_SOURCES = {"fwd": "RasterizeToPixels3DGSFwd.cu", "bwd": "RasterizeToPixels3DGSBwd.cu"}
# 3 and 32 channels; 3 + 256 is padded by rasterize_to_pixels to CDIM 512 (gsplat's
# `rasterization` instead renders it in chunks of 32 channels: 8 x CDIM 32 and one CDIM 3).
GSPLAT_CDIMS = (3, 32, 512)


def gsplat_dynamic_shared(kind: str, cdim: int) -> int:
    """Bytes of dynamic shared memory gsplat's launcher requests per block."""
    per_thread = 4 + 12 + 12 + (4 * cdim if kind == "bwd" else 0)
    return GSPLAT_TILE * GSPLAT_TILE * per_thread


def compile_gsplat(gsplat_dir: Path, nvcc: str, arch: int) -> list[dict]:
    """nvcc gsplat's two rasterize_to_pixels sources to cubins; one row per kernel and CDIM."""
    from torch.utils.cpp_extension import COMMON_NVCC_FLAGS, include_paths

    cuda = gsplat_dir / "cuda"
    includes = [cuda / "include", cuda / "csrc", cuda / "csrc" / "third_party" / "glm"]
    includes += [Path(p) for p in include_paths()]
    flags = ["-cubin", f"-arch=sm_{arch}", "-O3", "-use_fast_math", "-std=c++20"]
    flags += [*COMMON_NVCC_FLAGS, *(f"-I{p}" for p in includes)]

    def build(kind: str) -> tuple[str, dict]:
        with tempfile.TemporaryDirectory() as tmp:
            cubin = Path(tmp) / f"{kind}.cubin"
            source = cuda / "csrc" / GSPLAT_SOURCES[kind]
            subprocess.run([nvcc, *flags, "-o", str(cubin), str(source)], check=True)
            return kind, (read_resource_usage(cubin.read_bytes()), sass_tensor_cores(cubin))

    with ThreadPoolExecutor(len(GSPLAT_SOURCES)) as pool:
        usages = dict(pool.map(build, GSPLAT_SOURCES))
    rows = []
    for kind, (usage, tensor_cores) in usages.items():
        for name, use in usage.items():
            found = re.search(rf"rasterize_to_pixels_3dgs_{kind}_kernelILj(\d+)E", name)
            if not found or int(found.group(1)) not in GSPLAT_CDIMS:
                continue
            cdim = int(found.group(1))
            resources = Resources(
                kernel=f"gsplat {kind}",
                arch=arch,
                block_d=cdim,
                precision="fp32",
                num_warps=GSPLAT_TILE * GSPLAT_TILE // 32,
                registers=use["REG"],
                stack_bytes=use["STACK"],
                shared_bytes=use["SHARED"] + gsplat_dynamic_shared(kind, cdim),
                tensor_core=tensor_cores[name],
            )
            rows.append(resources.as_dict())
    return sorted(rows, key=lambda r: (r["kernel"], r["block_d"]))


def sass_tensor_cores(cubin: Path) -> dict[str, str]:
    """Per function of a cubin: "wgmma" (HGMMA), "mma" (HMMA) or "none", from its SASS."""
    tool = cuobjdump()
    sass = subprocess.run([str(tool), "-sass", str(cubin)], capture_output=True, text=True)
    found = {}
    for section in re.split(r"\n\s*Function : ", sass.stdout)[1:]:
        name, _, code = section.partition("\n")
        found[name.strip()] = next(
            (kind for op, kind in (("HGMMA", "wgmma"), ("HMMA", "mma")) if op in code), "none"
        )
    return found


def markdown(rows: list[dict]) -> str:
    """One table, one row per compiled kernel configuration."""
    header = ["kernel", "arch", "channels/block", "precision", "warps", "registers", "stack",
              "shared/block", "blocks/SM", "warps/SM", "tensor cores"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        cells = [r["kernel"], f"sm_{r['arch']}", r["block_d"], r["precision"], r["num_warps"],
                 r["registers"], f"{r['stack_bytes']} B", f"{r['shared_bytes'] / 1024:.1f} KiB",
                 r["blocks_per_sm"], r["warps_per_sm"], r["tensor_core"]]  # fmt: skip
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", type=int, nargs="+", choices=sorted(SM_LIMITS), default=[80, 90])
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead")
    parser.add_argument("--gsplat", type=Path, help="gsplat package folder to compile for sm_90")
    parser.add_argument("--nvcc", default="nvcc", help="nvcc for --gsplat")
    args = parser.parse_args()

    rows = [r.as_dict() for r in resource_table(tuple(args.arch))]
    if args.gsplat:
        rows += compile_gsplat(args.gsplat, args.nvcc, 90)
    print(json.dumps(rows, indent=1) if args.json else markdown(rows))


if __name__ == "__main__":
    main()
