"""Section plots: where a plane cuts the surfaces, the nominal's outline and the actual's, coloured.

Each plane of ``report.sections`` cuts every meshed surface of the picture (``trimesh.intersections.mesh_plane``);
a coloured surface's segments take the colour of the face they cross (the face's colour step, as in the
views and the legend), a context surface's are drawn dark grey. A point cloud contributes its points within
half a percent of the scene's diagonal of the plane, coloured by their distance.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import trimesh
from matplotlib.collections import LineCollection

from services.picture.legend import agg_figure
from services.picture.plan import Picture
from services.presets import SectionPlane

CONTEXT_RGB = (0.25, 0.25, 0.25)
SLAB = 0.005  # share of the diagonal: a cloud's points this near the plane are in the section


@dataclass
class Section:
    """One section's plot and what it cut: ``segments`` per surface role."""

    origin: tuple[float, float, float]
    normal: tuple[float, float, float]
    png: bytes
    segments: dict[str, int]


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes (u, v) for a plane of ``normal``, u as near the scene's x as it gets."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    seed = np.eye(3)[int(np.argmin(np.abs(n)))] if abs(n[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
    u = seed - np.dot(seed, n) * n
    u /= np.linalg.norm(u)
    return np.array([u, np.cross(n, u)])


def section_plots(picture: Picture, planes: list[SectionPlane]) -> list[Section]:
    """One plot per plane, in the plane's (u, v) coordinates (units of the inputs, equal aspect)."""
    return [_section(picture, plane) for plane in planes]


def _section(picture: Picture, plane: SectionPlane) -> Section:
    origin, normal = np.asarray(plane.origin, float), np.asarray(plane.normal, float)
    normal = normal / np.linalg.norm(normal)
    basis = plane_basis(normal)
    diagonal = float(np.linalg.norm(np.ptp(picture.bounds, axis=0)))
    fig = agg_figure((7, 4.2))
    ax = fig.subplots()
    counts: dict[str, int] = {}
    for part in picture.surfaces:
        if part.faces is None:
            near = np.abs((part.vertices - origin) @ normal) <= SLAB * diagonal
            uv = (part.vertices[near] - origin) @ basis.T
            steps = picture.scale.step(part.vertex_distance[near])
            ax.scatter(uv[:, 0], uv[:, 1], s=2, c=picture.step_rgb(steps), label=part.role)
            counts[part.role] = int(near.sum())
            continue
        mesh = trimesh.Trimesh(part.vertices, part.faces, process=False)
        lines, faces = trimesh.intersections.mesh_plane(mesh, normal, origin, return_faces=True)
        counts[part.role] = len(lines)
        if not len(lines):
            continue
        uv = (lines - origin) @ basis.T
        if part.coloured:
            colours = picture.step_rgb(part.face_step[faces])
            width, style, order = 3.0, "solid", 2
        else:  # a thin dashed line over the coloured one: both stay visible where they coincide
            colours = np.tile(CONTEXT_RGB, (len(lines), 1))
            width, style, order = 0.8, "dashed", 3
        role = "nominal (reference)" if part.role == "reference" else part.role
        ax.add_collection(LineCollection(uv, colors=colours, linewidths=width, linestyles=style, label=role,
                                         zorder=order))
    ax.autoscale()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("u " + _axis_text(basis[0]))
    ax.set_ylabel("v " + _axis_text(basis[1]))
    ax.set_title(f"section through ({_numbers(origin)}), normal ({_numbers(normal)})", fontsize=9)
    if any(counts.values()):
        ax.legend(fontsize=7, loc="upper right")
    else:
        ax.text(0.5, 0.5, "the plane does not cut the part", transform=ax.transAxes, ha="center")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=130)
    return Section(plane.origin, plane.normal, buffer.getvalue(), counts)


def _numbers(v: np.ndarray) -> str:
    return ", ".join(f"{x:.4g}" for x in v)


def _axis_text(axis: np.ndarray) -> str:
    return f"along ({_numbers(np.round(axis, 4) + 0.0)})"
