"""Precision of the channel products (weights @ values and their gradients).

"ieee" computes them in float32 (the exact default). "tf32" lets the Triton kernels use tensor
cores, which read float32 operands with TF32's 10-bit mantissa; the torch reference emulates it
by rounding every operand of those products to 10 mantissa bits, so both backends accept it.
"""

import torch
from torch import Tensor

PRECISIONS = ("ieee", "tf32")
TF32_MANTISSA_BITS = 10


def check_precision(precision: str) -> None:
    """Raise ValueError unless precision is one of PRECISIONS."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def round_to_tf32(x: Tensor) -> Tensor:
    """x rounded to nearest with a 10-bit mantissa (TF32's), in x's own dtype."""
    mantissa, exponent = torch.frexp(x)  # x = mantissa * 2**exponent, 0.5 <= |mantissa| < 1
    scale = 2.0 ** (TF32_MANTISSA_BITS + 1)
    return torch.ldexp(torch.round(mantissa * scale) / scale, exponent)


class _Tf32Matmul(torch.autograd.Function):
    """a @ b with TF32 operands; the backward's two products round their operands too."""

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor) -> Tensor:
        a, b = round_to_tf32(a), round_to_tf32(b)
        ctx.save_for_backward(a, b)
        return a @ b

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, Tensor]:
        a, b = ctx.saved_tensors
        grad = round_to_tf32(grad)
        return grad @ b.mT, a.mT @ grad


def channel_matmul(a: Tensor, b: Tensor, precision: str) -> Tensor:
    """a @ b at the given channel-product precision."""
    return _Tf32Matmul.apply(a, b) if precision == "tf32" else a @ b
