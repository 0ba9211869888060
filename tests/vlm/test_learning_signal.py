"""The shipped tiny VLM reads colour from its visual tokens, and a broken stage shows as the
loss of that signal: tokens of the wrong frame (frames and poses mismatched), frames read as
BGR (a broken image loader) or token channels out of order (a decoder feeding the wrong
layout) fall to the blind score. A decoder off by a scale factor does not: every Qwen2 layer
RMS-normalises its input, so the LLM reads tokens times 0.25 as it reads them. Rooms of the
pretraining stream far past those the model was trained and evaluated on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.core.params import load_section
from pipeline.stages import pretrain_tiny_vlm as stage
from pipeline.synth.params import SynthParams
from pipeline.vlm import pretrain
from pipeline.vlm.model import VLM
from pipeline.vlm.tiny import TinyVLMParams

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "tiny-llava-ov-2d"
PROFILE = REPO / "profiles" / "learn.yaml"
FIRST_ROOM = 1000  # far past the 144 rooms the model was trained and evaluated on


@pytest.fixture(scope="module")
def world():
    params = load_section(stage.PretrainTinyVLMParams, "pretrain_tiny_vlm", PROFILE)
    synth = load_section(SynthParams, "synth", PROFILE)
    widths = load_section(TinyVLMParams, "make_tiny_vlm", PROFILE)
    rooms = stage.render_split(params, synth, FIRST_ROOM, 20, widths.image_size,
                               widths.patch_size, "test rooms")
    return VLM.load(str(MODEL)), rooms


def colour_em(vlm: VLM, rooms: stage.Rendered, rgb: np.ndarray, blind: bool = False,
              shuffle: bool = False) -> float:
    features = stage.features(vlm, rgb, 16)
    if shuffle:  # every frame's tokens replaced by those of a frame of another room
        features = features.roll(len(features) // 2, dims=0)
    frames = pretrain.FrameSet(rooms.scenes, rooms.coverage, features)
    questions = [q for q in pretrain.heldout_questions(frames, 800, 1, 2.0, seed=0)
                 if pretrain.question_type(q.question) == "colour"][:120]
    return pretrain.exact_match(vlm, frames, questions, blind)["colour"]


@pytest.mark.slow
def test_colour_comes_from_the_tokens_and_breaks_with_them(world):
    vlm, rooms = world
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        right = colour_em(vlm, rooms, rooms.rgb)
        blind = colour_em(vlm, rooms, rooms.rgb, blind=True)
        wrong_frame = colour_em(vlm, rooms, rooms.rgb, shuffle=True)
        bgr = colour_em(vlm, rooms, np.ascontiguousarray(rooms.rgb[..., ::-1]))
        projector = vlm.model.model.multi_modal_projector
        hook = projector.register_forward_hook(lambda module, args, out: out.roll(1, dims=-1))
        try:
            misordered = colour_em(vlm, rooms, rooms.rgb)
        finally:
            hook.remove()
        hook = projector.register_forward_hook(lambda module, args, out: out * 0.25)
        try:
            scaled = colour_em(vlm, rooms, rooms.rgb)
        finally:
            hook.remove()
    finally:
        torch.set_num_threads(threads)
    scores = dict(right=right, blind=blind, wrong_frame=wrong_frame, bgr=bgr,
                  misordered=misordered, scaled=scaled)
    print(scores)
    # Measured (110 colour questions of 20 rooms, the shipped model): right 0.327, blind
    # 0.073, wrong frame 0.118, BGR 0.0, channels rolled 0.127, scaled 0.291.
    assert right >= blind + 0.2, scores
    for broken in (wrong_frame, bgr, misordered):
        assert broken <= blind + 0.1, scores
    assert scaled >= right - 0.1, scores
