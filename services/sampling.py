"""Dense, area-weighted surface sampling with a normal per sample.

(Skeleton: the contract; the implementation is being written.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .load import Surface


@dataclass
class Samples:
    """Samples on one surface.

    Attributes
    ----------
    points : (N, 3) float64
    normals : (N, 3) float64, unit length
    face : (N,) int64, the face each sample lies on; -1 for vertex samples and cloud points
    requested : int, the count asked for (after density -> count)
    """

    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    requested: int

    def __len__(self) -> int:
        return len(self.points)


def sample_surface(
    surface: Surface,
    *,
    count: int | None = None,
    density: float | None = None,
    seed: int = 0,
    include_vertices: bool = False,
) -> Samples:
    raise NotImplementedError
