"""Declarative comparison presets: the pydantic model, the built-ins, and their resolution.

A preset is a JSON document. It may ``extend`` a built-in preset and override single keys; the
result is validated against :class:`Preset`, which rejects unknown keys by name. Resolution
order: built-in base <- user preset <- overrides (``--set`` on the CLI, ``overrides`` in a job).

The key names below are a public contract (integrators store them in their MES and night jobs):
keep them, add beside them.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator, model_validator

from services import limits as work_limits
from services.alignment.rigid import AXES, rigidity_problem
from services.errors import AbstandInputError, PresetError
from services.lengthunits import UNIT_NAMES

PRESET_VERSION: Final = 1
# Counts are integers as written: lax validation would take the JSON float 1e12 (or 200000.0) as an int.
Int = Annotated[int, Strict()]
UnitName = Literal[UNIT_NAMES]  # type: ignore[valid-type]  # length units: services.lengthunits.ALIASES


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class Sampling(_Section):
    count: Int | None = Field(200_000, ge=1, description="Samples per surface.")
    density: float | None = Field(
        None, gt=0, description="Samples per unit area; the alternative to count (set count to null)."
    )
    seed: Int = Field(0, ge=0, description="Random seed; same inputs + preset give the same numbers.")
    include_vertices: bool = Field(False, description="Also use every vertex that a face uses as a sample.")

    @model_validator(mode="after")
    def _count_or_density(self) -> Sampling:
        if (self.count is None) == (self.density is None):
            raise ValueError("set exactly one of sampling.count and sampling.density (the other to null)")
        return self


class Distance(_Section):
    mode: Literal["surface", "samples"] = Field(
        "surface",
        description="surface: exact distance to the other surface's triangles; "
        "samples: nearest of the other surface's samples (kd-tree, the ABSTAND paper's method).",
    )
    metric: Literal["euclidean", "maximum", "sum"] = Field(
        "euclidean", description="Point metric; maximum (Chebyshev) and sum (Manhattan) need mode=samples."
    )
    signed: bool = Field(False, description="Positive outside the other surface, negative inside.")
    cone_angle: float | None = Field(
        None, gt=0, lt=90, description="Half-angle (degrees) of the double cone around each sample's normal."
    )
    lower_bound: float | None = Field(None, ge=0, description="Exclude |distance| below this (counted).")
    upper_bound: float | None = Field(None, gt=0, description="Exclude |distance| above this (counted).")
    bounds_unit: Literal["absolute", "diagonal"] = Field(
        "absolute", description="Bounds in the input's units, or as a fraction of the reference's bbox diagonal."
    )

    def absolute_bounds(self, diagonal: float) -> tuple[float | None, float | None]:
        """(lower, upper) bound in the input's units; ``diagonal`` is the comparison's scale (``summary.scale``)."""
        factor = diagonal if self.bounds_unit == "diagonal" else 1.0
        return (
            None if self.lower_bound is None else self.lower_bound * factor,
            None if self.upper_bound is None else self.upper_bound * factor,
        )

    @model_validator(mode="after")
    def _consistent(self) -> Distance:
        if self.metric != "euclidean" and self.mode != "samples":
            raise ValueError(f"distance.metric={self.metric!r} needs distance.mode='samples'")
        if self.lower_bound is not None and self.upper_bound is not None and self.lower_bound >= self.upper_bound:
            raise ValueError("distance.lower_bound must be below distance.upper_bound")
        return self


class Statistics(_Section):
    percentiles: list[float] = Field(
        default_factory=list, description="Extra percentiles (0..100) to report beside p50/p75/p90."
    )
    certify: bool = Field(
        False, description="Refine the bounds of the max distance over the whole surface (bounds.max) until "
        "upper - lower < certify_epsilon: a Hausdorff distance with a guarantee (services.certify)."
    )
    certify_epsilon: float = Field(
        1e-4, gt=0, lt=1, description="The gap statistics.certify closes to, as a fraction of the bbox diagonal."
    )
    confidence: float = Field(
        0.95, ge=0.5, lt=1, description="Confidence of the interval of the share in tolerance (Clopper-Pearson)."
    )

    @field_validator("percentiles")
    @classmethod
    def _in_range(cls, values: list[float]) -> list[float]:
        for value in values:
            if not 0 <= value <= 100:
                raise ValueError(f"percentile {value} is outside 0..100")
        return sorted(set(values))


class Histogram(_Section):
    bins: Int = Field(32, ge=1, le=10_000)
    range: tuple[float, float] | None = Field(None, description="[low, high]; null = automatic.")
    signed: bool | None = Field(None, description="Bin signed distances; null = follow distance.signed.")

    @field_validator("range")
    @classmethod
    def _ordered(cls, value):
        if value is not None and not value[0] < value[1]:
            raise ValueError("histogram.range must be [low, high] with low < high")
        return value


class Tolerance(_Section):
    lower: float = Field(description="Lowest allowed signed deviation (usually negative).")
    upper: float = Field(description="Highest allowed signed deviation.")
    min_share: float = Field(1.0, ge=0, le=1, description="Share of samples that must be in tolerance to pass.")

    @model_validator(mode="after")
    def _ordered(self) -> Tolerance:
        if not self.lower < self.upper:
            raise ValueError("tolerance.lower must be below tolerance.upper")
        return self


class ReferencePoint(_Section):
    name: str = Field(description="The point's name (as on the drawing).")
    reference: tuple[float, float, float] = Field(description="Nominal position, reference frame.")
    actual: tuple[float, float, float] = Field(description="The measured position, actual frame.")
    axes: str = Field("xyz", description="The reference axes this point fixes: a non-empty subset of 'xyz'.")

    @field_validator("axes")
    @classmethod
    def _axes(cls, value: str) -> str:
        if not value or set(value) - set("xyz") or len(set(value)) != len(value):
            raise ValueError(f"axes must be a non-empty subset of 'xyz' without repeats, got {value!r}")
        return value


class Alignment(_Section):
    mode: Literal["none", "best_fit", "reference_points", "transform"] = Field(
        "none", description="none: the inputs share a frame; best_fit: trimmed point-to-plane fit on the exact "
        "distances; reference_points: RPS (3-2-1); transform: apply alignment.transform.")
    initial: Literal["none", "moments", "global"] = Field(
        "none", description="The coarse pose before best_fit: none (identity or alignment.transform), moments "
        "(centroids and principal axes), global (any start pose: moments with every symmetric candidate); "
        "unused with mode=none.")
    locked: list[Literal["tx", "ty", "tz", "rx", "ry", "rz"]] = Field(
        default_factory=list, description="Degrees of freedom best_fit holds at the start pose: translations "
        "of the reference's bounding-box centre along, and rotation-vector components about, the reference "
        "axes (rotations turn about that centre).")
    trim: float = Field(0.0, ge=0.0, le=0.5, description="Fraction of the worst residuals left out in each "
                        "iteration (partial scans, outliers).")
    trim_mode: Literal["fixed", "adaptive"] = Field(
        "fixed", description="How alignment.trim is read: fixed (exactly that fraction of the worst residuals "
        "left out) or adaptive (the residuals beyond 3 robust standard deviations, from their median absolute "
        "value, left out, but never more than the fraction alignment.trim).")
    max_iterations: int = Field(100, ge=1, le=10_000, description="Iterations of best_fit in all.")
    tolerance: float = Field(1e-9, gt=0.0, lt=1.0, description="best_fit has converged when a step moves no "
                             "point by more than this fraction of the reference's bounding-box diagonal.")
    transform: list[list[float]] | None = Field(
        None, description="4x4 row-major rigid motion, actual -> reference coordinates (a fixture's known pose): "
        "applied by mode=transform, the start pose of best_fit.")
    reference_points: list[ReferencePoint] = Field(default_factory=list, description="RPS points: each "
                                                   "{name, reference, actual, axes}.")

    @field_validator("locked")
    @classmethod
    def _order(cls, value: list[str]) -> list[str]:
        return [name for name in AXES if name in value]

    @field_validator("transform")
    @classmethod
    def _rigid(cls, value):
        if value is not None:
            problem = rigidity_problem(value)
            if problem:
                raise ValueError(problem)
        return value

    @model_validator(mode="after")
    def _meaningful(self) -> Alignment:
        if self.mode == "transform" and self.transform is None:
            raise ValueError("alignment.mode='transform' applies alignment.transform: set it (4x4, row-major)")
        if self.mode == "best_fit" and len(self.locked) == len(AXES):
            raise ValueError("alignment.locked holds all six degrees of freedom: a best fit would not move; "
                             "use mode='transform' or 'none'")
        # mode 'none' switches the alignment off whatever else the section says, so that
        # `--set alignment.mode=none` turns off a preset's alignment (scan-to-cad's initial='global' included)
        if self.initial != "none" and self.mode not in ("best_fit", "none"):
            raise ValueError(f"alignment.initial={self.initial!r} is the coarse pose of mode='best_fit'")
        if self.initial != "none" and self.locked:
            raise ValueError("alignment.locked holds axes of the start pose, alignment.initial searches all "
                             "poses: use initial='none' (and alignment.transform as the start) with locked")
        if self.initial != "none" and self.transform is not None:
            raise ValueError("alignment.transform is best_fit's start pose and alignment.initial finds one: "
                             "set one of them")
        if self.mode == "reference_points":
            if not self.reference_points:
                raise ValueError("alignment.mode='reference_points' needs alignment.reference_points")
            from services.alignment.rps import check_determined

            try:
                check_determined([p.model_dump() for p in self.reference_points])
            except AbstandInputError as exc:
                raise ValueError(str(exc).removeprefix("alignment.reference_points: ")) from None
        return self


class Cad(_Section):
    deflection: float | None = Field(
        None, gt=0, description="Largest distance between a facet and the CAD surface when a STEP or IGES nominal "
        "is tessellated, in its units (millimetres); null = a tenth of the tolerance band's narrower side, else "
        "1e-4 of the part's bounding-box diagonal. The verdict's bounds are widened by it.")
    angular_deflection: float = Field(
        20.0, gt=0, le=90, description="Largest angle (degrees) between the normals of neighbouring facets of a "
        "tessellated CAD nominal.")


# --- visual sections (owned by the picture: services/visual, services/export) -------------------------


class Color(_Section):
    map: str = Field(
        "black-body",
        description="Colour map of the colour-coded surface: black-body (fire), isoluminant, isoluminant-cm, "
        "neutral (gray), diverging, coolwarm, viridis, rainbow (never a default), tolerance (in-band grey, "
        "signal colours outside tolerance.lower/upper), or any colorcet/matplotlib name.",
    )
    glyph_map: str | None = Field(None, description="Colour map of the glyphs; null = same as map.")
    neutral_map: str = Field(
        "neutral", description="Where single-colour geometry (context, excluded) takes its colour from, when one "
        "of its colours is far (CIELAB) from the active scale; else the farthest sRGB colour is used."
    )
    range: Literal["auto", "symmetric", "robust"] | tuple[float, float] = Field(
        "auto", description="auto: the data (from 0 when unsigned); symmetric: about zero; robust: the 1st to "
        "the 99th percentile (from 0 when unsigned), values beyond in the end colours and counted; or "
        "[low, high]. Automatic ranges are widened to round ticks."
    )
    steps: Int = Field(16, ge=2, le=256, description="Number of discrete colour steps (one material each).")

    @field_validator("range")
    @classmethod
    def _ordered(cls, value):
        if not isinstance(value, str) and not value[0] < value[1]:
            raise ValueError("color.range must be auto, symmetric, robust or [low, high] with low < high")
        return value

    @field_validator("map", "glyph_map", "neutral_map")
    @classmethod
    def _known_map(cls, value):
        # fail at validation, not after the distances
        from services.colormaps import colormap

        if value is not None:
            try:
                colormap(value)
            except PresetError as exc:
                raise ValueError(str(exc).split(": ", 1)[1]) from None
        return value


class Transparency(_Section):
    mode: Literal["alpha", "wireframe", "none"] = Field(
        "alpha", description="alpha: material opacity (d/Tr, glTF BLEND); wireframe: in the OBJ each translucent "
        "triangle becomes three edge quads covering its opacity's share of its area; none: all opaque."
    )
    reference_alpha: float = Field(0.15, ge=0, le=1, description="Opacity of neutral reference context.")
    by_signed_distance: bool = Field(False, description="Inside opaque, outside transparent (symmetric).")
    levels: Int = Field(4, ge=1, le=32, description="Number of distinct transparency values.")
    outside_alpha: float = Field(
        0.3, gt=0, le=1, description="Opacity of the farthest outside faces when by_signed_distance."
    )


class Glyphs(_Section):
    count: Int = Field(0, ge=0, description="Distance glyphs per direction; 0 = none.")
    shape: Literal["cylinder", "prism"] = Field(
        "cylinder", description="cylinder: `sides` sides (8 or more look round); prism: 3 to 6 sides, fewer polygons."
    )
    sides: Int = Field(8, ge=3, le=64, description="Sides at most; fewer when export.polygon_budget needs it.")
    radius: float | None = Field(None, gt=0, description="Glyph radius; null = automatic from the scene size.")

    @model_validator(mode="after")
    def _prism_sides(self) -> Glyphs:
        if self.shape == "prism" and self.sides > 6:
            raise ValueError("glyphs.sides: a prism has 3 to 6 sides; use glyphs.shape=cylinder for more")
        return self


class Legend(_Section):
    title: str = Field("Distance", max_length=200)  # drawn on every picture: a bounded line, not a page
    units: str = Field("", max_length=40, description="Units shown on the legend; empty = the inputs' units if "
                       "declared, else 'input units'.")
    ticks: Int = Field(5, ge=2, le=20, description="Approximate number of round tick values.")


class Export(_Section):
    formats: list[Literal["obj", "ply", "glb", "png", "histogram", "report"]] = Field(
        default_factory=list, description="obj: OBJ+MTL scene; ply: binary PLY per coloured surface; glb: glTF "
        "2.0; png: preview render; histogram: PNG+SVG; report: the inspection report, report.html (self-contained, "
        "with the 3D view) and report.pdf. Every colour-coded export comes with legend.png."
    )
    polygon_budget: Int = Field(2_000_000, ge=1000, description="Faces in the whole OBJ scene at most.")
    samples: bool = Field(True, description="Write the per-sample arrays samples_<direction>.npz (about 85 bytes "
                          "per sample: points, normals, distances, partners, status). A QA line that keeps only "
                          "the summary and verdict turns this off.")


class SectionPlane(_Section):
    origin: tuple[float, float, float] = Field(description="A point of the plane, reference frame.")
    normal: tuple[float, float, float] = Field(description="The plane's normal (any non-zero length).")

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if not sum(c * c for c in value) > 0:
            raise ValueError("normal must not be the zero vector")
        return value


class Report(_Section):
    """The inspection report (``export.formats`` "report")."""

    callouts: Int = Field(5, ge=0, le=50, description="Labels at the N worst deviations (signed values), one per "
                          "spot: a deviation within report.callout_spacing of a worse one is not labelled again.")
    callout_spacing: float = Field(0.05, gt=0, le=1, description="The radius, as a share of the reference's "
                                   "bounding-box diagonal, within which a worse callout suppresses others.")
    sections: list[SectionPlane] = Field(default_factory=list, max_length=12, description="Planes through the part: "
                                         "each adds a 2D plot of the nominal and actual outlines in that plane, "
                                         "the actual's coloured by deviation.")


class Units(_Section):
    reference: UnitName | None = Field(
        None, description="The reference's length unit where its file does not declare one (a unit contradicting "
        "the file's is refused). Every length of the preset and the summary is in the reference's unit.")
    actual: UnitName | None = Field(
        None, description="The actual's length unit where its file does not declare one; an actual in another "
        "unit than the reference is scaled into the reference's before alignment.")


class Streaming(_Section):
    enabled: bool | None = Field(None, description="null: stream a point-cloud actual (NPY, binary PLY) of more "
                                 "than `threshold` points; true: stream any such cloud; false: never (read it whole).")
    threshold: Int = Field(20_000_000, ge=1, description="Points above which a point-cloud actual is streamed.")
    chunk_size: Int = Field(1_000_000, ge=1, description="Points read and measured at a time when streaming.")


class Preset(_Section):
    """A fully resolved comparison preset."""

    version: Literal[1] = PRESET_VERSION
    name: str = Field("custom", max_length=200)
    description: str = Field("", max_length=2000)
    scenario: Literal["asymmetric", "symmetric"] = "asymmetric"
    sampling: Sampling = Field(default_factory=Sampling)
    distance: Distance = Field(default_factory=Distance)
    directions: Literal["actual_to_reference", "both"] = "actual_to_reference"
    statistics: Statistics = Field(default_factory=Statistics)
    histogram: Histogram = Field(default_factory=Histogram)
    tolerance: Tolerance | None = None
    alignment: Alignment = Field(default_factory=Alignment)
    cad: Cad = Field(default_factory=Cad)
    regions: bool = Field(True, description="Figures per region of the reference (CAD faces, OBJ groups, a PLY "
                          "face property 'region') in the summary's regions, and the OBJ scene grouped by them.")
    color: Color = Field(default_factory=Color)
    transparency: Transparency = Field(default_factory=Transparency)
    glyphs: Glyphs = Field(default_factory=Glyphs)
    legend: Legend = Field(default_factory=Legend)
    export: Export = Field(default_factory=Export)
    report: Report = Field(default_factory=Report)
    units: Units = Field(default_factory=Units)
    streaming: Streaming = Field(default_factory=Streaming)

    @model_validator(mode="after")
    def _tolerance_map(self) -> Preset:
        # Refused here, before any distance runs, rather than when the picture is drawn.
        if self.color.map == "tolerance":
            if self.tolerance is None:
                raise ValueError("color.map='tolerance' colours by the tolerance band: set tolerance.lower/upper")
            value_range = self.color.range
            if not isinstance(value_range, str) and not (
                self.tolerance.lower < value_range[1] and self.tolerance.upper > value_range[0]
            ):
                raise ValueError("color.range must overlap the tolerance band [tolerance.lower, tolerance.upper]")
        return self


    @model_validator(mode="after")
    def _certify_plain(self) -> Preset:
        # services.certify bounds the plain distance to the surface only (its module docstring says why)
        if self.statistics.certify:
            d = self.distance
            for key, value in (("cone_angle", d.cone_angle), ("upper_bound", d.upper_bound)):
                if value is not None:
                    raise ValueError(f"statistics.certify bounds the plain distance: it cannot be used with "
                                     f"distance.{key} (unset one of them)")
            if d.mode != "surface":
                raise ValueError("statistics.certify bounds the distance to the surface: it needs distance.mode="
                                 "'surface'")
        return self


BUILTIN_DIR = Path(__file__).with_name("presets")


def builtin_names() -> list[str]:
    """Names of the built-in presets, sorted."""
    return sorted(path.stem for path in BUILTIN_DIR.glob("*.json"))


def _builtin_document(name: str) -> dict:
    path = BUILTIN_DIR / f"{name}.json"
    if not path.is_file():
        raise PresetError(f"unknown preset {name!r}; built-in presets: {', '.join(builtin_names())}")
    return json.loads(path.read_text(encoding="utf-8"))


def deep_merge(base: dict, override: dict) -> dict:
    """Return ``base`` with ``override`` merged in; nested objects merge, everything else replaces."""
    merged = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _expand(document: dict, seen: tuple[str, ...] = ()) -> dict:
    """Follow ``extends`` chains down to a plain document without ``extends``."""
    document = dict(document)
    parent = document.pop("extends", None)
    if parent is None:
        return document
    if not isinstance(parent, str):
        raise PresetError("extends: must be the name of a built-in preset", [{"loc": "extends", "msg": "not a name"}])
    if parent in seen:
        raise PresetError(f"extends: preset {parent!r} extends itself")
    base = _expand(_builtin_document(parent), seen + (parent,))
    base.pop("name", None)
    base.pop("description", None)
    return deep_merge(base, document)


def validate(document: dict) -> Preset:
    """Validate a document without ``extends``; raise :class:`PresetError` naming every bad key."""
    try:
        return Preset.model_validate(document)
    except ValidationError as exc:
        errors = [
            {"loc": ".".join(str(part) for part in err["loc"]) or "(root)", "msg": _message(err)}
            for err in exc.errors()
        ]
        text = "; ".join(f"{e['loc']}: {e['msg']}" for e in errors)
        raise PresetError(f"invalid preset: {text}", errors) from None


def _message(err: Mapping[str, Any]) -> str:
    if err["type"] == "extra_forbidden":
        return "unknown key"
    if err["type"] == "int_type" and isinstance(err.get("input"), float):
        return f"must be an integer, not the number {err['input']!r} (write it without a fraction or exponent)"
    return err["msg"].removeprefix("Value error, ")


def resolve(preset: str | dict | None = None, overrides: dict | None = None, *,
            limits: work_limits.Limits | None = None, files: bool = True, check_limits: bool = True) -> Preset:
    """Resolve a preset to a validated :class:`Preset` within the work-size limits.

    Parameters
    ----------
    preset
        A built-in name, a path to a JSON file (only with ``files``), a preset document (a dict, which
        may ``extends`` a built-in), or None for ``asymmetric``.
    overrides
        A nested dict shaped like a preset, merged last.
    limits
        The work-size limits the preset must keep (:func:`services.limits.check_preset`); default:
        the ``ABSTAND_MAX_*`` environment (:func:`services.limits.current`).
    files
        Whether a string that is not a built-in name is read as a file. The service passes False: a
        client's string never names a file on the server, and the answer to one is the same whether such
        a file exists or not.
    check_limits
        False only to show a preset (a built-in listed by the API), not to run it.

    Raises
    ------
    PresetError
        Naming every bad key; :class:`services.limits.OverLimit` for a value over a limit.
    """
    if preset is None:
        preset = "asymmetric"
    if isinstance(preset, str):
        if preset in builtin_names():
            document = {"extends": preset, "name": preset}
            document.update({"description": _builtin_document(preset).get("description", "")})
        elif files:
            document = load_file(preset)
        else:
            raise PresetError(f"unknown preset {preset[:80]!r}; a preset is a built-in name "
                              f"({', '.join(builtin_names())}) or a preset object",
                              [{"loc": "preset", "msg": "not a built-in preset name"}])
    elif isinstance(preset, dict):
        document = preset
    else:
        raise PresetError(f"a preset is a name, a file or an object, not {type(preset).__name__}")
    try:
        work_limits.check_depth(document, "the preset")
        work_limits.check_depth(overrides or {}, "the overrides")
    except work_limits.TooDeep as exc:
        raise PresetError(str(exc), [{"loc": "(root)", "msg": str(exc)}]) from None
    if "version" in document and document["version"] != PRESET_VERSION:
        raise PresetError(f"version: preset version {document['version']!r} is not supported (use {PRESET_VERSION})")
    expanded = _expand(document)
    if overrides:
        expanded = deep_merge(expanded, overrides)
    resolved = validate(expanded)
    if check_limits:
        work_limits.check_preset(resolved, work_limits.current() if limits is None else limits)
    return resolved


def load_file(path: str | Path) -> dict:
    """Read a preset document from a JSON file."""
    path = Path(path)
    if not path.is_file():
        raise PresetError(f"{path}: no such preset file, and not a built-in preset ({', '.join(builtin_names())})")
    try:
        document = work_limits.loads(path.read_bytes(), str(path))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PresetError(f"{path}: not valid JSON ({exc})") from None
    except work_limits.TooDeep as exc:
        raise PresetError(str(exc)) from None
    if not isinstance(document, dict):
        raise PresetError(f"{path}: a preset is a JSON object")
    return document


def parse_set(assignments: list[str]) -> dict:
    """Turn ``["sampling.count=1000", "distance.signed=true"]`` into a nested overrides dict.

    A value is read as JSON where it parses (numbers, true/false, null, lists), else as a string.
    """
    overrides: dict[str, Any] = {}
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep or not key.strip():
            raise PresetError(f"--set {assignment!r}: expected KEY=VALUE, e.g. sampling.count=100000")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = overrides
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise PresetError(f"--set {assignment!r}: {part} is set both as a value and as a section")
        node[parts[-1]] = value
    return overrides


def json_schema() -> dict:
    """The published JSON Schema of a resolved preset (``extends`` allowed at the top)."""
    schema = Preset.model_json_schema()
    schema["properties"]["extends"] = {"type": "string", "enum": builtin_names(), "description": "Built-in base."}
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Abstand preset"
    return schema
