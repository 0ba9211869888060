"""Compiled resources of the fused Triton kernels, read without a GPU.

Each kernel is compiled for an NVIDIA target at the launch configurations in `launch`; ptxas
reports registers, stack (spills) and static shared memory in the cubin, read back with the
`cuobjdump` that ships in Triton's wheel. Occupancy follows from those three and the SM's
limits, as in CUDA's occupancy calculator. Needs TRITON_INTERPRET unset (interpreted kernels
cannot be compiled); `resource_table` runs the compiles in worker processes.
"""

import multiprocessing
import os
import re
import subprocess
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from .launch import DEFAULT_TILE, LAUNCHES, block_d_options, kernel_constexprs
from .precision import PRECISIONS

INTERPRET = "TRITON_INTERPRET"
INT32_POINTERS = ("ids_ptr", "offsets_ptr")  # `composite` passes int32 ids; all else is float32


@dataclass(frozen=True)
class SmLimits:
    """Per-SM limits of one compute capability (CUDA programming guide, compute capabilities)."""

    registers: int = 65536
    max_warps: int = 64
    max_blocks: int = 32
    shared_bytes: int = 233472  # 228 KiB on sm_90; 164 KiB on sm_80
    register_unit: int = 256  # registers are allocated per warp in units of 256
    shared_unit: int = 128
    # CUDA reserves 1 KiB of shared memory per block (sm_80 on). cuobjdump already shows 1 KiB
    # of static shared memory in every sm_90 cubin, so there it may be counted twice: the
    # occupancy errs low, never high.
    shared_reserved: int = 1024


SM_LIMITS = {80: SmLimits(shared_bytes=167936), 90: SmLimits()}


@dataclass(frozen=True)
class Resources:
    """What one compiled kernel needs per thread and per block, and what that leaves per SM."""

    kernel: str
    arch: int
    block_d: int
    precision: str
    num_warps: int
    registers: int
    stack_bytes: int  # local memory per thread: register spills (and indexed local arrays)
    shared_bytes: int  # per block: static (cuobjdump) + dynamic (Triton's launch)
    tensor_core: str  # "wgmma", "mma" or "none", from the PTX

    @property
    def blocks_per_sm(self) -> int:
        return blocks_per_sm(self.registers, self.shared_bytes, self.num_warps, self.arch)

    @property
    def warps_per_sm(self) -> int:
        return self.blocks_per_sm * self.num_warps

    def as_dict(self) -> dict:
        occupancy = {"blocks_per_sm": self.blocks_per_sm, "warps_per_sm": self.warps_per_sm}
        return asdict(self) | occupancy


def blocks_per_sm(registers: int, shared_bytes: int, num_warps: int, arch: int) -> int:
    """Resident blocks per SM: the tightest of the register, shared-memory, warp and block caps."""
    limits = SM_LIMITS[arch]
    unit = limits.register_unit
    warp_registers = -(-registers * 32 // unit) * unit
    by_registers = limits.registers // warp_registers // num_warps
    block_shared = -(-shared_bytes // limits.shared_unit) * limits.shared_unit
    by_shared = limits.shared_bytes // (block_shared + limits.shared_reserved)
    return min(by_registers, by_shared, limits.max_warps // num_warps, limits.max_blocks)


def cuobjdump() -> Path | None:
    """Triton's bundled cuobjdump, or None if this Triton wheel has none."""
    import triton

    path = Path(triton.__file__).parent / "backends" / "nvidia" / "bin" / "cuobjdump"
    return path if path.is_file() else None


def read_resource_usage(cubin: bytes) -> dict[str, dict[str, int]]:
    """Per function in a cubin: REG, STACK, SHARED, LOCAL, ... as cuobjdump prints them."""
    tool = cuobjdump()
    if tool is None:
        raise FileNotFoundError("cuobjdump is not in this Triton wheel (backends/nvidia/bin)")
    with tempfile.NamedTemporaryFile(suffix=".cubin") as f:
        f.write(cubin)
        f.flush()
        text = subprocess.run(
            [str(tool), "--dump-resource-usage", f.name], capture_output=True, text=True, check=True
        ).stdout
    usage, name = {}, None
    for line in text.splitlines():
        if line.strip().startswith("Function "):
            name = line.strip().removeprefix("Function ").rstrip(":")
        elif name and "REG:" in line:
            usage[name] = {k: int(v) for k, v in re.findall(r"([A-Z_]+)(?:\[\d+\])?:(\d+)", line)}
    return usage


def tensor_core_instructions(ptx: str) -> str:
    """Which tensor-core instructions the PTX issues: "wgmma", "mma" or "none"."""
    if re.search(r"\bwgmma\.mma_async", ptx):
        return "wgmma"
    return "mma" if re.search(r"\bmma\.sync", ptx) else "none"


def _signature(fn, constexprs: dict) -> tuple[dict, dict]:
    """Argument types and the 16-byte alignment Triton specialises torch's pointers with."""
    signature, attrs = {}, {}
    for i, name in enumerate(fn.arg_names):
        if name in constexprs:
            signature[name] = "constexpr"
        elif name.endswith("_ptr"):
            signature[name] = "*i32" if name in INT32_POINTERS else "*fp32"
            attrs[(i,)] = [["tt.divisibility", 16]]
        else:
            signature[name] = "i32"
    return signature, attrs


def compile_kernel(kernel: str, block_d: int, precision: str, arch: int) -> Resources:
    """Compile one splatcore kernel for sm_<arch> as the backend launches it; its resources."""
    import triton
    from triton.backends.compiler import GPUTarget

    from . import composite_triton

    fn = getattr(composite_triton, f"_{kernel}_kernel")
    if not isinstance(fn, triton.runtime.JITFunction):
        raise RuntimeError("kernels were defined interpreted: unset TRITON_INTERPRET to compile")
    constexprs = kernel_constexprs(kernel, DEFAULT_TILE, block_d, precision)
    signature, attrs = _signature(fn, constexprs)
    source = triton.compiler.ASTSource(fn, signature, constexprs, attrs)
    num_warps = LAUNCHES[kernel].num_warps
    compiled = triton.compile(
        source, target=GPUTarget("cuda", arch, 32), options={"num_warps": num_warps}
    )
    (usage,) = read_resource_usage(compiled.asm["cubin"]).values()
    return Resources(
        kernel=kernel,
        arch=arch,
        block_d=block_d,
        precision=precision,
        num_warps=num_warps,
        registers=usage["REG"],
        stack_bytes=usage["STACK"],
        shared_bytes=usage["SHARED"] + compiled.metadata.shared,
        tensor_core=tensor_core_instructions(compiled.asm["ptx"]),
    )


def _stop_interpreting() -> None:
    """Worker start-up: Triton reads TRITON_INTERPRET when each kernel is defined."""
    os.environ.pop(INTERPRET, None)


def _compile_args(args: tuple) -> Resources:
    return compile_kernel(*args)


def resource_table(
    archs: tuple[int, ...] = (80, 90), workers: int | None = None
) -> list[Resources]:
    """Every kernel at every channel block and precision the backend can launch, per arch."""
    jobs = [
        (kernel, block_d, precision, arch)
        for arch in archs
        for kernel in LAUNCHES
        for block_d in block_d_options(kernel)
        for precision in PRECISIONS
    ]
    # Fresh (spawned) workers define the kernels for real even where this process interprets.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers or os.cpu_count(), context, initializer=_stop_interpreting
    ) as pool:
        return list(pool.map(_compile_args, jobs))
