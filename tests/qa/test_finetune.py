"""LoRA fine-tuning teaches the tiny model the synthetic training answers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from safetensors.torch import load_file, save_file

from pipeline import answer, finetune


def clean(text: str) -> str:
    """EM compares stripped, lower-cased strings on both sides."""
    return text.strip().lower()


@pytest.mark.slow
@pytest.mark.xfail(
    strict=False,  # not strict: which seed crosses 0.80 varies with the CPU's float paths
    reason="open (issue 8): train EM reaches 0.56-0.81 with the tiny random model, by seed",
)
def test_finetune_raises_train_em_to_80_percent(tiny_dir: Path, qa_dir: Path, artifacts, tmp_path):
    # A random head (std 0.02 at D = 64) caps every logit near 1.3, so no adapter on the body
    # can make an answer win clearly; a trained model's head is far more decisive. Scale it.
    model = tmp_path / "model"
    shutil.copytree(tiny_dir, model)
    weights = load_file(model / "model.safetensors")
    weights["language_model.lm_head.weight"] *= 25
    save_file(weights, model / "model.safetensors", metadata={"format": "pt"})
    params = answer.AnswerParams(
        model=str(model), datasets=["scanqa"], split="train", max_new_tokens=6
    )
    art = artifacts

    def train_em(lora: Path | None) -> float:
        out = tmp_path / f"answers-{lora is not None}"
        answer.run(params, qa_dir, art.inputs, out, lora_dir=lora)
        lines = [json.loads(x) for x in (out / "scanqa.jsonl").read_text().splitlines()]
        return sum(clean(x["prediction"]) == clean(x["answers"][0]) for x in lines) / len(lines)

    before = train_em(None)
    print(f"train EM before fine-tuning: {before:.2f}")
    assert before < 0.2
    # Attention in the random 2-layer model is near-uniform over ~800 positions (729 visual),
    # so the adapter must learn to single out the question's object word.
    lora = finetune.LoraParams(enabled=True, lr=3e-3, epochs=40, batch_size=4)
    finetune.run(lora, params, qa_dir, art.inputs, tmp_path / "lora")
    assert (tmp_path / "lora" / "adapter_model.safetensors").is_file()
    after = train_em(tmp_path / "lora")
    print(f"train EM after fine-tuning: {after:.2f}")
    assert after >= 0.8
