"""The 3D data path carries the VLM's signal to views it was not lifted from, and a broken
stage shows as its loss.

An oracle 3D model with no training: one Gaussian at the sensor depth of every pixel of a
room's context views, coloured by the pixel and carrying the shipped VLM's token there
(the 27 x 27 grid resampled over the splat crop, as train-splat reads its targets). Rendered
by our rasterizer into the room's other views, its tokens agree with the tokens those views
have of their own. Poses read as OpenGL (y and z flipped) or a token grid shifted by four
cells (five of the 32 splat pixels) put the tokens in the wrong place, and the agreement falls
towards 0, that of one constant token. The rooms come from the real stages: synth,
sample-frames, extract-tokens.

What this signal cannot see (measured on these two rooms, centred cosine 0.69 / 0.71): a
shift of one or two cells (0.68 / 0.72, 0.67 / 0.71) or the crop ignored (0.66 / 0.70), as
the tiny VLM's tokens vary smoothly over the frame; `crop_codes` has its own test for that."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.artifacts.scan_manifest import build_manifest, read_manifest, write_manifest
from pipeline.artifacts.tokens import frame_grid, open_tokens, read_frames
from pipeline.artifacts.views import Views, read_views
from pipeline.core.params import load_section
from pipeline.freesplat.data import crop_codes
from pipeline.freesplat.gaussian_head import SH_C0, Gaussians
from pipeline.freesplat.geometry import backproject
from pipeline.freesplat.render import render
from pipeline.stages import extract_tokens, sample_frames, synth
from pipeline.synth.params import SynthParams
from pipeline.vlm.extraction import ExtractTokensParams

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "tiny-llava-ov-2d"
PROFILE = REPO / "profiles" / "learn.yaml"
OPENGL = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0]))  # OpenCV <-> OpenGL camera axes


@pytest.fixture(scope="module")
def rooms(tmp_path_factory) -> list[tuple[Views, torch.Tensor]]:
    """Two synthetic rooms: their views stores and token grids [F, 27, 27, D]."""
    root = tmp_path_factory.mktemp("lifted")
    params = dataclasses.replace(load_section(SynthParams, "synth", PROFILE),
                                 n_train_scenes=2, n_val_scenes=0, frames_per_scene=16,
                                 objects_min=4, objects_max=10)  # the cluttered rooms it was
    # calibrated on (the learning profile's own rooms hold 2-4 objects)
    synth.run(params, root / "scenes", root / "qa", root / "splits")
    sampling = dataclasses.replace(
        load_section(sample_frames.SampleFramesParams, "sample_frames", PROFILE), count=8)
    scans = root / "scans.json"
    write_manifest(scans, build_manifest(root / "scenes", sorted((root / "scenes").iterdir())))
    sample_frames.run(sampling, read_manifest(scans), root / "views")
    extraction = ExtractTokensParams(model=str(MODEL), batch_size=8, frames=0)
    extract_tokens.run(extraction, root / "views", scans, root / "tokens", device="cpu")
    out = []
    for path in sorted((root / "views").glob("*.zarr")):
        store = open_tokens(root / "tokens" / path.name)
        tokens = torch.from_numpy(read_frames(store, slice(None)).astype(np.float32))
        grid = tokens.reshape(len(tokens), *frame_grid(store), -1)
        out.append((read_views(path), grid))
    return out


def lift(views: Views, codes: torch.Tensor, c2w: torch.Tensor) -> Gaussians:
    """A Gaussian per context pixel with a depth reading, about a pixel wide at its depth."""
    rows = torch.from_numpy(views.context)
    depth = torch.from_numpy(views.depth[views.context]).float()
    K = torch.from_numpy(views.K[views.context]).float()
    means = backproject(depth, K, c2w[rows]).reshape(-1, 3)
    rgb = torch.from_numpy(views.rgb[views.context]).float().reshape(-1, 3) / 255
    keep = depth.reshape(-1) > 0
    n = int(keep.sum())
    width = depth.reshape(-1)[keep] / K[0, 0, 0]
    return Gaussians(
        means=means[keep],
        quats=torch.tensor([1.0, 0, 0, 0]).expand(n, 4),
        scales=width[:, None].expand(n, 3) * 0.8,
        opacities=torch.full((n,), 0.95),
        sh=((rgb[keep] - 0.5) / SH_C0)[:, None, :],
        frame=torch.eye(3).expand(n, 3, 3),
        codes=codes.reshape(-1, codes.shape[-1])[keep],
    )


def agreement(views: Views, grid: torch.Tensor, opengl: bool = False, shift: int = 0
              ) -> dict[str, float]:
    """Mean cosine of the rendered tokens with the true ones over every pixel of the views not
    lifted, and the PSNR of their colour. `opengl`, `shift` (cells, along x): broken stages."""
    size = views.rgb.shape[1:3]
    c2w = torch.from_numpy(views.c2w).float()
    if opengl:
        c2w = c2w @ OPENGL
    truth = crop_codes(grid, views.crop, size)
    lifted = crop_codes(grid[views.context].roll(shift, dims=2), views.crop, size)
    held_out = torch.from_numpy(np.setdiff1d(np.arange(len(views.frame_ids)), views.context))
    K = torch.from_numpy(views.K).float()
    with torch.no_grad():
        out = render(lift(views, lifted, c2w), c2w[held_out], K[held_out], size)
    # Centred on the room's mean context token: what the tokens share says nothing of where
    # a pixel looks (alone it scores a cosine of 0.84); an empty pixel (alpha 0) scores 0.
    mean = lifted.mean(dim=(0, 1, 2))
    unit = torch.nn.functional.normalize
    rendered = unit(out.codes - out.alpha[..., None] * mean, dim=-1)
    cosine = (rendered * unit(truth[held_out] - mean, dim=-1)).sum(-1)
    rgb = torch.from_numpy(views.rgb[held_out.numpy()]).float() / 255
    mse = ((out.rgb.clamp(0, 1) - rgb) ** 2).mean()
    return {"cosine": float(cosine.mean()), "psnr": float(-10 * torch.log10(mse))}


@pytest.mark.slow
def test_the_3d_path_carries_the_tokens_and_breaks_with_a_broken_stage(rooms):
    scores: dict[str, list[float]] = {}
    for views, grid in rooms:
        for name, broken in (("right", {}), ("opengl", {"opengl": True}),
                             ("shifted", {"shift": 4})):
            for metric, value in agreement(views, grid, **broken).items():
                scores.setdefault(f"{name}_{metric}", []).append(value)
    means = {k: round(float(np.mean(v)), 3) for k, v in scores.items()}
    print(means)
    # Measured: cosine right 0.698, OpenGL 0.327, shifted 0.580; PSNR right 19.2, OpenGL 9.9 dB.
    assert means["right_cosine"] >= 0.5, means
    assert means["opengl_cosine"] <= means["right_cosine"] - 0.25, means
    assert means["shifted_cosine"] <= means["right_cosine"] - 0.06, means
    assert means["right_psnr"] >= means["opengl_psnr"] + 5.0, means
