"""The lift probe of `benchmarks/learning.py`: does the 3D model carry the 2D tokens' meaning?

Linear probes (`pipeline.metrics.linear_probe`) learn a patch's object kind (or `room`) and
colour from the 2D tokens of the training rooms, labelled by the scene graph's ray cast
(`pipeline.synth.labels`). They are then read on the held-out rooms from (a) the 2D tokens,
(b) the same tokens through the autoencoder, decode(encode(t)), (c) every exported Gaussian's
decoded code, labelled by the surface nearest its centre (within `TOLERANCE`), and (d) the
Gaussians each sampler selects. No LLM is involved: if (c) reads what (a) reads, the 3D model
carries the tokens' meaning to the right place in 3D.

Beside the accuracies, the centred cosine of each Gaussian's decoded token with the 2D token
of its source pixel: the context view where its centre lies nearest the sensor depth (within
`SOURCE_DEPTH` of it, else it has none), the patch it projects to there; both tokens minus the
room's mean 2D token. Its chance level pairs each Gaussian with another one's source token.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.selected import read_selected
from pipeline.artifacts.tokens import open_tokens, read_frames
from pipeline.artifacts.views import read_views
from pipeline.autoencoder.model import load_autoencoder
from pipeline.metrics.linear_probe import LinearProbe, accuracy, fit_probe
from pipeline.synth.labels import (
    COLOUR_CLASSES,
    KIND_CLASSES,
    UNLABELLED,
    patch_labels,
    point_labels,
)
from pipeline.synth.scene_graph import Scene

TOLERANCE = 0.15  # metres from a surface for a Gaussian to be labelled by it (~ one patch at 3 m)
SOURCE_DEPTH = 0.3  # relative depth difference within which a context view is its source
ROOM = KIND_CLASSES.index("room")
VLM_SIZE, PATCH = 384, 14  # the tower's input and patch: the 27 x 27 grid
SIDE = VLM_SIZE // PATCH
FIT_ROWS = 200_000  # training patches the probes are fitted on (a seeded subsample)


@dataclasses.dataclass
class Items:
    """Token rows with their kind and colour classes (-1: unlabelled) and, for Gaussians,
    each one's centred cosine with its source 2D token (NaN: no source)."""

    tokens: np.ndarray  # float32 [N, D]
    kind: np.ndarray  # int64 [N]
    colour: np.ndarray  # int64 [N]
    cosine: np.ndarray | None = None  # [N]
    chance_cosine: np.ndarray | None = None  # [N], another Gaussian's source token

    def subset(self, rows: np.ndarray) -> Items:
        pick = (lambda a: None if a is None else a[rows])  # noqa: E731
        return Items(self.tokens[rows], self.kind[rows], self.colour[rows], pick(self.cosine),
                     pick(self.chance_cosine))


def concat(items: list[Items]) -> Items:
    fields = [f.name for f in dataclasses.fields(Items)]
    joined = {f: [getattr(i, f) for i in items] for f in fields}
    return Items(**{f: None if any(v is None for v in vs) else np.concatenate(vs)
                    for f, vs in joined.items()})


def read_scene(scenes: Path, scene_id: str) -> tuple[Scene, np.ndarray]:
    """The scene graph `synth` wrote and the colour camera's intrinsics [3, 3]."""
    scene = Scene.from_json(json.loads((scenes / scene_id / "scene_graph.json").read_text()))
    K = np.loadtxt(scenes / scene_id / "intrinsic" / "intrinsic_color.txt")[:3, :3]
    return scene, K


def patch_items(work: Path, scene_id: str) -> Items:
    """Every frame's 729 tokens of the scene's token store with their patch labels."""
    store = open_tokens(work / "tokens" / f"{scene_id}.zarr")
    views = read_views(work / "views" / f"{scene_id}.zarr")
    pose = {int(f): c2w for f, c2w in zip(views.frame_ids, views.c2w, strict=True)}
    scene, K = read_scene(work / "scenes", scene_id)
    x = read_frames(store, slice(None)).astype(np.float32)
    labels = [patch_labels(scene, pose[int(f)], K, *views.source_size, VLM_SIZE, PATCH)
              for f in store.frame_ids]
    return Items(x.reshape(-1, x.shape[-1]), np.concatenate([k for k, _ in labels]),
                 np.concatenate([c for _, c in labels]))


def _centred_cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    return (a * b).sum(axis=1) / np.maximum(norm, 1e-12)


def _cosines(tokens: np.ndarray, source: np.ndarray, patches: Items
             ) -> tuple[np.ndarray, np.ndarray]:
    """Centred cosine of each row of `tokens` with the 2D token of its `source` row (-1:
    none, NaN), and the same with a shuffled pairing (its chance level); both centred on the
    room's mean 2D token."""
    mean_token = patches.tokens.mean(axis=0)
    has = source >= 0
    cosine = np.full(len(tokens), np.nan)
    chance = np.full(len(tokens), np.nan)
    centred = patches.tokens - mean_token
    cosine[has] = _centred_cosine(tokens[has] - mean_token, centred[source[has]])
    shuffled = np.random.default_rng(0).permutation(source[has])
    chance[has] = _centred_cosine(tokens[has] - mean_token, centred[shuffled])
    return cosine, chance


def source_patches(means: np.ndarray, views_path: Path, store_path: Path, K_colour: np.ndarray
                   ) -> np.ndarray:
    """int64 [N]: the row of each Gaussian's source patch among the token store's tokens,
    frame by frame (frame row x 729 + patch); -1: it has none."""
    views = read_views(views_path, context_only=True)
    size = views.source_size
    store = open_tokens(store_path)
    row_of = {int(f): i for i, f in enumerate(store.frame_ids)}
    n, best = len(means), np.full(len(means), np.inf)
    source = np.full(n, -1, np.int64)
    homogeneous = np.concatenate([means, np.ones((n, 1))], axis=1)
    for view in views.context:
        w2c = np.linalg.inv(views.c2w[view])
        cam = homogeneous @ w2c.T
        z = cam[:, 2]
        ahead = z > 1e-3
        depth = views.depth[view]
        u = views.K[view][0, 0] * cam[:, 0] / np.where(ahead, z, 1) + views.K[view][0, 2]
        v = views.K[view][1, 1] * cam[:, 1] / np.where(ahead, z, 1) + views.K[view][1, 2]
        inside = ahead & (u >= 0) & (v >= 0) & (u < depth.shape[1]) & (v < depth.shape[0])
        sensor = np.zeros(n)
        sensor[inside] = depth[v[inside].astype(int), u[inside].astype(int)]
        rel = np.where(inside & (sensor > 0), np.abs(z - sensor) / np.maximum(sensor, 1e-6),
                       np.inf)
        better = (rel < best) & (rel < SOURCE_DEPTH)
        if not better.any():
            continue
        frame_row = row_of[int(views.frame_ids[view])]
        source[better] = frame_row * SIDE * SIDE + patch_of(cam[better, :3], K_colour, size)
        best[better] = rel[better]
    return source


def patch_of(cam: np.ndarray, K_colour: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """int64 [N]: the patch (row x 27 + column) of the token grid that camera-frame points
    [N, 3] (z > 0) fall in; the grid covers the whole colour frame of `size` (w, h), squashed
    to the tower's square input."""
    u = K_colour[0, 0] * cam[:, 0] / cam[:, 2] + K_colour[0, 2]
    v = K_colour[1, 1] * cam[:, 1] / cam[:, 2] + K_colour[1, 2]
    col = np.clip((u * VLM_SIZE / size[0] // PATCH).astype(np.int64), 0, SIDE - 1)
    row = np.clip((v * VLM_SIZE / size[1] // PATCH).astype(np.int64), 0, SIDE - 1)
    return row * SIDE + col


def oracle_items(work: Path, scene_id: str, patches: Items) -> Items:
    """A perfect lift: a point at the sensor depth of every context-view pixel carrying the
    2D token of the patch it shows, labelled by position as the Gaussians are (and its
    centred cosine with the token `source_patches` finds for it). What the probe reads when
    nothing is lost, and a check of the labelling and source search themselves."""
    scene, K = read_scene(work / "scenes", scene_id)
    views = read_views(work / "views" / f"{scene_id}.zarr", context_only=True)
    store = open_tokens(work / "tokens" / f"{scene_id}.zarr")
    row_of = {int(f): i for i, f in enumerate(store.frame_ids)}
    points, index = [], []
    for view in views.context:
        depth, Ks = views.depth[view], views.K[view]
        v, u = np.nonzero(depth > 0)
        z = depth[v, u].astype(np.float64)
        cam = np.stack([(u + 0.5 - Ks[0, 2]) / Ks[0, 0] * z, (v + 0.5 - Ks[1, 2]) / Ks[1, 1] * z,
                        z], axis=1)
        points.append(cam @ views.c2w[view][:3, :3].T + views.c2w[view][:3, 3])
        index.append(row_of[int(views.frame_ids[view])] * SIDE * SIDE
                     + patch_of(cam, K, views.source_size))
    means, own = np.concatenate(points), np.concatenate(index)
    kind, colour = point_labels(scene, means, TOLERANCE)
    found = source_patches(means, work / "views" / f"{scene_id}.zarr",
                           work / "tokens" / f"{scene_id}.zarr", K)
    return Items(patches.tokens[own], kind, colour, *_cosines(patches.tokens[own], found, patches))


def gaussian_items(work: Path, scene_id: str, decode: Callable[[np.ndarray], np.ndarray],
                   patches: Items) -> tuple[Items, Items]:
    """Every exported Gaussian of the scene, its decoded code labelled twice: by the surface
    nearest its centre (with its centred cosine with its source 2D token), and by its source
    patch's labels (the Gaussians that have one): where the code went vs what it says."""
    scene, K = read_scene(work / "scenes", scene_id)
    fields = read_parquet(work / "gaussians" / f"{scene_id}.parquet", ["means", "codes"])
    means, decoded = fields["means"].astype(np.float64), decode(fields["codes"])
    kind, colour = point_labels(scene, means, TOLERANCE)
    source = source_patches(means, work / "views" / f"{scene_id}.zarr",
                            work / "tokens" / f"{scene_id}.zarr", K)
    has = source >= 0
    by_source = Items(decoded[has], patches.kind[source[has]], patches.colour[source[has]])
    return Items(decoded, kind, colour, *_cosines(decoded, source, patches)), by_source


@dataclasses.dataclass
class Probes:
    kind: LinearProbe
    colour: LinearProbe
    kind_majority: int
    object_kind_majority: int
    colour_majority: int


def fit_probes(train: Items) -> Probes:
    """The kind probe on every labelled training patch, the colour probe on object patches."""
    rng = np.random.default_rng(0)
    labelled = np.flatnonzero(train.kind != UNLABELLED)
    rows = rng.choice(labelled, min(FIT_ROWS, len(labelled)), replace=False)
    objects = rows[train.colour[rows] != UNLABELLED]
    return Probes(
        fit_probe(train.tokens[rows], train.kind[rows], len(KIND_CLASSES)),
        fit_probe(train.tokens[objects], train.colour[objects], len(COLOUR_CLASSES)),
        int(np.bincount(train.kind[rows]).argmax()),
        int(np.bincount(train.kind[objects]).argmax()),
        int(np.bincount(train.colour[objects]).argmax()))


def row(probes: Probes, items: Items) -> dict[str, float]:
    """Accuracies on the labelled items: object or room (balanced: the mean of the two
    recalls), kind (room included), kind of the object items, colour of the object items;
    the labelled share; the mean centred cosine."""
    labelled = items.kind != UNLABELLED
    objects = items.colour != UNLABELLED
    said_room = probes.kind.predict(items.tokens[labelled]) == ROOM
    is_room = items.kind[labelled] == ROOM
    out = {
        "items": int(labelled.sum()),
        "labelled": float(labelled.mean()) if len(labelled) else float("nan"),
        "object_or_room": float(np.mean([np.mean(said_room[is_room]),
                                         np.mean(~said_room[~is_room])])),
        "kind": accuracy(probes.kind, items.tokens[labelled], items.kind[labelled]),
        "object_kind": accuracy(probes.kind, items.tokens[objects], items.kind[objects]),
        "colour": accuracy(probes.colour, items.tokens[objects], items.colour[objects]),
    }
    if items.cosine is not None:
        out["cosine"] = float(np.nanmean(items.cosine))
        out["chance_cosine"] = float(np.nanmean(items.chance_cosine))
    return out


def reference_rows(probes: Probes, items: Items) -> dict[str, dict[str, float]]:
    """Chance (a uniform guess) and the training majority class (of the object patches for
    the object columns), on the 2D items."""
    objects = items.colour != UNLABELLED
    labelled = items.kind != UNLABELLED
    return {
        "chance (uniform guess)": {"object_or_room": 0.5, "kind": 1 / len(KIND_CLASSES),
                                   "object_kind": 1 / len(KIND_CLASSES),
                                   "colour": 1 / len(COLOUR_CLASSES)},
        "majority class of the training patches": {
            "object_or_room": 0.5,
            "kind": float(np.mean(items.kind[labelled] == probes.kind_majority)),
            "object_kind": float(np.mean(items.kind[objects] == probes.object_kind_majority)),
            "colour": float(np.mean(items.colour[objects] == probes.colour_majority))},
    }


def lift_rows(work: Path, train_ids: list[str], val_ids: list[str],
              selections: dict[str, str]) -> dict[str, dict[str, float]]:
    """The probe table's rows; `selections`: row name -> the `selected/` folder it reads."""
    torch.set_num_threads(1)
    ae = load_autoencoder(work / "ae").eval()

    def round_trip(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return ae(torch.from_numpy(x))[1].numpy()  # (codes, reconstruction)

    probes = fit_probes(concat([patch_items(work, s) for s in train_ids]))
    held = {s: patch_items(work, s) for s in val_ids}
    flat = concat(list(held.values()))
    # each room's tokens through the autoencoder, once; the cosine centred on its own mean
    ae_held = {s: dataclasses.replace(h, tokens=round_trip(h.tokens)) for s, h in held.items()}
    through_ae = concat(list(ae_held.values()))
    centred = np.concatenate([
        _centred_cosine(ae_held[s].tokens - h.tokens.mean(axis=0), h.tokens - h.tokens.mean(axis=0))
        for s, h in held.items()])
    rows = reference_rows(probes, flat)
    rows["(a) 2D tokens of the held-out frames"] = row(probes, flat)
    rows["(b) the same through the autoencoder"] = {**row(probes, through_ae),
                                                   "cosine": float(centred.mean())}
    rows["(c) oracle: every context pixel at its sensor depth, its 2D token"] = row(
        probes, concat([oracle_items(work, s, held[s]) for s in val_ids]))
    def decode(codes: np.ndarray) -> np.ndarray:  # the loaded autoencoder, not one per scene
        with torch.no_grad():
            return ae.decode(torch.from_numpy(np.asarray(codes, np.float32))).numpy()

    both = {s: gaussian_items(work, s, decode, held[s]) for s in val_ids}
    gaussians = {s: at_position for s, (at_position, _) in both.items()}
    rows["(c) every exported Gaussian, decoded"] = row(probes, concat(list(gaussians.values())))
    rows["(c) the same, labelled by its source patch"] = row(
        probes, concat([by_source for _, by_source in both.values()]))
    for name, folder in selections.items():
        picked = [g.subset(read_selected(work / "selected" / folder / f"{s}.parquet").ids)
                  for s, g in gaussians.items()]
        rows[f"(d) {name}"] = row(probes, concat(picked))
    return rows


def lift_table(rows: dict[str, dict[str, float]], n_rooms: int) -> str:
    def cell(r: dict, key: str, fmt: str = "{:.3f}") -> str:
        value = r.get(key)
        return "-" if value is None or value != value else fmt.format(value)

    head = (f"| linear probe, {n_rooms} held-out rooms | items labelled | object or room "
            "(balanced) | kind (10 + room) | kind, object items | colour, object items "
            "| centred cosine with the source 2D token (another Gaussian's) |\n"
            "|---|---|---|---|---|---|---|\n")
    lines = []
    for name, r in rows.items():
        items = "-" if "items" not in r else f"{r['items']:,} ({100 * r['labelled']:.0f}%)"
        cos = cell(r, "cosine")
        if "chance_cosine" in r:
            cos += f" ({cell(r, 'chance_cosine')})"
        lines.append(f"| {name} | {items} | {cell(r, 'object_or_room')} | {cell(r, 'kind')} "
                     f"| {cell(r, 'object_kind')} "
                     f"| {cell(r, 'colour')} | {cos} |\n")
    return head + "".join(lines)
