"""The `pretrain-tiny-vlm` stage: the tiny LLaVA-OneVision trained on 2D data from synthetic
rooms of its own split (not the pipeline's scenes), as LLaVA-OV is trained on images.

It renders `n_scenes + heldout_scenes` rooms with the `synth` section's room and camera
settings (the object count may be its own: `objects_min`, `objects_max`) but its own seed
stream and `pre`-prefixed ids, `frames_per_scene` frames each (the frame as `synth` +
`sample-frames` deliver it to the VLM, and which objects cover each of the 27 x 27 patches),
builds the model of the `make_tiny_vlm` widths with a tokenizer trained on this split's
question and caption text, computes the frozen vision tower's features once, and trains the
projector and the LLM (`pipeline.vlm.pretrain`). Writes the model with `save_pretrained` (a
drop-in for `make-tiny-vlm`'s) and a metrics JSON: the loss curve's ends and held-out-frame
EM per question type with the full 729-token grid, the training grid density and no image
(blind).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import distinct_outputs, json_with
from pipeline.core.params import check, param, seed_param
from pipeline.core.progress import StageTimer, console, track
from pipeline.core.torch_setup import seed_everything, set_torch_threads
from pipeline.synth import frames2d
from pipeline.synth.params import SynthParams
from pipeline.synth.scene_graph import Scene, generate_scene
from pipeline.synth.trajectory import intrinsics, sweep
from pipeline.vlm import pretrain, tower
from pipeline.vlm.checkpoints import MODEL_FOLDER, save
from pipeline.vlm.model import VLM, Normalisation
from pipeline.vlm.tiny import TinyVLMParams, build

PRETRAIN_METRICS = json_with("pretraining metrics", "heldout_em_full_grid")

LAYOUT, CAMERAS = 0, 1  # random streams per scene, as `synth` keeps them
LOG_EVERY = 100  # steps between loss lines


@dataclasses.dataclass
class PretrainTinyVLMParams:
    """The `pretrain_tiny_vlm` section of params.yaml."""

    seed: int = seed_param(1000)  # scene stream; distinct from synth's seed by default
    n_scenes: int = param(160, ge=1)
    heldout_scenes: int = param(24, ge=1)
    frames_per_scene: int = param(8, ge=1)
    # objects per room (null: the synth section's); the shipped model saw 4-10 per room
    objects_min: int | None = param(None, ge=1)
    objects_max: int | None = param(None, ge=1)
    tower_steps: int = param(0, ge=0)  # dense patch pretraining of the tower first (0: random)
    tower_batch: int = param(16, ge=1)  # frames per tower step
    tower_lr: float = param(2e-3, gt=0)
    caption_steps: int = param(300, ge=0)
    qa_steps: int = param(1700, ge=1)
    batch_size: int = param(32, ge=1)
    lr: float = param(2e-3, gt=0)
    stride: int = param(3, ge=1)  # one token per stride x stride cell in training examples
    min_patches: float = param(2.0, gt=0)  # patches an object must cover to count as seen
    caption_share: float = param(0.2, ge=0, le=1)
    blind_share: float = param(0.05, ge=0, le=1)
    instruction_share: float = param(0.5, ge=0, le=1)  # + "Answer the question using a ..."
    max_blocks: int = param(4, ge=1)  # training positions as in prompts of up to 4 blocks
    max_frames: int = param(1, ge=1)  # frames of one room per example, a block each
    full_share: float = param(0.0, ge=0, le=1)  # examples with all 729 tokens of the frame
    full_steps: int = param(0, ge=0)  # stage 3: questions with every frame's whole grid
    full_batch: int = param(8, ge=1)  # examples per stage-3 step (up to 4 x 729 tokens each)
    vision_layers_trained: int = param(0, ge=0)  # the tower's last layers that train (0: frozen)
    eval_questions: int = param(400, ge=1)
    feature_batch: int = param(16, ge=1)
    threads: int = param(1, ge=0)

    def relations(self) -> list[tuple[bool, str]]:
        return [(27 % self.stride == 0, f"stride must divide 27, not {self.stride}"),
                (self.max_frames <= self.max_blocks,
                 f"max_frames {self.max_frames} > max_blocks {self.max_blocks}"),
                (None in (self.objects_min, self.objects_max)
                 or self.objects_min <= self.objects_max,  # type: ignore[operator]
                 f"objects_min {self.objects_min} > objects_max {self.objects_max}")]


@dataclasses.dataclass
class Rendered:
    scenes: list[Scene]  # one entry per frame
    coverage: list[np.ndarray]  # [729, n_objects] per frame
    rgb: np.ndarray  # uint8 [n_frames, S, S, 3]


def render_split(params: PretrainTinyVLMParams, synth: SynthParams, first: int, count: int,
                 size: int, patch: int, what: str) -> Rendered:
    """Frames, per-patch coverage and scene of rooms `first .. first + count - 1`."""
    K = intrinsics(synth.fov_deg, synth.color_width, synth.color_height)
    w, h = synth.color_width, synth.color_height
    objects = (synth.objects_min if params.objects_min is None else params.objects_min,
               synth.objects_max if params.objects_max is None else params.objects_max)
    scenes, coverage, rgb = [], [], []
    for index in track(range(first, first + count), f"pretrain-tiny-vlm: rendering {what}"):
        scene = generate_scene(
            f"pre{index:04d}_00", np.random.default_rng([params.seed, index, LAYOUT]),
            (synth.room_size_min, synth.room_size_max),
            (synth.room_height_min, synth.room_height_max),
            objects, synth.stack_probability)
        poses = sweep(scene, np.random.default_rng([params.seed, index, CAMERAS]),
                      params.frames_per_scene, (synth.camera_height_min, synth.camera_height_max))
        for c2w in poses:
            rgb.append(frames2d.vlm_image(scene, c2w, K, w, h, size, synth.jpeg_quality))
            cov = frames2d.patch_coverage(scene, c2w, K, w, h, size, patch)
            coverage.append(cov.reshape(-1, cov.shape[-1]))
            scenes.append(scene)
    return Rendered(scenes, coverage, np.stack(rgb))


def corpus(rendered: Rendered) -> list[str]:
    """Tokenizer text: every whole-room question with its answer, and captions."""
    rng = np.random.default_rng(0)
    texts = [pretrain.CAPTION_PROMPT]
    for scene in dict.fromkeys(rendered.scenes):
        texts += [f"{qa.question} {qa.answers[0]}" for qa in frames2d.frame_qas(scene, rng)]
        texts.append(frames2d.caption(scene, np.zeros(len(scene.objects))))
    return texts


def features(vlm: VLM, rgb: np.ndarray, batch: int, before: int = 0) -> torch.Tensor:
    """Frozen vision-tower features [n, 729, vision width], float32: the projector's input,
    or the input of the last `before` (trainable) layers."""
    rows = [vlm.vision_features(np.ascontiguousarray(rgb[i:i + batch]), before).float()
            for i in range(0, len(rgb), batch)]
    return torch.cat(rows)


def pretrain_tower(vlm: VLM, params: PretrainTinyVLMParams, train: Rendered, held: Rendered
                   ) -> dict:
    """Stage 0: the vision tower learns each patch's object kind and colour
    (`pipeline.vlm.tower`); returns its loss ends and held-out patch accuracy."""
    recipe = tower.TowerRecipe(params.tower_steps, params.tower_batch, params.tower_lr)

    def log(step: int, loss: float) -> None:
        if (step + 1) % LOG_EVERY == 0:
            console.print(f"pretrain-tiny-vlm: tower step {step + 1}/{recipe.steps} "
                          f"loss {loss:.3f}")

    losses, heads = tower.train_tower(vlm, train.rgb, *tower.patch_targets(
        train.scenes, train.coverage), recipe, params.seed, progress=log)
    return {"loss_start": round(float(np.mean(losses[:10])), 4),
            "loss_end": round(float(np.mean(losses[-20:])), 4),
            "heldout_patches": tower.patch_accuracy(
                vlm, heads, held.rgb, *tower.patch_targets(held.scenes, held.coverage))}


def run(params: PretrainTinyVLMParams, widths: TinyVLMParams, synth: SynthParams, out: Path,
        metrics: Path) -> dict:
    """Render, build, train, evaluate; write the model to `out` and metrics to `metrics`."""
    check(params, "pretrain_tiny_vlm params")
    distinct_outputs(out, metrics)
    MODEL_FOLDER.check(Path(out))  # before training: a path that is not ours fails at once
    PRETRAIN_METRICS.check(Path(metrics))
    check(widths, "make_tiny_vlm params")
    if params.vision_layers_trained > widths.vision_layers:
        raise InputError("pretrain_tiny_vlm params", f"vision_layers_trained "
                         f"{params.vision_layers_trained} > vision_layers {widths.vision_layers}")
    timer = StageTimer("pretrain-tiny-vlm", "steps")
    set_torch_threads(params.threads)
    seed_everything(params.seed)
    train = render_split(params, synth, 0, params.n_scenes, widths.image_size, widths.patch_size,
                         "training rooms")
    held = render_split(params, synth, params.n_scenes, params.heldout_scenes, widths.image_size,
                        widths.patch_size, "held-out rooms")
    model, processor = build(widths, corpus(train))
    vlm = VLM(model, processor.tokenizer, Normalisation.from_processor(processor.image_processor),
              name=str(out))
    report: dict = {}
    if params.tower_steps:
        report["tower"] = pretrain_tower(vlm, params, train, held)
    tail = params.vision_layers_trained
    train_set = pretrain.FrameSet(train.scenes, train.coverage,
                                  features(vlm, train.rgb, params.feature_batch, tail), tail)
    held_set = pretrain.FrameSet(held.scenes, held.coverage,
                                 features(vlm, held.rgb, params.feature_batch, tail), tail)
    recipe = pretrain.Recipe(params.caption_steps, params.qa_steps, params.batch_size, params.lr,
                             params.stride, params.min_patches, params.caption_share,
                             params.blind_share, params.instruction_share, params.max_blocks,
                             params.max_frames, params.full_share, params.full_steps,
                             params.full_batch)
    total = params.caption_steps + params.qa_steps + params.full_steps

    def log(step: int, loss: float) -> None:
        if (step + 1) % LOG_EVERY == 0:
            console.print(f"pretrain-tiny-vlm: step {step + 1}/{total} loss {loss:.3f}")

    losses = pretrain.train(vlm, train_set, recipe, params.seed, progress=log)
    report |= {"steps": total, "train_frames": len(train.scenes),
               "heldout_frames": len(held.scenes),
                    "loss_start": round(float(np.mean(losses[:20])), 4),
                    "loss_end": round(float(np.mean(losses[-50:])), 4)}
    questions = pretrain.heldout_questions(held_set, params.eval_questions, 1, params.min_patches,
                                           seed=params.seed + 1)
    for name, blind in (("full_grid", False), ("blind", True)):
        report[f"heldout_em_{name}"] = pretrain.exact_match(vlm, held_set, questions, blind)
    if params.max_frames > 1:  # whole grids of several frames, as the 2D baseline shows them
        several = pretrain.heldout_questions(held_set, params.eval_questions, 1,
                                             params.min_patches, params.seed + 2,
                                             params.max_frames)
        for name, blind in (("frames", False), ("frames_blind", True)):
            report[f"heldout_em_{name}"] = pretrain.exact_match(vlm, held_set, several, blind)
    with atomic_path(out, MODEL_FOLDER) as tmp:
        save(model, processor, tmp)
    metrics.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(metrics, PRETRAIN_METRICS) as tmp:
        tmp.write_text(json.dumps(report, indent=2) + "\n")
    full = report["heldout_em_full_grid"]
    timer.summary(total, extra=f"held-out EM {full['all']:.3f} (colour {full.get('colour', 0):.3f}"
                  f"), blind {report['heldout_em_blind']['all']:.3f} -> {out}")
    return report
