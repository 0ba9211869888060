"""The `select_tokens` section of params.yaml, in a library module: the select-tokens stage
reads it, and so does `evaluate` (the number of blocks asked for), which must not import
another stage's module.
"""

from __future__ import annotations

import dataclasses

from pipeline.core.params import param, seed_param
from pipeline.selection import samplers

ORDERS = ("score", "spatial")


@dataclasses.dataclass
class SelectTokensParams:
    """`select_tokens` section of params.yaml (the sampler is the top-level key `sampler`)."""

    n_blocks: int = param(44, ge=1)  # blocks of 729 tokens, one per <image> (paper: 44)
    # score (descending, as the paper) | spatial
    order: str = param("score", choices=ORDERS, released="score")
    seed: int = seed_param()  # fps start, random, density (mixed with the scene id), frames draws
    chunk: int = param(8192, ge=1)  # Gaussians decoded per forward pass (entropy): ~ chunk x D
    # entropy arithmetic: fp32 (exact) | released (fp16 as released: NaN rows ranked first)
    entropy_precision: str = param("fp32", choices=samplers.PRECISIONS, released="released")
    fps_height: int = param(7, ge=1)  # KD-tree height of fpsample's bucket FPS
    neighbours: int = param(10, ge=1)  # density: mean distance to this many nearest centres
    # density rows: score (by descending density) | draw (in draw order, as released)
    density_order: str = param("score", choices=samplers.DENSITY_ORDERS, released="draw")
    # the 2D baseline's frames: spaced (evenly) | random (torch.randperm from `seed`, as released)
    frames_pick: str = param("spaced", choices=samplers.FRAME_PICKS, released="random")
