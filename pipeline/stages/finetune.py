"""The optional `finetune` stage: a peft LoRA on the LLM, trained on the training questions.

Each example is the answer stage's own prompt (the scene's selected 3D tokens as blocks,
then the question and instruction) followed by the first ground-truth answer and
`<|im_end|>`; the loss is on those answer tokens only. LoRA goes on every linear layer of
the language model (q, k, v, o, gate, up, down in Qwen2; not the vision tower, the
projector or lm_head), as the released train.py. bf16 autocast and gradient checkpointing
on CUDA. The adapter is saved with `save_pretrained` (safetensors + JSON) in `data/lora/`.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import torch

from pipeline.artifacts.qa import Question, read_dataset
from pipeline.artifacts.trained_scenes import TRAIN_SCENES, write_trained_scenes
from pipeline.core.atomic import atomic_path
from pipeline.core.distributed import device_for_rank
from pipeline.core.errors import InputError
from pipeline.core.marker import write_disabled
from pipeline.core.ownership import DISABLED, either, folder_of
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, console, track
from pipeline.core.torch_setup import seed_everything
from pipeline.vlm.answerer import AnswerParams, load_answerer
from pipeline.vlm.lora import LoraParams, add_lora, lr_lambda
from pipeline.vlm.prompting import SceneInputs, pad_right, training_example, user_text

ADAPTER_FOLDER = folder_of(
    "a LoRA adapter folder",
    ["adapter_config.json", "adapter_model.safetensors", "README.md", TRAIN_SCENES],
    "adapter_config.json",
)


def examples(questions: list[Question]) -> list[Question]:
    """The questions that can teach: those with at least one ground-truth answer."""
    return [q for q in questions if q.answers]


def run(
    params: LoraParams,
    answer: AnswerParams,
    qa_dir: Path,
    inputs: SceneInputs,
    out: Path,
    device: str = "auto",
) -> Path:
    """Train the adapter on `params.split`'s questions of `answer.datasets`; save it to `out`.

    With `enabled: false` the stage stays in the DAG (DVC has no conditional stages) and writes
    only `out/disabled.json`, so `-S lora.enabled=true` is the one switch that turns LoRA on.
    """
    check(params, "lora params")
    check(answer, "answer params")
    either(ADAPTER_FOLDER, DISABLED).check(Path(out))  # before training: not ours fails at once
    if not params.enabled:
        write_disabled(out, ADAPTER_FOLDER)
        console.print("finetune: lora.enabled is false, nothing to train", highlight=False)
        return Path(out)
    timer = StageTimer("finetune", "examples")
    train = [
        (dataset, q)
        for dataset in answer.datasets
        for q in examples(read_dataset(dataset, qa_dir, params.split, answer.files))
    ]
    if not train:
        raise InputError(qa_dir, f"no {params.split} questions with answers to train on")
    torch_device = device_for_rank(device)
    answerer = load_answerer(answer, inputs, torch_device)
    vlm = answerer.vlm
    for scene in sorted({q.scene_id for _, q in train}):
        answerer.sources.check(scene)
    blocks = {s: answerer.sources.blocks(s, torch_device) for s in {q.scene_id for _, q in train}}
    # Seed here, not before loading: building the models draws from the global RNG (the
    # autoencoder's layers are initialised before its weights load), and the adapter's init
    # and dropout must depend on `params.seed` alone.
    seed_everything(params.seed)
    model = add_lora(vlm, params)
    cuda = torch_device.type == "cuda"
    if cuda:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=params.lr, weight_decay=params.weight_decay)
    per_epoch = math.ceil(len(train) / params.batch_size)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lr_lambda(params, per_epoch * params.epochs)
    )
    order = random.Random(params.seed)
    model.train()
    steps, total = 0, 0.0
    for _ in track(range(params.epochs), "fine-tuning (epochs)"):
        order.shuffle(train)
        for start in range(0, len(train), params.batch_size):
            batch = [
                training_example(
                    vlm,
                    user_text(q, answer.instructions.get(dataset, "")),
                    blocks[q.scene_id],
                    q.answers[0],
                )
                for dataset, q in train[start : start + params.batch_size]
            ]
            embeds, mask, labels = pad_right(batch)
            with torch.autocast(torch_device.type, torch.bfloat16, enabled=cuda):
                loss = model(inputs_embeds=embeds, attention_mask=mask, labels=labels).loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if params.max_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_(trainable, params.max_grad_norm)
            optimizer.step()
            scheduler.step()
            steps += 1
            total += loss.item()
    model.eval()
    with atomic_path(out, either(ADAPTER_FOLDER, DISABLED)) as tmp:
        model.save_pretrained(tmp)
        write_trained_scenes(tmp, [q.scene_id for _, q in train])
    timer.summary(
        len(train) * params.epochs,
        f"{steps} steps, mean loss {total / steps:.3f}, "
        f"{sum(p.numel() for p in trainable)} LoRA parameters -> {out}",
    )
    return Path(out)
