"""OBJ: the plainest files (``v``/``f`` lines only) in a few passes, any polygonal OBJ by the general reader."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface, _check_declared, _fan, _used_only
from services.surface.formats.text import _count_words, _numbers, _parse_numbers, _text_lines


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
