"""The views store `data/views/<scene>.zarr`: the frame pool of one scene (docs/design.md).

frame_ids int64 [F]   c2w float64 [F,4,4]   K float64 [F,3,3] (intrinsics of `rgb`)
rgb uint8 [F,h,w,3]   depth float32 [F,h,w] (optional, metres)
context int64 [V]: ascending rows of the scene's V context views (export's model input)
attrs: scene_id, source_size [W,H], crop [x0,y0,x1,y1] (normalised box of `rgb` in the frame),
       scan_digest (the scan manifest's digest of the scan the frames were decoded from)

The VLM's input frames are not stored: extract-tokens and encode-targets decode the frames
they need from the scan itself (`pipeline.artifacts.vlm_frames`), which at ScanNet's size
saves about 0.4 MB a frame (384 x 384 x 3) over every frame of the pool.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import zarr

from pipeline.artifacts.zarr_groups import create_array, create_frames, open_store, read
from pipeline.core.errors import InputError


@dataclasses.dataclass
class Views:
    """One scene's sampled frames, as held in memory."""

    scene_id: str
    frame_ids: np.ndarray
    c2w: np.ndarray
    K: np.ndarray
    rgb: np.ndarray
    source_size: tuple[int, int]
    crop: tuple[float, float, float, float]
    depth: np.ndarray | None = None
    context: np.ndarray | None = None  # rows of the context views; None: every row

    def __post_init__(self) -> None:
        if self.context is None:
            self.context = np.arange(len(self.frame_ids), dtype=np.int64)

    def context_views(self, first: int = 0) -> Views:
        """The context rows only (what export-gaussians feeds the model), as a store of them,
        in ascending order from the `first`-th, wrapping round (the order they are fused)."""
        rows = np.roll(self.context, -first)
        return dataclasses.replace(
            self,
            frame_ids=self.frame_ids[rows],
            c2w=self.c2w[rows],
            K=self.K[rows],
            rgb=self.rgb[rows],
            depth=None if self.depth is None else self.depth[rows],
            context=np.arange(len(rows), dtype=np.int64),
        )


def _expected(f: int, splat: tuple[int, int]) -> dict[str, tuple]:
    """Array name -> (dtype, shape) for F frames and splat size (h, w)."""
    return {
        "frame_ids": ("int64", (f,)),
        "c2w": ("float64", (f, 4, 4)),
        "K": ("float64", (f, 3, 3)),
        "rgb": ("uint8", (f, *splat, 3)),
        "depth": ("float32", (f, *splat)),
    }


SMALL = ("frame_ids", "c2w", "K", "context")  # one chunk each, read whole when opened


def write_views(path: Path, views: Views, attrs: dict) -> None:
    """Write `views` as a zarr v3 group at `path`, every image array a chunk a frame in one
    shard file (written whole by this one write), each chunk with a checksum
    (`zarr_groups.create_array`); the caller stamps it when done."""
    group = zarr.open_group(path, mode="w", zarr_format=3)
    arrays = {
        "frame_ids": views.frame_ids,
        "c2w": views.c2w,
        "K": views.K,
        "rgb": views.rgb,
        "context": views.context,
    }
    if views.depth is not None:
        arrays["depth"] = views.depth
    for name, data in arrays.items():
        if name in SMALL:
            create_array(group, name, data.shape, data.dtype)[...] = data
        else:
            create_frames(group, name, data.shape, data.dtype, batch=len(data))[...] = data
    group.attrs.update(
        {
            "scene_id": views.scene_id,
            "source_size": list(views.source_size),
            "crop": list(views.crop),
            **attrs,
        }
    )


def open_views(path: Path | str) -> zarr.Group:
    """Open a views store read-only, checking every array's dtype and shape against the contract."""
    path = Path(path)
    required = ("frame_ids", "c2w", "K", "rgb", "context")
    group, members = open_store(path, "views store", required)
    for key in ("scene_id", "source_size", "crop"):
        if key not in group.attrs:
            raise InputError(path, f"views store lacks the attribute '{key}'")
    f = members["frame_ids"].shape[0]
    splat = tuple(members["rgb"].shape[1:3])
    for name, (dtype, shape) in _expected(f, splat).items():
        if name not in members:
            continue
        array = members[name]
        if str(array.dtype) != dtype or tuple(array.shape) != shape:
            raise InputError(
                path / name,
                f"expected {dtype} {list(shape)}, found {array.dtype} {list(array.shape)}",
            )
    context = read(members["context"], store=path)
    if context.ndim != 1 or str(context.dtype) != "int64" or len(context) == 0:
        raise InputError(path / "context", f"expected int64 [V], found {context.dtype} "
                                           f"{list(context.shape)}")  # fmt: skip
    if np.any(np.diff(context) <= 0) or context[0] < 0 or context[-1] >= f:
        raise InputError(path / "context", f"rows must be ascending, distinct and in [0, {f})")
    return group


def read_views(path: Path | str, context_only: bool = False) -> Views:
    """Load a views store into memory; `context_only` keeps just the context rows
    (export-gaussians' input), the images read by row, not whole."""
    group = open_views(path)
    arrays = dict(group.arrays())
    rows = read(arrays["context"], store=path) if context_only else None

    def load(name: str) -> np.ndarray:
        if rows is None or name == "context":
            return read(arrays[name], store=path)
        if name in SMALL:
            return read(arrays[name], store=path)[rows]
        return read(arrays[name], (rows,), store=path, orthogonal=True)

    members = {name: load(name) for name in arrays}
    if rows is not None:
        members["context"] = np.arange(len(rows), dtype=np.int64)
    return Views(
        scene_id=str(group.attrs["scene_id"]),
        frame_ids=members["frame_ids"],
        c2w=members["c2w"],
        K=members["K"],
        rgb=members["rgb"],
        source_size=tuple(group.attrs["source_size"]),
        crop=tuple(group.attrs["crop"]),
        depth=members.get("depth"),
        context=members["context"],
    )
