"""`splattalk ask`: one question about a processed scene, answered from its cached artifacts.

Without a region the scene's selected tokens are used, as in the answer stage. With a
region (`--near x,y,z --radius r`, or `--box x0,y0,z0,x1,y1,z1`) only Gaussians inside it
are candidates: the selected ones that fall inside keep their order, then the region's
other Gaussians by decreasing opacity fill the same token budget (n_blocks x 729), so a
question like "what is here?" is about that place. The reply says, beside the answer, how
many Gaussians the region held and how many visual tokens and blocks the LLM was given.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.qa import Question
from pipeline.artifacts.selected import FRAMES
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.core.errors import InputError
from pipeline.vlm.answerer import Answerer
from pipeline.vlm.prompting import (
    VisualSources,
    check_rows,
    decoded_codes,
    gaussians_path,
    question_embeddings,
    split_blocks,
    user_text,
)


@dataclasses.dataclass(frozen=True)
class Region:
    """A ball (centre, radius) or an axis-aligned box (low, high corners), world metres."""

    low: np.ndarray  # [3]
    high: np.ndarray  # [3]
    centre: np.ndarray | None = None
    radius: float | None = None

    def contains(self, points: np.ndarray) -> np.ndarray:
        """bool [N] for points [N, 3]."""
        if self.centre is not None:
            return np.linalg.norm(points - self.centre, axis=1) <= self.radius
        return np.all((points >= self.low) & (points <= self.high), axis=1)


def _floats(text: str, n: int, option: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")], dtype=np.float32)
    except ValueError:
        values = np.zeros(0)
    if len(values) != n or not np.isfinite(values).all():
        raise InputError(option, f"expected {n} comma-separated numbers, got {text!r}")
    return values


def parse_region(
    near: str | None = None, radius: float | None = None, box: str | None = None
) -> Region | None:
    """The region of `--near x,y,z --radius r` or `--box x0,y0,z0,x1,y1,z1`; None for neither."""
    if box is not None and near is not None:
        raise InputError("--box", "give either --box or --near/--radius, not both")
    if near is not None:
        if radius is None or not 0 < radius < math.inf:  # NaN fails both comparisons
            raise InputError("--radius", "--near needs a positive, finite --radius (metres)")
        centre = _floats(near, 3, "--near")
        return Region(centre - radius, centre + radius, centre, float(radius))
    if radius is not None:
        raise InputError("--radius", "--radius needs --near x,y,z")
    if box is not None:
        corners = _floats(box, 6, "--box").reshape(2, 3)
        return Region(corners.min(axis=0), corners.max(axis=0))
    return None


@dataclasses.dataclass(frozen=True)
class Visual:
    """The visual blocks of a question and, with a region, how many Gaussians it held."""

    blocks: list[torch.Tensor]
    region_gaussians: int | None = None

    def summary(self) -> str:
        """One line: the tokens and blocks used (and the region's Gaussians)."""
        tokens = sum(len(b) for b in self.blocks)
        plural = "" if len(self.blocks) == 1 else "s"
        used = f"{tokens} visual tokens in {len(self.blocks)} block{plural}"
        if self.region_gaussians is None:
            return f"{used} (the scene's selection)"
        return f"{used}, from a region holding {self.region_gaussians} Gaussians"


@dataclasses.dataclass(frozen=True)
class Reply:
    """The model's answer and the visual input it was given."""

    answer: str
    visual: Visual


def region_rows(sources: VisualSources, scene: str, region: Region) -> tuple[np.ndarray, int]:
    """Gaussian rows inside `region`, in the order above, at most the scene's token budget,
    and how many Gaussians the region holds."""
    chosen = sources.selected(scene)
    if chosen.sampler == FRAMES:
        raise InputError(chosen.path, "the frames baseline has no 3D positions to restrict")
    path = gaussians_path(sources.gaussians_dir, scene)
    fields = read_parquet(path, ["means", "opacities"])
    check_rows(chosen.path, chosen.ids, len(fields["means"]))
    inside = region.contains(fields["means"])
    if not inside.any():
        raise InputError(path, "no Gaussians inside the region")
    first = chosen.ids[inside[chosen.ids]]
    rest = np.setdiff1d(np.flatnonzero(inside), first)
    rest = rest[np.argsort(-fields["opacities"][rest], kind="stable")]
    rows = np.concatenate([first, rest])[: chosen.n_blocks * TOKENS_PER_BLOCK]
    return rows, int(inside.sum())


def scene_blocks(
    sources: VisualSources, scene: str, region: Region | None, device: torch.device
) -> Visual:
    """The visual blocks for a question about `scene` (restricted to `region` when given)."""
    if region is None:
        sources.check(scene)
        return Visual(sources.blocks(scene, device))
    rows, held = region_rows(sources, scene, region)
    path = gaussians_path(sources.gaussians_dir, scene)
    return Visual(split_blocks(decoded_codes(path, rows, sources.decode, device)), held)


def ask(
    answerer: Answerer,
    scene: str,
    question: str,
    region: Region | None = None,
    instruction: str = "",
) -> Reply:
    """The model's answer to `question` about `scene`, with the visual input it was given."""
    gaussians_path(answerer.sources.gaussians_dir, scene)
    visual = scene_blocks(answerer.sources, scene, region, answerer.vlm.device)
    text = user_text(Question("ask", scene, question), instruction)
    embeds = question_embeddings(answerer.vlm, text, visual.blocks)
    answer = answerer.vlm.generate_from_embeddings(
        [embeds], answerer.params.max_new_tokens, use_cache=answerer.params.use_cache
    )[0]
    return Reply(answer, visual)
