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
N_QUESTIONS = 160


@pytest.fixture(scope="module")
def heldout():
    """Six rooms the model never saw (scene indices past its training and held-out rooms)."""
    vlm = VLM.load(str(MODEL))
    params = PretrainTinyVLMParams()
    first = params.n_scenes + params.heldout_scenes + 50
    rooms = render_split(params, SynthParams(), first, 6, 384, 14, "signal rooms")
    frames = pretrain.FrameSet(rooms.scenes, rooms.coverage,
                               features(vlm, rooms.rgb, params.feature_batch))
    questions = pretrain.heldout_questions(frames, N_QUESTIONS, 1, params.min_patches, seed=3)
    return vlm, rooms, frames, questions


def em(vlm, frames, questions, blind=False) -> float:
    return pretrain.exact_match(vlm, frames, questions, blind)["all"]


@pytest.mark.slow
def test_tokens_beat_blind_and_broken_tokens_do_not(heldout):
    vlm, rooms, frames, questions = heldout
    right, blind = em(vlm, frames, questions), em(vlm, frames, questions, blind=True)
    assert right >= blind + 0.10, (right, blind)
    # Each frame answered with the tokens of a frame of another room (a misaligned store).
    shifted = pretrain.FrameSet(frames.scenes, frames.coverage,
                                torch.roll(frames.features, 8 * 2, dims=0))
    assert em(vlm, shifted, questions) <= right - 0.08
    # Pixels without the processor's mean / std (0..1 instead of -1..1).
    raw = VLM(vlm.model, vlm.tokenizer, Normalisation(1 / 255, (0.0,) * 3, (1.0,) * 3), "raw")
    unnormalised = pretrain.FrameSet(frames.scenes, frames.coverage, features(raw, rooms.rgb, 16))
    assert em(vlm, unnormalised, questions) <= right - 0.08
