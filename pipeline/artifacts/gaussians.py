"""3D Gaussians of a scene and their files: `data/gaussians/<scene>.parquet` and `.ply`.

Parquet (docs/outputs.md): one row per Gaussian, `gaussian_id` int64 (the row index, the
key `data/selected/<scene>.parquet` names), float32 columns `x y z qw qx qy qz sx sy sz
opacity r g b` and `code` = fixed_size_list<float32>[C]; file metadata `scene_id`,
`code_dim`, `model` (checkpoint hash) and whatever extra string pairs the writer adds
(the exporter's resume `fingerprint`), and the row count and column hashes every reader
checks (`artifacts.tables`). Readers take only the fields they need.

PLY: the standard 3DGS layout for viewers (activations inverted: logit opacity, log
scales, SH DC colour).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa
from plyfile import PlyData, PlyElement

from pipeline.artifacts.tables import metadata_of, read_schema, read_verified, write_table
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import ply_comment
from pipeline.core.integrity import DIGESTS_KEY

SH_C0 = 0.28209479177387814  # the degree-0 real spherical harmonic, 1 / (2 sqrt(pi))
ID_COLUMN = "gaussian_id"  # int64 row index, written first; files before it lack the column

# Gaussians field -> its Parquet columns, in file order.
COLUMNS: dict[str, tuple[str, ...]] = {
    "means": ("x", "y", "z"),
    "quats": ("qw", "qx", "qy", "qz"),
    "scales": ("sx", "sy", "sz"),
    "opacities": ("opacity",),
    "colors": ("r", "g", "b"),
    "codes": ("code",),
}

# Gaussians field -> its shape after N (None: any width, C for the codes).
SHAPES: dict[str, tuple[int | None, ...]] = {
    "means": (3,),
    "quats": (4,),
    "scales": (3,),
    "opacities": (),
    "colors": (3,),
    "codes": (None,),
}


def _fits(shape: tuple[int, ...], n: int, tail: tuple[int | None, ...]) -> bool:
    """`shape` is (n, *tail), a None in `tail` matching any width."""
    if len(shape) != 1 + len(tail) or shape[0] != n:
        return False
    return all(t is None or s == t for s, t in zip(shape[1:], tail, strict=True))


@dataclasses.dataclass
class GaussianTable:
    """N Gaussians as the Parquet file holds them (numpy; the model's tensors are
    `freesplat.gaussian_head.Gaussians`), activated: world metres, unit wxyz quaternions,
    linear scales, opacity and colour in 0-1, and a C-dim language code each. Arrays are cast
    to float32."""

    means: np.ndarray  # [N, 3]
    quats: np.ndarray  # [N, 4] wxyz
    scales: np.ndarray  # [N, 3]
    opacities: np.ndarray  # [N]
    colors: np.ndarray  # [N, 3]
    codes: np.ndarray  # [N, C]

    def __post_init__(self) -> None:
        n = len(self.means)
        for name, tail in SHAPES.items():
            value = np.ascontiguousarray(getattr(self, name), dtype=np.float32)
            if not _fits(value.shape, n, tail):
                raise ValueError(f"GaussianTable.{name}: shape {value.shape} does not fit N = {n}")
            setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.means)

    @property
    def code_dim(self) -> int:
        return int(self.codes.shape[1])


def _table(gaussians: GaussianTable, metadata: Mapping[str, str]) -> pa.Table:
    arrays = [pa.array(np.arange(len(gaussians), dtype=np.int64))]
    fields = [pa.field(ID_COLUMN, pa.int64(), nullable=False)]
    for name, columns in COLUMNS.items():
        value = getattr(gaussians, name)
        if name == "codes":
            flat = pa.array(value.reshape(-1), type=pa.float32())
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, gaussians.code_dim))
            fields.append(pa.field("code", arrays[-1].type, nullable=False))
            continue
        for j, column in enumerate(columns):
            arrays.append(pa.array(value.reshape(len(value), -1)[:, j], type=pa.float32()))
            fields.append(pa.field(column, pa.float32(), nullable=False))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=dict(metadata)))


def write_parquet(
    path: Path | str,
    gaussians: GaussianTable,
    scene_id: str,
    model_hash: str,
    extra: Mapping[str, str] | None = None,
) -> None:
    """`<scene>.parquet` in the docs/design.md schema at `path` (the caller makes it atomic);
    `extra` adds metadata pairs."""
    metadata = {
        **(extra or {}),
        "scene_id": scene_id,
        "code_dim": str(gaussians.code_dim),
        "model": model_hash,
    }
    write_table(path, _table(gaussians, metadata))


def read_metadata(path: Path | str) -> dict[str, str]:
    """The key-value file metadata of a Parquet file (Arrow's own schema entry left out)."""
    return metadata_of(read_schema(Path(path), "Parquet file"), Path(path))


def read_parquet(path: Path | str, fields: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The `fields` (names of `Gaussians` fields; default all) of a Gaussians file as float32
    arrays, reading only their columns, each checked against its content hash;
    `GaussianTable(**read_parquet(path))` rebuilds all."""
    path = Path(path)
    fields = list(COLUMNS if fields is None else fields)
    unknown = sorted(set(fields) - set(COLUMNS))
    if unknown:
        raise ValueError(f"unknown Gaussians field(s) {unknown}; known: {list(COLUMNS)}")
    columns = [c for f in fields for c in COLUMNS[f]]
    table = read_verified(path, columns, "Gaussians file")
    return {name: _column_array(path, table, name) for name in fields}


def read_gaussian_ids(path: Path | str) -> np.ndarray:
    """The `gaussian_id` column (int64 [N], checked to be the row index 0..N-1); a file
    written before the column existed is a one-line error saying to re-export it."""
    path = Path(path)
    if ID_COLUMN not in read_schema(path, "Gaussians file").names:
        raise InputError(path, f"no {ID_COLUMN} column (older export: rerun export-gaussians)")
    column = read_verified(path, [ID_COLUMN], "Gaussians file").column(ID_COLUMN)
    ids = column.to_numpy()
    if column.type != pa.int64() or not np.array_equal(ids, np.arange(len(ids))):
        raise InputError(path, f"column {ID_COLUMN} is not the int64 row index 0..N-1")
    return ids


def _column_array(path: Path, table: pa.Table, name: str) -> np.ndarray:
    """One Gaussians field out of `table`, checked for type and nulls."""
    columns = [table.column(c) for c in COLUMNS[name]]
    if name == "codes":
        code = columns[0].combine_chunks()
        if not pa.types.is_fixed_size_list(code.type) or code.type.value_type != pa.float32():
            raise InputError(path, f"column code is {code.type}, not fixed_size_list<float32>")
        if code.null_count:
            raise InputError(path, f"column code has {code.null_count} null rows")
        width, claimed = code.type.list_size, metadata_of(table.schema, path).get("code_dim")
        if claimed != str(width):  # the decoder is chosen by code_dim: it would not fit
            raise InputError(path, f"column code is {width} wide, its code_dim metadata {claimed}")
        return code.flatten().to_numpy().reshape(len(code), width)
    for column, column_name in zip(columns, COLUMNS[name], strict=True):
        if column.type != pa.float32() or column.null_count:
            raise InputError(path, f"column {column_name} must be float32 without nulls")
    stacked = np.stack([c.to_numpy() for c in columns], axis=1)
    return stacked[:, 0] if name == "opacities" else stacked


def ply_properties(sh_rest_count: int) -> list[str]:
    """The 3DGS PLY vertex properties, in the layout of the reference implementation."""
    return [
        *("x", "y", "z", "nx", "ny", "nz"),
        *(f"f_dc_{i}" for i in range(3)),
        *(f"f_rest_{i}" for i in range(3 * sh_rest_count)),
        "opacity",
        *(f"scale_{i}" for i in range(3)),
        *(f"rot_{i}" for i in range(4)),
    ]


def write_ply(
    path: Path | str,
    gaussians: GaussianTable,
    sh_rest: np.ndarray | None = None,
    stamp: str | None = None,
) -> None:
    """The standard 3DGS PLY (binary little-endian float32) at `path` (the caller makes it
    atomic), with `stamp` as a header comment (`core.fingerprint.read_stamp` reads it) and
    the SHA-256 of its vertex data as another (`content_sha256`).

    Stored pre-activation as 3DGS does: f_dc = (rgb - 0.5) / SH_C0, opacity as a logit
    (clipped to 1e-6..1-1e-6 so that it stays finite), scale_* as logs (scales clipped to
    1e-12), rot_* = wxyz. `sh_rest` [N, K, 3] (K = 3, 8, 15 for degree 1, 2, 3) fills
    f_rest_* channel-major (f_rest_{c*K + k}), as 3DGS flattens them; without it there are
    no f_rest_* properties (degree 0). The normals are zeros.
    """
    n = len(gaussians)
    if sh_rest is None:
        sh_rest = np.zeros((n, 0, 3), np.float32)
    if sh_rest.ndim != 3 or sh_rest.shape[0] != n or sh_rest.shape[2] != 3:
        raise ValueError(f"sh_rest must be [N={n}, K, 3], not {sh_rest.shape}")
    opacity = np.clip(gaussians.opacities.astype(np.float64), 1e-6, 1 - 1e-6)
    values = np.concatenate(
        [
            gaussians.means,
            np.zeros((n, 3), np.float32),
            (gaussians.colors - 0.5) / SH_C0,
            sh_rest.transpose(0, 2, 1).reshape(n, -1),
            np.log(opacity / (1 - opacity))[:, None],
            np.log(np.maximum(gaussians.scales, 1e-12)),
            gaussians.quats,
        ],
        axis=1,
    ).astype("<f4")
    names = ply_properties(sh_rest.shape[1])
    vertices = np.rec.fromarrays(values.T, dtype=[(name, "<f4") for name in names])
    digest = hashlib.sha256(vertices.tobytes()).hexdigest()  # the body, as written below
    comments = [ply_comment(stamp)] if stamp else []
    comments.append(f"{DIGESTS_KEY} {digest}")  # what `integrity.ply_problem` checks
    element = PlyElement.describe(vertices, "vertex")
    PlyData([element], byte_order="<", comments=comments).write(str(path))
