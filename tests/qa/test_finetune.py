"""LoRA fine-tuning teaches the tiny model the synthetic training answers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.stages import answer, finetune
from pipeline.vlm.answerer import AnswerParams
from pipeline.vlm.lora import LoraParams


def clean(text: str) -> str:
    """EM compares stripped, lower-cased strings on both sides."""
    return text.strip().lower()


@pytest.mark.slow
def test_finetune_raises_train_em_to_80_percent(
    sharp_tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path
):
    params = AnswerParams(
        model=str(sharp_tiny_dir), datasets=["scanqa"], split="train", max_new_tokens=6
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
    lora = LoraParams(enabled=True, lr=1e-3, epochs=100, batch_size=4)
    finetune.run(lora, params, qa_dir, artifacts.inputs, tmp_path / "lora")
    assert (tmp_path / "lora" / "adapter_model.safetensors").is_file()
    after = train_em(tmp_path / "lora")
    print(f"train EM after fine-tuning: {after:.2f}")
    assert after >= 0.8
