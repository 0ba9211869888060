"""The fused Triton backend (on CUDA, or interpreted on CPU) against the torch backend on the
same device: outputs and grads. These tests never skip: if the Triton path cannot run, they fail.
"""

import pytest
import torch

import splatcore

DIFFERENTIABLE = ["means", "quats", "scales", "opacities", "colors", "features"]


def render_and_grads(scene: dict, backend: str, **kwargs) -> dict[str, torch.Tensor]:
    """Outputs, and gradients of a fixed random weighting of every output."""
    scene = {
        k: v.clone().requires_grad_() if k in DIFFERENTIABLE and v is not None else v
        for k, v in scene.items()
    }
    out = splatcore.rasterize(**scene, **kwargs, backend=backend)
    images = {k: getattr(out, k) for k in ("rgb", "features", "depth", "alpha")}
    images = {k: v for k, v in images.items() if v is not None}
    gen = torch.Generator().manual_seed(0)
    loss = sum(
        (v * torch.randn(v.shape, generator=gen).to(v.device)).sum() for v in images.values()
    )
    loss.backward()
    grads = {f"d_{k}": scene[k].grad for k in DIFFERENTIABLE if scene[k] is not None}
    return {k: v.detach() for k, v in images.items()} | grads


def assert_backends_agree(scene: dict, to_device, **kwargs) -> None:
    scene, kwargs = to_device(scene), to_device(kwargs)
    want = render_and_grads(scene, "torch", **kwargs)
    got = render_and_grads(scene, "triton", **kwargs)
    assert got.keys() == want.keys()
    for name, expected in want.items():
        scale = expected.abs().max().clamp_min(1.0)
        torch.testing.assert_close(got[name], expected, rtol=1e-3, atol=1e-4 * scale, msg=name)


@pytest.mark.parametrize("n_features", [1, 3, 16])
def test_matches_torch(make_scene, to_device, n_features):
    scene = make_scene(10 + n_features, n_features=n_features)
    background = torch.linspace(-0.5, 0.5, 3 + n_features)
    assert_backends_agree(scene, to_device, background=background)


def test_matches_torch_256_features(make_scene, to_device):
    scene = make_scene(7, n=20, n_cams=2, width=19, height=9, n_features=256)
    assert_backends_agree(scene, to_device)


@pytest.mark.parametrize("channels", ["colors", "features"])
def test_matches_torch_single_input(make_scene, to_device, channels):
    scene = make_scene(8, n_cams=2)
    scene["features" if channels == "colors" else "colors"] = None
    assert_backends_agree(scene, to_device, tile_size=8)


def test_transparent_view_and_dense_stop(make_scene, to_device):
    # Opaque crowded splats exercise the early stop; the last camera sees nothing.
    scene = make_scene(9, n=60, n_cams=1, look_away=True)
    scene["opacities"] = torch.full_like(scene["opacities"], 0.95)
    scene["scales"] = scene["scales"] * 2
    out = splatcore.rasterize(**to_device(scene), backend="triton")
    assert out.alpha[-1].eq(0).all() and out.alpha[0].amax() > 1 - 1e-3
    assert_backends_agree(scene, to_device)


def test_rejects_bad_tile_size(make_scene):
    with pytest.raises(ValueError, match="tile_size"):
        splatcore.rasterize(**make_scene(0), tile_size=12, backend="triton")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_matches_torch_larger_scene(make_scene, to_device):
    scene = make_scene(11, n=300, n_cams=2, width=70, height=45, n_features=32)
    assert_backends_agree(scene, to_device, background=torch.zeros(35))
