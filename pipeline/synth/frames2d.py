"""Single-frame 2D data from a synthetic room, for pretraining the tiny VLM as LLaVA-OV is
pretrained on images: the frame as the VLM sees it, which objects cover each of its 27 x 27
patches (exact ray casting through sub-patch samples), and questions about what it shows.

Visibility comes from the scene graph, the pose and the ray caster: an object is visible in a
set of patches when its share of their samples adds up to at least `min_patches` patches.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
from PIL import Image

from pipeline.synth import questions as q
from pipeline.synth.raycast import cast
from pipeline.synth.render import camera_rays, render_color
from pipeline.synth.scene_graph import Scene

SAMPLES = 3  # rays per patch side: 3 x 3 samples per patch


def vlm_image(scene: Scene, c2w: np.ndarray, K: np.ndarray, width: int, height: int,
              size: int, jpeg_quality: int) -> np.ndarray:
    """uint8 [size, size, 3]: the frame as `synth` stores it (JPEG) squash-resized (bicubic),
    exactly the path `synth` -> `sample-frames` takes."""
    rgb = render_color(scene, c2w, K, width, height)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=jpeg_quality)
    buf.seek(0)
    with Image.open(buf) as img:
        return np.asarray(img.convert("RGB").resize((size, size), Image.Resampling.BICUBIC))


def patch_coverage(scene: Scene, c2w: np.ndarray, K: np.ndarray, width: int, height: int,
                   size: int, patch: int) -> np.ndarray:
    """float32 [side, side, n_objects]: each object's share of each patch's ray samples.

    Patch (i, j) of the vision tower covers pixels [j*patch, (j+1)*patch) of the `size`-square
    squashed image (a valid-padding conv: the last `size % patch` pixels are never seen); its
    samples are mapped back to the frame's continuous pixel coordinates.
    """
    side = size // patch
    offsets = (np.arange(side * SAMPLES) + 0.5) * patch / SAMPLES  # squashed-image pixels
    u = offsets * width / size
    v = offsets * height / size
    uu, vv = np.meshgrid(u, v)
    cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    origin, _ = camera_rays(c2w, K, 1, 1)
    dirs = (cam.reshape(-1, 3) @ c2w[:3, :3].T).astype(origin.dtype)
    _, _, index = cast(scene, origin, dirs)
    index = index.reshape(side, SAMPLES, side, SAMPLES)
    n = len(scene.objects)
    hits = np.stack([(index == k).mean(axis=(1, 3)) for k in range(n)], axis=-1) if n else (
        np.zeros((side, side, 0)))
    return hits.astype(np.float32)


def visible(coverage: np.ndarray, keep: np.ndarray, min_patches: float) -> np.ndarray:
    """Indices of the objects covering at least `min_patches` of the kept patches `keep`
    (flat indices into the grid)."""
    share = coverage.reshape(-1, coverage.shape[-1])[keep].sum(axis=0)
    return np.flatnonzero(share >= min_patches)


def sub_scene(scene: Scene, ids: np.ndarray) -> Scene:
    """The room holding only objects `ids`, renumbered 0..k-1 (supports kept when present)."""
    keep = [int(i) for i in ids]
    new_id = {old: new for new, old in enumerate(keep)}
    objects = tuple(
        dataclasses.replace(scene.objects[old], id=new_id[old],
                            on_top_of=new_id.get(scene.objects[old].on_top_of))  # type: ignore[arg-type]
        for old in keep)
    return Scene(scene_id=scene.scene_id, room=scene.room, objects=objects)


def caption(scene: Scene, coverage_share: np.ndarray) -> str:
    """"<colour> <label>" of every object of `scene`, largest share first."""
    order = np.argsort(-coverage_share, kind="stable")
    return ", ".join(f"{scene.objects[i].color} {scene.objects[i].label}" for i in order)


def frame_qas(scene: Scene, rng: np.random.Generator) -> list[q.QA]:
    """The ScanQA templates (colour, counting, existence, on top of / next to) asked of the
    objects in `scene` (a frame's visible sub-scene), answers recomputed for it."""
    style = q.SCANQA
    return [*q.color_qas(scene, style), *q.count_qas(scene, style, rng), *q.exist_qas(scene, rng),
            *q.stack_qas(scene, style), *q.next_to_qas(scene, style)]
