"""The `extract_tokens` params section: which VLM makes the tokens and how they are stored.

Read by extract-tokens (the token sample) and by encode-targets, which runs the same VLM
over every pool frame and must match the tokens the autoencoder was trained on.
"""

from __future__ import annotations

import dataclasses

from pipeline.artifacts.tokens import CODECS
from pipeline.core.params import param
from pipeline.vlm.checkpoints import DTYPES


@dataclasses.dataclass
class ExtractTokensParams:
    """The `extract_tokens` section of params.yaml."""

    model: str = "data/models/tiny-llava-ov"  # a local directory or a hub id
    revision: str | None = None  # hub revision (pin a commit sha for exact resume)
    # auto: bf16 on CUDA, float32 on CPU (the released extraction: float16)
    dtype: str = param("auto", choices=DTYPES, released="float16")
    batch_size: int = param(16, ge=1)  # frames per forward pass
    # frames of the pool whose tokens are stored, spaced uniformly; 0 = every pool frame
    # (as released). At least train_ae.frames_per_scene and select_tokens.n_blocks.
    frames: int = param(44, ge=0, released=0, quiet_default=True)
    decode_workers: int = param(4, ge=1)  # threads decoding the scan's frames (not in the output)
    codec: str = param("zstd", choices=CODECS)  # none | zstd | blosc-zstd | blosc-lz4
    level: int = param(1, ge=0, le=22)  # Zstd(1) keeps ~1.08x at near-uncompressed speed

    def relations(self) -> list[tuple[bool, str]]:
        ok = not self.codec.startswith("blosc") or self.level <= 9
        return [(ok, f"level must be <= 9 with {self.codec}, not {self.level}")]
