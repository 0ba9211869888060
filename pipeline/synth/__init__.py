"""Procedural rooms in the ScanNet export layout and their ScanQA/SQA3D/MSQA questions (the
library behind the demo's `synth` stage, `pipeline.stages.synth`)."""
