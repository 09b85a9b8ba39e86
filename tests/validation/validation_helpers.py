"""Independent references for the validation tests and bench/metro_agreement.py.

MeshLab's Metro driven through pymeshlab, exact closed-form distances, and small mesh writers. Nothing
here imports the engine under test: these are the yardsticks.

Facts about pymeshlab's ``get_hausdorff_distance`` (2025.7), measured (see docs/validation.md):

- ``sampledmesh`` is the mesh the samples are drawn on, ``targetmesh`` the one the distances go to.
- ``savesample=True`` adds two layers, labelled "Hausdorff Sample Point" (points on the sampled mesh)
  and "Hausdorff Closest Points" (their partners on the target); both carry the distance as the
  vertex scalar. Pick them by label: their ids depend on how many meshes the set already holds.
- The per-sample scalars and coordinates are float64 (not float32-representable, and the scalar
  equals ``|sample - closest|`` to 4e-15); the returned ``mean``/``RMS``/``max`` are rounded to float32.
- ``maxdist`` silently drops samples farther than it (default 50% of the diagonal): set it large and
  check ``n_samples``.
- The random generator is process-global with a fixed start: a fresh process repeats its samples,
  successive calls in one process draw new ones. There is no seed parameter.
- Its closest-point search is not always exact: a few samples per million (ogre, fandisk) get a face
  that is not the nearest, up to 2.3e-5 of the diagonal too far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Noisy copies: vertex noise of RMS 0.1% of the diagonal, seeded; named "<stem>-noisy.obj".
NOISY_FRACTION, NOISY_SEED = 1e-3, 2


def noisy_name(name: str) -> str:
    return f"{Path(name).stem}-noisy.obj"


# Per sample, on Metro's own points: |ours - Metro| <= PER_SAMPLE_RELATIVE * Metro + PER_SAMPLE_FLOOR * diagonal.
# Both sides are float64, but Metro's value carries an absolute rounding of eps x coordinates (a few 1e-16
# of the diagonal; ours equals libigl's AABB to 4e-16 of the diagonal): relative 1e-6 cannot hold below
# ~1e-9 of the diagonal (thousands of fandisk samples lie on the target, Metro says exactly 0). The floor
# is 1000x that rounding and 1e6 below the engine's 1e-6-of-the-diagonal claim.
PER_SAMPLE_RELATIVE, PER_SAMPLE_FLOOR = 1e-6, 1e-12

SAMPLE_LAYER = "Hausdorff Sample Point"
CLOSEST_LAYER = "Hausdorff Closest Points"


@dataclass
class MetroRun:
    """One direction of Metro: samples drawn on ``sampled``, distances to ``target``.

    Attributes
    ----------
    mean, rms, max : float
        Metro's own figures as it returns them (float32-rounded).
    count : int
        Samples Metro counted (``n_samples``).
    points, closest : (N, 3) float64 or None
        The sample points and their closest points on the target (with ``save_samples``).
    distances : (N,) float64 or None
        Metro's per-sample distances (with ``save_samples``).
    """

    mean: float
    rms: float
    max: float
    count: int
    points: np.ndarray | None = None
    closest: np.ndarray | None = None
    distances: np.ndarray | None = None


def run_metro(sampled: str | Path, target: str | Path, count: int, *, save_samples: bool = False) -> MetroRun:
    """Run Metro with face sampling only (no vertex or edge samples), ``count`` samples on ``sampled``.

    Face sampling only, because Metro's vertex sampling also counts vertices that no face uses
    (stanford-bunny.obj has 1,113 of them), which a surface comparison must not.
    """
    import pymeshlab

    meshes = pymeshlab.MeshSet()
    meshes.load_new_mesh(str(target))
    meshes.load_new_mesh(str(sampled))
    reach = 4 * max(meshes.mesh(i).bounding_box().diagonal() for i in (0, 1))
    figures = meshes.get_hausdorff_distance(
        sampledmesh=1, targetmesh=0, savesample=save_samples, samplevert=False, sampleedge=False,
        samplefauxedge=False, sampleface=True, samplenum=count, maxdist=pymeshlab.PureValue(reach),
    )
    run = MetroRun(float(figures["mean"]), float(figures["RMS"]), float(figures["max"]), int(figures["n_samples"]))
    if save_samples:
        layers = {meshes.mesh(i).label(): meshes.mesh(i) for i in range(meshes.mesh_number())}
        run.points = np.array(layers[SAMPLE_LAYER].vertex_matrix(), dtype=np.float64)
        run.closest = np.array(layers[CLOSEST_LAYER].vertex_matrix(), dtype=np.float64)
        run.distances = np.array(layers[SAMPLE_LAYER].vertex_scalar_array(), dtype=np.float64)
    return run


def standard_errors(distances: np.ndarray) -> dict[str, float]:
    """Standard errors of the mean and of the RMS of i.i.d. samples (the RMS one by the delta method)."""
    distances = np.abs(np.asarray(distances, dtype=np.float64))
    n = len(distances)
    rms = math.sqrt(float(np.mean(distances**2)))
    return {
        "mean": float(np.std(distances)) / math.sqrt(n),
        "rms": float(np.std(distances**2)) / math.sqrt(n) / (2 * rms) if rms > 0 else 0.0,
    }


def agreement_bound(metro_value: float, ours_se: float, metro_se: float, *, relative: float = 0.01,
                    sigmas: float = 5.0) -> float:
    """How far two independent Monte-Carlo estimates of one figure may honestly differ.

    1% of Metro's value, unless the sampling noise of the two estimates alone exceeds that: a heavy
    tail (fandisk-20pct's far faces) makes Metro disagree with itself by 3% at a million samples,
    and no engine can beat its reference's own noise. Then ``sigmas`` combined standard errors.
    """
    return max(relative * abs(metro_value), sigmas * math.hypot(ours_se, metro_se))


def on_triangles(points: np.ndarray, triangles: np.ndarray, tolerance: float) -> np.ndarray:
    """Whether each point lies on its triangle (within ``tolerance``, a length).

    Parameters
    ----------
    points : (N, 3) float64
    triangles : (N, 3, 3) float64, the corners of each point's triangle (non-degenerate)

    Returns
    -------
    (N,) bool: off the plane by at most ``tolerance`` and inside the triangle grown by ``tolerance``.
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    normal = np.cross(b - a, c - a)
    twice_area = np.linalg.norm(normal, axis=1)
    normal = normal / twice_area[:, None]
    offset = points - a
    height = np.einsum("ij,ij->i", offset, normal)
    foot = points - height[:, None] * normal
    # Signed distance of the foot to each edge line, positive inside.
    inside = np.full(len(points), np.inf)
    for start, end in ((a, b), (b, c), (c, a)):
        edge = end - start
        inward = np.cross(normal, edge) / np.linalg.norm(edge, axis=1)[:, None]
        inside = np.minimum(inside, np.einsum("ij,ij->i", foot - start, inward))
    return (np.abs(height) <= tolerance) & (inside >= -tolerance)


def noisy_copy(source: str | Path, destination: str | Path, *, fraction: float = 1e-3, seed: int = 0) -> Path:
    """Write ``source`` (an OBJ) with every vertex position moved by Gaussian noise, same faces.

    The displacement's RMS length is ``fraction`` of the bounding-box diagonal. Vertices at the same
    position (texture seams) move together, so the copy gets no cracks.
    """
    import trimesh

    mesh = trimesh.load(str(source), process=False, force="mesh")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    diagonal = float(np.linalg.norm(np.ptp(vertices[np.unique(mesh.faces)], axis=0)))
    unique, inverse = np.unique(vertices, axis=0, return_inverse=True)
    rng = np.random.default_rng(seed)
    noise = rng.normal(scale=fraction * diagonal / math.sqrt(3), size=unique.shape)
    return write_obj(destination, vertices + noise[inverse.reshape(-1)], np.asarray(mesh.faces))


def write_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a triangle mesh as OBJ with round-trip precision (17 significant digits)."""
    path = Path(path)
    with path.open("w") as out:
        np.savetxt(out, np.asarray(vertices, dtype=np.float64), fmt="v %.17g %.17g %.17g")
        np.savetxt(out, np.asarray(faces, dtype=np.int64) + 1, fmt="f %d %d %d")
    return path


def grid_rectangle(half_u: float, half_v: float, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat rectangle ``[-half_u, half_u] x [-half_v, half_v]`` in z=0, ``cells`` squares a side, normal +z."""
    u = np.linspace(-half_u, half_u, cells + 1)
    v = np.linspace(-half_v, half_v, cells + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    vertices = np.column_stack([uu.ravel(), vv.ravel(), np.zeros(uu.size)])
    index = np.arange(uu.size).reshape(uu.shape)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return vertices, faces


def rectangle_distance(points: np.ndarray, rotation: np.ndarray, origin: np.ndarray,
                       half_u: float, half_v: float) -> np.ndarray:
    """Exact signed distance from points to a rectangle placed by ``x = rotation @ local + origin``.

    The rectangle is ``[-half_u, half_u] x [-half_v, half_v]`` in its local z=0 plane, normal local +z;
    the sign is that of the local z coordinate (the side the closest face looks to).

    Returns
    -------
    (N,) float64
    """
    local = (np.asarray(points, dtype=np.float64) - origin) @ rotation
    du = np.maximum(np.abs(local[:, 0]) - half_u, 0.0)
    dv = np.maximum(np.abs(local[:, 1]) - half_v, 0.0)
    return np.sign(local[:, 2]) * np.sqrt(du**2 + dv**2 + local[:, 2] ** 2)


def box_distance(points: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """Exact signed distance (positive outside) from points to the surface of the box ``[-h, h]``.

    Outside, the distance is the length of the per-axis excess (the closest point may be a corner or an
    edge); inside, the distance to the nearest face.

    Returns
    -------
    (N,) float64
    """
    excess = np.abs(np.asarray(points, dtype=np.float64)) - np.asarray(half_extents, dtype=np.float64)
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=1)
    inside = np.minimum(excess.max(axis=1), 0.0)
    return outside + inside


def subdivided_box(half_extents: np.ndarray, subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented triangulated box ``[-h, h]``, each face split ``4**subdivisions`` times."""
    import trimesh

    mesh = trimesh.creation.box(extents=2 * np.asarray(half_extents, dtype=np.float64))
    for _ in range(subdivisions):
        mesh = mesh.subdivide()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def sphere_shell(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
    """Radii ``(inner, outer)`` of a shell around the origin that holds every point of a triangle mesh.

    A point of a triangle is no nearer the origin than the triangle's plane and no farther than its
    farthest vertex: ``inner`` is the smallest distance from the origin to a face plane, ``outer`` the
    largest vertex radius. For an icosphere of radius r (vertices on the true sphere) ``outer`` is r and
    ``r - inner`` is the faceting error, r(1 - cos) of the largest face's angular radius.
    """
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    inner = float(np.min(np.abs(np.einsum("ij,ij->i", normals, a))))
    outer = float(np.max(np.linalg.norm(vertices, axis=1)))
    return inner, outer
