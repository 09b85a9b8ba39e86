"""NPY arrays of points: (N, 3) x y z or (N, 6) with normals; the header check shared with the streamed source."""

from __future__ import annotations

import io
from pathlib import Path
from typing import BinaryIO

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface


def npy_header(path: str | Path, stream: BinaryIO, size: int) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """The header of the NPY file open in ``stream`` (at its start), held to the file's ``size`` in bytes.

    Returns
    -------
    shape : the array's shape
    fortran : whether the body is in Fortran order
    dtype : the array's dtype, a numeric one (integer, unsigned or float)
    offset : int, the byte where the body starts

    Raises
    ------
    MeshError
        Not an NPY file, a damaged header, a dtype that is not numbers, or a body shorter or longer than
        the header's shape says.
    """
    if stream.read(6) != b"\x93NUMPY":
        raise MeshError(path, "not an NPY file (it does not start with the NPY magic bytes)")
    stream.seek(-6, io.SEEK_CUR)
    try:
        version = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, fortran, dtype = read_header(stream)
    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises several kinds
        reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise MeshError(path, f"the NPY header is damaged ({reason})") from None
    if dtype.hasobject or dtype.kind not in "fiu":
        raise MeshError(path, f"the array has dtype {dtype}, expected numbers")
    offset = stream.tell()
    expected = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != size:
        raise MeshError(path, f"the NPY header declares an array of shape {tuple(shape)} ({expected:,} bytes with "
                              f"the header) but the file has {size:,} bytes (truncated, or bytes after it)")
    return tuple(shape), bool(fortran), dtype, offset


def _read_npy(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    shape, _, _, _ = npy_header(path, io.BytesIO(data), len(data))
    if len(shape) != 2:
        raise MeshError(path, f"the array has shape {shape}, expected (N, 3) or (N, 6)")
    table = np.load(io.BytesIO(data), allow_pickle=False)
    return _cloud_from_table(path, table.astype(np.float64), "columns")


def _cloud_from_table(path: Path, table: np.ndarray, what: str) -> RawSurface:
    if table.shape[1] not in (3, 6):
        raise MeshError(path, f"expected 3 (x y z) or 6 (x y z nx ny nz) {what}, found {table.shape[1]}")
    normals = np.ascontiguousarray(table[:, 3:6]) if table.shape[1] == 6 else None
    return RawSurface(np.ascontiguousarray(table[:, :3]), None, normals)
