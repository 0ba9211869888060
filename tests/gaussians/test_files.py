"""`data/gaussians/<scene>.parquet` and `.ply`: the docs/design.md schema, exact round trips."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from plyfile import PlyData

from pipeline.artifacts.gaussians import (
    COLUMNS,
    SH_C0,
    GaussianTable,
    ply_properties,
    read_gaussian_ids,
    read_metadata,
    read_parquet,
    write_parquet,
    write_ply,
)
from pipeline.artifacts.tables import write_table
from pipeline.core.errors import InputError

SCALARS = ["x", "y", "z", "qw", "qx", "qy", "qz", "sx", "sy", "sz", "opacity", "r", "g", "b"]


@pytest.fixture
def written(tmp_path, make_gaussians):
    gaussians = make_gaussians(1500, code_dim=16)
    gaussians.codes[0, :4] = [np.float32(1e-42), -0.0, np.inf, np.nan]  # bits survive too
    path = tmp_path / "scene0000_00.parquet"
    write_parquet(path, gaussians, "scene0000_00", "abc123", extra={"fingerprint": "f0"})
    return path, gaussians


def test_schema_and_metadata(written):
    path, _ = written
    schema = pq.read_schema(path)
    assert schema.names == ["gaussian_id", *SCALARS, "code"]
    assert schema.field("gaussian_id").type == pa.int64()
    assert all(schema.field(c).type == pa.float32() for c in SCALARS)
    assert schema.field("code").type == pa.list_(pa.float32(), 16)
    metadata = read_metadata(path)
    digests = json.loads(metadata.pop("content_sha256"))
    assert metadata == {
        "scene_id": "scene0000_00",
        "code_dim": "16",
        "model": "abc123",
        "fingerprint": "f0",
        "rows": "1500",
    }
    assert sorted(digests) == sorted(schema.names)
    assert pq.ParquetFile(path).metadata.num_rows == 1500


def test_round_trip_is_exact(written):
    path, gaussians = written
    back = GaussianTable(**read_parquet(path))
    for name in COLUMNS:
        a, b = getattr(gaussians, name), getattr(back, name)
        assert a.shape == b.shape and a.dtype == b.dtype == np.float32
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32)), name


def test_only_some_fields_and_columns(written):
    path, gaussians = written
    means = read_parquet(path, ["means"])
    assert list(means) == ["means"] and np.array_equal(means["means"], gaussians.means)
    table = pq.read_table(path, columns=["x", "code"])
    assert table.column_names == ["x", "code"]
    assert np.array_equal(table.column("x").to_numpy(), gaussians.means[:, 0])


def test_pandas_reads_it(written):
    path, gaussians = written
    frame = pd.read_parquet(path)
    assert list(frame.columns) == ["gaussian_id", *SCALARS, "code"]
    assert np.array_equal(frame["gaussian_id"].to_numpy(), np.arange(1500))
    assert frame["opacity"].dtype == np.float32
    assert np.array_equal(frame[["x", "y", "z"]].to_numpy(), gaussians.means)
    assert np.array_equal(frame["code"].iloc[7], gaussians.codes[7])


def test_gaussian_ids_are_the_row_index(written):
    path, _ = written
    ids = read_gaussian_ids(path)
    assert ids.dtype == np.int64 and np.array_equal(ids, np.arange(1500))


def test_a_file_without_gaussian_ids_still_reads_but_has_no_ids(tmp_path, written):
    path, gaussians = written
    old = tmp_path / "old.parquet"
    table = pq.read_table(path).drop_columns(["gaussian_id"])
    write_table(old, table)
    assert np.array_equal(read_parquet(old, ["means"])["means"], gaussians.means)
    with pytest.raises(InputError, match="no gaussian_id column"):
        read_gaussian_ids(old)


def test_same_gaussians_same_bytes(tmp_path, written):
    path, gaussians = written
    again = tmp_path / "again.parquet"
    write_parquet(again, gaussians, "scene0000_00", "abc123", extra={"fingerprint": "f0"})
    assert hashlib.sha256(path.read_bytes()).digest() == hashlib.sha256(again.read_bytes()).digest()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporaries


def test_not_a_gaussians_file_is_one_line(tmp_path):
    pq.write_table(pa.table({"x": np.zeros(3, np.float32)}), tmp_path / "other.parquet")
    (tmp_path / "text.parquet").write_text("not parquet")
    for name in ("other.parquet", "text.parquet", "missing.parquet"):
        with pytest.raises(InputError) as err:
            read_parquet(tmp_path / name)
        assert name in str(err.value) and "\n" not in str(err.value)


def test_ply_layout_and_round_trip(tmp_path, make_gaussians):
    gaussians = make_gaussians(300)
    sh_rest = np.random.default_rng(1).standard_normal((300, 3, 3)).astype(np.float32)
    write_ply(tmp_path / "s.ply", gaussians, sh_rest=sh_rest)
    ply = PlyData.read(tmp_path / "s.ply")
    assert ply.header.splitlines()[1] == "format binary_little_endian 1.0"
    vertex = ply["vertex"]
    names = [p.name for p in vertex.properties]
    assert names == ply_properties(3)
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:18] == [f"f_rest_{i}" for i in range(9)]
    assert names[18:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2",
                          "rot_3"]  # fmt: skip
    assert all(p.val_dtype == "f4" for p in vertex.properties)

    def column(*keys: str) -> np.ndarray:
        return np.stack([vertex[k] for k in keys], axis=1)

    assert np.array_equal(column("x", "y", "z"), gaussians.means)
    assert np.all(column("nx", "ny", "nz") == 0)
    np.testing.assert_allclose(column("f_dc_0", "f_dc_1", "f_dc_2") * SH_C0 + 0.5,
                               gaussians.colors, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(1 / (1 + np.exp(-vertex["opacity"])), gaussians.opacities, 1e-5)
    np.testing.assert_allclose(np.exp(column("scale_0", "scale_1", "scale_2")), gaussians.scales,
                               rtol=1e-6)  # fmt: skip
    assert np.array_equal(column("rot_0", "rot_1", "rot_2", "rot_3"), gaussians.quats)
    rest = column(*(f"f_rest_{i}" for i in range(9)))  # channel-major, as 3DGS: c * K + k
    assert np.array_equal(rest.reshape(300, 3, 3).transpose(0, 2, 1), sh_rest)


def test_ply_without_sh_is_degree_zero(tmp_path, make_gaussians):
    gaussians = make_gaussians(50)
    gaussians.opacities[:2] = [0.0, 1.0]  # saturated sigmoids stay finite as logits
    write_ply(tmp_path / "s.ply", gaussians)
    vertex = PlyData.read(tmp_path / "s.ply")["vertex"]
    assert [p.name for p in vertex.properties] == ply_properties(0)
    assert np.isfinite(vertex["opacity"]).all()
