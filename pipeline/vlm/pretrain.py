"""Training the tiny LLaVA-OneVision on single-frame 2D data (LLaVA's recipe, in small):
the vision tower stays frozen, so its features are computed once per frame; the projector and
the LLM learn, first on captions ("<colour> <label>" of the visible objects), then on
questions about what the frame shows, with captions mixed in.

Each example shows the LLM a subset of the frame's real projector tokens: one token per
`stride` x `stride` cell of the 27 x 27 grid (random within the cell), in grid order. The
model is the pipeline's model at the pipeline's grid (`extract-tokens` stores all 729
tokens); only the training examples are thinner, which makes a step about 5x cheaper. What
is "visible" is recomputed on the kept tokens, so every answer is about what the LLM sees.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import torch

from pipeline.synth import frames2d
from pipeline.synth.scene_graph import Scene
from pipeline.vlm.answerer import SHORT_ANSWER
from pipeline.vlm.model import VLM

CAPTION_PROMPT = "What objects are in the image?"
IGNORE = -100


@dataclasses.dataclass(frozen=True)
class Example:
    frames: tuple[int, ...]  # rows of the feature table, one per block shown
    keeps: tuple[np.ndarray, ...] | None  # per frame, flat grid indices shown; None: blind
    question: str
    answer: str
    slots: tuple[int, ...] = (0,)  # the block of each frame, of `blocks` 729-token blocks
    blocks: int = 1


@dataclasses.dataclass
class FrameSet:
    """Frames with their scene, per-patch object coverage [729, n] and frozen features."""

    scenes: list[Scene]  # one per frame (frames of a room share the object)
    coverage: list[np.ndarray]
    features: torch.Tensor  # [n_frames, 729, vision_hidden], float32
    tail: int = 0  # features are the input of the tower's last `tail` layers (which train)

    def same_room(self, frame: int) -> list[int]:
        """The rows of every frame of `frame`'s room, itself included."""
        room = self.scenes[frame]
        return [i for i, scene in enumerate(self.scenes) if scene is room]


def tail_layers(model, tail: int) -> list[torch.nn.Module]:
    """The vision tower's encoder layers that end at `vision_feature_layer` (-1: the last)."""
    layers = list(model.model.vision_tower.encoder.layers)
    end = len(layers) + 1 + model.config.vision_feature_layer  # hidden_states[k]: after k
    return layers[end - tail:end] if tail else []


def frame_features(model, frames: FrameSet, rows: Sequence[int]) -> dict[int, torch.Tensor]:
    """The projector's input [729, width] of frames `rows`, through the trainable tail."""
    unique = sorted(set(rows))
    h = frames.features[torch.as_tensor(unique)]
    for layer in tail_layers(model, frames.tail):
        h = layer(h, None)
    return dict(zip(unique, h, strict=True))


def stratified_keep(rng: np.random.Generator, side: int, stride: int) -> np.ndarray:
    """One random patch per `stride` x `stride` cell, flat indices in grid order."""
    cells = side // stride
    i = np.arange(cells)[:, None] * stride + rng.integers(stride, size=(cells, cells))
    j = np.arange(cells)[None, :] * stride + rng.integers(stride, size=(cells, cells))
    return (i * side + j).reshape(-1)


def draw(frames: FrameSet, rng: np.random.Generator, task: str, stride: int,
         min_patches: float, n_frames: int = 1) -> Example | None:
    """One caption (`task` "caption") or question ("qa") about up to `n_frames` random
    frames of one room (what any of them shows); None when the kept tokens show nothing to
    ask about."""
    first = int(rng.integers(len(frames.scenes)))
    others = [f for f in frames.same_room(first) if f != first]
    more = rng.permutation(others)[:n_frames - 1].tolist() if n_frames > 1 else []
    shown = (first, *more)
    scene = frames.scenes[first]
    side = int(round(frames.features.shape[1] ** 0.5))
    keeps = tuple(stratified_keep(rng, side, stride) if stride > 1 else np.arange(side * side)
                  for _ in shown)
    share = sum(frames.coverage[f][keep].sum(axis=0) for f, keep in zip(shown, keeps,
                                                                        strict=True))
    share = share * stride * stride  # in full-grid patches, summed over the frames
    seen = np.flatnonzero(share >= min_patches)
    unsure = {scene.objects[k].label for k in np.flatnonzero((share > 0) & (share < min_patches))}
    sub = frames2d.sub_scene(scene, seen)
    if task == "caption":
        if not len(seen):
            return None
        return Example(shown, keeps, CAPTION_PROMPT, frames2d.caption(sub, share[seen]))
    qas = [qa for qa in frames2d.frame_qas(sub, rng)
           if not any(label in qa.question for label in unsure)]
    if not qas:
        return None
    qa = qas[int(rng.integers(len(qas)))]
    return Example(shown, keeps, qa.question, qa.answers[0])


def batch_inputs(vlm: VLM, examples: Sequence[Example], frames: FrameSet
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(inputs_embeds [B, L, D], attention_mask [B, L], labels [B, L], position_ids [B, L]),
    right-padded: the answering prompt (`VLM.chat_prompt`) whose `<image>` placeholder becomes
    the projector's tokens of the kept patches, then the answer and `<|im_end|>` (the only
    labelled part). Each kept token sits at the position it has in the full grid, in block
    `block` of `blocks`, and the text after the image where it is after `blocks` whole blocks,
    so that training sees the positions of the pipeline's prompts."""
    model, tokenizer = vlm.model, vlm.tokenizer
    embed = model.get_input_embeddings()
    projector = model.model.multi_modal_projector
    image_id = model.config.image_token_id
    shown = [f for ex in examples if ex.keeps is not None for f in ex.frames]
    features = frame_features(model, frames, shown) if shown else {}
    grid = frames.features.shape[1]
    rows, targets, places = [], [], []
    for ex in examples:
        prompt = tokenizer(vlm.chat_prompt(ex.question, int(ex.keeps is not None)),
                           add_special_tokens=False)["input_ids"]
        answer = tokenizer(ex.answer + "<|im_end|>", add_special_tokens=False)["input_ids"]
        ids = torch.tensor(prompt + answer)
        pieces = [embed(ids)]
        n_visual = 0
        position = torch.arange(len(ids))
        if ex.keeps is not None:
            at = prompt.index(image_id)
            keeps = [torch.as_tensor(keep) for keep in ex.keeps]
            visual = torch.cat([projector(features[f][keep])
                                for f, keep in zip(ex.frames, keeps, strict=True)])
            pieces = [pieces[0][:at], visual, pieces[0][at + 1:]]
            n_visual = len(visual) - 1
            blocks = [at + slot * grid + keep for slot, keep in zip(ex.slots, keeps, strict=True)]
            position = torch.cat([position[:at], *blocks,
                                  at + ex.blocks * grid + torch.arange(len(ids) - at - 1)])
        places.append(position)
        rows.append(torch.cat(pieces))
        label = torch.full((len(ids) + n_visual,), IGNORE)
        label[len(prompt) + n_visual:] = torch.tensor(answer)
        targets.append(label)
    longest = max(len(r) for r in rows)
    dim = rows[0].shape[-1]
    x = torch.zeros(len(rows), longest, dim)
    mask = torch.zeros(len(rows), longest, dtype=torch.long)
    labels = torch.full((len(rows), longest), IGNORE)
    positions = torch.zeros(len(rows), longest, dtype=torch.long)
    for b, (r, t, pos) in enumerate(zip(rows, targets, places, strict=True)):
        x[b, : len(r)] = r
        mask[b, : len(r)] = 1
        labels[b, : len(t)] = t
        positions[b, : len(pos)] = pos
    return x, mask, labels, positions


def question_type(question: str) -> str:
    """colour | counting | existence | spatial, from the ScanQA templates' openings."""
    if question.startswith("What color"):
        return "colour"
    if question.startswith("How many"):
        return "counting"
    if question.startswith("Is there"):
        return "existence"
    return "spatial"


@dataclasses.dataclass(frozen=True)
class Recipe:
    """The two-stage schedule: captions only, then questions with some captions and some
    image-less examples (so that the model without visual tokens is a fair blind baseline)."""

    caption_steps: int
    qa_steps: int
    batch_size: int
    lr: float
    stride: int
    min_patches: float
    caption_share: float
    blind_share: float
    instruction_share: float  # questions followed by the answer stage's short-answer line
    max_blocks: int = 1  # positions as in prompts of 1 .. max_blocks blocks of 729 tokens
    max_frames: int = 1  # frames of one room per example, each in its own block (<= blocks)
    full_share: float = 0.0  # examples showing all 729 tokens of the frame
    full_steps: int = 0  # stage 3: stage-2 batches of `full_batch` examples, whole grids only
    full_batch: int = 8
    warmup_steps: int = 50
    grad_clip: float = 1.0


def warmup_cosine(opt: torch.optim.Optimizer, warmup: int, total: int
                  ) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over `warmup` steps, then cosine decay to 0 at step `total`."""

    def factor(step: int) -> float:
        warm = min(1.0, (step + 1) / warmup)
        return warm * 0.5 * (1 + np.cos(np.pi * min(step, total) / total))

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def examples(frames: FrameSet, rng: np.random.Generator, recipe: Recipe, stage: int
             ) -> list[Example]:
    """One batch of stage 1 (captions), stage 2 (questions, captions, blind) or stage 3 (as 2,
    every frame's whole 27 x 27 grid: the density the pipeline's prompts have) examples."""
    out: list[Example] = []
    while len(out) < (recipe.full_batch if stage == 3 else recipe.batch_size):
        task = "caption" if stage == 1 or rng.random() < recipe.caption_share else "qa"
        whole = stage == 3 or rng.random() < recipe.full_share
        stride = 1 if whole else recipe.stride
        blocks = int(rng.integers(1, recipe.max_blocks + 1))
        n_frames = int(rng.integers(1, min(blocks, recipe.max_frames) + 1))
        ex = draw(frames, rng, task, stride, recipe.min_patches, n_frames)
        if ex is None:
            continue
        slots = tuple(sorted(rng.choice(blocks, size=len(ex.frames), replace=False).tolist()))
        ex = dataclasses.replace(ex, slots=slots, blocks=blocks)
        if task == "qa" and rng.random() < recipe.instruction_share:
            ex = dataclasses.replace(ex, question=f"{ex.question}\n{SHORT_ANSWER}")
        if stage > 1 and task == "qa" and rng.random() < recipe.blind_share:
            ex = dataclasses.replace(ex, keeps=None)
        out.append(ex)
    return out


def train(vlm: VLM, frames: FrameSet, recipe: Recipe, seed: int,
          progress: Callable[[int, float], None] | None = None) -> list[float]:
    """AdamW on the projector and the LLM (vision tower frozen), linear warm-up then cosine
    decay over both stages; returns the per-step losses."""
    model = vlm.model
    for name, p in model.named_parameters():
        p.requires_grad_("vision_tower" not in name)
    for layer in tail_layers(model, frames.tail):
        layer.requires_grad_(True)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=recipe.lr, weight_decay=0.0)
    total = recipe.caption_steps + recipe.qa_steps + recipe.full_steps
    sched = warmup_cosine(opt, recipe.warmup_steps, total)
    rng = np.random.default_rng(seed)
    model.train()
    losses = []
    for step in range(total):
        stage = 1 if step < recipe.caption_steps else (
            2 if step < recipe.caption_steps + recipe.qa_steps else 3)
        batch = examples(frames, rng, recipe, stage)
        x, mask, labels, positions = batch_inputs(vlm, batch, frames)
        loss = model(inputs_embeds=x, attention_mask=mask, labels=labels,
                     position_ids=positions).loss
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite pretraining loss at step {step}")
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, recipe.grad_clip)
        opt.step()
        sched.step()
        losses.append(loss.item())
        if progress is not None:
            progress(step, losses[-1])
    model.eval()
    return losses


def heldout_questions(frames: FrameSet, n: int, stride: int, min_patches: float, seed: int,
                      n_frames: int = 1) -> list[Example]:
    """`n` seeded questions about `n_frames` held-out frames of a room each (the same draw
    as training uses), the frames in blocks 0 .. n_frames - 1 of as many."""
    rng = np.random.default_rng(seed)
    out: list[Example] = []
    for _ in range(100 * n):
        if len(out) == n:
            break
        ex = draw(frames, rng, "qa", stride, min_patches, n_frames)
        if ex is not None:
            shown = len(ex.frames)
            out.append(dataclasses.replace(ex, slots=tuple(range(shown)), blocks=shown))
    return out


@torch.inference_mode()
def exact_match(vlm: VLM, frames: FrameSet, questions: Sequence[Example], blind: bool,
                batch: int = 32) -> dict[str, float]:
    """EM of greedy answers per question type and overall (`blind`: no visual tokens)."""
    hits: dict[str, list[bool]] = {"all": []}
    for start in range(0, len(questions), batch):
        chunk = questions[start:start + batch]
        embeds = []
        for ex in chunk:
            shown = dataclasses.replace(ex, keeps=None if blind else ex.keeps, answer="")
            x, _, _, _ = batch_inputs(vlm, [shown], frames)
            embeds.append(x[0, :-1])  # the empty answer's <|im_end|> is not part of the prompt
        for ex, pred in zip(chunk, vlm.generate_from_embeddings(embeds, max_new_tokens=8),
                            strict=True):
            hits.setdefault(question_type(ex.question), []).append(pred == ex.answer)
            hits["all"].append(pred == ex.answer)
    return {k: round(float(np.mean(v)), 4) for k, v in sorted(hits.items())}
