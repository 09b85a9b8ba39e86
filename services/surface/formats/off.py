"""ASCII OFF (with the N, C and ST vertex extras and face colours); binary and 4D/nD OFF are refused."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface, _check_declared, _fan
from services.surface.formats.text import _count_words, _numbers, _parse_numbers, _text_lines

_OFF_KEYWORD = re.compile(rb"(ST)?(C)?(N)?(4)?(n)?OFF")


def _read_off(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """ASCII OFF: the keyword (counts may follow on its line), ``V F E``, V vertex rows, F face rows, nothing more.

    Each row is one line (as every writer makes them); a vertex row has x y z and the extras its keyword
    announces (N: a normal, C: a colour of 3 or 4, ST: texture coordinates), a face row ``k i1 .. ik`` and
    an optional colour (1, 3 or 4 numbers).
    """
    text = _text_lines(data)
    if b"#" in text:
        text = re.sub(rb"#[^\n]*", b"", text)
    per_line, _, _ = _count_words(text)
    line_end = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == 10)
    filled = np.flatnonzero(per_line)

    def words_of(line: int) -> list[bytes]:
        return text[(line_end[line - 1] + 1 if line else 0): line_end[line]].split()

    first = words_of(filled[0]) if len(filled) else [b""]
    keyword = _OFF_KEYWORD.fullmatch(first[0])
    if keyword is None:
        raise MeshError(path, "not an OFF file: it must start with 'OFF'")
    if keyword.group(4) or keyword.group(5):
        raise MeshError(path, f"{first[0].decode()} files (points of 4 or n dimensions) are not read: 3D OFF only")
    if b"BINARY" in first[1:]:
        raise MeshError(path, "binary OFF files are not read: write it as ASCII OFF, or as PLY or OBJ")
    counts, body_rows = first[1:], filled[1:]
    if not counts:
        counts, body_rows = (words_of(filled[1]) if len(filled) > 1 else []), filled[2:]
    if len(counts) not in (2, 3) or not all(c.isdigit() for c in counts):
        raise MeshError(path, "the OFF file has no counts line (vertices faces edges) after its keyword")
    n_vertices, n_faces = int(counts[0]), int(counts[1])
    _check_declared(path, n_vertices + n_faces, max_elements)
    declared = f"{n_vertices:,} vertices and {n_faces:,} faces"
    if len(body_rows) < n_vertices + n_faces:
        raise MeshError(path, f"the counts line declares {declared} but only {len(body_rows):,} rows follow it "
                              "(cut short?)")
    if len(body_rows) > n_vertices + n_faces:
        raise MeshError(path, f"{len(body_rows) - n_vertices - n_faces:,} more rows than the counts line declares "
                              f"({declared})")
    if n_faces == 0:
        raise MeshError(path, "the OFF file has no faces (point clouds are read from .ply, .xyz or .npy)")
    count = per_line[body_rows]
    line = body_rows + 1
    file_line = np.arange(1, len(line_end) + 1)
    # vertices and faces parsed apart: integers parse several times faster as integers than as floats
    face_first = body_rows[n_vertices - 1] + 1 if n_vertices else body_rows[0]  # the line after the vertices
    start, split = line_end[body_rows[0] - 1] + 1, line_end[face_first - 1] + 1
    vertex_numbers = _numbers(path, text[start:split], int(count[:n_vertices].sum()),
                              file_line[body_rows[0]:], np.float64)
    face_text, face_words = text[split:], int(count[n_vertices:].sum())
    face_numbers = _parse_numbers(face_text, np.int64)
    if face_numbers is None or len(face_numbers) != face_words:  # colours may be fractions
        face_numbers = _numbers(path, face_text, face_words, file_line[face_first:], np.float64)

    extras = 3 * bool(keyword.group(3)) + 2 * bool(keyword.group(1))
    allowed = [3 + extras + colour for colour in ((3, 4) if keyword.group(2) else (0,))]
    vertex_count = count[:n_vertices]
    wrong = ~np.isin(vertex_count, allowed)
    if wrong.any():
        i = int(np.argmax(wrong))
        raise MeshError(path, f"line {line[i]:,}: a vertex row with {vertex_count[i]} numbers, expected "
                              f"{' or '.join(map(str, allowed))} for {first[0].decode()}")
    vertex_start = np.cumsum(vertex_count) - vertex_count
    vertices = vertex_numbers[vertex_start[:, None] + np.arange(3)]

    face_count, face_line = count[n_vertices:], line[n_vertices:]
    face_start = np.cumsum(face_count) - face_count
    corners = face_numbers[face_start]
    colour = face_count - 1 - corners
    bad = (corners != np.floor(corners)) | (corners < 3) | (colour < 0) | ~np.isin(colour, (0, 1, 3, 4))
    if bad.any():
        i = int(np.argmax(bad))
        k = corners[i]
        if k != np.floor(k) or k < 3:
            problem = f"a face with {k:g} corners (at least 3)"
        elif colour[i] < 0:
            problem = (f"a face row whose count says {k:g} vertices but has only {face_count[i] - 1} "
                       "(fewer than its count says)")
        else:
            problem = f"a face row with {colour[i]:g} numbers after its {k:g} vertices (a colour has 1, 3 or 4)"
        raise MeshError(path, f"line {face_line[i]:,}: {problem}")
    lengths = corners.astype(np.int64)
    within = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    indices = face_numbers[np.repeat(face_start + 1, lengths) + within]
    if indices.dtype.kind == "f":
        fractional = indices != np.floor(indices)
        if fractional.any():
            owner = np.repeat(np.arange(n_faces), lengths)[int(np.argmax(fractional))]
            raise MeshError(path, f"line {face_line[owner]:,}: a vertex index that is not a whole number")
        indices = np.clip(indices, -1, n_vertices).astype(np.int64)  # out of range stays so: refused later
    return RawSurface(vertices, _fan(indices, lengths))
