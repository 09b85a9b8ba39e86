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
