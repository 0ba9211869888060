"""Parameters of the `synth` stage (the `synth` section of params.yaml), checked once up front."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.core.errors import InputError


@dataclass
class SynthParams:
    """Procedural rooms, their camera sweeps and the question budget; defaults fit the demo."""

    seed: int = 0
    n_train_scenes: int = 3
    n_val_scenes: int = 2
    frames_per_scene: int = 40
    # ScanNet records colour and depth at different sizes (1296x968 vs 640x480); so do we.
    color_width: int = 320
    color_height: int = 240
    depth_width: int = 160
    depth_height: int = 120
    fov_deg: float = 65.0  # horizontal field of view of both cameras
    room_size_min: float = 4.0  # floor side lengths (x and y) in metres
    room_size_max: float = 7.0
    room_height_min: float = 2.6
    room_height_max: float = 3.0
    objects_min: int = 4
    objects_max: int = 10
    stack_probability: float = 0.6  # chance that a small object goes on a free table/desk/cabinet
    camera_height_min: float = 1.5  # above the tallest stack (1.45 m): no camera inside one
    camera_height_max: float = 1.9
    questions_per_scene: int = 12  # per format
    situations_per_scene: int = 2  # agent placements for the SQA3D and MSQA questions
    jpeg_quality: int = 95

    def validate(self) -> None:
        """Raise `InputError` naming the first parameter that cannot give a valid dataset."""
        checks = [
            (self.seed >= 0, f"seed must be >= 0, got {self.seed}"),
            (self.n_train_scenes >= 0 and self.n_val_scenes >= 0,
             "n_train_scenes and n_val_scenes must be >= 0"),
            (self.n_train_scenes + self.n_val_scenes <= 10_000,
             "at most 10000 scenes (4-digit ids)"),
            (self.frames_per_scene >= 1, "frames_per_scene must be >= 1"),
            (min(self.color_width, self.color_height, self.depth_width, self.depth_height) >= 8,
             "image sizes must be at least 8 pixels"),
            (0.0 < self.fov_deg < 170.0, f"fov_deg must be in (0, 170), got {self.fov_deg}"),
            (3.0 <= self.room_size_min <= self.room_size_max,
             "need 3 <= room_size_min <= room_size_max"),
            (2.2 <= self.room_height_min <= self.room_height_max,
             "need 2.2 <= room_height_min <= room_height_max"),
            (1 <= self.objects_min <= self.objects_max <= 16,
             "need 1 <= objects_min <= objects_max <= 16"),
            (0.0 <= self.stack_probability <= 1.0, "stack_probability must be in [0, 1]"),
            (1.5 <= self.camera_height_min <= self.camera_height_max < self.room_height_min,
             "need 1.5 <= camera_height_min <= camera_height_max < room_height_min"),
            (self.questions_per_scene >= 0 and self.situations_per_scene >= 0,
             "questions_per_scene and situations_per_scene must be >= 0"),
            (1 <= self.jpeg_quality <= 100, "jpeg_quality must be in [1, 100]"),
        ]
        for ok, problem in checks:
            if not ok:
                raise InputError("params.yaml [synth]", problem)
