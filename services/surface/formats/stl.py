"""STL, ASCII (several solids too) and binary (a header starting with 'solid' told apart by its size)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface, _check_declared
from services.surface.formats.text import _count_words, _numbers, _text_lines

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
