"""`ask`: one question about a scene; a region restricts the candidate Gaussians."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.core.errors import InputError
from pipeline.stages import ask
from pipeline.vlm.answerer import AnswerParams, load_answerer
from pipeline.vlm.prompting import VisualSources, read_selected

N = 1500  # Gaussians per synthetic scene (conftest); code[:, 0] = row / N


def _sources(art) -> VisualSources:
    """Codes padded to D as the 'decoder', so a token's first value names its Gaussian row."""
    return VisualSources(art.selected, art.gaussians, art.tokens, lambda c: F.pad(c, (0, 48)), 64)


def test_a_ball_restricts_the_tokens_to_it(artifacts, scenes: list[str]) -> None:
    scene = scenes[0]
    region = ask.parse_region(near="2.5,2.5,1.5", radius=1.2)
    visual = ask.scene_blocks(_sources(artifacts), scene, region, torch.device("cpu"))
    rows = np.rint(torch.cat(visual.blocks)[:, 0].numpy() * N).astype(int)
    means = read_parquet(artifacts.gaussians / f"{scene}.parquet", ["means"])["means"]
    inside = np.flatnonzero(np.linalg.norm(means - [2.5, 2.5, 1.5], axis=1) <= 1.2)
    assert set(rows) <= set(inside)
    assert len(rows) == min(len(inside), TOKENS_PER_BLOCK)
    assert visual.region_gaussians == len(inside)
    assert len(visual.blocks) == 1 and visual.summary() == (
        f"{len(rows)} visual tokens in 1 block, from a region holding {len(inside)} Gaussians"
    )
    chosen = read_selected(artifacts.selected / f"{scene}.parquet").ids  # these come first
    first = [i for i in chosen if i in set(inside)]
    assert rows[: len(first)].tolist() == first


def test_a_box_and_no_region(artifacts, scenes: list[str]) -> None:
    sources = _sources(artifacts)
    box = ask.parse_region(box="0,0,0,1,5,3")
    rows, held = ask.region_rows(sources, scenes[0], box)
    means = read_parquet(artifacts.gaussians / f"{scenes[0]}.parquet", ["means"])["means"]
    assert (means[rows, 0] <= 1).all()
    assert held == int(np.all((means >= 0) & (means <= [1, 5, 3]), axis=1).sum())
    whole = ask.scene_blocks(sources, scenes[0], None, torch.device("cpu"))
    assert [len(b) for b in whole.blocks] == [TOKENS_PER_BLOCK] and whole.region_gaussians is None
    assert whole.summary() == f"{TOKENS_PER_BLOCK} visual tokens in 1 block (the scene's selection)"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"near": "1,2"}, "--radius"),
        ({"near": "1,2", "radius": 1.0}, "expected 3 comma-separated numbers"),
        ({"box": "0,0,0,1,1"}, "expected 6"),
        ({"radius": 1.0}, "--radius needs --near"),
    ],
)
def test_bad_regions(kwargs: dict, message: str) -> None:
    with pytest.raises(InputError, match=message):
        ask.parse_region(**kwargs)


def test_ask_answers_and_an_unprocessed_scene_is_a_clear_error(
    tiny_dir: Path, artifacts, scenes: list[str]
) -> None:
    params = AnswerParams(model=str(tiny_dir), max_new_tokens=4)
    answerer = load_answerer(params, artifacts.inputs, torch.device("cpu"))
    region = ask.parse_region(near="2.5,2.5,1.5", radius=1.0)
    reply = ask.ask(answerer, scenes[0], "What is here?", region)
    assert isinstance(reply.answer, str) and reply.visual.region_gaussians > 0
    with pytest.raises(InputError, match="scene scene0999_00 has no processed Gaussians"):
        ask.ask(answerer, "scene0999_00", "What is here?")
