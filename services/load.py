"""Load meshes and point clouds, check them, and refuse bad files clearly.

(Skeleton: the contract; the implementation is being written.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Surface:
    """One input: a triangle mesh, or a point cloud (``faces is None``).

    Attributes
    ----------
    path : str
        Where it came from (for messages).
    vertices : (V, 3) float64
        Vertex positions (mesh: only vertices that a face uses; cloud: the points).
    faces : (F, 3) int64 or None
        Triangles, after removing degenerate and duplicate faces; None for a point cloud.
    point_normals : (V, 3) float64 or None
        Unit normals of a point cloud (from the file, else estimated); None for a mesh.
    report : dict
        JSON-serialisable checks and warnings (see ``load_surface``).
    """

    path: str
    vertices: np.ndarray
    faces: np.ndarray | None
    point_normals: np.ndarray | None = None
    report: dict = field(default_factory=dict)

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding box's diagonal."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))


def load_surface(path: str | Path, *, max_bytes: int | None = None, max_elements: int | None = None) -> Surface:
    raise NotImplementedError
