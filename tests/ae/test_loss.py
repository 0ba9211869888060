"""`train_ae.loss`: `ours` (cosine per token, the loss as it was before the choice) and
`released` (the released train.py's MSE + 1 - mean cosine per channel down the batch)."""

from __future__ import annotations

import copy
import math

import pytest
import torch
import torch.nn.functional as F

from pipeline.autoencoder.model import LOSSES, Autoencoder, AutoencoderConfig
from pipeline.stages.train_ae import TrainAEParams, evaluate, train_epoch

# 3 tokens x 2 channels: shaped so that per token (rows) and per channel (columns) differ
TARGET = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
RECON = torch.tensor([[1.0, 1.0], [0.0, 2.0], [1.0, 1.0]])
MSE = 2 / 6  # the squared errors are 0, 1, 0, 1, 0, 0


def test_ours_on_a_hand_worked_batch():
    # per token: (1,1)·(1,0) / sqrt(2) = 1/sqrt(2); (0,2) ∥ (0,1): 1; (1,1) = (1,1): 1
    expected = MSE + ((1 - 1 / math.sqrt(2)) + 0 + 0) / 3
    assert float(LOSSES["ours"](RECON, TARGET)) == pytest.approx(expected, rel=1e-6)


def test_released_on_a_hand_worked_batch():
    # per channel, down the 3 tokens: column 0, (1,0,1) = (1,0,1): 1; column 1, (1,2,1)·(0,1,1)
    # = 3 over sqrt(6) sqrt(2): sqrt(3)/2. Both terms weighted 1, as released.
    expected = MSE + 1 - (1 + math.sqrt(3) / 2) / 2
    assert float(LOSSES["released"](RECON, TARGET)) == pytest.approx(expected, rel=1e-6)


def test_the_default_is_ours():
    assert TrainAEParams().loss == "ours"


class Batches:
    """Fixed token batches in place of a `TokenLoader` (train_epoch and evaluate iterate
    `batches(epoch)` only)."""

    def __init__(self, batches: list[torch.Tensor]):
        self.fixed = batches

    def batches(self, epoch: int = 0) -> list[torch.Tensor]:
        return self.fixed


def loss_before_the_choice(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The autoencoder loss as train-ae computed it before `train_ae.loss` existed."""
    cosine = F.cosine_similarity(recon, target, dim=-1)
    return F.mse_loss(recon, target) + (1.0 - cosine).mean()


def trained(batches: Batches, loss_name: str | None, by_hand=None) -> dict[str, torch.Tensor]:
    """Weights after one epoch of train_epoch with `loss_name` (None: its default), or of a
    plain loop on `by_hand`, from the same seeded start."""
    torch.manual_seed(0)
    model = Autoencoder(AutoencoderConfig(in_dim=6, encoder_dims=(5, 4), decoder_dims=(5,)))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2, foreach=True)
    if by_hand is None:
        named = {} if loss_name is None else {"loss_name": loss_name}
        train_epoch(model, optimizer, batches, 0, torch.device("cpu"), **named)
    else:
        for tokens in batches.batches():
            loss = by_hand(model(tokens)[1], tokens)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    return copy.deepcopy(model.state_dict())


def same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture
def batches() -> Batches:
    generator = torch.Generator().manual_seed(1)
    return Batches([torch.randn(n, 6, generator=generator) for n in (8, 8, 5)])


def test_ours_trains_as_before_bit_for_bit(batches: Batches):
    before = trained(batches, None, by_hand=loss_before_the_choice)
    assert same(trained(batches, None), before) and same(trained(batches, "ours"), before)
    assert not same(trained(batches, "released"), before)


def test_released_trains_on_the_released_formula(batches: Batches):
    def by_hand(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return ((recon - target) ** 2).mean() + (1 - F.cosine_similarity(recon, target, 0).mean())

    assert same(trained(batches, "released"), trained(batches, None, by_hand=by_hand))


def test_heldout_loss_follows_the_choice(batches: Batches):
    """ours: the mean over tokens of each token's loss; released: the mean over batches of
    each batch's loss, as the released code scores its test batches."""
    torch.manual_seed(0)
    model = Autoencoder(AutoencoderConfig(in_dim=6, encoder_dims=(5, 4), decoder_dims=(5,)))
    model.eval()
    with torch.no_grad():
        pairs = [(model.decode(model.encode(x)), x) for x in batches.batches()]
    per_token = torch.cat(
        [((r - x) ** 2).mean(-1) + 1 - F.cosine_similarity(r, x) for r, x in pairs]
    )
    per_batch = [float(LOSSES["released"](r, x)) for r, x in pairs]
    ours = evaluate(model, batches, torch.device("cpu"))
    released = evaluate(model, batches, torch.device("cpu"), "released")
    assert ours["loss"] == pytest.approx(float(per_token.mean()), rel=1e-6)
    assert released["loss"] == pytest.approx(sum(per_batch) / len(per_batch), rel=1e-6)
    assert {k: v for k, v in released.items() if k != "loss"} == {
        k: v for k, v in ours.items() if k != "loss"
    }
