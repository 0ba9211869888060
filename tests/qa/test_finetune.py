"""LoRA fine-tuning teaches the tiny model the synthetic training answers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from safetensors.torch import load_file, save_file

from pipeline import answer, finetune

HEAD_SCALE = 25  # lm_head logits: from at most ~1.3 (std 0.02 at D = 64) to decisive
ATTENTION_SCALE = 12  # q and k: attention-score std from ~0.03 to ~4, peaked as a trained LLM's


def decisive_copy(tiny_dir: Path, out: Path) -> Path:
    """The tiny random model with a trained model's sharpness: larger head and q/k weights.

    With std-0.02 weights, attention is uniform over the ~800 positions (729 of them visual)
    and the head's logits cannot separate answers, so an adapter learns the scene and the
    question type (10 of 16 train answers) but not the question's object word. Scaling keeps
    the weights random; only their sharpness changes.
    """
    shutil.copytree(tiny_dir, out)
    weights = load_file(out / "model.safetensors")
    for name in weights:
        if name == "language_model.lm_head.weight":
            weights[name] *= HEAD_SCALE
        elif name.endswith(("self_attn.q_proj.weight", "self_attn.k_proj.weight")):
            weights[name] *= ATTENTION_SCALE
    save_file(weights, out / "model.safetensors", metadata={"format": "pt"})
    return out


def clean(text: str) -> str:
    """EM compares stripped, lower-cased strings on both sides."""
    return text.strip().lower()


@pytest.mark.slow
def test_finetune_raises_train_em_to_80_percent(tiny_dir: Path, qa_dir: Path, artifacts, tmp_path):
    model = decisive_copy(tiny_dir, tmp_path / "model")
    params = answer.AnswerParams(
        model=str(model), datasets=["scanqa"], split="train", max_new_tokens=6
    )

    def train_em(lora: Path | None) -> float:
        out = tmp_path / f"answers-{lora is not None}"
        answer.run(params, qa_dir, artifacts.inputs, out, lora_dir=lora)
        lines = [json.loads(x) for x in (out / "scanqa.jsonl").read_text().splitlines()]
        return sum(clean(x["prediction"]) == clean(x["answers"][0]) for x in lines) / len(lines)

    before = train_em(None)
    print(f"train EM before fine-tuning: {before:.2f}")
    assert before < 0.2
    # 16 train questions; 100 epochs at lr 1e-3 reached 0.88-0.94 train EM for seeds 0-9.
    lora = finetune.LoraParams(enabled=True, lr=1e-3, epochs=100, batch_size=4)
    finetune.run(lora, params, qa_dir, artifacts.inputs, tmp_path / "lora")
    assert (tmp_path / "lora" / "adapter_model.safetensors").is_file()
    after = train_em(tmp_path / "lora")
    print(f"train EM after fine-tuning: {after:.2f}")
    assert after >= 0.8
