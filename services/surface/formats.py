"""Read surface files into raw arrays: one reader per format, each reading the file exactly as written.

OBJ, PLY (ASCII and binary, faces and triangle strips), STL (ASCII and binary) and OFF are parsed here in
whole-array passes; glTF/GLB scenes go through trimesh (flattened with their node transforms) after their
declared byte layout is checked; point clouds come from PLY files without faces, XYZ text or NPY arrays.
3MF (``threemf``), XYZ/TXT with columns and PTS (``textclouds``), E57 and LAS/LAZ (``scanners``) and STEP/IGES
(``cad``, tessellated through Open CASCADE) have modules of their own; ``readers.READERS`` is the one table of
every format's reader. Regions (a face's named set): OBJ ``g``/``o`` statements, a PLY face property
``region``, a CAD file's B-rep faces.
Every count a file declares is held to what follows it: a body with fewer or more elements than its
header says, a row with fewer or more values than its properties, a face with fewer corners than its
count, or bytes after the last element are refused, never read as far as they go (a file cut short would
otherwise be measured as a surface with holes). Polygons are triangulated as a fan from their first
corner: (a b c d) gives (a b c), (a c d).

A reader raises :class:`MeshError` for problems it recognises and lets anything else propagate:
``load_surface`` turns those into a one-line MeshError.
"""

from __future__ import annotations

import base64
import gc
import io
import itertools
import json
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import numpy as np

from services.errors import MeshError
from services.surface.cad import CAD_FORMATS

MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf", "3mf") + CAD_FORMATS
CLOUD_FORMATS = ("xyz", "txt", "pts", "npy", "e57", "las", "laz")  # every format: services.surface.readers


@dataclass
class RawSurface:
    """What a reader found in a file, before checks and repairs."""

    vertices: np.ndarray
    faces: np.ndarray | None
    normals: np.ndarray | None = None
    units: str | None = None
    unreferenced: int = 0  # vertices the file lists but no face uses, already dropped by the parser
    warnings: list[str] = field(default_factory=list)
    regions: np.ndarray | None = None  # (F,) int64 into region_names: the region of each face (None: no regions)
    region_names: list[str] | None = None
    cad: dict | None = None  # a CAD nominal's tessellation (services.surface.cad): deflection, faces, triangles
    # per point of a cloud: "intensity" (V,) float32, "colors" (V, 3) uint8, where the file has them
    point_attributes: dict[str, np.ndarray] = field(default_factory=dict)


def _check_declared(path: Path, count: int, max_elements: int | None) -> None:
    """Refuse before the expensive parse when a cheap look at the file already shows too many elements."""
    if max_elements is not None and count > max_elements:
        raise MeshError(path, f"the file declares at least {count:,} elements, over the limit of {max_elements:,}")


# ------------------------------------------------------------------------------ whitespace-separated text


def _text_lines(data: bytes) -> bytes:
    """``data`` with every line ended by one ``\\n`` (``\\r\\n`` and a lone ``\\r`` alike), the last one too."""
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    if not data.endswith(b"\n"):
        data += b"\n"
    return data


def _count_words(text: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Words (runs of bytes above space) of ``text``, whose lines all end with ``\\n``.

    Returns
    -------
    per_line : (L,) int64, words on each line
    word_line : (W,) int64, the line of each word
    word_start : (W,) int64, the byte where each word starts
    """
    a = np.frombuffer(text, dtype=np.uint8)
    space = a <= 32
    word_start = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    line_end = np.flatnonzero(a == 10)
    before = np.searchsorted(word_start, line_end)  # words before each line's end (fewer lines than words)
    per_line = np.diff(before, prepend=0)
    return per_line, np.repeat(np.arange(len(line_end)), per_line), word_start


def _parse_numbers(text: bytes, dtype) -> np.ndarray | None:
    """Every word of ``text`` as a number of ``dtype``, or None if any word is not one."""
    if not text or text.isspace():  # (numpy warns on text without a number, as on a bad word)
        return np.zeros(0, dtype=dtype)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy only warns when it stops at a word that is no number
            return np.fromstring(text, dtype=dtype, sep=" ")
    except (ValueError, Warning):
        return None


def _numbers(path: Path, text: bytes, words: int, file_line: np.ndarray, dtype) -> np.ndarray:
    """The ``words`` words of ``text`` as numbers, or a MeshError naming the line of the first that is not.

    ``file_line[i]`` is the 1-based line number in the file of line i of ``text``.
    """
    values = _parse_numbers(text, dtype)
    if values is None or len(values) != words:
        raise MeshError(path, _first_bad_word(text, file_line, dtype))
    return values


def _first_bad_word(text: bytes, file_line: np.ndarray, dtype) -> str:
    """Which word of ``text`` is not a number: chunks parsed in turn, the failing one split again (errors only)."""
    kind = "an integer" if np.dtype(dtype).kind in "iu" else "a number"
    line_end = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == 10)

    def chunk(first: int, last: int) -> bytes:  # lines first..last-1
        return text[(line_end[first - 1] + 1 if first else 0): line_end[last - 1] + 1]

    def parses(piece: bytes) -> bool:
        values = _parse_numbers(piece, dtype)
        return values is not None and len(values) == len(piece.split())

    low, high = 0, len(line_end)
    while high - low > 1:
        bounds = np.unique(np.linspace(low, high, min(high - low, 64) + 1).astype(np.int64))
        failing = [(a, b) for a, b in itertools.pairwise(bounds) if not parses(chunk(a, b))]
        if not failing:
            break
        low, high = int(failing[0][0]), int(failing[0][1])
    for word in chunk(low, high).split():
        if not parses(word):
            shown = word[:24].decode("ascii", "backslashreplace")
            return f"line {int(file_line[low]):,}: {shown!r} is not {kind}"
    return "a value that is not a number"


def _fan(corners: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Triangles of polygons stored one after another, each as a fan from its first corner.

    Parameters
    ----------
    corners : (K,) int64, the corners of every polygon in turn
    lengths : (P,) int64, corners of each polygon, every one at least 3

    Returns
    -------
    (sum(lengths - 2), 3) int64: (c0 c1 c2), (c0 c2 c3), ... for each polygon, polygons in file order
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if len(lengths) and np.all(lengths == 3):
        return corners.reshape(-1, 3).astype(np.int64, copy=False)
    first = np.cumsum(lengths) - lengths
    per = lengths - 2
    owner = np.repeat(np.arange(len(lengths)), per)
    step = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + 1  # 1 .. k-2 within a polygon
    base = first[owner]
    return np.column_stack([corners[base], corners[base + step], corners[base + step + 1]]).astype(np.int64)


def _used_only(vertices: np.ndarray, faces: np.ndarray) -> RawSurface:
    """Vertices no face uses dropped (and counted), the others kept in file order."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    inverse = np.zeros(len(vertices), dtype=np.int64)
    inverse[used] = np.arange(int(used.sum()))
    return RawSurface(vertices[used], inverse[faces], units=None, unreferenced=int(len(vertices) - used.sum()))


# ------------------------------------------------------------------------------------------------- OBJ


def _read_obj(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    simple = plain_obj(data)
    if simple is not None:
        vertices, faces = simple
        _check_declared(path, len(vertices) + len(faces), max_elements)
        raw = _used_only(vertices, faces)
    else:
        raw = _read_obj_text(path, data, max_elements)
    if not data[-256:].rstrip(b" \t").endswith((b"\n", b"\r")):  # OBJ declares no counts: the one sign of a cut
        raw.warnings.append("the file does not end with a line end: if it was cut short, faces are missing")
    return raw


# statements that carry no polygon geometry (names, groups, materials, smoothing, display and free-form
# attributes) and those whose geometry is not a surface of polygons (reported as ignored)
_OBJ_QUIET = {b"o", b"g", b"s", b"mg", b"usemtl", b"mtllib", b"maplib", b"usemap", b"lod", b"bevel", b"c_interp",
              b"d_interp", b"shadow_obj", b"trace_obj", b"ctech", b"stech", b"cstype", b"deg", b"bmat", b"step",
              b"parm", b"trim", b"hole", b"scrv", b"sp", b"end", b"con", b"vp", b"call", b"csh"}
_OBJ_IGNORED = {b"l": "line", b"p": "point", b"curv": "free-form curve", b"curv2": "free-form curve",
                b"surf": "free-form surface"}
_OBJ_CORNER = re.compile(rb"([+-]?\d+)(?:/([+-]?\d+)?(?:/([+-]?\d+))?)?")
_OBJ_FORMS = {0: 1, 1: 2, 2: 3, 3: 2}  # corner form -> numbers per corner: v, v/vt, v/vt/vn, v//vn


def _read_obj_text(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """Any polygonal OBJ: v/vt/vn corners, relative indices, polygons, groups, materials; whole-array passes.

    Relative (negative) indices count back from the vertices (texture coordinates, normals) defined before
    the face's line, as the OBJ specification says; positive ones may point forward to later lines.
    """
    if b"\\" in data:  # a backslash at a line's end continues the line
        data = re.sub(rb"\\[ \t]*\r?\n", b"  ", data)
    data = _text_lines(data)
    if b"\t" in data:
        data = data.replace(b"\t", b" ")
    if b"#" in data:  # comments, whole lines or after a statement
        data = re.sub(rb"#[^\n]*", b"", data)
    if data[:1] == b" " or b"\n " in data:
        data = re.sub(rb"(?m)^ +", b"", data)
    a = np.frombuffer(data + b"\n\n", dtype=np.uint8)  # padded: a line start's next two bytes always exist
    ends = np.flatnonzero(a[: len(data)] == 10)
    starts = np.concatenate(([0], ends[:-1] + 1))
    c0, c1, c2 = a[starts], a[starts + 1], a[starts + 2]
    space1, space2 = (c1 == 32) | (c1 == 10), (c2 == 32) | (c2 == 10)
    is_v = (c0 == ord("v")) & space1
    is_vt = (c0 == ord("v")) & (c1 == ord("t")) & space2
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & space2
    is_f = (c0 == ord("f")) & space1
    known = is_v | is_vt | is_vn | is_f | (c0 == ord("#")) | (c0 == 10)
    notes = _obj_other_statements(path, data, starts, ends, np.flatnonzero(~known))
    listed = int(is_v.sum())
    if listed == 0:
        raise MeshError(path, "not an OBJ file: no vertex ('v') lines found")
    _check_declared(path, listed + int(is_f.sum()), max_elements)
    if not is_f.any():
        raise MeshError(path, f"no faces found ({listed:,} vertices); point clouds are read from .ply, .xyz or .npy")

    text, lines = _obj_lines(data, a, starts, ends, is_v, 1)
    per_line, _, _ = _count_words(text)
    short = np.flatnonzero(per_line < 3)
    if len(short):
        if np.all(per_line == per_line[0]):
            raise MeshError(path, f"vertices have {per_line[0]} coordinates each, expected 3 (x y z)")
        raise MeshError(path, f"line {lines[short[0]] + 1:,}: a vertex with {per_line[short[0]]} coordinates, "
                              "expected 3 (x y z)")
    numbers = _numbers(path, text, int(per_line.sum()), lines + 1, np.float64)
    if np.all(per_line == per_line[0]):
        vertices = numbers.reshape(listed, -1)[:, :3].copy()
    else:
        first = np.cumsum(per_line) - per_line
        vertices = numbers[first[:, None] + np.arange(3)]

    text, lines = _obj_lines(data, a, starts, ends, is_f, 1)
    corners, line_of_corner = _obj_corners(path, text, lines)
    per_face = np.bincount(line_of_corner, minlength=len(lines))
    few = np.flatnonzero(per_face < 3)
    if len(few):
        raise MeshError(path, f"line {lines[few[0]] + 1:,}: a face with {per_face[few[0]]} corners (at least 3)")
    corner_file_line = lines[line_of_corner]
    resolved = _obj_resolve(path, corners[:, 0], is_v, corner_file_line, "vertex")
    # texture and normal indices are not used, but one pointing at nothing is a damaged file
    for column, defined, what in ((1, is_vt, "texture coordinate"), (2, is_vn, "normal")):
        if column < corners.shape[1]:
            _obj_resolve(path, corners[:, column], defined, corner_file_line, what)
    raw = _used_only(vertices, _fan(resolved, per_face))
    raw.warnings.extend(notes)
    raw.regions, raw.region_names = _obj_regions(data, starts, ends, c0, c1, lines, per_face)
    return raw


def _obj_regions(data: bytes, starts: np.ndarray, ends: np.ndarray, c0: np.ndarray, c1: np.ndarray,
                 face_lines: np.ndarray, per_face: np.ndarray) -> tuple[np.ndarray | None, list[str] | None]:
    """Each triangle's region: the name of the last ``g`` or ``o`` statement before its face's line (faces
    before any are in ``default``, as the OBJ specification says); (None, None) when the file has neither."""
    named = np.flatnonzero(((c0 == ord("g")) | (c0 == ord("o"))) & ((c1 == 32) | (c1 == 10)))
    if len(named) == 0:
        return None, None
    names: dict[str, int] = {}
    ids = np.array([names.setdefault(data[starts[i] + 1: ends[i]].decode("utf-8", "replace").strip() or "default",
                                     len(names)) for i in named.tolist()], dtype=np.int64)
    which = np.searchsorted(named, face_lines) - 1  # the statement each face line follows; -1: none yet
    if np.any(which < 0):
        ids = np.append(ids, names.setdefault("default", len(names)))
    per_face_region = ids[which]  # which == -1 takes the appended "default"
    return np.repeat(per_face_region, per_face - 2), list(names)


def _obj_lines(data: bytes, a: np.ndarray, starts: np.ndarray, ends: np.ndarray, chosen: np.ndarray,
               keyword: int) -> tuple[bytes, np.ndarray]:
    """The chosen lines' text with their keyword (``keyword`` bytes) blanked, and their 0-based line numbers."""
    lines = np.flatnonzero(chosen)
    contiguous = lines[-1] - lines[0] + 1 == len(lines)  # one block of lines, the usual layout: a slice
    offset = starts[lines[0]] if contiguous else 0
    block = a[offset: ends[lines[-1]] + 1 if contiguous else len(data)].copy()
    for k in range(keyword):
        block[starts[lines] - offset + k] = 32
    if not contiguous:
        block = block[np.repeat(chosen, ends - starts + 1)]
    return block.tobytes(), lines


def _obj_other_statements(path: Path, data: bytes, starts: np.ndarray, ends: np.ndarray,
                          lines: np.ndarray) -> list[str]:
    """Warnings for statements whose geometry is ignored; a MeshError for one that is not OBJ."""
    ignored: dict[str, int] = {}
    for line in lines.tolist():
        words = data[starts[line]: ends[line]].split(maxsplit=1)
        keyword = words[0] if words else b""
        if keyword in _OBJ_QUIET:
            continue
        if keyword in _OBJ_IGNORED:
            ignored[_OBJ_IGNORED[keyword]] = ignored.get(_OBJ_IGNORED[keyword], 0) + 1
            continue
        shown = keyword[:24].decode("ascii", "backslashreplace")
        raise MeshError(path, f"line {line + 1:,}: {shown!r} is not an OBJ statement (not an OBJ file, or damaged)")
    return [f"{count:,} {what} elements in the file were ignored (only polygons are read)"
            for what, count in ignored.items()]


def _obj_corners(path: Path, text: bytes, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corners of face lines (keyword blanked) as raw OBJ indices.

    Returns
    -------
    corners : (C, m) int64, per corner its vertex index and, if the faces give them, texture and normal
        indices (0 where a corner gives none); as written: 1-based, negative for relative
    line : (C,) int64, which of ``lines`` each corner is on
    """
    _, word_line, word_start = _count_words(text)
    if b"/" not in text:
        return _numbers(path, text, len(word_line), lines + 1, np.int64)[:, None], word_line
    a = np.frombuffer(text, dtype=np.uint8)
    slash = np.flatnonzero(a == ord("/"))
    owner = np.searchsorted(word_start, slash, side="right") - 1
    slashes = np.bincount(owner, minlength=len(word_start))
    doubled = np.zeros(len(word_start), dtype=bool)
    doubled[owner[a[slash + 1] == ord("/")]] = True
    form = np.where(doubled, 3, slashes)  # 0 v, 1 v/vt, 2 v/vt/vn, 3 v//vn
    if np.all(form == form[0]) and form[0] in _OBJ_FORMS:
        flat = text.replace(b"//", b" ") if form[0] == 3 else text
        values = _parse_numbers(flat.replace(b"/", b" "), np.int64)
        m = _OBJ_FORMS[int(form[0])]
        if values is not None and len(values) == m * len(word_start) and values.all():  # a 0: named below
            corners = values.reshape(-1, m)
            if form[0] == 3:  # v//vn: no texture index
                corners = np.column_stack([corners[:, 0], np.zeros(len(corners), dtype=np.int64), corners[:, 1]])
            return corners, word_line
    return _obj_corners_one_by_one(path, text, lines), word_line


def _obj_corners_one_by_one(path: Path, text: bytes, lines: np.ndarray) -> np.ndarray:
    """Corners of mixed forms, or the first malformed one named (a Python step per corner: rare files only)."""
    corners = []
    for i, line in enumerate(text.split(b"\n")[: len(lines)]):
        for word in line.split():
            match = _OBJ_CORNER.fullmatch(word)
            if match is None or (match.group(2) is None and word.count(b"/") == 1) or word.endswith(b"/"):
                shown = word[:24].decode("ascii", "backslashreplace")
                raise MeshError(path, f"line {lines[i] + 1:,}: {shown!r} is not a face corner "
                                      "(v, v/vt, v//vn or v/vt/vn)")
            numbers = [int(g) if g else 0 for g in match.groups()]
            if any(g is not None and n == 0 for g, n in zip(match.groups(), numbers)):
                raise MeshError(path, f"line {lines[i] + 1:,}: index 0 in the corner {word.decode()!r} "
                                      "(OBJ indices count from 1)")
            corners.append(numbers)
    return np.asarray(corners, dtype=np.int64).reshape(-1, 3)


def _obj_resolve(path: Path, index: np.ndarray, defined: np.ndarray, corner_line: np.ndarray,
                 what: str) -> np.ndarray:
    """0-based indices of OBJ indices (1-based, or negative: relative to what the lines before defined).

    ``defined`` marks the lines that define one of ``what``; ``corner_line`` is each index's 0-based line.
    For texture and normal indices 0 means the corner gives none (checked as such only for vertices).
    """
    total = int(defined.sum())
    before = (np.cumsum(defined) - defined)[corner_line]  # how many were defined before each corner's line
    resolved = np.where(index > 0, index - 1, before + index)
    given = index != 0 if what != "vertex" else np.ones(len(index), dtype=bool)
    bad = given & ((index == 0) | (resolved >= total) | (resolved < 0))
    if bad.any():
        i = int(np.argmax(bad))
        where, number = f"line {corner_line[i] + 1:,}", int(index[i])
        plural = {"vertex": "vertices", "texture coordinate": "texture coordinates", "normal": "normals"}[what]
        if number == 0:
            raise MeshError(path, f"{where}: {what} index 0 (OBJ indices count from 1)")
        if number > 0:
            raise MeshError(path, f"{where}: {what} index {number} is outside the {total:,} {plural} the file lists")
        raise MeshError(path, f"{where}: relative {what} index {number}, but only {int(before[i]):,} {plural} "
                              "are defined before that line")
    return resolved


_VERTEX_BYTES = bytes(range(128)).translate(None, b"0123456789.+-eE v\n")  # the ASCII a vertex line may not hold
_FACE_BYTES = bytes(range(128)).translate(None, b"0123456789 f\n")
_OTHER, _VERTEX, _FACE = 0, 1, 2


def plain_obj(data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and triangles of an OBJ file written in the plainest form, or None for any other.

    Plain means ASCII with only ``v x y z [more numbers]`` lines (the same count of numbers on each),
    ``f a b c`` lines of three positive vertex numbers, ``#`` comments and blank lines, tokens separated by
    spaces, ``\\n`` or ``\\r\\n`` line ends. Most scans and CAD exports are; they parse in a few whole-array
    passes, faster still than the general reader (``_read_obj_text``), whose numbers go through the same
    ``np.fromstring``, so the values are the same bit for bit. Anything else (normal or texture indices,
    quads, negative indices, groups, materials, tabs, indentation, continuation lines) gives None, and the
    general reader reads the file.

    Returns
    -------
    vertices : (V, 3) float64, every vertex listed (extra numbers, e.g. colours, ignored)
    faces : (F, 3) int64, 0-based, each in 0..V-1
    """
    if not data.isascii() or (b"\\" in data and (b"\\\n" in data or b"\\\r\n" in data)):  # continuation lines
        return None
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n")
    if not data.endswith(b"\n"):
        data += b"\n"
    a = np.frombuffer(data, dtype=np.uint8)
    ends = np.flatnonzero(a == ord("\n"))
    starts = np.concatenate([[0], ends[:-1] + 1])
    first = a[starts]
    kind = np.full(len(starts), _OTHER, dtype=np.uint8)
    kind[first == ord("v")], kind[first == ord("f")] = _VERTEX, _FACE
    data_line = kind != _OTHER
    if not np.all(data_line | (first == ord("#")) | (first == ord("\n"))):
        return None
    if np.any(a[starts[data_line] + 1] != ord(" ")):  # 'vn', 'vt', 'fo': not a plain line
        return None
    # The line end becomes one more number that no token can produce (NaN; -1 among positive indices):
    # parsed as a table with one column more, any line with a different count shifts it out of place.
    # faces first: the cheaper parse, and the one that rules out most files that are not plain
    faces = _plain_table(data, a, starts, ends, kind, _FACE, b"f", _FACE_BYTES, b" -1\n", np.int64)
    if faces is None or faces.shape[1] != 4:
        return None
    vertices = _plain_table(data, a, starts, ends, kind, _VERTEX, b"v", _VERTEX_BYTES, b" nan\n", np.float64)
    if vertices is None or vertices.shape[1] < 4:
        return None
    if not np.isnan(vertices[:, -1]).all() or np.isnan(vertices[:, :-1]).any():
        return None
    corners = faces[:, :3]
    if np.any(faces[:, 3] != -1) or corners.min() < 1 or corners.max() > len(vertices):
        return None
    return vertices[:, :3].copy(), corners - 1


def _plain_table(data: bytes, a: np.ndarray, starts: np.ndarray, ends: np.ndarray, kind: np.ndarray, which: int,
                 keyword: bytes, forbidden: bytes, line_end: bytes, dtype) -> np.ndarray | None:
    """The numbers on the lines of one kind, a row per line, with ``line_end`` parsed as a last column."""
    lines = np.flatnonzero(kind == which)
    if len(lines) == 0:
        return None
    if lines[-1] - lines[0] + 1 == len(lines):  # one block of lines (the usual layout): a slice
        text = data[starts[lines[0]]:ends[lines[-1]] + 1]
    else:
        text = a[np.repeat(kind == which, ends - starts + 1)].tobytes()
    if len(text.translate(None, forbidden)) != len(text) or text.count(keyword) != len(lines):
        return None  # a character no plain line has, or the keyword letter inside a line
    if b"-e" in text or b"+e" in text:  # "1.5-e3" and the like: the general reader names the line it refuses
        return None
    columns = len(text[: text.index(b"\n")].split())  # the keyword, the numbers, and line_end's one more
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            numbers = np.fromstring(text.replace(keyword, b"").replace(b"\n", line_end), dtype=dtype, sep=" ")
    except (ValueError, Warning):  # a token that is not a number
        return None
    if len(numbers) != len(lines) * columns:
        return None
    return numbers.reshape(len(lines), columns)


# ------------------------------------------------------------------------------------------------- PLY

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
    """A list property of every row: the items of all rows in turn, and how many each row has."""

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
    pieces: list[np.ndarray] = []
    done, p = 0, position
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
            out[prop.name] = _PlyList(np.concatenate([t[prop.name].reshape(-1) for t in pieces]),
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
    vertices = np.column_stack([vertex[a] for a in "xyz"]).astype(np.float64)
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
        raw = RawSurface(vertices, np.concatenate(faces))
        if regions:
            raw.regions, raw.region_names = _ply_regions(regions[0], sum(len(f) for f in faces))
        return raw
    normals = None
    if all(isinstance(vertex.get(a), np.ndarray) for a in ("nx", "ny", "nz")):
        normals = np.column_stack([vertex[a] for a in ("nx", "ny", "nz")]).astype(np.float64)
    return RawSurface(vertices, None, normals)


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
    return _PlyList(found.items.astype(np.int64), found.lengths)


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



# ------------------------------------------------------------------------------------------------- OFF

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


# ------------------------------------------------------------------------------------------------- STL

_STL_FACET = re.compile(rb"\s*facet\s+normal\s+\S+\s+\S+\s+\S+\s+outer\s+loop(?:\s+vertex\s+\S+\s+\S+\s+\S+){3}"
                        rb"\s+endloop\s+endfacet")
# the 21 words of a facet: "facet normal n n n outer loop" and 3 x "vertex x y z", "endloop endfacet"
_STL_KEYWORDS = ((0, b"facet"), (1, b"normal"), (5, b"outer"), (6, b"loop"), (7, b"vertex"), (11, b"vertex"),
                 (15, b"vertex"), (19, b"endloop"), (20, b"endfacet"))


def _read_stl(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    if data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:1000]:
        try:
            return _read_stl_ascii(path, data, max_elements)
        except MeshError:
            # some binary writers start their 80-byte header with "solid": binary if its size says so exactly
            if len(data) < 84 or len(data) != 84 + 50 * int(np.frombuffer(data[80:84], dtype="<u4")[0]):
                raise
    # binary STL: an 80-byte header, a triangle count, then exactly 50 bytes per triangle
    if len(data) < 84:
        raise MeshError(path, f"not an STL file: {len(data)} bytes, too short for a binary STL header")
    count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    _check_declared(path, 4 * count, max_elements)  # as stored: three vertices of its own per facet
    if len(data) < 84 + 50 * count:  # (some writers pad the end: longer is tolerated)
        raise MeshError(
            path,
            f"not a valid binary STL: the header says {count:,} triangles ({84 + 50 * count:,} bytes) "
            f"but the file has {len(data):,} bytes (truncated, or not an STL file)",
        )
    if count == 0:
        raise MeshError(path, "not an STL file: no triangles could be read")
    facet = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
    corners = np.frombuffer(data, facet, count, 84)["corners"].reshape(-1, 3).astype(np.float64)
    return RawSurface(corners, np.arange(3 * count, dtype=np.int64).reshape(-1, 3))


def _read_stl_ascii(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    """``solid`` .. facets of exactly three vertices .. ``endsolid`` (several solids one after another too).

    Every facet is 21 words, its keywords in their places: checked over all facets at once, then the
    keywords are blanked and the 12 numbers of each facet parsed in one pass.
    """
    text = _text_lines(data).lower()
    if not text[-4096:].rstrip().rsplit(b"\n", 1)[-1].lstrip().startswith(b"endsolid"):
        raise MeshError(path, "the ASCII STL file does not end with 'endsolid' (cut short?)")
    block, opened, closed = bytearray(text), 0, 0
    position = text.find(b"solid")
    while position >= 0:  # blank the (few) solid and endsolid lines
        start, end = text.rfind(b"\n", 0, position) + 1, text.find(b"\n", position)
        prefix = text[start:position].strip()
        if prefix in (b"", b"end"):
            opened, closed = opened + (prefix == b""), closed + (prefix == b"end")
            block[start:end] = b" " * (end - start)
        position = text.find(b"solid", end)
    if opened != closed:
        raise MeshError(path, "the ASCII STL file's 'solid' and 'endsolid' lines do not pair up")
    body = bytes(block)
    _, _, word_start = _count_words(body)
    count = len(word_start) // 21
    _check_declared(path, 4 * count, max_elements)
    a = np.frombuffer(body, dtype=np.uint8)  # ends with a line end: a byte follows every word
    wrong = len(word_start) != 21 * count
    if not wrong:
        starts = word_start.reshape(count, 21)
        for column, keyword in _STL_KEYWORDS:
            at = starts[:, column]
            letters = a[at[:, None] + np.arange(len(keyword))]
            whole_word = a[at + len(keyword)] <= 32
            if not (np.all(letters == np.frombuffer(keyword, dtype=np.uint8)) and np.all(whole_word)):
                wrong = True
                break
    if wrong:
        position = 0
        while (match := _STL_FACET.match(body, position)) is not None:
            position = match.end()
        line = body[: position].count(b"\n") + 1 + (body[position:].lstrip(b" \t").startswith(b"\n"))
        raise MeshError(path, f"line {line:,}: not a facet of three vertices (facet normal, outer loop, three "
                              "vertex lines, endloop, endfacet)")
    if count == 0:
        raise MeshError(path, "not an STL file: no triangles could be read")
    blanked = a.copy()
    for column, keyword in _STL_KEYWORDS:
        blanked[starts[:, column][:, None] + np.arange(len(keyword))] = 32
    numbers = _numbers(path, blanked.tobytes(), 12 * count, np.arange(1, body.count(b"\n") + 2), np.float64)
    corners = numbers.reshape(count, 12)[:, 3:].reshape(-1, 3)
    return RawSurface(corners, np.arange(3 * count, dtype=np.int64).reshape(-1, 3))


# ---------------------------------------------------------------------------------------------- glTF


def _read_gltf(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    fmt = path.suffix.lower().lstrip(".")
    declared, ignored_lines = _check_gltf_layout(path, data, fmt)
    raw, read = _read_trimesh(path, data, fmt)
    if raw.faces is None or len(raw.faces) == 0:
        raise MeshError(path, "the glTF file has no triangle meshes")
    if read != declared:  # trimesh leaves out a primitive it fails to decode, without a word
        raise MeshError(path, f"the glTF file's triangle primitives hold {declared:,} triangles but {read:,} could "
                              "be read (damaged, or compressed with an extension that is not read)")
    if ignored_lines:
        raw.warnings.append(f"{ignored_lines} line-strip or line-loop primitives in the file were ignored")
    return raw


def _check_gltf_layout(path: Path, data: bytes, fmt: str) -> tuple[int, int]:
    """The byte layout a glTF declares, held to its bytes: the GLB's length and chunks, each buffer's size,
    every buffer view and accessor inside its buffer.

    Returns
    -------
    triangles : int, what the triangle and triangle-strip primitives declare (each mesh once, not per node)
    line_primitives : int, line strips and loops (which trimesh skips without a word)
    """
    binary = None
    if fmt == "glb":
        if len(data) < 12 or data[:4] != b"glTF":
            raise MeshError(path, "not a GLB file (it does not start with 'glTF')")
        length = struct.unpack_from("<I", data, 8)[0]
        if length != len(data):
            raise MeshError(path, f"the GLB header declares a length of {length:,} bytes but the file has "
                                  f"{len(data):,} (truncated, or bytes after its end)")
        chunks, position = [], 12
        while position < len(data):
            if position + 8 > len(data):
                raise MeshError(path, "the GLB file is truncated inside a chunk header")
            size, kind = struct.unpack_from("<I4s", data, position)
            if position + 8 + size > len(data):
                raise MeshError(path, f"a GLB chunk declares {size:,} bytes but only {len(data) - position - 8:,} "
                                      "remain (truncated)")
            chunks.append((kind, data[position + 8: position + 8 + size]))
            position += 8 + size
        if not chunks or chunks[0][0] != b"JSON":
            raise MeshError(path, "the GLB file does not begin with a JSON chunk")
        document = chunks[0][1]
        binary = next((chunk for kind, chunk in chunks[1:] if kind == b"BIN\0"), None)
    else:
        document = data
    try:
        gltf = json.loads(document.decode("utf-8").rstrip(" \0"))
    except (UnicodeDecodeError, ValueError):
        raise MeshError(path, "the glTF JSON is not valid JSON") from None
    if not isinstance(gltf, dict):
        raise MeshError(path, "the glTF JSON is not an object")
    sizes = []
    for i, buffer in enumerate(gltf.get("buffers", [])):
        declared = int(buffer.get("byteLength", 0))
        uri = buffer.get("uri")
        if uri is None:
            have = len(binary) if binary is not None else 0
        elif uri.startswith("data:"):
            have = len(base64.b64decode(uri.split(",", 1)[-1])) if ";base64," in uri else len(unquote(uri))
        else:
            file = path.parent / unquote(uri)
            have = file.stat().st_size if file.is_file() else -1
            if have < 0:
                raise MeshError(path, f"buffer {i} names the file {uri!r}, which does not exist beside it")
        if have < declared:
            raise MeshError(path, f"buffer {i} holds {have:,} bytes but the glTF declares {declared:,} "
                                  "(truncated?)")
        sizes.append(declared)
    views = gltf.get("bufferViews", [])
    for i, view in enumerate(views):
        buffer = view.get("buffer", -1)
        end = int(view.get("byteOffset", 0)) + int(view.get("byteLength", 0))
        if not 0 <= buffer < len(sizes) or end > sizes[buffer]:
            raise MeshError(path, f"buffer view {i} reaches byte {end:,}, past the end of its buffer")
    components = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
    widths = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
    for i, accessor in enumerate(gltf.get("accessors", [])):
        if "bufferView" not in accessor or not accessor.get("count"):
            continue
        view_index = accessor["bufferView"]
        if not 0 <= view_index < len(views):
            raise MeshError(path, f"accessor {i} names buffer view {view_index}, which does not exist")
        view = views[view_index]
        element = components.get(accessor.get("componentType"), 0) * widths.get(accessor.get("type"), 0)
        stride = int(view.get("byteStride", element)) or element
        end = int(accessor.get("byteOffset", 0)) + (int(accessor["count"]) - 1) * stride + element
        if element == 0 or end > int(view.get("byteLength", 0)):
            raise MeshError(path, f"accessor {i} ({accessor['count']:,} elements) reaches past the end of its "
                                  "buffer view (truncated or damaged)")
    accessors = gltf.get("accessors", [])
    triangles = line_primitives = 0
    for mesh in gltf.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            mode = primitive.get("mode", 4)
            if mode == 6:
                raise MeshError(path, "a glTF primitive is a triangle fan (mode 6), which is not read")
            if mode in (2, 3):
                line_primitives += 1
            if mode not in (4, 5):  # points and lines: not a surface (reported as ignored)
                continue
            source = primitive.get("indices", primitive.get("attributes", {}).get("POSITION"))
            if not isinstance(source, int) or not 0 <= source < len(accessors):
                raise MeshError(path, "a glTF triangle primitive names an accessor that does not exist")
            count = int(accessors[source].get("count", 0))
            if mode == 4 and count % 3:
                raise MeshError(path, f"a glTF triangle primitive has {count:,} corners, not a multiple of 3")
            triangles += count // 3 if mode == 4 else max(count - 2, 0)
    return triangles, line_primitives


# ------------------------------------------------------------------------------------------ XYZ, NPY


def _read_npy(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    if not data.startswith(b"\x93NUMPY"):
        raise MeshError(path, "not an NPY file (it does not start with the NPY magic bytes)")
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(stream)
    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises several kinds
        reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise MeshError(path, f"the NPY header is damaged ({reason})") from None
    if dtype.hasobject:
        raise MeshError(path, f"the array has dtype {dtype}, expected numbers")
    expected = stream.tell() + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != len(data):
        raise MeshError(path, f"the NPY header declares an array of shape {tuple(shape)} ({expected:,} bytes with "
                              f"the header) but the file has {len(data):,} bytes (truncated, or bytes after it)")
    table = np.load(io.BytesIO(data), allow_pickle=False)
    if table.dtype.kind not in "fiu":
        raise MeshError(path, f"the array has dtype {table.dtype}, expected numbers")
    if table.ndim != 2:
        raise MeshError(path, f"the array has shape {table.shape}, expected (N, 3) or (N, 6)")
    return _cloud_from_table(path, table.astype(np.float64), "columns")


def _cloud_from_table(path: Path, table: np.ndarray, what: str) -> RawSurface:
    if table.shape[1] not in (3, 6):
        raise MeshError(path, f"expected 3 (x y z) or 6 (x y z nx ny nz) {what}, found {table.shape[1]}")
    normals = np.ascontiguousarray(table[:, 3:6]) if table.shape[1] == 6 else None
    return RawSurface(np.ascontiguousarray(table[:, :3]), None, normals)


READERS = {
    "obj": _read_obj,
    "ply": _read_ply,
    "stl": _read_stl,
    "off": _read_off,
    "glb": _read_gltf,
    "gltf": _read_gltf,
    "npy": _read_npy,
}


# ------------------------------------------------------------------------------------ glTF through trimesh


def _read_trimesh(path: Path, data: bytes, fmt: str) -> tuple[RawSurface, int]:
    """Any trimesh-readable mesh; a scene is flattened with its transforms.

    Returns the surface and how many triangles its meshes have (each mesh once, however many nodes use it).
    """
    import trimesh

    if fmt == "gltf":  # a .gltf points at sibling buffer files: let trimesh resolve them from the path
        scene = trimesh.load_scene(str(path), process=False)
    else:
        scene = trimesh.load_scene(io.BytesIO(data), file_type=fmt, process=False)
    read = sum(len(g.faces) for g in scene.geometry.values() if isinstance(g, trimesh.Trimesh))
    vertices, faces, offset, skipped = [], [], 0, 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if not isinstance(geometry, trimesh.Trimesh):
            skipped += 1
            continue
        v = np.asarray(geometry.vertices, dtype=np.float64)
        if not np.array_equal(transform, np.eye(4)):
            v = trimesh.transform_points(v, transform)
        f = np.asarray(geometry.faces, dtype=np.int64).reshape(-1, 3)
        if np.linalg.det(transform[:3, :3]) < 0:  # a mirroring transform turns the winding inside out
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    units = "meters" if fmt in ("glb", "gltf") else scene.units  # glTF is metres by specification
    raw = RawSurface(
        np.concatenate(vertices) if vertices else np.zeros((0, 3)),
        np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
        units=units,
    )
    del scene, vertices, faces
    gc.collect()  # trimesh's scene graph holds reference cycles: free its copies of the arrays now
    if skipped:
        raw.warnings.append(f"{skipped} non-mesh geometries (lines or points) in the file were ignored")
    return raw, read

