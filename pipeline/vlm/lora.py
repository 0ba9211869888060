"""LoRA on the language model of a VLM: its params, the peft adapter, its schedule, merging.

LoRA goes on every linear layer of the language model (q, k, v, o, gate, up, down in Qwen2;
not the vision tower, the projector or lm_head), as the released train.py does.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

from torch import nn

from pipeline.core.errors import InputError
from pipeline.core.params import param, seed_param
from pipeline.vlm.model import VLM

SCHEDULES = ("cosine", "constant")  # after the warm-up: cosine decay to 0 (train.py) or flat


@dataclasses.dataclass
class LoraParams:
    """The `lora` section of params.yaml (train.py's LoRA defaults; DER's lr)."""

    enabled: bool = False
    r: int = param(16, ge=1)
    alpha: int = param(64, ge=1)
    dropout: float = param(0.05, ge=0, lt=1)
    lr: float = param(1e-5, gt=0)
    epochs: int = param(1, ge=1)
    batch_size: int = param(1, ge=1)
    weight_decay: float = param(0.0, ge=0)
    warmup_ratio: float = param(0.03, ge=0, lt=1)  # linear warm-up over this share of the steps
    schedule: str = param("cosine", choices=SCHEDULES)  # then cosine decay to 0 (train.py)
    max_grad_norm: float = param(1.0, ge=0)  # gradient clipping as HF Trainer; 0 turns it off
    split: str = "train"
    seed: int = seed_param()


def language_linear_layers(model: nn.Module) -> list[str]:
    """Names of every nn.Linear inside the language model, lm_head excluded."""
    llm = model.get_decoder()
    prefix = next(name for name, module in model.named_modules() if module is llm)
    return [f"{prefix}.{name}" for name, m in llm.named_modules() if isinstance(m, nn.Linear)]


def add_lora(vlm: VLM, params: LoraParams) -> nn.Module:
    """Wrap the VLM's model in a trainable peft LoRA; the base weights stay frozen."""
    from peft import LoraConfig, get_peft_model

    config = LoraConfig(
        r=params.r,
        lora_alpha=params.alpha,
        lora_dropout=params.dropout,
        bias="none",
        target_modules=language_linear_layers(vlm.model),
        task_type="CAUSAL_LM",
    )
    return get_peft_model(vlm.model, config)


def lr_lambda(params: LoraParams, total_steps: int) -> Callable[[int], float]:
    """The learning-rate multiplier at each step: linear warm-up, then cosine or constant."""
    warmup = math.ceil(params.warmup_ratio * total_steps)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / (warmup + 1)
        if params.schedule == "constant":
            return 1.0
        progress = (step - warmup) / max(1, total_steps - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return factor


def merge_adapter(vlm: VLM, lora_dir: Path) -> None:
    """Load the adapter saved in `lora_dir` and merge it into the VLM's weights."""
    from peft import PeftModel

    lora_dir = Path(lora_dir)
    if not (lora_dir / "adapter_config.json").is_file():
        raise InputError(lora_dir, "no LoRA adapter here (adapter_config.json; run finetune)")
    wrapped = PeftModel.from_pretrained(vlm.model, lora_dir)
    vlm.model = wrapped.merge_and_unload().eval()
