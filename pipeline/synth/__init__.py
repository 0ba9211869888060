"""The `synth` stage: procedural rooms in ScanNet export layout, with ScanQA/SQA3D/MSQA QA."""

from pipeline.synth.params import SynthParams
from pipeline.synth.stage import run

__all__ = ["SynthParams", "run"]
