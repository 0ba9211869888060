"""ScanNet's `.sens` file (the download layout, `<scene>/<scene>.sens`): index, decode, write.

Little-endian: `uint32` version (4), `uint64` n + n bytes sensor name, colour intrinsic,
colour extrinsic, depth intrinsic, depth extrinsic (float32[16] each, row-major 4x4),
`int32` colour and depth compression (2 = JPEG, 1 = zlib of uint16 [H][W]), `uint32`
colour W, H, depth W, H, `float32` depth shift (1000: millimetres), `uint64` frame count;
per frame float32[16] camera-to-world (-inf where tracking failed), `uint64` colour and
depth timestamps, `uint64` colour and depth byte counts, then those bytes; last an IMU
trailer (`uint64` count, 128 bytes a frame), checked for its length and otherwise ignored.

`index_sens` walks the frame headers with one `pread` each, never reading an image, so a
scan of thousands of frames is indexed in a fraction of a second; `color_jpeg` /
`depth_mm` read and decode one frame. Every problem is an `InputError` naming the file
(and the frame).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from pipeline.core.errors import InputError

SENS_VERSION = 4
COLOR_JPEG = 2
DEPTH_ZLIB = 1
_MATRICES = struct.Struct("<64f")  # the four calibration matrices
_FORMAT = struct.Struct("<iiIIIIfQ")  # compressions, sizes, depth shift, frame count
_FRAME = struct.Struct("<16fQQQQ")  # pose, timestamps, byte counts: 96 bytes
_IMU_FRAME_BYTES = 15 * 8 + 8  # five double[3] and a uint64 timestamp


@dataclasses.dataclass(frozen=True)
class SensIndex:
    """Where every frame of a `.sens` file lies, with its calibration and poses."""

    path: Path
    sensor_name: str
    intrinsic_color: np.ndarray  # float64 [4, 4]
    intrinsic_depth: np.ndarray  # float64 [4, 4]
    color_size: tuple[int, int]  # (W, H)
    depth_size: tuple[int, int]  # (W, H)
    depth_shift: float  # raw depth units per metre
    c2w: np.ndarray  # float64 [N, 4, 4], as stored (-inf where tracking failed)
    color_offset: np.ndarray  # int64 [N]
    color_bytes: np.ndarray  # int64 [N]
    depth_offset: np.ndarray  # int64 [N]
    depth_bytes: np.ndarray  # int64 [N]
    headers_sha256: str  # of the file header and every frame header, as read

    @property
    def n_frames(self) -> int:
        return len(self.c2w)


def _read(fd: int, size: int, offset: int, path: Path, what: str) -> bytes:
    data = os.pread(fd, size, offset)
    if len(data) != size:
        raise InputError(path, f"{what} past the end of the file (truncated)")
    return data


def _walk(fd: int, path: Path, file_size: int) -> SensIndex:
    (version,) = struct.unpack("<I", _read(fd, 4, 0, path, "version"))
    if version != SENS_VERSION:
        raise InputError(path, f"not a .sens file of version {SENS_VERSION} (found {version})")
    (name_len,) = struct.unpack("<Q", _read(fd, 8, 4, path, "sensor name length"))
    if 12 + name_len > file_size:
        raise InputError(path, f"sensor name of {name_len} bytes past the end of the file")
    head_len = 12 + name_len + _MATRICES.size + _FORMAT.size
    head = _read(fd, head_len, 0, path, "header")
    matrices = np.array(_MATRICES.unpack_from(head, 12 + name_len), np.float64).reshape(4, 4, 4)
    color_type, depth_type, cw, ch, dw, dh, shift, n = _FORMAT.unpack_from(
        head, 12 + name_len + _MATRICES.size
    )
    if color_type != COLOR_JPEG:
        raise InputError(path, f"colour compression {color_type} not supported (2 = JPEG)")
    if depth_type != DEPTH_ZLIB:
        raise InputError(path, f"depth compression {depth_type} not supported (1 = zlib)")
    if not (shift > 0 and np.isfinite(shift)):
        raise InputError(path, f"depth shift must be positive, found {shift}")
    if n * _FRAME.size > file_size - head_len:
        raise InputError(path, f"{n} frames cannot fit in {file_size} bytes (truncated)")
    digest = hashlib.sha256(head)
    frames = bytearray(n * _FRAME.size)
    offsets = np.empty((n, 2), np.int64)
    sizes = np.empty((n, 2), np.int64)
    pos = head_len
    for i in range(n):
        header = _read(fd, _FRAME.size, pos, path, f"frame {i}: header")
        frames[i * _FRAME.size : (i + 1) * _FRAME.size] = header
        color_bytes, depth_bytes = struct.unpack_from("<QQ", header, 80)
        end = pos + _FRAME.size + color_bytes + depth_bytes
        if end > file_size:
            raise InputError(path, f"frame {i}: image data past the end of the file (truncated?)")
        offsets[i] = pos + _FRAME.size, pos + _FRAME.size + color_bytes
        sizes[i] = color_bytes, depth_bytes
        pos = end
    digest.update(frames)
    _check_trailer(fd, path, pos, file_size)
    poses = np.frombuffer(bytes(frames), np.dtype([("c2w", "<f4", 16), ("rest", "<u8", 4)]))
    return SensIndex(
        path=path,
        sensor_name=head[12 : 12 + name_len].decode(errors="replace"),
        intrinsic_color=matrices[0],
        intrinsic_depth=matrices[2],
        color_size=(cw, ch),
        depth_size=(dw, dh),
        depth_shift=float(shift),
        c2w=poses["c2w"].astype(np.float64).reshape(n, 4, 4),
        color_offset=offsets[:, 0],
        color_bytes=sizes[:, 0],
        depth_offset=offsets[:, 1],
        depth_bytes=sizes[:, 1],
        headers_sha256=digest.hexdigest(),
    )


def _check_trailer(fd: int, path: Path, pos: int, file_size: int) -> None:
    """The bytes after the last frame are nothing or the IMU trailer, whole."""
    if pos == file_size:
        return
    (count,) = struct.unpack("<Q", _read(fd, 8, pos, path, "IMU trailer"))
    expected = pos + 8 + count * _IMU_FRAME_BYTES
    if expected != file_size:
        raise InputError(
            path,
            f"{file_size - pos} bytes after the last frame, not an IMU trailer of {count} "
            "frames (a frame's byte counts are wrong, or the file is truncated)",
        )


def index_sens(path: Path | str) -> SensIndex:
    """Index a `.sens` file from its headers alone."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as err:
        raise InputError(path, f"unreadable ({err.strerror or err.__class__.__name__})") from err
    try:
        return _walk(fd, path, os.fstat(fd).st_size)
    finally:
        os.close(fd)


def _payload(index: SensIndex, frame: int, offsets: np.ndarray, sizes: np.ndarray) -> bytes:
    if not 0 <= frame < index.n_frames:
        raise InputError(index.path, f"frame {frame}: not in the file ({index.n_frames} frames)")
    with index.path.open("rb") as stream:
        stream.seek(int(offsets[frame]))
        data = stream.read(int(sizes[frame]))
    if len(data) != sizes[frame]:
        raise InputError(index.path, f"frame {frame}: image data past the end of the file")
    return data


def color_jpeg(index: SensIndex, frame: int) -> Image.Image:
    """Frame `frame`'s colour JPEG, fully decoded by PIL (as a `.jpg` of it would be)."""
    data = _payload(index, frame, index.color_offset, index.color_bytes)
    try:
        with Image.open(io.BytesIO(data), formats=["JPEG"]) as img:
            img.load()
            decoded = img.copy()
    except (OSError, UnidentifiedImageError, SyntaxError) as err:
        raise InputError(
            index.path, f"frame {frame}: unreadable or truncated JPEG ({err})"
        ) from err
    if decoded.size != index.color_size:
        raise InputError(
            index.path, f"frame {frame}: JPEG of size {decoded.size}, the header says "
                        f"{index.color_size}"
        )  # fmt: skip
    return decoded


def depth_mm(index: SensIndex, frame: int) -> np.ndarray:
    """Frame `frame`'s raw depth, uint16 [H, W] (divide by `depth_shift` for metres)."""
    data = _payload(index, frame, index.depth_offset, index.depth_bytes)
    try:
        raw = zlib.decompress(data)
    except zlib.error as err:
        raise InputError(index.path, f"frame {frame}: depth is not zlib data ({err})") from err
    w, h = index.depth_size
    if len(raw) != 2 * w * h:
        raise InputError(
            index.path, f"frame {frame}: depth of {len(raw)} bytes, not {w}x{h} uint16"
        )
    return np.frombuffer(raw, "<u2").reshape(h, w)


def write_sens(
    path: Path | str,
    jpegs: Sequence[bytes],
    depths: Sequence[np.ndarray],
    c2w: np.ndarray,
    intrinsic_color: np.ndarray,
    intrinsic_depth: np.ndarray,
    color_size: tuple[int, int],
    imu: np.ndarray | None = None,
    depth_shift: float = 1000.0,
    sensor_name: str = "StructureSensor",
) -> None:
    """Write a `.sens` file of JPEG colour and uint16 depth frames (tests, benchmarks);
    `imu`, float64 [M, 15], becomes the IMU trailer (timestamps 0, 1, ...)."""
    depth_h, depth_w = depths[0].shape
    identity = np.eye(4, dtype="<f4").tobytes()
    name = sensor_name.encode()
    parts = [
        struct.pack("<IQ", SENS_VERSION, len(name)),
        name,
        np.asarray(intrinsic_color, "<f4").tobytes(),
        identity,
        np.asarray(intrinsic_depth, "<f4").tobytes(),
        identity,
        _FORMAT.pack(
            COLOR_JPEG, DEPTH_ZLIB, *color_size, depth_w, depth_h, depth_shift, len(jpegs)
        ),  # fmt: skip
    ]
    for i, (jpeg, depth) in enumerate(zip(jpegs, depths, strict=True)):
        packed = zlib.compress(np.ascontiguousarray(depth, "<u2").tobytes())
        pose = np.asarray(c2w[i], "<f4").ravel()
        parts += [_FRAME.pack(*pose, i, i, len(jpeg), len(packed)), jpeg, packed]
    imu = np.zeros((0, 15)) if imu is None else np.asarray(imu, "<f8")
    parts.append(struct.pack("<Q", len(imu)))
    for t, row in enumerate(imu):
        parts += [row.tobytes(), struct.pack("<Q", t)]
    Path(path).write_bytes(b"".join(parts))
