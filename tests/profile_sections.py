"""Every section of a complete params file, read with the dataclass of the stage that reads it.

The paper profile already names the parameters the released-parity branches add (issue 15:
`train_splat.model.mode`, ...). Where this checkout's dataclass lacks such a field, the key is
set aside (and reported) instead of failing as unknown; once the field exists it is checked
like any other.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import yaml

from pipeline.artifacts.selected import SamplerParam
from pipeline.artifacts.user_data import DataRoots, SceneSelection
from pipeline.core.params import field_specs, from_mapping
from pipeline.metrics.score import ScoreParams
from pipeline.stages.ablate import AblateParams
from pipeline.stages.encode_targets import EncodeTargetsParams
from pipeline.stages.export_gaussians import ExportGaussiansParams
from pipeline.stages.extract_tokens import ExtractTokensParams
from pipeline.stages.sample_frames import SampleFramesParams
from pipeline.stages.select_tokens import SelectTokensParams
from pipeline.stages.train_ae import TrainAEParams
from pipeline.stages.train_splat import TrainSplatParams
from pipeline.synth.params import SynthParams
from pipeline.vlm.answerer import AnswerParams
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
    "ablate": AblateParams,
}
TOP_LEVEL: tuple[type, ...] = (DataRoots, SamplerParam)

# The keys agreed with the issue-15 branches (section, ..., field).
PENDING = {
    ("train_splat", "model", "mode"),
    ("train_splat", "view_sampler"),
    ("train_splat", "cycle_momentum"),
    ("select_tokens", "entropy_precision"),
    ("answer", "postprocess"),
}


def _lacks(cls: type, path: tuple[str, ...]) -> bool:
    """Whether params dataclass `cls` has no field at `path` (nested sections followed)."""
    kind: Any = cls
    for name in path:
        specs = field_specs(kind) if dataclasses.is_dataclass(kind) else {}
        if name not in specs:
            return True
        kind = specs[name][0]
    return False


def without_pending(data: dict[str, Any]) -> tuple[dict[str, Any], set[str]]:
    """`data` without the pending keys this checkout's dataclasses lack; and those keys."""
    data = copy.deepcopy(data)
    dropped = set()
    for section, *path in sorted(PENDING):
        parent = data.get(section)
        for name in path[:-1]:
            parent = parent.get(name) if isinstance(parent, dict) else None
        if isinstance(parent, dict) and path[-1] in parent and _lacks(SECTIONS[section], path):
            del parent[path[-1]]
            dropped.add(".".join([section, *path]))
    return data, dropped


def load_sections(path: Path) -> tuple[dict[str, Any], set[str]]:
    """Every section and top-level value of params file `path`, checked by its dataclass;
    and the pending keys set aside. A key no reader knows is an error."""
    data, dropped = without_pending(yaml.safe_load(path.read_text()))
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
    return loaded, dropped
