"""The pretrain-tiny-vlm stage end to end at a tiny scale: it writes a model the pipeline
loads and the same bytes twice (the shipped model's rebuild command is reproducible)."""

from __future__ import annotations

import hashlib
import json

import torch

from pipeline.stages import pretrain_tiny_vlm as stage
from pipeline.synth.params import SynthParams
from pipeline.vlm.model import VLM
from pipeline.vlm.tiny import TinyVLMParams

TINY = dict(n_scenes=2, heldout_scenes=1, frames_per_scene=2, tower_steps=2, tower_batch=2,
            caption_steps=2, qa_steps=3, batch_size=4, max_frames=2, eval_questions=3,
            full_steps=2, full_batch=2)


def digest(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_the_stage_is_reproducible_and_its_model_loads(tmp_path):
    threads = torch.get_num_threads()
    params = stage.PretrainTinyVLMParams(**TINY)
    try:
        for run in ("a", "b"):
            report = stage.run(params, TinyVLMParams(), SynthParams(), tmp_path / run / "model",
                               tmp_path / run / "metrics.json")
    finally:
        torch.set_num_threads(threads)
    assert digest(tmp_path / "a" / "model") == digest(tmp_path / "b" / "model")
    a, b = (json.loads((tmp_path / r / "metrics.json").read_text()) for r in "ab")
    assert a == b == report
    assert {"tower", "heldout_em_full_grid", "heldout_em_blind", "heldout_em_frames"} <= set(a)
    vlm = VLM.load(str(tmp_path / "a" / "model"))
    rgb = torch.zeros(1, 384, 384, 3, dtype=torch.uint8)
    assert vlm.image_tokens(rgb).shape == (1, 729, vlm.model.config.text_config.hidden_size)
