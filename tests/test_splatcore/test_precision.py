"""precision="tf32": the emulation's rounding, and both backends against the float64 reference
within the error model of TF32 operands (each operand's relative error at most u)."""

import pytest
import torch

import splatcore
from splatcore.precision import round_to_tf32

U_NEAREST = 2.0**-11  # unit roundoff of a 10-bit mantissa, rounding to nearest (the emulation)
U_TRUNCATED = 2.0**-10  # tensor cores may drop the low bits instead of rounding them
FLOAT32_SLACK = 1e-5  # relative error of the float32 weights and sums the kernels add on top
CHANNELS = ("colors", "features")


def product_bound(u: float) -> float:
    """|fl(w) fl(v) - w v| <= (2u + u^2) |w| |v| when each operand has relative error <= u."""
    return 2 * u + u * u


def render(scene: dict, cotangent: dict | None = None, **kwargs) -> dict[str, torch.Tensor]:
    """Images [C, H, W, 3 + F] and, given cotangents, the colour/feature gradients of
    sum(cotangent * image), as one [N, 3 + F] tensor."""
    leaves = {k: scene[k].clone().requires_grad_() for k in CHANNELS}
    out = splatcore.rasterize(**(scene | leaves), **kwargs)
    image = torch.cat([out.rgb, out.features], dim=-1)
    result = {"image": image.detach()}
    if cotangent is not None:
        grads = torch.autograd.grad((image * cotangent).sum(), [leaves[k] for k in CHANNELS])
        result["d_values"] = torch.cat(grads, dim=1)
    return result


def error_model(scene: dict, cotangent: torch.Tensor) -> dict[str, torch.Tensor]:
    """sum |w| |v| per output and sum |w| |dL/dout| per value gradient, by the float64 torch
    reference: the weights are >= 0, so they composite |values| and pull back |cotangent|."""
    absolute = scene | {k: scene[k].abs() for k in CHANNELS}
    return render(absolute, cotangent.abs(), backend="torch")


def tf32_scene(make_scene, seed: int) -> tuple[dict, torch.Tensor]:
    """A float64 scene with 16 features and a fixed random cotangent for its image."""
    scene = make_scene(seed, n_cams=2, n_features=16, dtype=torch.float64)
    shape = (2, scene["height"], scene["width"], 19)
    gen = torch.Generator().manual_seed(seed)
    cotangent = torch.randn(shape, generator=gen, dtype=torch.float64)
    return scene, cotangent


def test_round_to_tf32_hand_worked():
    x = torch.tensor([1 + 2**-10, 1 + 2**-11, 1 + 3 * 2**-12, -3.0, 2**-130, 0.0])
    want = torch.tensor([1 + 2**-10, 1.0, 1 + 2**-10, -3.0, 2**-130, 0.0])  # ties to even
    assert torch.equal(round_to_tf32(x), want)
    y = torch.randn(10_000, dtype=torch.float64)
    rounded = round_to_tf32(y)
    assert ((rounded - y).abs() <= U_NEAREST * y.abs()).all()
    mantissa, _ = torch.frexp(rounded)
    assert torch.equal(mantissa * 2**11, (mantissa * 2**11).round()), "at most 11 significant bits"


@pytest.mark.parametrize("seed", [0, 1])
def test_torch_tf32_emulation_within_and_near_error_model(make_scene, seed):
    scene, cotangent = tf32_scene(make_scene, seed)
    exact = render(scene, cotangent, backend="torch")
    tf32 = render(scene, cotangent, backend="torch", precision="tf32")
    bound = error_model(scene, cotangent)
    for name in ("image", "d_values"):
        error = (tf32[name] - exact[name]).abs()
        limit = product_bound(U_NEAREST) * bound[name]
        assert (error <= limit + 1e-15).all(), name
        # The bound is attained to within a small factor: the operands really are rounded.
        assert (error / limit.clamp_min(1e-12)).max() > 0.25, name


@pytest.mark.parametrize("seed", [0, 1])
def test_triton_tf32_within_error_model(make_scene, device, to_device, seed):
    scene, cotangent = tf32_scene(make_scene, seed)
    exact = render(scene, cotangent, backend="torch")
    bound = error_model(scene, cotangent)
    f32 = to_device({k: v.float() if isinstance(v, torch.Tensor) else v for k, v in scene.items()})
    got = render(f32, cotangent.float().to(device), backend="triton", precision="tf32")
    for name in ("image", "d_values"):
        error = (got[name].double().cpu() - exact[name]).abs()
        limit = (product_bound(U_TRUNCATED) + FLOAT32_SLACK) * bound[name] + 1e-6
        assert (error <= limit).all(), f"{name}: worst {(error / limit).max():.3g} of the bound"


def test_rejects_unknown_precision(make_scene):
    with pytest.raises(ValueError, match="precision"):
        splatcore.rasterize(**make_scene(0), precision="bf16")
