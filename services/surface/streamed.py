"""Point clouds read in chunks from NPY and binary PLY files (``services.surface.stream.PointSource``).

Both formats declare their size before the body, so a source checks the file's length against the header
when it is opened (a truncated file, or bytes after the body, is refused in one line before any point is
read) and then reads the body a chunk at a time (``numpy.fromfile`` at the chunk's offset), so only the chunk
is held. Not ``numpy.memmap``: the pages of a mapped file that has been read through count in the
process's resident memory until they are unmapped, 2.4 GB for a scan of 100 million float64 points, while
a read chunk's memory is returned when the next is read. Points are converted exactly as
:func:`services.surface.load.load_surface` converts them (float32 columns to float64), so a streamed run
measures the same numbers as an in-memory one.

XYZ text is not streamed: it declares no count, so the count is known only after a pass over the text.
Scanner formats (E57, LAS/LAZ) have sources of their own; :data:`SOURCES` is the registry by file
extension that :func:`open_stream` dispatches on, to which they add theirs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats import _PLY_END, _PLY_ORDER, _ply_header, npy_header
from services.surface.stream import PointChunk, PointSource

HEADER_BYTES = 1 << 20  # a PLY header longer than this (comments) is not a point cloud's


def _finite(path: str, start: int, points: np.ndarray) -> np.ndarray:
    """The chunk's points, refused (one line naming the first bad point) where any coordinate is not finite."""
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise MeshError(path, f"point {start + int(np.argmax(bad)):,} has a coordinate that is not finite")
    return points


def _unit(normals: np.ndarray) -> np.ndarray:
    """Unit normals as the in-memory loader makes them; a zero or non-finite one becomes NaN."""
    length = np.linalg.norm(normals, axis=1)
    with np.errstate(all="ignore"):
        unit = normals / length[:, None]
    unit[~(np.isfinite(length) & (length > 0))] = np.nan
    return unit


def _read(path: str, offset: int, row: np.dtype, count: int, size: int) -> Iterator[tuple[int, np.ndarray]]:
    """(first row, rows) of ``count`` fixed-size rows from byte ``offset``, ``size`` rows at a time."""
    if size < 1:
        raise ValueError(f"chunk size must be at least 1, got {size}")
    with open(path, "rb") as f:
        f.seek(offset)
        for start in range(0, count, size):
            rows = np.fromfile(f, dtype=row, count=min(size, count - start))
            if len(rows) < min(size, count - start):  # the file shrank since it was opened
                raise MeshError(path, f"the body ends after {start + len(rows):,} of the {count:,} points it declares")
            yield start, rows


class NpySource:
    """An (N, 3) or (N, 6) (x y z [nx ny nz]) numeric array in an NPY file, read a chunk at a time.

    Raises
    ------
    MeshError
        Not an NPY file, a damaged header, a body shorter or longer than the header's shape, a shape
        other than (N, 3) or (N, 6), a dtype that is not numbers, or (when its chunk is read) a point
        that is not finite.
    """

    path: str
    count: int
    units: str | None

    def __init__(self, path: str | Path):
        self.path, self.units = str(path), None
        with open(path, "rb") as f:
            shape, fortran, dtype, offset = npy_header(self.path, f, Path(path).stat().st_size)
        if len(shape) != 2 or shape[1] not in (3, 6) or fortran:
            raise MeshError(self.path, f"the array has shape {tuple(shape)}{' (Fortran order)' if fortran else ''}, "
                                       "expected (N, 3) or (N, 6) in C order")
        self.count = int(shape[0])
        self._row = np.dtype((dtype, (shape[1],)))
        self._offset = offset

    def chunks(self, size: int) -> Iterator[PointChunk]:
        for start, block in _read(self.path, self._offset, self._row, self.count, size):
            points = _finite(self.path, start, np.ascontiguousarray(block[:, :3], dtype=np.float64))
            normals = _unit(np.asarray(block[:, 3:6], dtype=np.float64)) if block.shape[1] == 6 else None
            yield PointChunk(points, normals)


class PlySource:
    """The vertices of a binary PLY file without faces (x y z, and nx ny nz, red green blue where present),
    read a chunk at a time.

    Raises
    ------
    MeshError
        Not a PLY file, ASCII PLY (no fixed row size to map), faces or other non-empty elements, list
        properties, no x y z, a body whose length disagrees with the header's vertex count (one line with
        both figures), or (when its chunk is read) a point that is not finite.
    """

    path: str
    count: int
    units: str | None

    def __init__(self, path: str | Path):
        self.path, self.units = str(path), None
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)
        if _PLY_END.search(head) is None and head.startswith(b"ply"):
            raise MeshError(self.path, f"no 'end_header' line in the first {HEADER_BYTES:,} bytes")
        fmt, elements, body, _ = _ply_header(Path(path), head)
        order = _PLY_ORDER[fmt]
        if order is None:
            raise MeshError(self.path, "an ASCII PLY is not read in chunks (its rows have no fixed size): "
                                       "write it as binary_little_endian, or turn streaming off")
        others = [e for e in elements if e.name != "vertex" and e.count]
        vertex = next((e for e in elements if e.name == "vertex"), None)
        if others:
            raise MeshError(self.path, f"the PLY has {others[0].count:,} {others[0].name}: only vertex-only clouds "
                                       "are read in chunks")
        if vertex is None or not {"x", "y", "z"} <= {p.name for p in vertex.properties}:
            raise MeshError(self.path, "the PLY file has no 'vertex' element with x, y and z")
        if any(p.count_type is not None for p in vertex.properties):
            raise MeshError(self.path, "the PLY vertex element has a list property: rows of no fixed size")
        dtype = np.dtype([(p.name, order + p.type) for p in vertex.properties])
        size = Path(path).stat().st_size
        expected = body + vertex.count * dtype.itemsize
        if expected != size:
            raise MeshError(self.path, f"the header declares {vertex.count:,} vertices ({expected:,} bytes with the "
                                       f"header) but the file has {size:,} bytes (truncated, or bytes after it)")
        self.count = vertex.count
        names = set(dtype.names or ())
        self._normals = {"nx", "ny", "nz"} <= names
        self._colors = {"red", "green", "blue"} <= names
        self._row, self._offset = dtype, body

    def chunks(self, size: int) -> Iterator[PointChunk]:
        for start, rows in _read(self.path, self._offset, self._row, self.count, size):
            # column_stack then float64, as the in-memory reader converts them: the same numbers
            points = _finite(self.path, start, np.column_stack([rows[a] for a in "xyz"]).astype(np.float64))
            normals = (_unit(np.column_stack([rows[a] for a in ("nx", "ny", "nz")]).astype(np.float64))
                       if self._normals else None)
            colors = (np.column_stack([rows[a] for a in ("red", "green", "blue")]).astype(np.uint8)
                      if self._colors else None)
            yield PointChunk(points, normals, colors)


SOURCES: dict[str, Callable[[str | Path], PointSource]] = {"npy": NpySource, "ply": PlySource}
"""File extension -> the point source reading it in chunks (a constant: readers are added here in the code)."""


def open_stream(path: str | Path) -> PointSource:
    """The chunked source of a point-cloud file, by its extension (:data:`SOURCES`); ``MeshError`` if none."""
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in SOURCES:
        raise MeshError(str(path), f"a .{fmt} file is not read in chunks; streamed clouds are "
                                   + ", ".join("." + f for f in SOURCES))
    return SOURCES[fmt](path)


def declared_points(path: str | Path) -> int | None:
    """The points a streamable point-cloud file declares, from its header alone; None when it is not one
    (another format, a mesh, a file its source refuses: the in-memory loader then says why)."""
    try:
        return open_stream(path).count
    except (MeshError, OSError, ValueError):
        return None
