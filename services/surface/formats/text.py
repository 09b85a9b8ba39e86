"""Whitespace-separated text parsed in whole-array passes: line ends made one, words counted, numbers
parsed at once, and the first word that is not a number named by its line (errors only)."""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import numpy as np

from services.errors import MeshError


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
    if np.dtype(dtype) == np.float64:
        values = _plain_decimals(text)
        if values is not None:
            return values
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy only warns when it stops at a word that is no number
            return np.fromstring(text, dtype=dtype, sep=" ")
    except (ValueError, Warning):
        return None


_POWERS_OF_TEN = np.array([10.0**k for k in range(23)])  # each exact in float64 (10**22 < 2**53 * 2**22)
_DECIMAL_BYTES = np.zeros(256, dtype=np.uint8)  # 1: a digit, 2: '-', 3: '.', 4: space, tab or line end
_DECIMAL_BYTES[ord("0"):ord("9") + 1] = 1
_DECIMAL_BYTES[[ord("-"), ord("."), ord(" "), ord("\t"), ord("\n")]] = [2, 3, 4, 4, 4]
_DECIMAL_BYTES.flags.writeable = False


def _plain_decimals(text: bytes) -> np.ndarray | None:
    """The words of ``text`` as float64 when every one is a plain decimal (``-12.0625``: digits, at most one
    point, a leading minus, no exponent) whose digits make an integer below 2**53; None otherwise (the caller
    parses it as before).

    Bit for bit what numpy's correctly rounded parse gives, at the cost of an integer parse: a word's digits
    without its point are an integer m below 2**53 (exact in float64) and its f digits after the point make
    its value m / 10**f, and for f <= 22 10**f is exact too, so the one division rounds the exact value
    correctly (Clinger's fast path, the one every correctly rounding strtod takes first). -0.0 keeps its sign.
    """
    a = np.frombuffer(text, dtype=np.uint8)
    kind = _DECIMAL_BYTES[a]
    if not kind.all():  # a letter (an exponent, inf, nan), a plus, another control byte: numpy's parse
        return None
    space = kind == 4
    edge = np.flatnonzero(np.diff(np.concatenate(([True], space, [True])).view(np.int8)))
    start, end = edge[0::2], edge[1::2]  # words: [start, end)
    minus, point = np.flatnonzero(kind == 2), np.flatnonzero(kind == 3)
    word_of_point = np.searchsorted(start, point, side="right") - 1
    if not space[minus[minus > 0] - 1].all():  # a minus inside a word ("1-2")
        return None
    if (np.diff(word_of_point) == 0).any():  # two points in a word (points and their words both ascend)
        return None
    negative = kind[start] == 2
    has_point = np.zeros(len(start), dtype=bool)
    has_point[word_of_point] = True
    digits = end - start - negative - has_point
    # ("-", ".", "-."; or 17 digits and more, as full-precision writers give: mostly not exact, numpy's parse)
    if len(start) == 0 or digits.min() < 1 or digits.max() > 16:
        return None
    fraction = np.zeros(len(start), dtype=np.int64)
    fraction[word_of_point] = end[word_of_point] - point - 1
    if fraction.max() > 22:
        return None
    mantissa = np.fromstring(a[kind != 3].tobytes(), dtype=np.int64, sep=" ")
    if len(mantissa) != len(start) or np.abs(mantissa).max() >= 2**53:  # (not exact in float64)
        return None
    values = mantissa / _POWERS_OF_TEN[fraction]
    values[negative & (mantissa == 0)] = -0.0
    return values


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
