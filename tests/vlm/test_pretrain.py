"""The 2D pretraining data and batches: patch coverage against full-resolution ray casting,
visible sub-scenes, the token subsets, and the training batch against `VLM.prompt_embeddings`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.synth import frames2d
from pipeline.synth.raycast import cast
from pipeline.synth.render import camera_rays
from pipeline.synth.scene_graph import generate_scene
from pipeline.synth.trajectory import intrinsics, sweep
from pipeline.vlm import pretrain
from pipeline.vlm.model import VLM

W, H = 320, 240


@pytest.fixture(scope="module")
def room():
    scene = generate_scene("pre0000_00", np.random.default_rng(1), (4, 6), (2.6, 3.0), (8, 10),
                           0.8)
    poses = sweep(scene, np.random.default_rng(4), 4, (1.5, 1.9))
    return scene, poses, intrinsics(65.0, W, H)


def test_patch_coverage_matches_the_full_resolution_index_map(room):
    """Each patch's object shares from 3x3 rays agree with the full frame's per-pixel object
    index, squash-resized (nearest) to 384 and averaged over the patch's 14x14 pixels."""
    scene, poses, K = room
    for c2w in poses:
        cov = frames2d.patch_coverage(scene, c2w, K, W, H, 384, 14)
        _, _, index = cast(scene, *camera_rays(c2w, K, W, H))
        big = np.asarray(Image.fromarray(index.reshape(H, W).astype(np.int32) + 1).resize(
            (384, 384), Image.Resampling.NEAREST)) - 1
        grid = big[:378, :378].reshape(27, 14, 27, 14)
        ref = np.stack([(grid == k).mean(axis=(1, 3)) for k in range(len(scene.objects))], -1)
        assert cov.shape == (27, 27, len(scene.objects))
        assert np.abs(cov - ref).mean() < 0.02  # 9 rays per patch: edge patches differ a bit
        assert np.all(cov.sum(-1) <= 1 + 1e-6)


def test_sub_scene_renumbers_and_keeps_present_supports(room):
    scene, _, _ = room
    stacked = [o for o in scene.objects if o.on_top_of is not None]
    assert stacked, "the fixture room should hold a stack"
    top = stacked[0]
    keep = np.array([top.on_top_of, top.id])
    sub = frames2d.sub_scene(scene, keep)
    assert [o.id for o in sub.objects] == [0, 1]
    assert sub.objects[1].on_top_of == 0 and sub.objects[1].label == top.label
    alone = frames2d.sub_scene(scene, np.array([top.id]))
    assert alone.objects[0].on_top_of is None
    qas = frames2d.frame_qas(sub, np.random.default_rng(0))
    answers = {qa.question: qa.answers[0] for qa in qas}
    support = scene.objects[top.on_top_of]
    assert answers[f"What is on top of the {support.label}?"] == top.label


def test_stratified_keep_takes_one_token_per_cell():
    keep = pretrain.stratified_keep(np.random.default_rng(0), 27, 3)
    assert len(keep) == 81
    i, j = keep // 27, keep % 27
    cells = sorted(zip((i // 3).tolist(), (j // 3).tolist(), strict=True))
    assert cells == [(a, b) for a in range(9) for b in range(9)]


def test_batch_matches_prompt_embeddings_and_labels_only_the_answer(tiny_dir):
    vlm = VLM.load(str(tiny_dir))
    feats = torch.randn(2, 729, vlm.model.config.vision_config.hidden_size)
    keep = pretrain.stratified_keep(np.random.default_rng(1), 27, 3)
    examples = [pretrain.Example((1,), (keep,), "What color is the table?", "brown"),
                pretrain.Example((0,), None, "How many pillows are on the bed?", "two")]
    x, mask, labels, positions = pretrain.batch_inputs(vlm, examples,
                                                       pretrain.FrameSet([], [], feats))
    with torch.no_grad():
        visual = vlm.model.model.multi_modal_projector(feats[1, torch.as_tensor(keep)])
        ref = vlm.prompt_embeddings(vlm.chat_prompt("What color is the table?", 1) + "brown",
                                    [visual])
    n = len(ref)
    torch.testing.assert_close(x[0, :n], ref)
    answer = vlm.tokenizer("brown<|im_end|>", add_special_tokens=False)["input_ids"]
    assert labels[0][labels[0] != pretrain.IGNORE].tolist() == answer
    assert int(mask[0].sum()) == n + 1  # the prompt, "brown", then <|im_end|>
    blind = vlm.prompt_embeddings(vlm.chat_prompt("How many pillows are on the bed?", 0), [])
    torch.testing.assert_close(x[1, : len(blind)], blind)
    assert positions[1, : len(blind)].tolist() == list(range(len(blind)))
    at = vlm.tokenizer(vlm.chat_prompt("", 1), add_special_tokens=False)["input_ids"].index(
        vlm.model.config.image_token_id)
    assert positions[0, :at].tolist() == list(range(at))
    assert positions[0, at:at + 81].tolist() == (at + keep).tolist()  # their full-grid places
    assert positions[0, at + 81] == at + 729  # the text goes on after the whole block
    third = dataclasses.replace(examples[0], slots=(2,), blocks=3)
    *_, pos3 = pretrain.batch_inputs(vlm, [third], pretrain.FrameSet([], [], feats))
    assert pos3[0, at:at + 81].tolist() == (at + 2 * 729 + keep).tolist()
    assert pos3[0, at + 81] == at + 3 * 729


def test_the_trainable_tail_reproduces_the_towers_features(tiny_dir):
    """The last k layers run on the hidden state k layers earlier give `vision_features`."""
    vlm = VLM.load(str(tiny_dir))
    rgb = np.random.default_rng(0).integers(0, 256, (2, 384, 384, 3), dtype=np.uint8)
    ref = vlm.vision_features(rgb)
    for tail in (1, 2):
        frames = pretrain.FrameSet([], [], vlm.vision_features(rgb, before=tail), tail)
        with torch.no_grad():
            out = pretrain.frame_features(vlm.model, frames, [1, 0])
        torch.testing.assert_close(torch.stack([out[0], out[1]]), ref, rtol=1e-5, atol=1e-5)


def test_several_frames_sit_in_their_blocks(tiny_dir):
    """Frames 1 and 0 in blocks 0 and 2 of 3: their tokens in that order, each at its
    full-grid place in its block, the text after the third block."""
    vlm = VLM.load(str(tiny_dir))
    feats = torch.randn(2, 729, vlm.model.config.vision_config.hidden_size)
    rng = np.random.default_rng(2)
    keeps = (pretrain.stratified_keep(rng, 27, 3), pretrain.stratified_keep(rng, 27, 3))
    ex = pretrain.Example((1, 0), keeps, "What color is the table?", "brown", (0, 2), 3)
    x, _, _, positions = pretrain.batch_inputs(vlm, [ex], pretrain.FrameSet([], [], feats))
    with torch.no_grad():
        visual = [vlm.model.model.multi_modal_projector(feats[f, torch.as_tensor(k)])
                  for f, k in ((1, keeps[0]), (0, keeps[1]))]
        ref = vlm.prompt_embeddings(vlm.chat_prompt("What color is the table?", 2) + "brown",
                                    visual)
    torch.testing.assert_close(x[0, : len(ref)], ref)
    at = vlm.tokenizer(vlm.chat_prompt("", 1), add_special_tokens=False)["input_ids"].index(
        vlm.model.config.image_token_id)
    assert positions[0, at:at + 81].tolist() == (at + keeps[0]).tolist()
    assert positions[0, at + 81:at + 162].tolist() == (at + 2 * 729 + keeps[1]).tolist()
    assert positions[0, at + 162] == at + 3 * 729


def test_what_several_frames_show_adds_up(room):
    """An object seen by a third of the needed patches in each of three frames counts."""
    scene, _, _ = room
    n = len(scene.objects)
    coverage = [np.zeros((729, n), np.float32) for _ in range(3)]
    for cov in coverage:
        cov[:, 0] = 0.7 / 729  # 0.7 patches of object 0 per frame, spread thin
    frames = pretrain.FrameSet([scene] * 3, coverage, torch.zeros(3, 729, 4))
    assert frames.same_room(1) == [0, 1, 2]
    one = pretrain.draw(frames, np.random.default_rng(0), "caption", 1, 2.0, n_frames=1)
    three = pretrain.draw(frames, np.random.default_rng(0), "caption", 1, 2.0, n_frames=3)
    assert one is None  # 0.7 patches: not seen
    assert sorted(three.frames) == [0, 1, 2]
    assert three.answer.startswith(f"{scene.objects[0].color} {scene.objects[0].label}")
