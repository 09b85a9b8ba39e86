"""When a scan is streamed (:func:`wants_streaming`), and why a streamed run would not be exact
(:func:`refusal`, before the reference is read): the run refuses those in one line rather than measure
something else. A reference's regions and a CAD nominal's tessellation deflection are streamed as in the
in-memory run (``services.regions.RegionTally``, the bounds widened by the deflection)."""

from __future__ import annotations

from pathlib import Path

from services.presets import Preset
from services.surface.streamed import declared_points

NAME = "actual_to_reference"
"""The one direction a streamed run measures."""


def wants_streaming(actual: str | Path, preset: Preset) -> bool:
    """Whether ``actual`` is streamed: a point cloud a source reads in chunks, of more than
    ``streaming.threshold`` points (any size with ``streaming.enabled`` true; never with false)."""
    if preset.streaming.enabled is False:
        return False
    count = declared_points(actual)
    return count is not None and (bool(preset.streaming.enabled) or count > preset.streaming.threshold)


def refusal(preset: Preset, points: int) -> str | None:
    """Why ``preset`` cannot be run exactly on a streamed scan of ``points`` points (None: it can)."""
    if preset.directions != NAME:
        return (f"directions={preset.directions}: the reference->actual distances need an index over all "
                f"{points:,} points of the streamed scan, which is not built in bounded memory; measure "
                "directions=actual_to_reference, or set streaming.enabled=false to read the scan whole")
    if preset.distance.cone_angle is not None:
        return ("distance.cone_angle: the cone needs the scan's normals, estimated from neighbours over the "
                "whole scan; a streamed scan has none (set streaming.enabled=false to read it whole)")
    if preset.alignment.mode != "none":
        return (f"alignment.mode={preset.alignment.mode}: the fit needs the whole scan; align it first, or set "
                "streaming.enabled=false to read it whole")
    return None

