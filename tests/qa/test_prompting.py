"""The prompt builder: exactly n_blocks x 729 visual rows where the placeholders were."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.artifacts.selected import read_selected
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK, create_tokens
from pipeline.core.errors import InputError
from pipeline.core.params import fingerprint_values
from pipeline.vlm.answerer import AnswerParams
from pipeline.vlm.model import VLM
from pipeline.vlm.prompting import (
    frame_tokens,
    question_embeddings,
    split_blocks,
    training_example,
)

D = 64  # the tiny VLM's hidden size (conftest)


@pytest.fixture(scope="module")
def vlm(tiny_dir: Path) -> VLM:
    return VLM.load(str(tiny_dir))


@pytest.mark.parametrize("n_blocks", [1, 3])
def test_visual_rows_replace_the_placeholders_and_nothing_else(vlm: VLM, n_blocks: int) -> None:
    blocks = split_blocks(torch.randn(n_blocks * TOKENS_PER_BLOCK, D))
    text = "What color is the desk?\nAnswer the question using a single word or phrase."
    embeds = question_embeddings(vlm, text, blocks)
    ids = vlm.tokenizer(vlm.chat_prompt(text, n_blocks), add_special_tokens=False)["input_ids"]
    where = [i for i, t in enumerate(ids) if t == vlm.image_token_id]
    assert where == list(range(where[0], where[0] + n_blocks))  # consecutive placeholders
    assert embeds.shape == (len(ids) - n_blocks + n_blocks * TOKENS_PER_BLOCK, D)
    text_ids = torch.tensor([t for t in ids if t != vlm.image_token_id])
    text_rows = vlm.model.get_input_embeddings()(text_ids)
    start, stop = where[0], where[0] + n_blocks * TOKENS_PER_BLOCK
    torch.testing.assert_close(embeds[start:stop], torch.cat(blocks))
    torch.testing.assert_close(torch.cat([embeds[:start], embeds[stop:]]), text_rows)


CHAT = (
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n{user}"
    "<|im_end|>\n<|im_start|>assistant\n"
)


@pytest.mark.parametrize(("blind_prompt", "user"), [
    ("question", "What color is the desk?"),
    ("newline", "\nWhat color is the desk?"),  # as released: no <image>, then "\n", then q
])  # fmt: skip
def test_the_blind_prompt_by_hand(vlm: VLM, blind_prompt: str, user: str) -> None:
    embeds = question_embeddings(vlm, "What color is the desk?", [], blind_prompt)
    ids = vlm.tokenizer(CHAT.format(user=user), add_special_tokens=False)["input_ids"]
    torch.testing.assert_close(embeds, vlm.model.get_input_embeddings()(torch.tensor(ids)))


def test_the_blind_prompt_changes_only_prompts_without_blocks(vlm: VLM) -> None:
    blocks = split_blocks(torch.randn(TOKENS_PER_BLOCK, D))
    text = "What color is the desk?"
    released = question_embeddings(vlm, text, blocks, "newline")
    torch.testing.assert_close(released, question_embeddings(vlm, text, blocks))
    blind = [len(question_embeddings(vlm, text, [], b)) for b in ("question", "newline")]
    assert blind[1] > blind[0]  # without blocks, the newline makes the prompt longer


def test_the_blind_prompt_at_its_default_keeps_the_answer_stamps() -> None:
    values = fingerprint_values(AnswerParams())
    assert values == {k: v for k, v in dataclasses.asdict(AnswerParams()).items()
                      if k != "blind_prompt"}  # fmt: skip
    assert fingerprint_values(AnswerParams(blind_prompt="newline"))["blind_prompt"] == "newline"


def test_training_labels_cover_the_answer_only(vlm: VLM) -> None:
    blocks = split_blocks(torch.randn(TOKENS_PER_BLOCK, D))
    embeds, labels = training_example(vlm, "What color is the desk?", blocks, "blue")
    answer = vlm.tokenizer("blue<|im_end|>", add_special_tokens=False)["input_ids"]
    assert len(embeds) == len(labels)
    assert labels[-len(answer) :].tolist() == answer
    assert (labels[: -len(answer)] == -100).all()


def test_batched_generation_matches_one_by_one(sharp_tiny_dir: Path) -> None:
    vlm = VLM.load(str(sharp_tiny_dir))  # peaked attention: positions and padding matter
    torch.manual_seed(0)
    embeds = [
        question_embeddings(vlm, q, split_blocks(5 * torch.randn(TOKENS_PER_BLOCK, D)))
        for q in ("What color is the desk?", "How many chairs are there in the room?")
    ]
    one = [vlm.generate_from_embeddings([e], 6)[0] for e in embeds]
    assert vlm.generate_from_embeddings(embeds, 6) == one
    # The KV cache and the left padding change nothing against a full forward per token.
    assert vlm.generate_from_embeddings(embeds, 6, use_cache=False) == one
    forced = vlm.generate_from_embeddings(embeds, 6, min_new_tokens=6)
    assert vlm.generate_from_embeddings(embeds, 6, use_cache=False, min_new_tokens=6) == forced


def test_a_cached_scene_prefix_changes_no_answer(sharp_tiny_dir: Path) -> None:
    vlm = VLM.load(str(sharp_tiny_dir))
    torch.manual_seed(1)
    blocks = split_blocks(5 * torch.randn(2 * TOKENS_PER_BLOCK, D))
    questions = ("What color is the desk?", "How many chairs are there in the room?", "Is it?")
    embeds = [question_embeddings(vlm, q, blocks) for q in questions]
    start = vlm.visual_prefix_length(blocks)
    # The prefix ends with the last visual row; every question shares it, and no more.
    assert torch.equal(embeds[0][start - 1], blocks[-1][-1])
    assert all(torch.equal(e[:start], embeds[0][:start]) for e in embeds)
    prefix = vlm.prefill(embeds[0][:start])
    reference = vlm.generate_from_embeddings(embeds, 6, use_cache=False, min_new_tokens=3)
    for _ in range(2):  # the prefix cache is reused, not consumed
        got = vlm.generate_from_embeddings(embeds, 6, min_new_tokens=3, prefix=prefix)
        assert got == reference
    assert [vlm.generate_from_embeddings([e], 6, prefix=prefix)[0] for e in embeds] == [
        vlm.generate_from_embeddings([e], 6)[0] for e in embeds
    ]
    other = question_embeddings(vlm, "Is it?", split_blocks(torch.randn(2 * TOKENS_PER_BLOCK, D)))
    with pytest.raises(ValueError, match="does not start with the cached prefix"):
        vlm.generate_from_embeddings([other], 6, prefix=prefix)


def test_selected_must_hold_n_blocks_x_729_rows(tmp_path: Path, selected_writer) -> None:
    path = selected_writer(tmp_path / "s.parquet", np.arange(700), "entropy", 1)
    with pytest.raises(InputError, match="700 rows, but n_blocks 1 needs 729"):
        read_selected(path)
    with pytest.raises(InputError, match="no selected tokens"):
        read_selected(tmp_path / "missing.parquet")


def test_frames_baseline_reads_frame_x_729_plus_token(tmp_path: Path) -> None:
    tokens = np.random.default_rng(0).normal(size=(3, TOKENS_PER_BLOCK, D)).astype(np.float16)
    store = create_tokens(tmp_path / "t.zarr", 3, TOKENS_PER_BLOCK, D, np.arange(3), {}, "none", 0)
    store[...] = tokens
    ids = np.array([2 * TOKENS_PER_BLOCK + 5, 7, TOKENS_PER_BLOCK])
    out = frame_tokens(tmp_path / "t.zarr", ids, D)
    expected = np.stack([tokens[2, 5], tokens[0, 7], tokens[1, 0]]).astype(np.float32)
    np.testing.assert_array_equal(out.numpy(), expected)
