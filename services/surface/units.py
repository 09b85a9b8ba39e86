"""Length units of the inputs: their names, where they come from, and the actual converted to the reference's.

A file says its unit where its format does (glTF and E57: metres by specification; LAS: metres unless its
coordinate-system record names another linear unit; 3MF: its ``unit`` attribute; STEP: its length unit);
elsewhere the preset's ``units.reference`` / ``units.actual`` say it. A preset key that contradicts the
unit a file declares is refused, not preferred: one of the two is wrong and the user has to say which.

When both units are known and differ, the actual is scaled into the reference's unit before alignment
and sampling, so every length of the summary (distances, tolerance band, scale) is in the reference's
unit (``units.figures``). An input whose unit is known on neither side is taken to be in the other
input's unit. The likely-mistake rule: when the unit of at least one input is unknown and the ratio of
the two inputs' bounding-box diagonals (actual over reference, after any conversion) lies outside
[1/300, 300], a warning names the ratio: a part scanned in metres against a nominal in millimetres is
1000x off, while a partial scan of a part rarely differs from its nominal's size by more than 300x.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from services.errors import MeshError
from services.lengthunits import MILLIMETRES, short_name

if TYPE_CHECKING:
    from services.surface.load import Surface

SUSPICIOUS_RATIO = 300.0  # diagonals further apart than this (either way) with a unit unknown: warned about


def convert_units(surfaces: dict[str, Surface], reference_key: str | None,
                  actual_key: str | None) -> tuple[dict[str, Surface], dict, list[str]]:
    """Each input's unit settled, and the actual scaled into the reference's unit.

    Parameters
    ----------
    surfaces : {"reference": Surface, "actual": Surface}, as loaded (``report["units"]`` is the file's word)
    reference_key, actual_key : the preset's ``units.reference`` / ``units.actual`` (any spelling), or None

    Returns
    -------
    surfaces : the same, the actual replaced by a scaled copy where its unit differs from the reference's
    block : the summary's ``units``: ``reference``, ``actual`` and ``figures`` (short names, None where
        unknown), ``scale_applied`` (what the actual's coordinates were multiplied by), ``sources`` (per
        input "file", "preset" or None)
    warnings : the likely-unit-mistake warning, if any

    Raises
    ------
    MeshError
        A preset key contradicting the unit its file declares.
    """
    units, sources = {}, {}
    for role, key in (("reference", reference_key), ("actual", actual_key)):
        surface = surfaces[role]
        declared, given = short_name(surface.report.get("units")), short_name(key)
        if declared and given and declared != given:
            raise MeshError(surface.path, f"the file declares its unit as {declared} but units.{role}={key!r}: "
                                          f"remove units.{role} or correct it")
        units[role] = declared or given
        sources[role] = "file" if declared else ("preset" if given else None)
    factor = 1.0
    if units["reference"] and units["actual"] and units["reference"] != units["actual"]:
        factor = MILLIMETRES[units["actual"]] / MILLIMETRES[units["reference"]]
        surfaces = {**surfaces, "actual": scaled(surfaces["actual"], factor)}
    block = {"reference": units["reference"], "actual": units["actual"],
             "figures": units["reference"] or units["actual"], "scale_applied": factor, "sources": sources}
    warnings = []
    if not (units["reference"] and units["actual"]):
        ratio = surfaces["actual"].diagonal / max(surfaces["reference"].diagonal, np.finfo(float).tiny)
        if not 1.0 / SUSPICIOUS_RATIO <= ratio <= SUSPICIOUS_RATIO:
            unknown = " and ".join(role for role in ("reference", "actual") if not units[role])
            warnings.append(f"the actual's bounding box is {ratio:.3g} times the reference's and the unit of the "
                            f"{unknown} is not known: likely a unit mistake (set units.reference / units.actual)")
    return surfaces, block, warnings


def scaled(surface: Surface, factor: float) -> Surface:
    """A copy of ``surface`` with its coordinates multiplied by ``factor`` (normals unchanged), its report's
    lengths (bbox, area, volume) converted alike and ``scale_applied`` noted."""
    report: dict = dict(surface.report, scale_applied=factor)
    bbox = report.get("bbox")
    if isinstance(bbox, dict):
        report["bbox"] = {key: (np.asarray(value) * factor).tolist() if key != "diagonal" else value * factor
                          for key, value in bbox.items()}
    if report.get("area") is not None:
        report["area"] = report["area"] * factor ** 2
    if report.get("volume") is not None:
        report["volume"] = report["volume"] * factor ** 3
    return dataclasses.replace(surface, vertices=surface.vertices * factor, report=report)
