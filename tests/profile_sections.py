"""Every section of a complete params file, read with the dataclass of the stage that reads it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pipeline.artifacts.released import ImportCheckpointParams, ReleasedParams
from pipeline.artifacts.selected import SamplerParam
from pipeline.artifacts.user_data import DataRoots, SceneSelection
from pipeline.core.distributed import DistributedParams
from pipeline.core.params import field_specs, from_mapping
from pipeline.metrics.score import ScoreParams
from pipeline.selection.params import SelectTokensParams
from pipeline.stages.ablate import AblateParams
from pipeline.stages.encode_targets import EncodeTargetsParams
from pipeline.stages.export_gaussians import ExportGaussiansParams
from pipeline.stages.pretrain_tiny_vlm import PretrainTinyVLMParams
from pipeline.stages.sample_frames import SampleFramesParams
from pipeline.stages.train_ae import TrainAEParams
from pipeline.stages.train_splat import TrainSplatParams
from pipeline.synth.params import SynthParams
from pipeline.vlm.answerer import AnswerParams
from pipeline.vlm.extraction import ExtractTokensParams
from pipeline.vlm.lora import LoraParams
from pipeline.vlm.tiny import TinyVLMParams

SECTIONS: dict[str, type] = {
    "scenes": SceneSelection,
    "synth": SynthParams,
    "sample_frames": SampleFramesParams,
    "make_tiny_vlm": TinyVLMParams,
    "extract_tokens": ExtractTokensParams,
    "train_ae": TrainAEParams,
    "encode_targets": EncodeTargetsParams,
    "score": ScoreParams,
    "export_gaussians": ExportGaussiansParams,
    "select_tokens": SelectTokensParams,
    "answer": AnswerParams,
    "lora": LoraParams,
    "train_splat": TrainSplatParams,
    "released": ReleasedParams,
    "import_checkpoint": ImportCheckpointParams,
    "pretrain_tiny_vlm": PretrainTinyVLMParams,
    "ablate": AblateParams,
    "distributed": DistributedParams,
}
TOP_LEVEL: tuple[type, ...] = (DataRoots, SamplerParam)

def load_sections(path: Path) -> dict[str, Any]:
    """Every section and top-level value of params file `path`, checked by its dataclass.
    A key no reader knows is an error."""
    data = yaml.safe_load(path.read_text())
    top = {name for cls in TOP_LEVEL for name in field_specs(cls)}
    unknown = set(data) - set(SECTIONS) - top
    assert not unknown, f"{path}: keys no stage reads: {sorted(unknown)}"
    loaded: dict[str, Any] = {
        section: from_mapping(cls, data.get(section) or {}, f"{path} [{section}]")
        for section, cls in SECTIONS.items()
    }
    for cls in TOP_LEVEL:
        values = {name: data[name] for name in field_specs(cls) if name in data}
        loaded[cls.__name__] = from_mapping(cls, values, str(path))
    return loaded
