"""How much work one comparison may ask for: the limits, and the checks that every entry point runs.

A preset is a few hundred bytes of JSON, but ``sampling.count = 1e12`` in it asks a worker for terabytes.
Every way in (the CLI, ``POST /v1/jobs``, ``POST /v1/presets:validate``, batches, and the worker once
the inputs' areas are known) checks against the same :class:`Limits`, before anything is allocated,
and refuses with the key, the value and the limit. No queue or HTTP code here.

The limits are ``ABSTAND_MAX_*`` environment variables; :class:`services.settings.Settings` is a
:class:`Limits`, so the service reads them with the rest of its configuration and the CLI, which has
no service settings, reads the same variables through :func:`current`.

The memory estimate (:func:`estimate_job_bytes`) uses per-item costs measured with ``/usr/bin/time -v``
(maximum resident set) on CLI runs of the shared meshes, taken as the slope between two sizes and
rounded up: see docs/service.md, "Limits".
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.errors import AbstandInputError, PresetError

# Measured slopes, rounded up (docs/service.md, "Limits"): per sample of one sampled surface (points,
# normals, faces, distances, closest points, partners, status, processing order, the npz written),
# per face of an input (arrays, BVH, pseudonormals), per face of an exported scene (OBJ/PLY/glTF).
BYTES_PER_SAMPLE = 128
BYTES_PER_INPUT_FACE = 320
BYTES_PER_EXPORTED_FACE = 512
EXPORT_BASE_BYTES = 128 * 1024 * 1024  # the exporters' imports, the preview raster and matplotlib
SCENE_FORMATS = ("obj", "ply", "glb", "png", "report")
MAX_JSON_DEPTH = 32
MAX_JSON_BYTES = 4 * 1024 * 1024  # a job or preset document; inputs travel as files, never inside JSON


def machine_memory() -> int:
    """Bytes of memory this process may use: the physical memory, or the cgroup's limit if lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as handle:
                text = handle.read().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


def default_job_bytes() -> int:
    """40 % of :func:`machine_memory`: a job that fits leaves the worker, its imports and a second job room."""
    return int(machine_memory() * 0.4)


class Limits(BaseSettings):
    """The largest comparison one job may ask for; each field is ``ABSTAND_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="ABSTAND_", extra="ignore")

    max_samples: int = Field(50_000_000, ge=1, description="Samples per direction (sampling.count, or what "
                             "sampling.density gives on the input's area) at most.")
    max_glyphs: int = Field(100_000, ge=0, description="glyphs.count at most.")
    max_polygon_budget: int = Field(10_000_000, ge=1000, description="export.polygon_budget at most.")
    max_percentiles: int = Field(100, ge=0, description="Entries of statistics.percentiles at most.")
    max_labels: int = Field(32, ge=0, description="Labels of one job at most.")
    max_label_key_length: int = Field(64, ge=1, description="Characters of a label's key at most.")
    max_label_value_length: int = Field(256, ge=1, description="Characters of a label's value at most.")
    max_job_bytes: int = Field(default_factory=default_job_bytes, ge=1, description="Estimated memory of one "
                               "job at most (bytes); default: 40 % of the machine's (or the cgroup's) memory.")


def current() -> Limits:
    """The limits from the environment (the CLI's; the service passes its :class:`Settings`).

    Raises :class:`AbstandInputError` naming the variable, like :func:`services.settings.get_settings`.
    """
    try:
        return Limits()
    except ValidationError as exc:
        problems = "; ".join(f"ABSTAND_{'_'.join(map(str, e['loc'])).upper()}: {e['msg']}" for e in exc.errors())
        raise AbstandInputError(f"configuration: {problems}") from None


class OverLimit(PresetError):
    """A value over one of the :class:`Limits`; ``errors`` holds ``{"loc", "msg", "value", "limit"}``."""


def _over(loc: str, value, limit: int, what: str, variable: str) -> dict:
    return {"loc": loc, "msg": f"{value} {what} is over the limit of {limit} ({variable})", "value": value,
            "limit": limit}


def _raise(found: list[dict]) -> None:
    if found:
        raise OverLimit("; ".join(f"{e['loc']}: {e['msg']}" for e in found), found)


def check_preset(preset, limits: Limits) -> None:
    """Refuse a resolved preset that asks for more than ``limits`` allow (:class:`OverLimit`).

    ``sampling.density`` is checked once the area is known (:func:`check_comparison`); here only the
    memory its count-based samples need.
    """
    found = []
    count = preset.sampling.count
    if count is not None and count > limits.max_samples:
        found.append(_over("sampling.count", count, limits.max_samples, "samples per direction",
                           "ABSTAND_MAX_SAMPLES"))
    if preset.glyphs.count > limits.max_glyphs:
        found.append(_over("glyphs.count", preset.glyphs.count, limits.max_glyphs, "glyphs", "ABSTAND_MAX_GLYPHS"))
    if preset.export.polygon_budget > limits.max_polygon_budget:
        found.append(_over("export.polygon_budget", preset.export.polygon_budget, limits.max_polygon_budget,
                           "faces", "ABSTAND_MAX_POLYGON_BUDGET"))
    if len(preset.statistics.percentiles) > limits.max_percentiles:
        found.append(_over("statistics.percentiles", len(preset.statistics.percentiles), limits.max_percentiles,
                           "percentiles", "ABSTAND_MAX_PERCENTILES"))
    _raise(found)
    if count is not None:
        estimate = estimate_job_bytes(preset, {role: count for role in sampled_roles(preset)})
        _check_bytes(estimate, limits, "sampling.count", count)


def check_labels(labels: Mapping[str, str], limits: Limits, loc: str = "labels") -> None:
    """Refuse more labels, or longer keys or values, than ``limits`` allow (:class:`OverLimit`)."""
    found = []
    if len(labels) > limits.max_labels:
        found.append(_over(loc, len(labels), limits.max_labels, "labels", "ABSTAND_MAX_LABELS"))
    for key, value in labels.items():
        shown = key if len(key) <= 40 else key[:40] + "..."
        if len(key) > limits.max_label_key_length:
            found.append(_over(f"{loc}.{shown}", len(key), limits.max_label_key_length, "characters of key",
                               "ABSTAND_MAX_LABEL_KEY_LENGTH"))
        if len(value) > limits.max_label_value_length:
            found.append(_over(f"{loc}.{shown}", len(value), limits.max_label_value_length, "characters of value",
                               "ABSTAND_MAX_LABEL_VALUE_LENGTH"))
        if len(found) >= 10:  # enough to fix the request; a million long labels need not all be listed
            break
    _raise(found)


def sampled_roles(preset) -> tuple[str, ...]:
    """The surfaces that are sampled: the sources of the directions, and in samples mode their targets."""
    roles = {"actual"} | ({"reference"} if preset.directions == "both" else set())
    if preset.distance.mode == "samples":
        roles |= {"reference"}
    return tuple(sorted(roles))


def estimate_job_bytes(preset, samples: Mapping[str, int], input_faces: int = 0, vertices: int = 0) -> int:
    """The memory a job needs beyond the worker's own, in bytes (an estimate, rounded up per item).

    Parameters
    ----------
    preset : services.presets.Preset
    samples : role -> number of samples drawn on that surface (before ``include_vertices``)
    input_faces : int
        Faces of both inputs together (0 before they are loaded).
    vertices : int
        Vertices added as samples (``sampling.include_vertices``), all surfaces together.
    """
    total = BYTES_PER_SAMPLE * (sum(samples.values()) + vertices) + BYTES_PER_INPUT_FACE * input_faces
    if set(preset.export.formats) & set(SCENE_FORMATS):
        directions = 2 if preset.directions == "both" else 1
        glyph_faces = preset.glyphs.count * (4 * preset.glyphs.sides) * directions
        exported = min(preset.export.polygon_budget, input_faces + glyph_faces)
        total += EXPORT_BASE_BYTES + BYTES_PER_EXPORTED_FACE * exported
    return total


def _check_bytes(estimate: int, limits: Limits, loc: str, value) -> None:
    if estimate > limits.max_job_bytes:
        _raise([{"loc": loc, "msg": f"{value} needs an estimated {_gb(estimate)} of memory, over the limit of "
                 f"{_gb(limits.max_job_bytes)} (ABSTAND_MAX_JOB_BYTES)", "value": value, "limit":
                 limits.max_job_bytes, "estimate": estimate}])


def _gb(size: int) -> str:
    return f"{size / 1e9:.2f} GB ({size} bytes)"


def check_comparison(preset, counts: Mapping[str, int], input_faces: int, vertices: int, limits: Limits) -> None:
    """Refuse, before sampling, a comparison whose resolved sample counts or memory are over ``limits``.

    ``counts`` maps each sampled role to its sample count (``sampling.density`` times the area, when
    the preset gives a density).
    """
    key = "sampling.count" if preset.sampling.count is not None else "sampling.density"
    for role, count in counts.items():
        if count > limits.max_samples:
            what = "samples per direction" + ("" if key == "sampling.count" else
                                              f" ({preset.sampling.density} per unit area on the {role})")
            _raise([_over(key, count, limits.max_samples, what, "ABSTAND_MAX_SAMPLES")])
    estimate = estimate_job_bytes(preset, counts, input_faces, vertices)
    value = preset.sampling.count if key == "sampling.count" else preset.sampling.density
    if estimate > limits.max_job_bytes:
        _raise([{"loc": key, "msg": f"{value} gives {sum(counts.values()) + vertices} samples on inputs of "
                 f"{input_faces} faces, which need an estimated {_gb(estimate)} of memory, over the limit of "
                 f"{_gb(limits.max_job_bytes)} (ABSTAND_MAX_JOB_BYTES)", "value": value,
                 "limit": limits.max_job_bytes, "estimate": estimate}])


# --- JSON with a depth limit ------------------------------------------------------------------------

class TooDeep(AbstandInputError):
    """JSON nested deeper, or longer, than the limit: refused before it is parsed."""


def json_depth(data: bytes | str) -> int:
    """How deep arrays and objects nest in the JSON text ``data``, brackets inside strings not counted.

    Linear time and vectorised (no regular expression: one that skips strings backtracks quadratically
    on an unterminated run of escaped quotes). A quote opens or closes a string unless an odd number of
    backslashes precedes it.
    """
    import numpy as np

    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if b"[" not in raw and b"{" not in raw:
        return 0
    codes = np.frombuffer(raw, dtype=np.uint8)
    quotes = np.flatnonzero(codes == ord('"'))
    if len(quotes):
        # a quote is escaped when an odd run of backslashes ends right before it: runs from their edges
        backslash = np.concatenate(([False], codes == ord("\\"), [False])).view(np.int8)
        edges = np.diff(backslash)
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # run [start, end)
        run = np.searchsorted(ends, quotes)  # the first run ending at or after the quote
        ends_here = run < len(ends)
        ends_here[ends_here] = ends[run[ends_here]] == quotes[ends_here]
        length = np.zeros(len(quotes), dtype=np.int64)
        length[ends_here] = quotes[ends_here] - starts[run[ends_here]]
        quotes = quotes[length % 2 == 0]
    brackets = np.flatnonzero((codes == ord("[")) | (codes == ord("]")) | (codes == ord("{")) | (codes == ord("}")))
    # outside every string: an even number of string quotes before the bracket
    outside = np.searchsorted(quotes, brackets) % 2 == 0
    kinds = codes[brackets[outside]]
    step = np.where((kinds == ord("[")) | (kinds == ord("{")), 1, -1).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def loads(data: bytes | str, where: str, max_depth: int = MAX_JSON_DEPTH, max_bytes: int = MAX_JSON_BYTES):
    """``json.loads`` that refuses text nested deeper than ``max_depth`` or longer than ``max_bytes``
    first (:class:`TooDeep`).

    Python's parser recurses once per level: thousands of levels end in a RecursionError, or worse, in
    code that walks the document afterwards. Raises ``json.JSONDecodeError`` for text that is not JSON.
    """
    size = len(data.encode("utf-8", "surrogatepass")) if isinstance(data, str) else len(data)
    if size > max_bytes:
        raise TooDeep(f"{where} is {size} bytes of JSON, over the limit of {max_bytes}")
    depth = json_depth(data)
    if depth > max_depth:
        raise TooDeep(f"{where} nests {depth} levels deep, over the limit of {max_depth}")
    return json.loads(data)


def check_depth(document, where: str, max_depth: int = MAX_JSON_DEPTH) -> None:
    """Refuse an already parsed document nested deeper than ``max_depth`` (:class:`TooDeep`), iteratively."""
    stack: list[tuple[object, int]] = [(document, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth > max_depth:
                raise TooDeep(f"{where} nests more than {max_depth} levels deep")
            children: Iterable = node.values() if isinstance(node, dict) else node
            stack.extend((child, depth + 1) for child in children)
