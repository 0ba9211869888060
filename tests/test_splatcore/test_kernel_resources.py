"""The fused kernels' compiled resources for sm_80/sm_90, checked on CPU (no GPU needed):
no spills, at least 16 resident warps per SM, tensor cores exactly where tf32 is chosen."""

import pytest

from splatcore.kernel_resources import (
    blocks_per_sm,
    cuobjdump,
    resource_table,
    tensor_core_instructions,
)
from splatcore.launch import LAUNCHES, block_d_options
from splatcore.precision import PRECISIONS

MIN_WARPS_PER_SM = 16

needs_cuobjdump = pytest.mark.skipif(
    cuobjdump() is None, reason="this Triton wheel ships no cuobjdump (backends/nvidia/bin)"
)


@pytest.mark.parametrize(
    ("registers", "shared", "num_warps", "arch", "blocks"),
    [
        (255, 20 * 1024, 8, 90, 1),  # 255 x 256 threads fill the register file
        (178, 17 * 1024, 8, 90, 1),  # 178 -> 5888 registers per warp: 11 warps fit, one block
        (32, 51 * 1024, 8, 90, 4),  # shared memory binds: 228 KiB / 51 KiB
        (32, 51 * 1024, 8, 80, 3),  # 164 KiB on sm_80
        (128, 33 * 1024, 16, 90, 1),  # 128 x 512 threads: exactly the register file
        (129, 1024, 16, 90, 0),  # one register more and a 16-warp block no longer fits
        (16, 0, 1, 90, 32),  # the block cap
        (64, 0, 4, 90, 8),  # 64 x 128 threads per block -> 8 blocks (32 warps) by registers
    ],
)
def test_blocks_per_sm_hand_worked(registers, shared, num_warps, arch, blocks):
    assert blocks_per_sm(registers, shared, num_warps, arch) == blocks


def test_tensor_core_instructions():
    wgmma = "wgmma.mma_async.sync.aligned.m64n32k8.f32.tf32.tf32 {%f1}, %rd1, %rd2, 1, 1, 1;"
    assert tensor_core_instructions(wgmma) == "wgmma"
    mma = "mma.sync.aligned.m16n8k8.row.col.f32.tf32.tf32.f32 {%f1}, {%r1}, {%r2}, {%f2};"
    assert tensor_core_instructions(mma) == "mma"
    assert tensor_core_instructions("fma.rn.f32 %f1, %f2, %f3, %f4;") == "none"


def check_resources(arch: int) -> None:
    rows = resource_table((arch,))
    want = {(k, b, p) for k in LAUNCHES for b in block_d_options(k) for p in PRECISIONS}
    assert {(r.kernel, r.block_d, r.precision) for r in rows} == want
    for r in rows:
        where = f"{r.kernel} BLOCK_D {r.block_d} {r.precision} sm_{arch}"
        assert r.stack_bytes == 0, f"{where}: {r.stack_bytes} B of stack (spills)"
        assert r.warps_per_sm >= MIN_WARPS_PER_SM, f"{where}: {r.warps_per_sm} warps per SM"
        expected = "none" if r.precision == "ieee" else ("wgmma", "mma")
        assert r.tensor_core in expected, f"{where}: tensor cores {r.tensor_core}"


@needs_cuobjdump
@pytest.mark.timeout(300)
def test_resources_sm90():
    check_resources(90)


@needs_cuobjdump
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_resources_sm80():
    check_resources(80)
