"""Scanner point clouds read a chunk at a time: E57 (pye57's libE57) and LAS/LAZ (laspy, LAZ through lazrs).

:func:`open_point_source` is the one dispatch by suffix (``POINT_SOURCES``, at the top); the whole-file
reader :func:`read_scan` (what ``load_surface`` calls for these formats) concatenates the same chunks,
so each format is read one way. The libraries are imported when a file is opened.

What each source holds to what its file declares, refusing (``MeshError`` naming the file) otherwise:

- E57: libE57 checks the file's declared length and every page's checksum when the file is opened (a
  file cut short is refused there); each scan's rows read must number what its header declares. Poses
  (a unit quaternion and a translation per scan) are applied; rows flagged invalid
  (``cartesianInvalidState`` / ``sphericalInvalidState`` not 0) carry no position and are left out, so a
  source yields ``count`` minus the invalid rows. Spherical scans are converted to Cartesian. Units:
  metres (the E57 standard, ASTM E2807).
- LAS: the point records must fill the bytes between the header's point offset and the end of the
  records (the file's end, or the first extended VLR) exactly: ``count * record_length``. LAZ: the chunk
  table must be readable (a cut file loses it) and account for the declared count (fixed-size chunks:
  ``ceil(count / chunk_size)`` chunks; variable ones: their point counts summed); decompression failing
  midway is refused too; the points the header counts by return number may not outnumber its count
  (a LAZ count lowered within its last chunk passes the chunk table, not this check where the writer
  filled the counts by return, as laspy, LAStools and PDAL do). Scale and offset are applied
  (coordinates as float64). Units: metres unless the coordinate-system VLR (GeoTIFF keys or WKT) names
  feet; another linear unit or a geographic (degrees) system is refused. Colours are 16-bit in LAS:
  divided by 257 to 8 bits.
"""

from __future__ import annotations

import importlib
import math
import re
import struct
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats import RawSurface, _check_declared
from services.surface.stream import PointChunk, PointSource

POINT_SOURCES: dict[str, Callable[[Path], PointSource]] = {
    "e57": lambda path: E57Source(path),
    "las": lambda path: LasSource(path),
    "laz": lambda path: LasSource(path),
}
WHOLE_FILE_CHUNK = 1 << 20  # rows per chunk when a whole file is read


def open_point_source(path: str | Path) -> PointSource:
    """A chunked reader of the scan at ``path``, chosen by its suffix (a key of ``POINT_SOURCES``)."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in POINT_SOURCES:
        raise MeshError(path, f"no chunked reader for {path.suffix or '(no extension)'!r}: expected one of "
                              + ", ".join("." + f for f in POINT_SOURCES))
    if not path.is_file():
        raise MeshError(path, "file not found")
    return POINT_SOURCES[fmt](path)


def read_scan(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """A whole scan file as one cloud, from its source's chunks. Attributes that only some chunks (scans)
    have are dropped, with a warning.

    The libraries read files, not bytes: ``data`` is read from ``path`` where that file holds it, else
    (an upload checked before it is stored) from a temporary copy, errors naming ``path``.
    """
    path = Path(path)
    if path.is_file() and path.stat().st_size == len(data):
        return _read_whole(path, max_elements)
    with tempfile.TemporaryDirectory(prefix="abstand-scan-") as folder:
        copy = Path(folder) / f"scan{path.suffix.lower()}"
        copy.write_bytes(data)
        try:
            return _read_whole(copy, max_elements)
        except MeshError as exc:
            raise MeshError(path, exc.problem) from None


def _read_whole(path: Path, max_elements: int | None) -> RawSurface:
    source = open_point_source(path)
    _check_declared(path, source.count, max_elements)
    chunks = list(source.chunks(WHOLE_FILE_CHUNK))
    if not chunks:
        raise MeshError(path, "the file holds no points")
    points = np.concatenate([c.points for c in chunks])
    raw = RawSurface(points, None, _joined(chunks, "normals"), units=source.units)
    for name, attribute in (("intensity", "intensity"), ("colors", "colors")):
        joined = _joined(chunks, attribute)
        if joined is not None:
            raw.point_attributes[name] = joined
        elif any(getattr(c, attribute) is not None for c in chunks):
            raw.warnings.append(f"only some scans in the file carry {name}: not kept")
    return raw


def _joined(chunks: list[PointChunk], attribute: str) -> np.ndarray | None:
    parts = [getattr(c, attribute) for c in chunks]
    return np.concatenate(parts) if all(p is not None for p in parts) else None


def library(name: str, path: str | Path):
    """The module ``name`` of the ``scanners`` extra, or a MeshError saying how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError:
        raise MeshError(path, f"reading {Path(path).suffix or 'this file'} needs the {name} package: "
                              "pip install 'abstand[scanners]'") from None


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return (lines[0] if lines else type(exc).__name__)[:160]


# ---------------------------------------------------------------------------------------------- E57


def quaternion_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """(3, 3) rotation of the quaternion w + xi + yj + zk (normalised first, as E57 readers do)."""
    q = np.array([w, x, y, z], dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def posed(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(n, 3) ``rotation @ p + translation`` for every row p, by columns (BLAS's matmul on a 3-wide
    matrix is many times slower than these nine multiply-adds when the cores are shared)."""
    out = np.empty_like(points, dtype=np.float64)
    for i in range(3):
        out[:, i] = (points[:, 0] * rotation[i, 0] + points[:, 1] * rotation[i, 1] + points[:, 2] * rotation[i, 2]
                     + translation[i])
    return out


class E57Source:
    """The scans of an E57 file in file order, each in blocks of rows, poses applied (metres)."""

    units: str | None = "meters"

    def __init__(self, path: str | Path):
        self.path = str(path)
        with self._open() as e57:
            self.scans = []  # per scan: (declared rows, fields)
            for index in range(e57.scan_count):
                header = e57.get_header(index)
                fields = set(header.point_fields)
                if not ({"cartesianX", "cartesianY", "cartesianZ"} <= fields
                        or {"sphericalRange", "sphericalAzimuth", "sphericalElevation"} <= fields):
                    raise MeshError(self.path, f"scan {index} has neither Cartesian nor spherical coordinates")
                self.scans.append((int(header.point_count), fields))
        if not self.scans:
            raise MeshError(self.path, "the E57 file holds no scans (data3D is empty)")
        self.count = sum(rows for rows, _ in self.scans)

    def _open(self):
        pye57 = library("pye57", self.path)
        try:
            return pye57.E57(self.path)
        except Exception as exc:  # noqa: BLE001 - libE57's exceptions: a damaged or truncated file
            raise MeshError(self.path, f"not a readable E57 file ({_first_line(exc)})") from None

    def chunks(self, size: int) -> Iterator[PointChunk]:
        with self._open() as e57:
            for index, (rows, fields) in enumerate(self.scans):
                yield from self._scan(e57, index, rows, fields, size)

    def _scan(self, e57, index: int, rows: int, fields: set[str], size: int) -> Iterator[PointChunk]:
        header = e57.get_header(index)
        cartesian = "cartesianX" in fields
        names = (["cartesianX", "cartesianY", "cartesianZ"] if cartesian
                 else ["sphericalRange", "sphericalAzimuth", "sphericalElevation"])
        state = "cartesianInvalidState" if cartesian else "sphericalInvalidState"
        colors = {"colorRed", "colorGreen", "colorBlue"} <= fields
        names += [state] * (state in fields) + ["intensity"] * ("intensity" in fields)
        names += ["colorRed", "colorGreen", "colorBlue"] * colors
        rotation, translation = None, None
        if header.has_pose():
            rotation = quaternion_matrix(*header.rotation)
            translation = np.asarray(header.translation, dtype=np.float64)
            if np.array_equal(rotation, np.eye(3)) and not translation.any():  # the identity: nothing to apply
                rotation = translation = None
        capacity = max(1, min(size, rows))
        read = 0
        try:
            data, buffers = e57.make_buffers(names, capacity)
            reader = header.points.reader(buffers)
            try:
                while (n := reader.read()) > 0:
                    read += n
                    if read > rows:
                        break
                    yield self._chunk({k: v[:n].copy() for k, v in data.items()}, cartesian, state,
                                      rotation, translation)
            finally:
                reader.close()
        except MeshError:
            raise
        except Exception as exc:  # noqa: BLE001 - libE57 failing inside the data: a damaged file
            raise MeshError(self.path, f"scan {index}: the points cannot be read ({_first_line(exc)})") from None
        if read != rows:
            raise MeshError(self.path, f"scan {index} declares {rows:,} points but {read:,} could be read")

    @staticmethod
    def _chunk(d: dict, cartesian: bool, state: str, rotation, translation) -> PointChunk:
        if cartesian:
            points = np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]])
        else:
            r, azimuth, elevation = d["sphericalRange"], d["sphericalAzimuth"], d["sphericalElevation"]
            points = np.column_stack([r * np.cos(elevation) * np.cos(azimuth),
                                      r * np.cos(elevation) * np.sin(azimuth), r * np.sin(elevation)])
        keep = d[state] == 0 if state in d else None
        if rotation is not None:
            points = posed(points, rotation, translation)
        intensity = d["intensity"].astype(np.float32) if "intensity" in d else None
        colors = (np.column_stack([d["colorRed"], d["colorGreen"], d["colorBlue"]]).astype(np.uint8)
                  if "colorRed" in d else None)
        if keep is not None and not keep.all():
            points = points[keep]
            intensity = None if intensity is None else intensity[keep]
            colors = None if colors is None else colors[keep]
        return PointChunk(np.ascontiguousarray(points, dtype=np.float64), None, colors, intensity)


# ------------------------------------------------------------------------------------------ LAS, LAZ

_LASZIP_VLR = ("laszip encoded", 22204)
_GEOKEYS_VLR = ("LASF_Projection", 34735)
_WKT_VLR = ("LASF_Projection", 2112)
_EPSG_LINEAR = {9001: "meters", 9002: "feet"}  # ProjLinearUnitsGeoKey values read
_WKT_UNIT = re.compile(r'(?:LENGTHUNIT|UNIT)\[\s*"([^"]+)"\s*,\s*([0-9.eE+-]+)')


class LasSource:
    """The point records of a LAS or LAZ file, in blocks, scale and offset applied."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        laspy = library("laspy", self.path)
        try:
            with laspy.open(self.path) as reader:
                header = reader.header
        except Exception as exc:  # noqa: BLE001 - laspy's errors on a damaged header
            raise MeshError(self.path, f"not a readable LAS/LAZ file ({_first_line(exc)})") from None
        self.count = int(header.point_count)
        self.units = _las_units(self.path, header)
        self.dimensions = set(header.point_format.dimension_names)
        by_return = int(np.sum(np.asarray(header.number_of_points_by_return, dtype=np.int64)))
        if by_return > self.count:  # points of returns 1-5 (1-15) are some of the points, never more
            raise MeshError(self.path, f"the header declares {self.count:,} points but counts {by_return:,} by "
                                       "return number: a wrong count")
        if header.are_points_compressed:
            self._check_chunk_table(header)
        else:
            self._check_record_bytes(header)

    def _check_record_bytes(self, header) -> None:
        size = Path(self.path).stat().st_size
        end = size
        if header.version.minor >= 4 and header.number_of_evlrs and header.start_of_first_evlr:
            end = min(size, int(header.start_of_first_evlr))
        record = header.point_format.size
        have, declared = end - int(header.offset_to_point_data), self.count * record
        if have != declared:
            raise MeshError(self.path, f"the header declares {self.count:,} points ({declared:,} bytes of "
                                       f"{record}-byte records) but the body holds {max(have, 0):,} bytes "
                                       f"({max(have, 0) / record:,.1f} records): truncated, or a wrong count")

    def _check_chunk_table(self, header) -> None:
        lazrs = library("lazrs", self.path)

        vlr = next((v for v in header.vlrs if (v.user_id, v.record_id) == _LASZIP_VLR), None)
        if vlr is None:
            raise MeshError(self.path, "a compressed LAS without its LASzip record")
        laz = lazrs.LazVlr(vlr.record_data)
        try:
            with open(self.path, "rb") as source:
                source.seek(int(header.offset_to_point_data))
                table = lazrs.read_chunk_table(source, laz)
        except Exception as exc:  # noqa: BLE001 - lazrs's IoError on a file cut before its chunk table
            raise MeshError(self.path, f"the LAZ chunk table cannot be read: truncated? ({_first_line(exc)})") from None
        if laz.uses_variable_size_chunks():
            held = sum(int(points) for points, _ in table)
            if held != self.count:
                raise MeshError(self.path, f"the header declares {self.count:,} points but the LAZ chunks hold "
                                           f"{held:,}")
        elif len(table) != (chunks := math.ceil(self.count / laz.chunk_size())):
            raise MeshError(self.path, f"the header declares {self.count:,} points ({chunks} chunks of "
                                       f"{laz.chunk_size():,}) but the file has {len(table)} chunks")

    def chunks(self, size: int) -> Iterator[PointChunk]:
        laspy = library("laspy", self.path)
        read = 0
        colors = {"red", "green", "blue"} <= self.dimensions
        try:
            with laspy.open(self.path) as reader:
                for records in reader.chunk_iterator(max(1, size)):
                    n = len(records)
                    if n == 0:
                        break
                    read += n
                    points = np.column_stack([np.asarray(records.x, dtype=np.float64),
                                              np.asarray(records.y, dtype=np.float64),
                                              np.asarray(records.z, dtype=np.float64)])
                    intensity = (np.asarray(records.intensity).astype(np.float32)
                                 if "intensity" in self.dimensions else None)
                    rgb = (np.column_stack([np.asarray(records[c]) for c in ("red", "green", "blue")])
                           .astype(np.float64) / 257.0).round().astype(np.uint8) if colors else None
                    yield PointChunk(points, None, rgb, intensity)
        except MeshError:
            raise
        except Exception as exc:  # noqa: BLE001 - laspy / lazrs failing inside the records
            raise MeshError(self.path, f"the point records cannot be read after {read:,} of {self.count:,} "
                                       f"({_first_line(exc)})") from None
        if read != self.count:
            raise MeshError(self.path, f"the header declares {self.count:,} points but {read:,} could be read")


def _las_units(path: str, header) -> str:
    """The linear unit the file's coordinate-system VLR names ("meters" where it names none)."""
    for vlr in list(header.vlrs):
        key = (getattr(vlr, "user_id", ""), getattr(vlr, "record_id", -1))
        if key == _GEOKEYS_VLR:
            raw = bytes(vlr.record_data) if hasattr(vlr, "record_data") else b""
            if not raw and hasattr(vlr, "geo_keys"):  # laspy parses the GeoKeyDirectory itself
                keys = {k.id: k.value_offset for k in vlr.geo_keys}
            else:
                values = struct.unpack(f"<{len(raw) // 2}H", raw[: len(raw) // 2 * 2])
                keys = {values[i]: values[i + 3] for i in range(4, len(values) - 3, 4) if values[i + 1] == 0}
            if keys.get(1024) == 2:
                raise MeshError(path, "the coordinates are geographic (degrees, GTModelTypeGeoKey=2): project "
                                      "the scan to a metric system first")
            if 3076 in keys:
                unit = _EPSG_LINEAR.get(int(keys[3076]))
                if unit is None:
                    raise MeshError(path, f"the coordinate system's linear unit is EPSG:{keys[3076]}, which is "
                                          "not read (metres and international feet are)")
                return unit
        if key == _WKT_VLR:
            text = bytes(getattr(vlr, "record_data", b"")).decode("utf-8", "replace") or str(getattr(vlr, "string", ""))
            linear = [(name, float(f)) for name, f in _WKT_UNIT.findall(text)
                      if not re.search("degree|grad|radian|arc", name, re.IGNORECASE)]
            if "PROJCS" not in text and "PROJCRS" not in text and _WKT_UNIT.search(text) and not linear:
                raise MeshError(path, "the coordinates are geographic (degrees): project the scan to a metric "
                                      "system first")
            if linear:
                name, factor = linear[0]
                for unit, metres in (("meters", 1.0), ("feet", 0.3048), ("millimeters", 0.001)):
                    if abs(factor - metres) <= 1e-9 * metres:
                        return unit
                raise MeshError(path, f"the coordinate system's linear unit is {name!r} ({factor:g} m), which is "
                                      "not read (metres and international feet are)")
    return "meters"
