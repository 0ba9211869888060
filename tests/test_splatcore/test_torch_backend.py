"""The torch backend against an independent float64 per-pixel compositor, and gradcheck."""

import numpy as np
import pytest
import torch

import splatcore
from splatcore import composite_torch

NEAR, FAR, EPS2D = 0.01, 1e10, 0.3


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def brute_force(scene: dict, background: np.ndarray) -> dict[str, np.ndarray]:
    """Every pixel of every camera against every Gaussian, in float64, one Gaussian at a time."""
    s = {k: v.double().numpy() if isinstance(v, torch.Tensor) else v for k, v in scene.items()}
    width, height = s["width"], s["height"]
    values = np.concatenate([s["colors"], s["features"]], axis=1)
    ys, xs = np.mgrid[0:height, 0:width]
    pixels = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)  # [H*W, 2]
    images, depths, alphas = [], [], []
    for view, K in zip(s["viewmats"], s["Ks"], strict=True):
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        lim_x = (-cx / fx - 0.15 * width / fx, (width - cx) / fx + 0.15 * width / fx)
        lim_y = (-cy / fy - 0.15 * height / fy, (height - cy) / fy + 0.15 * height / fy)
        splats = []  # (z, mean2d, conic, opacity, value)
        for i in range(len(s["means"])):
            x, y, z = view[:3, :3] @ s["means"][i] + view[:3, 3]
            if not NEAR < z < FAR:
                continue
            m = quat_to_rotation(s["quats"][i]) @ np.diag(s["scales"][i])
            cov = view[:3, :3] @ m @ m.T @ view[:3, :3].T
            u, v = np.clip(x / z, *lim_x), np.clip(y / z, *lim_y)
            jac = np.array([[fx / z, 0, -fx * u / z], [0, fy / z, -fy * v / z]])
            cov2d = jac @ cov @ jac.T + EPS2D * np.eye(2)
            mean2d = np.array([fx * x / z + cx, fy * y / z + cy])
            splats.append((z, mean2d, np.linalg.inv(cov2d), s["opacities"][i], values[i]))
        splats.sort(key=lambda g: g[0])
        image = np.zeros((len(pixels), values.shape[1]))
        depth, trans = np.zeros(len(pixels)), np.ones(len(pixels))
        for p, centre in enumerate(pixels):
            for z, mean2d, conic, opacity, value in splats:
                d = centre - mean2d
                alpha = min(0.99, opacity * np.exp(-0.5 * d @ conic @ d))
                if alpha < 1 / 255:
                    continue
                if trans[p] * (1 - alpha) <= 1e-4:
                    break
                image[p] += trans[p] * alpha * value
                depth[p] += trans[p] * alpha * z
                trans[p] *= 1 - alpha
        images.append((image + trans[:, None] * background).reshape(height, width, -1))
        depths.append(depth.reshape(height, width, 1))
        alphas.append((1 - trans).reshape(height, width, 1))
    return {"image": np.stack(images), "depth": np.stack(depths), "alpha": np.stack(alphas)}


@pytest.mark.parametrize("tile_size", [None, 16])  # the torch default (8) and gsplat's
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force(make_scene, seed, tile_size):
    scene = make_scene(seed, look_away=seed == 0)
    if seed == 2:  # crowded and nearly opaque: pixels hit the transmittance stop
        scene["opacities"] = 0.9 + 0.099 * scene["opacities"]
        scene["scales"] = 2 * scene["scales"]
    n_channels = 3 + scene["features"].shape[1]
    background = np.linspace(0.1, 0.9, n_channels)
    out = splatcore.rasterize(
        **scene, background=torch.tensor(background, dtype=torch.float32), backend="torch",
        tile_size=tile_size,
    )
    want = brute_force(scene, background)
    image = torch.cat([out.rgb, out.features], dim=-1).double().numpy()
    np.testing.assert_allclose(image, want["image"], atol=2e-5)
    np.testing.assert_allclose(out.alpha.double().numpy(), want["alpha"], atol=2e-5)
    np.testing.assert_allclose(out.depth.double().numpy(), want["depth"], rtol=1e-5, atol=1e-4)


def test_culling_and_transparent_view(make_scene):
    scene = make_scene(3, look_away=True)
    out = splatcore.rasterize(**scene, background=torch.full((8,), 0.25), backend="torch")
    assert out.radii[0, -2:].eq(0).all(), "behind the camera / in front of near must be culled"
    assert out.alpha[-1].eq(0).all() and out.rgb[-1].eq(0.25).all()
    assert out.features[-1].eq(0.25).all() and out.depth[-1].eq(0).all()
    assert out.alpha[:-1].max() > 0.9


@pytest.mark.parametrize("checkpointed", [False, True])
def test_gradcheck_float64(make_scene, monkeypatch, checkpointed):
    """Both backward paths: autograd through every step, and checkpointed steps recomputed."""
    budget = 0 if checkpointed else composite_torch.CHECKPOINT_ABOVE_BYTES
    monkeypatch.setattr(composite_torch, "CHECKPOINT_ABOVE_BYTES", budget)
    scene = make_scene(4, n=6, n_cams=2, width=13, height=10, n_features=2, dtype=torch.float64)
    names = ["means", "quats", "scales", "opacities", "colors", "features"]
    scene["opacities"] = scene["opacities"].clamp(max=0.9)  # away from the 0.99 clamp's kink
    inputs = [scene.pop(name).requires_grad_() for name in names]
    background = torch.tensor([0.2, 0.5, 0.7, -0.3, 0.4], dtype=torch.float64)

    def render(*tensors):
        out = splatcore.rasterize(
            *tensors, **scene, background=background, tile_size=8, backend="torch"
        )
        return out.rgb, out.features, out.depth, out.alpha

    assert torch.autograd.gradcheck(render, inputs, eps=1e-6, atol=1e-5, fast_mode=True)


def test_rejects_bad_input(make_scene):
    scene = make_scene(5)
    with pytest.raises(ValueError, match="opacities"):
        splatcore.rasterize(**{**scene, "opacities": scene["opacities"][:, None]})
    with pytest.raises(ValueError, match="colors, features or both"):
        splatcore.rasterize(**{**scene, "colors": None, "features": None})
    with pytest.raises(ValueError, match="background"):
        splatcore.rasterize(**scene, background=torch.zeros(3))
    with pytest.raises(ValueError, match="backend"):
        splatcore.rasterize(**scene, backend="cuda")


def test_auto_backend_is_torch_on_cpu(make_scene):
    scene = make_scene(6, n_cams=1)
    auto, torch_out = (splatcore.rasterize(**scene, backend=b) for b in ("auto", "torch"))
    assert torch.equal(auto.rgb, torch_out.rgb) and torch.equal(auto.features, torch_out.features)


def test_activation_bytes_counts_chunk_slots():
    """Tiles of 0, 1, 128 and 129 Gaussians take 0 + 1 + 1 + 2 chunk steps of 128 slots."""
    counts = torch.tensor([0, 1, 128, 129])
    per_slot = 256 * composite_torch.BYTES_KEPT_PER_PAIR + 7 * 4
    assert composite_torch.activation_bytes(counts, 256, 7) == 4 * 128 * per_slot
