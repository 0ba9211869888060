"""docs/paper_run.md "Using the released checkpoints", as written: released-layout checkpoints (the
parity tests' weight rule, at widths that fit the demo: tokens D = 64 -> C = 16, the 3D
model's feature slot 16) go into `released/`, the `released` params name them, `dvc repro`
runs the DAG on them (train-ae and train-splat adopt them, nothing trains) and leaves
`dvc status` clean. A small demo (one training and one validation scene) in a temporary
clone keeps it short."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from released_weights import autoencoder_keys, lightning_checkpoint, rule_state, small_encoder_keys
from safetensors.torch import load_file
from test_pipeline_e2e import (  # noqa: F401 (clone is a fixture)
    assert_up_to_date,
    clone,
    sh,
    stages_ran,
)

from pipeline.artifacts.gaussians import read_metadata, read_parquet
from pipeline.artifacts.views import read_views
from pipeline.freesplat.model import with_fusion_thresholds
from pipeline.freesplat.released_checkpoint import DROPPED, load_released_splat

CODE_DIM, NUM_VIEWS = 16, 4
SHAPES = {"num_views": NUM_VIEWS, "depth_multiplier": 0.06}  # import_checkpoint params


def small_demo(values: dict) -> dict:
    """The demo's params with one scene per split, short scenes and short answers."""
    values["synth"] |= {"n_train_scenes": 1, "n_val_scenes": 1, "frames_per_scene": 8,
                        "questions_per_scene": 2, "situations_per_scene": 1}  # fmt: skip
    values["sample_frames"]["count"] = NUM_VIEWS
    values["train_splat"] |= {"context_views": NUM_VIEWS, "eval_targets": 2}
    values["select_tokens"]["n_blocks"] = 1
    values["answer"]["max_new_tokens"] = 4
    values["score"]["judge_max_new_tokens"] = 4
    return values


@pytest.mark.slow
def test_dvc_repro_on_the_released_checkpoints_then_status_is_clean(clone: Path):  # noqa: F811
    params = clone / "params.yaml"
    values = small_demo(yaml.safe_load(params.read_text()))
    params.write_text(yaml.safe_dump(values, sort_keys=False))
    sh(["git", "commit", "-q", "-am", "a small demo"], clone)
    # The user's steps: the two files into released/, the params naming them, dvc repro.
    splat_state = rule_state(small_encoder_keys(NUM_VIEWS, CODE_DIM))
    ae_state = rule_state(autoencoder_keys(64, [48, 32, CODE_DIM], [32, 48]))
    torch.save(lightning_checkpoint(splat_state), clone / "released" / "splattalk.ckpt")
    torch.save(ae_state, clone / "released" / "best_ckpt.pth")
    values["released"] = {"splattalk_ckpt": "released/splattalk.ckpt",
                          "autoencoder_pth": "released/best_ckpt.pth"}  # fmt: skip
    values["import_checkpoint"] = SHAPES
    params.write_text(yaml.safe_dump(values, sort_keys=False))
    out = sh(["dvc", "repro"], clone)
    assert {"train-ae", "train-splat", "export-gaussians", "select-tokens", "answer",
            "evaluate"} <= stages_ran(out), out  # fmt: skip
    assert "train-ae: adopted released/best_ckpt.pth" in out, out
    assert "train-splat: adopted released/splattalk.ckpt" in out, out
    ae_metrics = json.loads((clone / "data" / "ae" / "metrics.json").read_text())
    splat_metrics = json.loads((clone / "reports" / "train_splat" / "metrics.json").read_text())
    assert ae_metrics["epochs"] == 0 and ae_metrics["released"] == "released/best_ckpt.pth"
    assert splat_metrics["steps"] == 0 and splat_metrics["released"] == "released/splattalk.ckpt"
    assert not (clone / "data" / "splat_checkpoints").exists()  # no training step ran
    # The models the DAG wrote are the released tensors under our names.
    ae = load_file(clone / "data" / "ae" / "model.safetensors")
    assert ae.keys() == {k.removeprefix("module.") for k in ae_state}
    for key, value in ae_state.items():
        torch.testing.assert_close(ae[key.removeprefix("module.")], value, rtol=0, atol=0)
    splat = load_file(clone / "data" / "splat" / "model.safetensors")
    kept = {k.removeprefix("encoder."): v for k, v in splat_state.items()
            if k.removeprefix("encoder.") in splat}  # fmt: skip
    assert len(kept) == len(splat) == len(splat_state) - 4 - 4 * 2 - 3  # docs/released.md
    assert not any(re.search(p, k) for p in DROPPED for k in splat)
    for key, value in kept.items():
        torch.testing.assert_close(splat[key], value, rtol=0, atol=0)
    # The exported Gaussians are a direct forward of the released model on the context views,
    # fused at the export's thresholds (the demo's; the released model's own are 5% / 0.1 m).
    model = load_released_splat(clone / "released" / "splattalk.ckpt", **SHAPES)
    export = values["export_gaussians"]
    with_fusion_thresholds(model, export["fusion_rel_threshold"], export["fusion_abs_threshold"])
    scenes = sorted((clone / "data" / "views").glob("*.zarr"))
    assert len(scenes) == 2
    for store in scenes:
        views = read_views(store).context_views()
        rgb = torch.from_numpy(views.rgb).permute(0, 3, 1, 2).float() / 255  # uint8 [F, h, w, 3]
        K, c2w = (torch.from_numpy(a).float() for a in (views.K, views.c2w))
        with torch.no_grad():
            gaussians, _ = model(rgb, K, c2w)
        parquet = clone / "data" / "gaussians" / f"{store.stem}.parquet"
        codes = read_parquet(parquet, ["codes"])["codes"]
        assert codes.shape == (len(gaussians.codes), CODE_DIM)
        # float32 through a network, the stage on one thread and this process on several: sums
        # in another order. A run measured 3 of 64,640 values off by up to 2e-5 (codes of |4|).
        np.testing.assert_allclose(codes, gaussians.codes.numpy(), rtol=1e-4, atol=1e-4)
        assert read_metadata(parquet)["scene_id"] == store.stem
    for dataset in ("scanqa", "sqa3d", "msqa"):
        assert (clone / "data" / "answers" / f"{dataset}.jsonl").stat().st_size > 0, dataset
        assert (clone / "reports" / "metrics" / f"{dataset}.json").is_file(), dataset
    assert_up_to_date(clone)
