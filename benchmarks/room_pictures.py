"""A top-down picture of a synthetic room's exported Gaussians beside its scene graph.

Left: every Gaussian centre below `CEILING_CUT` of the room's height, seen from above, in its
own colour, higher ones drawn over lower ones (a z-buffer of points). Right: the truth, each
object's footprint filled with its albedo on the floor's grey. Both panels share the room's
scale and a 1 m grid, so a reader sees where the model put the floor, walls and furniture.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from pipeline.synth.scene_graph import Scene

PIXELS_PER_M = 48
CEILING_CUT = 0.85  # share of the room's height above which Gaussians are left out (ceiling)
FLOOR_GREY = (150, 150, 150)
GAP = 8  # pixels between the two panels


def _footprint(obj, scale: float, height: int) -> list[tuple[float, float]]:
    """The object's floor outline in image pixels (+y up in the room, down in the image)."""
    cx, cy = obj.center[0], obj.center[1]
    if obj.shape == "box":
        hx, hy = obj.size[0] / 2, obj.size[1] / 2
        c, s = np.cos(obj.yaw), np.sin(obj.yaw)
        corners = [(cx + c * x - s * y, cy + s * x + c * y)
                   for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
    else:  # cylinder or sphere: a circle of its radius
        r = obj.size[0] / 2
        corners = [(cx + r * np.cos(a), cy + r * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 24)]
    return [(x * scale, height - y * scale) for x, y in corners]


def _grid(draw: ImageDraw.ImageDraw, room: tuple[float, float, float], x0: int,
          scale: float, height: int) -> None:
    for metre in range(int(room[0]) + 1):
        draw.line([(x0 + metre * scale, 0), (x0 + metre * scale, height)], fill=(90, 90, 90))
    for metre in range(int(room[1]) + 1):
        draw.line([(x0, height - metre * scale), (x0 + room[0] * scale, height - metre * scale)],
                  fill=(90, 90, 90))


def top_down(means: np.ndarray, colors: np.ndarray, scene: Scene) -> Image.Image:
    """RGB image: the Gaussians [N, 3] (colours [N, 3] in 0-1) from above | the scene graph."""
    scale = PIXELS_PER_M
    width, height = int(np.ceil(scene.room[0] * scale)), int(np.ceil(scene.room[1] * scale))
    points = np.zeros((height, width, 3), np.uint8)
    keep = means[:, 2] < CEILING_CUT * scene.room[2]
    order = np.argsort(means[keep, 2])  # low first, so higher points overwrite them
    xy, rgb = means[keep][order], colors[keep][order]
    u = np.clip((xy[:, 0] * scale).astype(int), 0, width - 1)
    v = np.clip(height - 1 - (xy[:, 1] * scale).astype(int), 0, height - 1)
    for du in (0, 1):  # each point 2 x 2 pixels: a Gaussian is ~ 10 cm at 32 x 32
        for dv in (0, 1):
            points[np.clip(v + dv, 0, height - 1), np.clip(u + du, 0, width - 1)] = (
                np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    image = Image.new("RGB", (2 * width + GAP, height), (255, 255, 255))
    image.paste(Image.fromarray(points), (0, 0))
    draw = ImageDraw.Draw(image)
    truth_x0 = width + GAP
    draw.rectangle([truth_x0, 0, truth_x0 + width - 1, height - 1], fill=FLOOR_GREY)
    for obj in sorted(scene.objects, key=lambda o: o.top):  # stacked objects on top
        outline = [(x + truth_x0, y) for x, y in _footprint(obj, scale, height)]
        draw.polygon(outline, fill=tuple(obj.rgb), outline=(0, 0, 0))
    _grid(draw, scene.room, 0, scale, height)
    _grid(draw, scene.room, truth_x0, scale, height)
    return image
