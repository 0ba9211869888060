"""`mode: released` against the released SplatTalk code's own outputs (tests/fixtures/released):
rule weights written as a Lightning checkpoint, imported, loaded as export-gaussians loads
a model, run; every output and intermediate the fixtures hold must match."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from released_weights import (
    FIXTURES,
    lightning_checkpoint,
    released_keys,
    rule_state,
    small_encoder_keys,
)
from safetensors.torch import load_file

from pipeline.freesplat.model import load_model
from pipeline.stages import import_checkpoint
from pipeline.stages.export_gaussians import load_splat_model

TOL = dict(rtol=1e-4, atol=1e-4)
NUM_VIEWS = {"encoder_small": 3, "encoder_allviews": 4}  # local branch; every view a source
# trace key -> fixture key (`released.py` forward and head)
COMPARED = {
    "src_indices": "dbg.src_indices",
    "depth_probs_s0": "dbg.depth_decoder.depth_probs_s0",
    "depth_s0": "results.depth_num0_s0_b1hw",
    "depth": "results.depth_num0_s-1_b1hw",
    "pre_fusion_weights": "dbg.pre_fusion.weights",
    "pre_fusion_densities": "dbg.pre_fusion.densities",
    "fused_per_step": "dbg.fusion.num_fused_per_step",
    "appended_per_step": "dbg.fusion.num_appended_per_step",
    **{k: f"gaussians.{k}" for k in ("means", "covariances", "harmonics", "opacities",
                                     "features", "scales", "rotations")},
}  # fmt: skip


def small_ae_checkpoint(path: Path) -> Path:
    """A released-layout autoencoder (`module.` keys, 64 -> 256 -> 64) with rule weights: the
    code width of the small encoder, so the pair imports together."""
    shapes = {}
    widths = [(48, 64), (40, 48), (32, 40), (256, 32)]
    for n, (out, inp) in enumerate(widths):
        shapes[f"module.encoder.{3 * n}.weight"] = (out, inp)
        shapes[f"module.encoder.{3 * n}.bias"] = (out,)
        if n < 3:
            for name in ("weight", "bias", "running_mean", "running_var"):
                shapes[f"module.encoder.{3 * n + 1}.{name}"] = (out,)
            shapes[f"module.encoder.{3 * n + 1}.num_batches_tracked"] = ()
    for n, (out, inp) in enumerate([(32, 256), (40, 32), (48, 40), (64, 48)]):
        shapes[f"module.decoder.{2 * n}.weight"] = (out, inp)
        shapes[f"module.decoder.{2 * n}.bias"] = (out,)
    torch.save(rule_state(shapes), path)
    return path


@pytest.fixture(scope="module", params=sorted(NUM_VIEWS))
def imported(request, tmp_path_factory) -> tuple[str, Path]:
    name = request.param
    root = tmp_path_factory.mktemp(name)
    ckpt = root / "splattalk.ckpt"
    torch.save(lightning_checkpoint(rule_state(small_encoder_keys(NUM_VIEWS[name]))), ckpt)
    ae = small_ae_checkpoint(root / "best_ckpt.pth")
    params = import_checkpoint.ImportCheckpointParams(NUM_VIEWS[name], depth_multiplier=0.06)
    import_checkpoint.run(params, ckpt, ae, root / "splat", root / "ae")
    return name, root / "splat"


def run_fixture(name: str, splat: Path) -> tuple[dict, dict, torch.Tensor]:
    model, _ = load_splat_model(splat, torch.device("cpu"))
    inputs = load_file(FIXTURES / name / "inputs.safetensors")
    rgb, K, c2w = (inputs[f"context_{k}"][0] for k in ("image", "intrinsics", "extrinsics"))
    K = K.clone()
    K[:, 0] *= rgb.shape[-1]  # the fixtures' intrinsics are normalised by width and height
    K[:, 1] *= rgb.shape[-2]
    trace: dict = {}
    with torch.no_grad():
        gaussians, depth = model(rgb, K, c2w, trace)
    return trace, load_file(FIXTURES / name / "outputs.safetensors"), gaussians


def test_small_key_list_is_the_fixtures():
    assert len(small_encoder_keys(3)) == 487  # the README's count for the small encoder
    assert len(released_keys("encoder")) == 1159


def test_every_output_and_intermediate_matches(imported):
    trace, ref, _ = run_fixture(*imported)
    assert int(ref["results.num_gaussians"]) == trace["means"].shape[0]
    assert int(ref["dbg.pre_fusion.num_gaussians"]) == trace["pre_fusion_weights"].numel()
    for ours, theirs in COMPARED.items():
        expected, got = ref[theirs], trace[ours]
        got = got.reshape(expected.shape)
        if expected.is_floating_point():
            torch.testing.assert_close(got, expected, **TOL, msg=lambda m, k=ours: f"{k}: {m}")
        else:
            assert torch.equal(got, expected), ours


def test_our_gaussians_carry_the_released_covariances(imported):
    """The Gaussians handed to render/export (wxyz quaternions and scales from the SVD of
    the released covariance factor) give back the released covariances; SH in world axes."""
    _, ref, g = run_fixture(*imported)
    w, x, y, z = g.quats.unbind(-1)
    rot = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)  # fmt: skip
    cov = rot @ torch.diag_embed(g.scales**2) @ rot.transpose(1, 2)
    torch.testing.assert_close(cov[None], ref["gaussians.covariances"], **TOL)
    torch.testing.assert_close(g.sh.transpose(1, 2)[None], ref["gaussians.harmonics"], **TOL)
    assert torch.equal(g.frame, torch.eye(3).expand_as(g.frame))
    torch.testing.assert_close(g.codes[None], ref["gaussians.features"], **TOL)


def test_the_converted_folder_is_ours(imported):
    """model.safetensors + config.json (mode released), loadable by load_model."""
    _, splat = imported
    assert sorted(p.name for p in splat.iterdir()) == ["config.json", "model.safetensors"]
    assert load_model(splat).cfg.mode == "released"


@pytest.mark.parametrize("imported", ["encoder_small"], indirect=True)  # one run-through
def test_export_gaussians_runs_on_the_imported_model(imported, tmp_path: Path):
    """The converted folder feeds the export-gaussians stage unchanged."""
    from freesplat.wall import write_scene

    from pipeline.artifacts.gaussians import read_metadata
    from pipeline.stages import export_gaussians

    write_scene(tmp_path, "wall0000_00", frames=4, code_dim=8)
    params = export_gaussians.ExportGaussiansParams(preview_views=2, preview_scale=1)
    written = export_gaussians.run(params, tmp_path / "views", imported[1], tmp_path / "g",
                                   tmp_path / "p", device="cpu")  # fmt: skip
    assert [p.name for p in written] == ["wall0000_00.parquet"]
    assert read_metadata(written[0])["code_dim"] == "256"
