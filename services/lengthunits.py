"""Names of length units: the spellings the preset's ``units`` keys accept and the files' words, each
with its short name and its size in millimetres. Kept apart from ``services.surface`` so that the preset
contract (and the API process) reads them without loading the readers."""

from __future__ import annotations

# millimetres per unit, by the short name the summary reports
MILLIMETRES = {"um": 1e-3, "mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "ft": 304.8}
# every accepted spelling (preset keys, and what readers and trimesh write in ``report["units"]``)
ALIASES = {
    "um": "um", "µm": "um", "micron": "um", "microns": "um", "micrometer": "um", "micrometers": "um",
    "micrometre": "um", "micrometres": "um",
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
    "in": "in", "inch": "in", "inches": "in",
    "ft": "ft", "foot": "ft", "feet": "ft",
}
UNIT_NAMES = tuple(ALIASES)  # what the preset's units keys accept


def short_name(name: str | None) -> str | None:
    """The short name (``"mm"``, ``"m"``, ...) of a unit's spelling; None for None or an unknown spelling."""
    if name is None:
        return None
    return ALIASES.get(str(name).strip().lower())
