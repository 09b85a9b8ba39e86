"""Point clouds read in chunks: the protocol every streamed scan reader implements.

A night's archive holds scans of tens to hundreds of millions of points; they are never held as Python
objects or read whole. A reader opens the file, checks its header, and hands out the points a chunk at a
time; it refuses (``MeshError`` naming the file) a body that disagrees with what the header declares, at
the latest when the last chunk is read.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class PointChunk:
    """Consecutive points of one scan.

    Attributes
    ----------
    points : (n, 3) float64
        Positions in the source's ``units``, any pose in the file already applied.
    normals : (n, 3) float64 or None
        Unit normals where the file has them.
    colors : (n, 3) uint8 or None
        RGB where the file has it.
    intensity : (n,) float32 or None
        Return intensity where the file has it, as written.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    intensity: np.ndarray | None = None


class PointSource(Protocol):
    """A scan on disk that can be read a chunk at a time."""

    path: str
    count: int  # points the file declares, over all its scans
    units: str | None  # as the file declares them ("meters", "millimeters", ...), None where it does not

    def chunks(self, size: int) -> Iterator[PointChunk]:
        """Yield the points in file order, at most ``size`` per chunk, ``count`` in all."""
        ...
