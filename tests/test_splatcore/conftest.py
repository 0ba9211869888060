"""Random scenes for the splatcore tests; the Triton backend runs on CUDA tensors where a GPU
is present and interpreted on CPU tensors elsewhere (`device` fixture)."""

import math
import os

import torch

if not torch.cuda.is_available():
    # Must precede the first definition of the Triton kernels (splatcore imports them lazily).
    os.environ.setdefault("TRITON_INTERPRET", "1")

import pytest  # noqa: E402

from splatcore.cameras import look_at  # noqa: E402


def random_scene(
    seed: int,
    n: int = 40,
    n_cams: int = 3,
    width: int = 37,
    height: int = 20,
    n_features: int | None = 5,
    dtype: torch.dtype = torch.float32,
    look_away: bool = False,
) -> dict:
    """Keyword arguments for `splatcore.rasterize`: n random Gaussians around the origin plus
    one very large, one very small, one behind camera 0 and one in front of its near plane.
    `look_away` adds a last camera that faces away from everything (a transparent image)."""
    gen = torch.Generator().manual_seed(seed)

    def uniform(*shape, lo=0.0, hi=1.0):
        return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=torch.float64)

    eyes = [
        torch.tensor([4 * math.cos(a), 4 * math.sin(a), 1.0], dtype=torch.float64)
        for a in uniform(n_cams, hi=2 * math.pi)
    ]
    viewmats = [look_at(eye, uniform(3, lo=-0.2, hi=0.2)) for eye in eyes]
    if look_away:
        viewmats.append(look_at(1.5 * eyes[0], 3 * eyes[0]))
    focal = width * uniform(len(viewmats), 2, lo=0.8, hi=1.2)
    Ks = torch.zeros(len(viewmats), 3, 3, dtype=torch.float64)
    Ks[:, 0, 0], Ks[:, 1, 1] = focal[:, 0], focal[:, 1]
    Ks[:, 0, 2] = width / 2 + uniform(len(viewmats), lo=-2, hi=2)
    Ks[:, 1, 2] = height / 2 + uniform(len(viewmats), lo=-2, hi=2)
    Ks[:, 2, 2] = 1

    means = uniform(n + 4, 3, lo=-1, hi=1)
    scales = torch.exp(uniform(n + 4, 3, lo=math.log(0.03), hi=math.log(0.4)))
    to_eye = eyes[0] / eyes[0].norm()
    means[n], scales[n] = 0.0, 1.5  # very large
    scales[n + 1] = 1e-3  # very small: eps2d dominates
    means[n + 2] = eyes[0] * 1.1  # behind camera 0
    means[n + 3] = eyes[0] - 0.005 * to_eye  # in front of camera 0's near plane (0.01)
    return {
        "means": means.to(dtype),
        "quats": torch.randn(n + 4, 4, generator=gen, dtype=torch.float64).to(dtype),
        "scales": scales.to(dtype),
        "opacities": uniform(n + 4, lo=0.05, hi=0.999).to(dtype),  # > 0.99 exercises the clamp
        "colors": uniform(n + 4, 3).to(dtype),
        "features": None
        if n_features is None
        else torch.randn(n + 4, n_features, generator=gen, dtype=torch.float64).to(dtype),
        "viewmats": torch.stack(viewmats).to(dtype),
        "Ks": Ks.to(dtype),
        "width": width,
        "height": height,
    }


@pytest.fixture
def make_scene():
    """The `random_scene` builder, as a fixture."""
    return random_scene


@pytest.fixture
def device() -> torch.device:
    """Where the Triton backend's tests put their tensors: CUDA if present, else CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@pytest.fixture
def to_device(device):
    """Moves the tensors among a dict's values (a scene, keyword arguments) to `device`."""
    return lambda named: {
        k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in named.items()
    }
