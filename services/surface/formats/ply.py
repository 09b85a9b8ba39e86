"""PLY, ASCII and binary (either byte order): faces, triangle strips, a face property ``region``; without
faces, a point cloud (with normals where the vertices have nx ny nz)."""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface, _check_declared, _fan
from services.surface.formats.text import _count_words, _numbers, _text_lines

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_ORDER = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_END = re.compile(rb"(?m)^end_header[ \t]*(?:\r\n|\n|\r|\Z)")


@dataclass
class _PlyProperty:
    name: str
    type: str  # numpy type code of the value, or of a list's items
    count_type: str | None = None  # numpy type code of a list's length; None for a single value


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[_PlyProperty]


@dataclass
class _PlyList:
    """A list property of every row: the items of all rows in turn ((K,), or (N, L) when every row has L
    items), and how many each row has."""

    items: np.ndarray
    lengths: np.ndarray


def _ply_header(path: Path, data: bytes) -> tuple[str, list[_PlyElement], int, int]:
    """(format, elements, byte where the body starts, lines of the header) of a PLY file."""
    end = _PLY_END.search(data)
    if not data.startswith(b"ply") or end is None:
        raise MeshError(path, "not a PLY file: it must start with 'ply' and have an 'end_header' line")
    try:
        lines = data[: end.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise MeshError(path, "the PLY header is not ASCII text") from None
    fmt, elements = None, []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        bad = f"line {number}: {line.strip()[:60]!r} is not a valid PLY header line"
        if words[0] == "format" and len(words) == 3 and words[1] in _PLY_ORDER and fmt is None:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append(_PlyElement(words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _PLY_TYPES:
            elements[-1].properties.append(_PlyProperty(words[2], _PLY_TYPES[words[1]]))
        elif (words[0] == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES and _PLY_TYPES[words[2]][0] in "iu"):
            elements[-1].properties.append(_PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
        else:
            raise MeshError(path, bad)
    if fmt is None:
        raise MeshError(path, "the PLY header has no 'format' line")
    for element in elements:
        names = [p.name for p in element.properties]
        if len(set(names)) != len(names) or not names:
            raise MeshError(path, f"the PLY element {element.name!r} has no properties or repeats one")
    if len({e.name for e in elements}) != len(elements):
        raise MeshError(path, "the PLY header declares an element twice")
    return fmt, elements, end.end(), len(lines) + 1


def _describe(elements: list[_PlyElement]) -> str:
    return " and ".join(f"{e.count:,} {e.name}" for e in elements if e.count) or "no elements"


def _read_ply(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    fmt, elements, body, header_lines = _ply_header(path, data)
    declared = sum(e.count for e in elements)
    _check_declared(path, declared, max_elements)
    if declared > len(data):  # every element takes at least a byte: a corrupt or truncated file
        raise MeshError(path, f"the header declares {declared:,} elements but the file has only {len(data):,} bytes")
    order = _PLY_ORDER[fmt]
    if order is None:  # ascii
        values = _ply_ascii_body(path, data[body:], elements, header_lines + 1)
    else:
        values = _ply_binary_body(path, data, body, elements, order)
    return _ply_surface(path, elements, values)


def _ply_ascii_body(path: Path, body: bytes, elements: list[_PlyElement], first_line: int) -> dict[str, dict]:
    """Each element's properties from an ASCII body: a line per row, each row exactly its properties."""
    body = _text_lines(body)
    per_line, _, _ = _count_words(body)
    rows = np.flatnonzero(per_line)  # blank lines carry nothing; every other line is one row
    declared = sum(e.count for e in elements)
    if len(rows) < declared:
        raise MeshError(path, f"the header declares {_describe(elements)} rows but only {len(rows):,} rows follow "
                              "it (cut short?)")
    if len(rows) > declared:
        raise MeshError(path, f"{len(rows) - declared:,} more rows than the header declares ({_describe(elements)})")
    line_end = np.flatnonzero(np.frombuffer(body, dtype=np.uint8) == 10)
    values: dict[str, dict] = {}
    first = 0
    for element in elements:
        if element.count == 0:
            values[element.name] = {}
            continue
        mine = rows[first: first + element.count]
        first += element.count
        start = line_end[mine[0] - 1] + 1 if mine[0] else 0
        text = body[start: line_end[mine[-1]] + 1]
        line_base = mine[0]
        counts = per_line[mine]
        integers = all(p.type[0] in "iu" for p in element.properties)
        numbers = _numbers(path, text, int(counts.sum()), first_line + np.arange(line_base, mine[-1] + 1),
                           np.int64 if integers else np.float64)
        values[element.name] = _ply_ascii_rows(path, element, numbers, counts, first_line + mine)
    return values


def _ply_ascii_rows(path: Path, element: _PlyElement, numbers: np.ndarray, counts: np.ndarray,
                    line: np.ndarray) -> dict:
    """Walk an element's properties over its rows at once: every row must hold exactly what they declare."""
    end = np.cumsum(counts)
    offset = end - counts
    out: dict[str, np.ndarray | _PlyList] = {}
    for prop in element.properties:
        missing = offset >= end
        if missing.any():
            i = int(np.argmax(missing))
            raise MeshError(path, f"line {line[i]:,}: a {element.name} row with {counts[i]} values, fewer than its "
                                  "properties declare")
        if prop.count_type is None:
            out[prop.name] = _as_declared(path, numbers[offset], prop.type, line, element.name)
            offset = offset + 1
            continue
        length = _as_declared(path, numbers[offset], prop.count_type, line, element.name).astype(np.int64)
        negative = length < 0
        over = offset + 1 + length > end
        if negative.any() or over.any():
            i = int(np.argmax(negative | over))
            raise MeshError(path, f"line {line[i]:,}: a {element.name} row whose list count says {length[i]} values "
                                  f"but {end[i] - offset[i] - 1} follow it (fewer than its count says)"
                                  if not negative[i] else f"line {line[i]:,}: a list count of {length[i]}")
        within = np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)
        items = numbers[np.repeat(offset + 1, length) + within]
        out[prop.name] = _PlyList(_as_declared(path, items, prop.type, None, element.name), length)
        offset = offset + 1 + length
    extra = offset < end
    if extra.any():
        i = int(np.argmax(extra))
        raise MeshError(path, f"line {line[i]:,}: a {element.name} row with {end[i] - offset[i]} more values than "
                              "its properties declare")
    return out


def _as_declared(path: Path, values: np.ndarray, code: str, line: np.ndarray | None, element: str) -> np.ndarray:
    """ASCII values held to their declared type: integers whole and in range, floats rounded to it."""
    dtype = np.dtype(code)
    if dtype.kind == "f":
        return values.astype(dtype)
    info = np.iinfo(dtype)
    bad = (values != np.floor(values)) | (values < info.min) | (values > info.max)
    if bad.any():
        i = int(np.argmax(bad))
        where = f"line {line[i]:,}: " if line is not None else ""
        raise MeshError(path, f"{where}the {element} value {values[i]!r} is not a {dtype.name} as the header declares")
    return values.astype(dtype)


def _ply_binary_body(path: Path, data: bytes, body: int, elements: list[_PlyElement], order: str) -> dict[str, dict]:
    """Each element's properties from a binary body, which must end exactly where the last element does."""
    values, position = {}, body
    for element in elements:
        values[element.name], position = _ply_binary_element(path, data, position, element, order, elements)
    if position != len(data):
        raise MeshError(path, f"{len(data) - position:,} bytes after the last element the header declares "
                              f"({_describe(elements)}): more data than declared")
    return values


def _cut_short(path: Path, elements: list[_PlyElement], file_bytes: int) -> MeshError:
    return MeshError(path, f"the file is truncated (cut short): the header declares {_describe(elements)}, more "
                           f"than its {file_bytes:,} bytes hold")


_PLY_RUNS = 64  # runs of equal-layout rows read as strided views before the rest is walked row by row


def _ply_binary_element(path: Path, data: bytes, position: int, element: _PlyElement, order: str,
                        elements: list[_PlyElement]) -> tuple[dict, int]:
    """An element's rows from ``position``: runs of rows laid out alike (lists as long as in the run's first
    row) each read as one strided view, their count fields all checked; the usual file is a single run
    (all triangles), a mostly-triangle one a few. Past ``_PLY_RUNS`` runs the rest is walked row by row."""
    n, props = element.count, element.properties
    if n == 0:
        return {}, position  # as an ASCII body's: the element's properties absent
    pieces: list[np.ndarray] = []
    done, p = 0, position
    whole = _ply_single_run(path, data, p, element, order, elements)
    if whole is not None:  # the usual file: one view of every row, no pieces to join
        return {prop.name: whole[prop.name] if prop.count_type is None else
                _PlyList(whole[prop.name], np.full(n, whole[prop.name].shape[1]))
                for prop in props}, p + n * whole.itemsize
    while done < n and len(pieces) < _PLY_RUNS:
        row = _ply_row_layout(path, data, p, element, order, elements)
        counts = [("#" + prop.name, row[prop.name].shape[0]) for prop in props if prop.count_type is not None]
        run, chunk = 0, 1024
        while done + run < n:  # how many rows from p share this layout: checked in growing chunks
            fit = min(chunk, n - done - run, (len(data) - p - run * row.itemsize) // row.itemsize)
            if fit <= 0:
                break
            table = np.frombuffer(data, row, fit, p + run * row.itemsize)
            same = np.ones(fit, dtype=bool)
            for name, length in counts:
                same &= table[name] == length
            if not same.all():
                run += int(np.argmin(same))
                break
            run, chunk = run + fit, chunk * 4
        if run == 0:
            raise _cut_short(path, elements, len(data))
        pieces.append(np.frombuffer(data, row, run, p))
        done, p = done + run, p + run * row.itemsize
    out: dict[str, Any] = {}  # a property's (N,) values, or a _PlyList for a list property
    for prop in props:
        if prop.count_type is None:
            out[prop.name] = np.concatenate([t[prop.name] for t in pieces])
        else:
            items = [t[prop.name].reshape(-1) for t in pieces]  # (a copy each: the rows interleave the values)
            out[prop.name] = _PlyList(np.concatenate(items) if len(items) > 1 else items[0],
                                      np.concatenate([np.full(len(t), t[prop.name].shape[1]) for t in pieces]))
    if done < n:
        rest, p = _ply_binary_rows_one_by_one(path, data, p, n - done, element, order, elements)
        for prop in props:
            if prop.count_type is None:
                out[prop.name] = np.concatenate([out[prop.name], rest[prop.name]])
            else:
                out[prop.name] = _PlyList(np.concatenate([out[prop.name].items, rest[prop.name].items]),
                                          np.concatenate([out[prop.name].lengths, rest[prop.name].lengths]))
    return out, p


def _ply_single_run(path: Path, data: bytes, p: int, element: _PlyElement, order: str,
                    elements: list[_PlyElement]) -> np.ndarray | None:
    """All of an element's rows from byte ``p`` as one structured view when they are laid out as the first
    (no lists, or every list as long as the first row's: all triangles), every count field checked; None
    when the rows differ or the file ends before the last (the general walk then finds where and says so)."""
    row = _ply_row_layout(path, data, p, element, order, elements)
    if p + element.count * row.itemsize > len(data):
        return None
    table = np.frombuffer(data, row, element.count, p)
    for prop in element.properties:
        if prop.count_type is not None and not (table["#" + prop.name] == table[prop.name].shape[1]).all():
            return None
    return table


def _ply_row_layout(path: Path, data: bytes, p: int, element: _PlyElement, order: str,
                    elements: list[_PlyElement]) -> np.dtype:
    """The structured dtype of the row at byte ``p``, its lists as long as their counts there say."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for prop in element.properties:
        if prop.count_type is None:
            fields.append((prop.name, order + prop.type))
            p += np.dtype(prop.type).itemsize
            continue
        size = np.dtype(prop.count_type).itemsize
        if p + size > len(data):
            raise _cut_short(path, elements, len(data))
        length = int(np.frombuffer(data, order + prop.count_type, 1, p)[0])
        if length < 0:
            raise MeshError(path, f"a {element.name} row has a list count of {length}")
        p += size + length * np.dtype(prop.type).itemsize
        if p > len(data):  # (before a dtype is made of a corrupt count of billions)
            raise _cut_short(path, elements, len(data))
        fields += [("#" + prop.name, order + prop.count_type), (prop.name, order + prop.type, (length,))]
    return np.dtype(fields)


def _ply_binary_rows_one_by_one(path: Path, data: bytes, position: int, n: int, element: _PlyElement, order: str,
                                elements: list[_PlyElement]) -> tuple[dict, int]:
    """``n`` rows whose lists keep changing length (mixed polygons, strips): a Python step per row finds
    where each starts, then every property is gathered at once."""
    props = element.properties
    starts = {prop.name: np.empty(n, dtype=np.int64) for prop in props}
    lengths = {prop.name: np.empty(n, dtype=np.int64) for prop in props if prop.count_type}
    steps: list[tuple[np.ndarray, np.ndarray | None, struct.Struct | None, int, int]] = []
    for prop in props:
        size = np.dtype(prop.type).itemsize
        if prop.count_type is None:
            steps.append((starts[prop.name], None, None, size, 0))
        else:
            unpack = struct.Struct(order + np.dtype(prop.count_type).char)
            steps.append((starts[prop.name], lengths[prop.name], unpack, size, unpack.size))
    p, end = position, len(data)
    try:
        for i in range(n):
            for start, length, count, size, count_size in steps:
                start[i] = p
                if count is None or length is None:  # a single value (both None together)
                    p += size
                else:
                    k = count.unpack_from(data, p)[0]
                    if k < 0:
                        raise MeshError(path, f"{element.name} row {i:,} has a list count of {k}")
                    length[i] = k
                    p += count_size + k * size
    except struct.error:
        raise _cut_short(path, elements, len(data)) from None
    if p > end:
        raise _cut_short(path, elements, len(data))
    a = np.frombuffer(data, dtype=np.uint8)
    out = {}
    for prop in props:
        size = np.dtype(prop.type).itemsize
        dtype = np.dtype(order + prop.type)
        if prop.count_type is None:
            out[prop.name] = a[starts[prop.name][:, None] + np.arange(size)].view(dtype).reshape(-1)
            continue
        k = lengths[prop.name]
        first = starts[prop.name] + np.dtype(prop.count_type).itemsize
        within = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
        offsets = np.repeat(first, k) + within * size
        out[prop.name] = _PlyList(a[offsets[:, None] + np.arange(size)].view(dtype).reshape(-1), k)
    return out, p


def _ply_surface(path: Path, elements: list[_PlyElement], values: dict[str, dict]) -> RawSurface:
    counts = {e.name: e.count for e in elements}
    vertex = values.get("vertex", {})
    if not counts.get("vertex") or not all(isinstance(vertex.get(a), np.ndarray) for a in "xyz"):
        raise MeshError(path, "the PLY file has no 'vertex' element with x, y and z")
    vertices = _float_columns([vertex[a] for a in "xyz"])
    faces = []
    if counts.get("tristrips"):
        strips = _ply_indices(path, values["tristrips"], "tristrips")
        joined = np.full(len(strips.items) + len(strips.lengths), -1, dtype=np.int64)  # -1 between strips
        joined[np.arange(len(strips.items)) + np.repeat(np.arange(len(strips.lengths)), strips.lengths)] = strips.items
        faces.append(strips_to_triangles(joined))
    regions = []
    if counts.get("face"):
        polygons = _ply_indices(path, values["face"], "face")
        few = np.flatnonzero(polygons.lengths < 3)
        if len(few):
            raise MeshError(path, f"face {few[0]:,} has {polygons.lengths[few[0]]} corners (at least 3)")
        faces.append(_fan(polygons.items, polygons.lengths))
        region = values["face"].get(PLY_REGION)
        if isinstance(region, np.ndarray) and region.dtype.kind in "iu":
            regions.append(np.repeat(region.astype(np.int64), polygons.lengths - 2))
    if faces:
        raw = RawSurface(vertices, np.concatenate(faces) if len(faces) > 1 else faces[0])
        if regions:
            raw.regions, raw.region_names = _ply_regions(regions[0], sum(len(f) for f in faces))
        return raw
    normals = None
    if all(isinstance(vertex.get(a), np.ndarray) for a in ("nx", "ny", "nz")):
        normals = _float_columns([vertex[a] for a in ("nx", "ny", "nz")])
    return RawSurface(vertices, None, normals)


def _float_columns(columns: list[np.ndarray]) -> np.ndarray:
    """(N, k) float64 of k (N,) columns (strided views of the rows, any number type): one array, each column
    converted into it."""
    out = np.empty((len(columns[0]), len(columns)), dtype=np.float64)
    for k, column in enumerate(columns):
        out[:, k] = column
    return out


PLY_REGION = "region"  # an integer property of the face element: its value names the face's region


def _ply_regions(values: np.ndarray, faces: int) -> tuple[np.ndarray, list[str]]:
    """Regions from a PLY face property: ``region-<value>`` each (triangle strips, which come first and carry
    no property, in ``tristrips``)."""
    strips = faces - len(values)
    distinct, ids = np.unique(values, return_inverse=True)
    names = [f"region-{v}" for v in distinct.tolist()]
    if strips:
        ids = np.concatenate([np.full(strips, len(names)), ids])
        names.append("tristrips")
    return ids.astype(np.int64), names


def _ply_indices(path: Path, element: dict, name: str) -> _PlyList:
    found = element.get("vertex_indices", element.get("vertex_index"))
    if not isinstance(found, _PlyList) or found.items.dtype.kind not in "iu":
        raise MeshError(path, f"the {name} element has no integer 'vertex_indices' list")
    return _PlyList(found.items.astype(np.int64).reshape(-1), found.lengths)  # (one copy of the rows' items)


def strips_to_triangles(strips: np.ndarray) -> np.ndarray:
    """Triangles of concatenated triangle strips.

    Parameters
    ----------
    strips : (K,) int
        Vertex indices; -1 restarts a strip.

    Returns
    -------
    (T, 3) int64
        Strip triangles with alternating winding (every second one reversed) so that all face the same way;
        the zero-area triangles strips use for stitching come through and are removed later as degenerate.
    """
    strips = np.asarray(strips, dtype=np.int64)
    if len(strips) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    a, b, c = strips[:-2], strips[1:-1], strips[2:]
    position = np.arange(len(strips))
    start = np.maximum.accumulate(np.where(strips < 0, position + 1, 0))  # index where each run starts
    odd = ((position[:-2] - start[:-2]) % 2).astype(bool)
    triangles = np.column_stack([np.where(odd, b, a), np.where(odd, a, b), c])
    return triangles[(a >= 0) & (b >= 0) & (c >= 0)]
