"""Per-sample distances: exact point-to-surface (compiled BVH) and sample-to-sample (kd-tree).

(Skeleton: the contract; the implementation is being written.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass
class DistanceResult:
    """Per-query results.

    Attributes
    ----------
    distance : (N,) float64
        Distance to the partner; signed (positive outside) when asked; NaN where no partner.
    closest : (N, 3) float64
        The partner point; NaN where none.
    index : (N,) int64
        The partner's triangle (surface mode) or sample index (samples mode); -1 where none.
    """

    distance: np.ndarray
    closest: np.ndarray
    index: np.ndarray


def surface_distances(
    queries: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    signed: bool = False,
    query_normals: np.ndarray | None = None,
    cone_angle: float | None = None,
    max_distance: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> DistanceResult:
    raise NotImplementedError


def sample_distances(
    queries: np.ndarray,
    targets: np.ndarray,
    *,
    metric: str = "euclidean",
    signed: bool = False,
    target_normals: np.ndarray | None = None,
    query_normals: np.ndarray | None = None,
    cone_angle: float | None = None,
    max_distance: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> DistanceResult:
    raise NotImplementedError
