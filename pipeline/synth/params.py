"""Parameters of the `synth` stage (the `synth` section of params.yaml), checked on load."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.core.params import param, seed_param


@dataclass
class SynthParams:
    """Procedural rooms, their camera sweeps and the question budget; defaults fit the demo."""

    enabled: bool = True  # false in a real profile: write only disabled.json, check the roots
    seed: int = seed_param()
    n_train_scenes: int = param(3, ge=0)
    n_val_scenes: int = param(2, ge=0)
    frames_per_scene: int = param(40, ge=1)
    # ScanNet records colour and depth at different sizes (1296x968 vs 640x480); so do we.
    color_width: int = param(320, ge=8)
    color_height: int = param(240, ge=8)
    depth_width: int = param(160, ge=8)
    depth_height: int = param(120, ge=8)
    fov_deg: float = param(65.0, gt=0, lt=170)  # horizontal field of view of both cameras
    room_size_min: float = param(4.0, ge=3)  # floor side lengths (x and y) in metres
    room_size_max: float = 7.0
    room_height_min: float = param(2.6, ge=2.2)
    room_height_max: float = 3.0
    objects_min: int = param(4, ge=1)
    objects_max: int = param(10, le=16)
    stack_probability: float = param(0.6, ge=0, le=1)  # chance a small object goes on a table
    camera_height_min: float = param(1.5, ge=1.5)  # above the tallest stack (1.45 m)
    camera_height_max: float = 1.9
    questions_per_scene: int = param(12, ge=0)  # per format
    situations_per_scene: int = param(2, ge=0)  # agent placements for SQA3D and MSQA
    jpeg_quality: int = param(95, ge=1, le=100)

    def relations(self) -> list[tuple[bool, str]]:
        """The checks that relate fields: ids, ranges in order, cameras below the ceiling."""
        return [
            (self.n_train_scenes + self.n_val_scenes <= 10_000,
             "n_train_scenes + n_val_scenes must be at most 10000 (4-digit ids), not "
             f"{self.n_train_scenes + self.n_val_scenes}"),
            (self.room_size_min <= self.room_size_max,
             f"room_size_min must be <= room_size_max ({self.room_size_max:g}), "
             f"not {self.room_size_min:g}"),
            (self.room_height_min <= self.room_height_max,
             f"room_height_min must be <= room_height_max ({self.room_height_max:g}), "
             f"not {self.room_height_min:g}"),
            (self.objects_min <= self.objects_max,
             f"objects_min must be <= objects_max ({self.objects_max}), not {self.objects_min}"),
            (self.camera_height_min <= self.camera_height_max < self.room_height_min,
             "need camera_height_min <= camera_height_max < room_height_min, not "
             f"{self.camera_height_min:g}, {self.camera_height_max:g}, {self.room_height_min:g}"),
        ]  # fmt: skip
