"""The no-cache greedy decoder (the released code's decoding) on a hand-worked case."""

from __future__ import annotations

from types import SimpleNamespace

import torch
from torch import nn

from pipeline.vlm.model import greedy_without_cache

EOS, PAD, VOCAB = 2, 0, 10


class Preferences(nn.Module):
    """Row 0 prefers EOS, then token 5; row 1 always token 7. Records each input length."""

    def __init__(self) -> None:
        super().__init__()
        self.embed = nn.Embedding(VOCAB, 4)
        self.lengths: list[int] = []

    def get_input_embeddings(self) -> nn.Embedding:
        return self.embed

    def forward(self, inputs_embeds, attention_mask, position_ids, use_cache):
        assert not use_cache and attention_mask.shape == inputs_embeds.shape[:2]
        self.lengths.append(inputs_embeds.shape[1])
        logits = torch.zeros(*inputs_embeds.shape[:2], VOCAB)
        logits[0, :, EOS], logits[0, :, 5], logits[1:, :, 7] = 2.0, 1.0, 2.0
        return SimpleNamespace(logits=logits)


def test_min_tokens_then_eos_then_padding_and_one_forward_per_token() -> None:
    model = Preferences()
    mask = torch.tensor([[0, 1, 1], [1, 1, 1]])  # row 0 left-padded
    new = greedy_without_cache(model, torch.zeros(2, 3, 4), mask, 4, 2, EOS, PAD)
    # Row 0: EOS is barred for two steps (5, 5), then chosen, then padded; row 1 never ends.
    assert new.tolist() == [[5, 5, EOS, PAD], [7, 7, 7, 7]]
    assert model.lengths == [3, 4, 5, 6]  # the whole, growing sequence every step


def test_stops_when_every_row_has_ended() -> None:
    model = Preferences()
    embeds, mask = torch.zeros(1, 3, 4), torch.ones(1, 3, dtype=torch.long)
    assert greedy_without_cache(model, embeds, mask, 8, 0, EOS, PAD).tolist() == [[EOS]]
    assert model.lengths == [3]
