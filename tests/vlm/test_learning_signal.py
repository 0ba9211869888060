"""The trained tiny VLM (`models/tiny-llava-ov-2d`, `splattalk pretrain-tiny-vlm`) answers
questions about held-out rooms' frames from their tokens, so a broken token path shows as a
drop to the blind score: tokens of another room's frames, or pixels fed without the
processor's normalisation, score like no tokens at all."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pipeline.stages.pretrain_tiny_vlm import PretrainTinyVLMParams, features, render_split
from pipeline.synth.params import SynthParams
from pipeline.vlm import pretrain
from pipeline.vlm.model import VLM, Normalisation

MODEL = Path(__file__).resolve().parents[2] / "models" / "tiny-llava-ov-2d"
N_QUESTIONS = 300


@pytest.fixture(scope="module")
def heldout():
    """Six rooms the model never saw (scene indices past its training and held-out rooms)."""
    vlm = VLM.load(str(MODEL))
    params = PretrainTinyVLMParams()
    first = params.n_scenes + params.heldout_scenes + 50
    rooms = render_split(params, SynthParams(), first, 6, 384, 14, "signal rooms")
    frames = pretrain.FrameSet(rooms.scenes, rooms.coverage,
                               features(vlm, rooms.rgb, params.feature_batch))
    # The shipped model was trained with contiguous token positions and answers well only at
    # its training density (docs/learning.md), so the signal is read there: 81 tokens/frame.
    questions = pretrain.heldout_questions(frames, N_QUESTIONS, params.stride,
                                           params.min_patches, seed=3)
    return vlm, rooms, frames, questions


def colour(vlm, frames, questions, blind=False) -> float:
    """Held-out colour EM: the skill the model learnt (blind it answers the prior)."""
    return pretrain.exact_match(vlm, frames, questions, blind)["colour"]


@pytest.mark.slow
def test_tokens_beat_blind_and_broken_tokens_do_not(heldout):
    """Measured on these rooms: colour EM 0.29 from the right tokens, 0.16 from another
    room's; the margins below are calibrated to them (greedy decoding, seeded rooms)."""
    vlm, rooms, frames, questions = heldout
    right, blind = colour(vlm, frames, questions), colour(vlm, frames, questions, blind=True)
    assert right >= blind + 0.12, (right, blind)
    # Each frame answered with the tokens of a frame of another room (a misaligned store).
    shifted = pretrain.FrameSet(frames.scenes, frames.coverage,
                                torch.roll(frames.features, 8 * 2, dims=0))
    assert colour(vlm, shifted, questions) <= right - 0.10
    # Pixels without the processor's mean / std (0..1 instead of -1..1).
    raw = VLM(vlm.model, vlm.tokenizer, Normalisation(1 / 255, (0.0,) * 3, (1.0,) * 3), "raw")
    unnormalised = pretrain.FrameSet(frames.scenes, frames.coverage, features(raw, rooms.rgb, 16))
    assert colour(vlm, unnormalised, questions) <= right - 0.10
