"""Point clouds as text: XYZ/TXT tables and Leica PTS.

XYZ and TXT: one point per line, numbers separated by spaces or commas, ``#`` comments. Without a column
spec a row is ``x y z`` (3 numbers) or ``x y z nx ny nz`` (6); any other layout names its columns in a
comment line before the first row, ``# columns: x y z r g b intensity`` (names: ``x y z``, ``nx ny nz``,
``r g b`` or ``red green blue`` as 0-255, ``intensity`` or ``i``, and ``_`` for a column to skip). Every
row must have the table's number of values.

PTS (Leica): a line with the point count, then that many rows of ``x y z``, ``x y z intensity``,
``x y z r g b`` or ``x y z intensity r g b``; a file may hold several such blocks (one per scan), each
held to its count line. Intensity is kept as written (often -2048..2047), colours as 0-255.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats import RawSurface, _check_declared, _count_words, _numbers, _text_lines

_SPEC = re.compile(rb"^[ \t]*#[ \t]*columns[ \t]*:([^\r\n]*)", re.IGNORECASE | re.MULTILINE)
_NAMES = {"x": "x", "y": "y", "z": "z", "nx": "nx", "ny": "ny", "nz": "nz", "r": "r", "g": "g", "b": "b",
          "red": "r", "green": "g", "blue": "b", "intensity": "intensity", "i": "intensity", "_": "_"}
_PTS_LAYOUTS = {3: ["x", "y", "z"], 4: ["x", "y", "z", "intensity"], 6: ["x", "y", "z", "r", "g", "b"],
                7: ["x", "y", "z", "intensity", "r", "g", "b"]}


def read_xyz(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """An XYZ/TXT table, its columns by count (3 or 6) or by its ``# columns:`` line."""
    columns = _column_spec(path, data)
    first = next((line for line in data[:4096].splitlines() if line.strip() and not line.startswith(b"#")), b"")
    delimiter = "," if b"," in first else None  # "x y z" and "x,y,z" are both common
    try:
        table = np.loadtxt(io.BytesIO(data), dtype=np.float64, comments="#", delimiter=delimiter, ndmin=2)
    except ValueError as exc:  # loadtxt names the row: a row with fewer or more numbers, or a word
        reason = str(exc).split(";")[0].strip().splitlines()[0] if str(exc).strip() else "not a table of numbers"
        raise MeshError(path, f"not a table of numbers: {reason}") from None
    if columns is None:
        if table.shape[1] not in (3, 6):
            raise MeshError(path, f"expected 3 (x y z) or 6 (x y z nx ny nz) numbers per line, found "
                                  f"{table.shape[1]} (name other layouts in a '# columns: ...' line)")
        columns = _PTS_LAYOUTS[3] + (["nx", "ny", "nz"] if table.shape[1] == 6 else [])
    elif len(table) and table.shape[1] != len(columns):
        raise MeshError(path, f"the '# columns:' line names {len(columns)} columns but the rows have "
                              f"{table.shape[1]} numbers")
    raw = _cloud(path, table, columns)
    if not data[-256:].rstrip(b" \t").endswith((b"\n", b"\r")):  # no counts declared: the one sign of a cut
        raw.warnings.append("the file does not end with a line end: if it was cut short, points are missing")
    return raw


def _column_spec(path: Path, data: bytes) -> list[str] | None:
    match = _SPEC.search(data[:65536])
    if match is None:
        return None
    words = match.group(1).decode("ascii", "replace").replace(",", " ").lower().split()
    unknown = [w for w in words if w not in _NAMES]
    if unknown:
        raise MeshError(path, f"the '# columns:' line names {unknown[0]!r}: expected x y z, nx ny nz, r g b, "
                              "intensity or _")
    columns = [_NAMES[w] for w in words]
    for group in (("x", "y", "z"), ("nx", "ny", "nz"), ("r", "g", "b")):
        present = [c in columns for c in group]
        if any(present) and not all(present) or any(columns.count(c) > 1 for c in group):
            raise MeshError(path, f"the '# columns:' line must name {' '.join(group)} once each, or none of them")
    if "x" not in columns:
        raise MeshError(path, "the '# columns:' line does not name x y z")
    return columns


def read_pts(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """A Leica PTS file: blocks of a count line and that many rows, each block held to its count."""
    text = _text_lines(data)
    per_line, _, _ = _count_words(text)
    used = np.flatnonzero(per_line > 0)
    if len(used) == 0:
        raise MeshError(path, "the PTS file holds no lines")
    counts = used[per_line[used] == 1]  # count lines: one word each
    if len(counts) == 0 or used[0] != counts[0]:
        raise MeshError(path, "a PTS file starts with a line holding the point count")
    rows = used[per_line[used] > 1]
    layout = per_line[rows[0]] if len(rows) else 3
    if layout not in _PTS_LAYOUTS:
        raise MeshError(path, f"line {rows[0] + 1:,}: {layout} values, expected x y z [intensity] [r g b] "
                              "(3, 4, 6 or 7)")
    odd = rows[per_line[rows] != layout]
    if len(odd):
        raise MeshError(path, f"line {odd[0] + 1:,}: {per_line[odd[0]]} values where the rows before have {layout}")
    lines = text.split(b"\n")
    declared = [_count_value(path, lines[i], i) for i in counts.tolist()]
    _check_declared(path, sum(declared), max_elements)
    held = np.diff(np.searchsorted(rows, np.append(counts, len(per_line))))  # rows after each count line
    for line, want, have in zip(counts.tolist(), declared, held.tolist(), strict=True):
        if want != have:
            raise MeshError(path, f"line {line + 1:,} declares {want:,} points but {have:,} rows follow it "
                                  "(truncated, or a wrong count)")
    body = np.frombuffer(text, dtype=np.uint8).copy()
    ends = np.flatnonzero(body == 10)
    starts = np.concatenate(([0], ends[:-1] + 1))
    for i in counts.tolist():  # count lines blanked: the rest is one table of numbers
        body[starts[i]: ends[i]] = 32
    values = _numbers(path, body.tobytes(), int(layout) * len(rows), np.arange(1, len(per_line) + 1), np.float64)
    return _cloud(path, values.reshape(len(rows), int(layout)), _PTS_LAYOUTS[int(layout)])


def _count_value(path: Path, line: bytes, index: int) -> int:
    word = line.strip()
    if not word.isdigit():
        shown = word[:24].decode("ascii", "backslashreplace")
        raise MeshError(path, f"line {index + 1:,}: {shown!r} is not a point count")
    return int(word)


def _cloud(path: Path, table: np.ndarray, columns: list[str]) -> RawSurface:
    """The named columns of ``table`` as a cloud with normals, colours and intensity where named."""
    at = {name: i for i, name in enumerate(columns) if name != "_"}
    points = np.ascontiguousarray(table[:, [at["x"], at["y"], at["z"]]])
    normals = np.ascontiguousarray(table[:, [at["nx"], at["ny"], at["nz"]]]) if "nx" in at else None
    raw = RawSurface(points, None, normals)
    if "r" in at:
        rgb = table[:, [at["r"], at["g"], at["b"]]]
        if len(rgb) and (rgb.min() < 0 or rgb.max() > 255):
            raise MeshError(path, "colour values outside 0..255")
        raw.point_attributes["colors"] = rgb.round().astype(np.uint8)
    if "intensity" in at:
        raw.point_attributes["intensity"] = table[:, at["intensity"]].astype(np.float32)
    return raw
