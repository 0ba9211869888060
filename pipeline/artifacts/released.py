"""The `released` and `import_checkpoint` params: the authors' checkpoints as the DAG's input
(docs/released.md).

DVC has no optional dependencies and cannot interpolate a null into a dep path, so "no
checkpoint" is the tracked placeholder file `released/none`: train-ae and train-splat take
their file as a dep either way and train from scratch when it is the placeholder.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.core.params import param

NO_CHECKPOINT = "released/none"  # the placeholder: train from scratch


@dataclasses.dataclass
class ReleasedParams:
    """The `released` section: paths of the authors' checkpoints, or the placeholder."""

    splattalk_ckpt: str = NO_CHECKPOINT  # the 3D model's Lightning .ckpt -> train-splat
    autoencoder_pth: str = NO_CHECKPOINT  # best_ckpt.pth (nn.DataParallel) -> train-ae

    def relations(self) -> list[tuple[bool, str]]:
        alone = self.splattalk_ckpt != NO_CHECKPOINT and self.autoencoder_pth == NO_CHECKPOINT
        problem = "splattalk_ckpt needs autoencoder_pth: its codes are the released autoencoder's"
        return [(not alone, problem)]

    @property
    def splattalk(self) -> Path | None:
        return None if self.splattalk_ckpt == NO_CHECKPOINT else Path(self.splattalk_ckpt)

    @property
    def autoencoder(self) -> Path | None:
        return None if self.autoencoder_pth == NO_CHECKPOINT else Path(self.autoencoder_pth)


@dataclasses.dataclass
class ImportCheckpointParams:
    """The `import_checkpoint` section: what the released 3D checkpoint does not hold."""

    num_views: int = param(16, ge=2)  # the released cost-volume window (scannet/fvt)
    depth_multiplier: float = param(1.0, gt=0)  # backbone block scale; the tests' small: 0.06
