"""Hand-placed mutants for ``bench/mutation.py``: plausible bugs, one source patch each.

Each mutant replaces one exact piece of a module's source (``before``, which must occur exactly once) by
``after``. They are the bugs a careful person could still write at the edges the contracts name: an
operator flipped (``<=`` to ``<``), an interval made open, an index off by one, a weight dropped, a sign or
an axis swapped, a default or a unit forgotten. The first five of issue 16 (formerly surviving) are marked
``issue16``.

``GROUPS`` names, per module group, the files it mutates and the fast tests that cover it (a subset of
``tests/core``, ``tests/validation`` and ``tests/picture``, chosen so that one mutant's run stays short).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Mutant:
    """One mutant: in ``path`` (relative to the repository), ``before`` becomes ``after``."""

    id: str
    group: str
    path: str
    before: str
    after: str
    what: str


@dataclass(frozen=True)
class Group:
    """A module group: its mutated files (for the table) and the tests run against each of its mutants."""

    name: str
    modules: tuple[str, ...]
    tests: tuple[str, ...]


GROUPS = {
    g.name: g
    for g in (
        Group("stats", ("services/stats.py",),
              ("tests/core/test_stats.py", "tests/core/test_edges.py")),
        Group("boundaries", ("services/boundaries.py",),
              ("tests/core/test_edges.py", "tests/picture/test_colors.py", "tests/core/test_stats.py",
               "tests/picture/test_boundaries.py")),
        Group("pipeline", ("services/pipeline/comparison.py", "services/pipeline/inputs.py",
                           "services/pipeline/summary.py"),
              ("tests/core/test_edges.py", "tests/core/test_pipeline_edges.py", "tests/core/test_parts.py",
               "tests/core/test_one_dispatcher.py", "tests/core/test_pipeline.py")),
        Group("presets", ("services/presets.py",),
              ("tests/core/test_presets.py", "tests/core/test_pipeline_edges.py", "tests/core/test_edges.py")),
        Group("colours", ("services/picture/colors.py", "services/colormaps.py"),
              ("tests/picture/test_colors.py", "tests/picture/test_boundaries.py", "tests/picture/test_legend.py")),
        Group("readers", tuple(f"services/surface/formats/{name}.py" for name in ("raw", "text", "obj", "ply", "off", "stl")),
              ("tests/core/test_readers_exact.py", "tests/core/test_load.py")),
        Group("pseudonormals", ("services/distance/pseudonormals.py",),
              ("tests/validation/test_intermediates.py", "tests/core/test_distance_signed.py")),
    )
}

STATS, BOUNDS, PRESETS = "services/stats.py", "services/boundaries.py", "services/presets.py"
COMPARISON, INPUTS, SUMMARY = ("services/pipeline/comparison.py", "services/pipeline/inputs.py",
                               "services/pipeline/summary.py")
COLORS, MAPS = "services/picture/colors.py", "services/colormaps.py"
RAW, TEXT, OBJ, PLY, OFF, STL = (f"services/surface/formats/{name}.py" for name in ("raw", "text", "obj", "ply", "off", "stl"))
NORMALS = "services/distance/pseudonormals.py"


def _m(id_, group, path, before, after, what):
    return Mutant(id_, group, path, before, after, what)


MUTANTS: list[Mutant] = [
    # --- stats ------------------------------------------------------------------------------------------
    _m("stats-01", "stats", STATS, "inside = int(np.count_nonzero(kept < -on_surface))",
       "inside = int(np.count_nonzero(kept <= -on_surface))",
       "issue16: the inside share counts samples exactly on the surface (d == 0 with no threshold)"),
    _m("stats-02", "stats", STATS, "outside = int(np.count_nonzero(kept > on_surface))",
       "outside = int(np.count_nonzero(kept >= on_surface))", "the outside share counts d == +threshold"),
    _m("stats-03", "stats", STATS, "inside = (deviation >= tolerance.lower) & (deviation <= tolerance.upper)",
       "inside = (deviation >= tolerance.lower) & (deviation < tolerance.upper)",
       "issue16: the tolerance band open at its upper edge"),
    _m("stats-04", "stats", STATS, "inside = (deviation >= tolerance.lower) & (deviation <= tolerance.upper)",
       "inside = (deviation > tolerance.lower) & (deviation <= tolerance.upper)", "the band open at its lower edge"),
    _m("stats-05", "stats", STATS, "rank = max(1, math.ceil(percent * len(sorted_values) / 100.0))",
       "rank = max(1, math.floor(percent * len(sorted_values) / 100.0))", "nearest rank rounded down"),
    _m("stats-06", "stats", STATS, "return float(sorted_values[rank - 1])",
       "return float(np.percentile(sorted_values, percent))", "percentiles interpolated between samples"),
    _m("stats-07", "stats", STATS, '"rms": float(np.sqrt(np.mean(unsigned**2))),', '"rms": float(unsigned.std()),',
       "RMS confused with the standard deviation"),
    _m("stats-08", "stats", STATS, "stats.update(sorted_figures(unsigned, percentiles))",
       "stats.update(sorted_figures(unsigned, percentiles), mean=float(kept.mean()) if len(kept) else None)",
       "d6 (mean) of the signed distances instead of |d|"),
    _m("stats-09", "stats", STATS, "result[key] = max(values) if len(values) == 2 else None",
       "result[key] = min(values) if len(values) == 2 else None", "both ways: min of the directions, not max"),
    _m("stats-10", "stats", STATS, "else values[key] / diagonal)", "else values[key] / (2 * diagonal))",
       "relative figures divided by twice the diagonal"),
    _m("stats-11", "stats", STATS, "low, high = 0.0, float(values.max()) or 1.0",
       "low, high = float(values.min()), float(values.max()) or 1.0",
       "unsigned automatic histogram range from the smallest value, not from 0"),
    _m("stats-12", "stats", STATS, "extent = float(np.max(np.abs(values))) or 1.0", "extent = float(np.max(values)) or 1.0",
       "signed automatic range forgets the most negative value"),
    _m("stats-13", "stats", STATS, "counts = np.bincount(index[(index >= 0) & (index < settings.bins)]",
       "counts = np.bincount(index[(index > 0) & (index < settings.bins)]", "the first histogram bin dropped"),
    _m("stats-14", "stats", STATS, '"pass": bool(share >= tolerance.min_share),\n        "share_in_tolerance"',
       '"pass": bool(share > tolerance.min_share),\n        "share_in_tolerance"',
       "a share exactly at min_share fails"),
    _m("stats-15", "stats", STATS, "deviation = snap_to_surface(values if signed else np.abs(values), on_surface)\n    inside = ",
       "deviation = snap_to_surface(values, on_surface)\n    inside = ", "unsigned verdict without |d|"),
    _m("stats-16", "stats", STATS, "deviation = snap_to_surface(values if signed else np.abs(values), on_surface)\n    inside = ",
       "deviation = values if signed else np.abs(values)\n    inside = ", "verdict reads rounding noise as deviation (no snap)"),
    _m("stats-17", "stats", STATS, "worst = int(np.argmax(excess))", "worst = int(np.argmin(excess))",
       "worst deviation: the one deepest inside the band"),
    _m("stats-18", "stats", STATS, '"total": int(len(distance)),', '"total": int(len(kept)),',
       "total counts the kept samples only"),
    _m("stats-19", "stats", STATS, "    values = snap_to_surface(values, on_surface)\n    if settings.range",
       "    if settings.range", "histogram bins rounding noise below zero (no snap)"),
    _m("stats-20", "stats", STATS, '"std": float(unsigned.std()),', '"std": float(unsigned.std(ddof=1)),',
       "sample instead of population standard deviation"),
    # --- boundaries -------------------------------------------------------------------------------------
    _m("bounds-01", "boundaries", BOUNDS, "values[np.abs(values) <= tolerance] = 0.0",
       "values[np.abs(values) < tolerance] = 0.0", "the on-surface threshold itself is off the surface"),
    _m("bounds-02", "boundaries", BOUNDS, "ON_SURFACE = 1e-12", "ON_SURFACE = 1e-9", "threshold 1e-9 of the diagonal"),
    _m("bounds-03", "boundaries", BOUNDS, "return ON_SURFACE * float(diagonal)", "return ON_SURFACE",
       "threshold not scaled by the diagonal"),
    _m("bounds-04", "boundaries", BOUNDS, "index = np.where(values > pivot, downward, upward)",
       "index = np.where(values >= pivot, downward, upward)", "zero on an inner edge goes to the bin below"),
    _m("bounds-05", "boundaries", BOUNDS, "index = np.where(values > pivot, downward, upward)",
       "index = np.where(values > pivot, upward, downward)", "edge values lean away from zero"),
    _m("bounds-06", "boundaries", BOUNDS, 'upward = np.searchsorted(edges, values, side="right") - 1',
       'upward = np.searchsorted(edges, values, side="left") - 1', "every edge value goes down (numpy-style left)"),
    _m("bounds-07", "boundaries", BOUNDS, "    index[values == edges[0]] = 0\n", "",
       "lowest edge not closed (a range above zero loses its low end)"),
    _m("bounds-08", "boundaries", BOUNDS, "    index[values == edges[-1]] = bins - 1\n", "",
       "top edge not closed (a range below zero loses its top end)"),
    _m("bounds-09", "boundaries", BOUNDS, "index[values < edges[0]] = -1", "index[values < edges[0]] = 0",
       "values below the range counted in the first bin"),
    _m("bounds-10", "boundaries", BOUNDS, "index[values > edges[-1]] = bins", "index[values > edges[-1]] = bins - 1",
       "values above the range counted in the last bin"),
    _m("bounds-11", "boundaries", BOUNDS, "    index[np.isnan(values)] = -1\n", "", "NaN not marked -1"),
    _m("bounds-12", "boundaries", BOUNDS, "values = np.array(values, dtype=float)",
       "values = np.asarray(values, dtype=float)", "snapping writes into the caller's array"),
    _m("bounds-13", "boundaries", BOUNDS, "index = np.where(values > pivot, downward, upward)",
       "index = np.where(values > 0.0, downward, upward)", "the pivot ignored (edges always lean to zero)"),
    _m("bounds-14", "boundaries", BOUNDS, "bins = len(edges) - 1", "bins = len(edges)", "bin count off by one"),
    # --- pipeline ---------------------------------------------------------------------------------------
    _m("pipe-01", "pipeline", COMPARISON, "status[~missing & (magnitude > upper)] = ABOVE_UPPER_BOUND",
       "status[~missing & (magnitude >= upper)] = ABOVE_UPPER_BOUND",
       "issue16: the upper bound exclusive (a sample exactly at it excluded)"),
    _m("pipe-02", "pipeline", COMPARISON, "status[~missing & (magnitude < lower)] = BELOW_LOWER_BOUND",
       "status[~missing & (magnitude <= lower)] = BELOW_LOWER_BOUND", "the lower bound exclusive"),
    _m("pipe-03", "pipeline", COMPARISON, "status[~missing & (magnitude < lower)] = BELOW_LOWER_BOUND",
       "status[~missing & (magnitude < lower)] = ABOVE_UPPER_BOUND", "lower-bound exclusions counted as upper"),
    _m("pipe-04", "pipeline", COMPARISON, "np.where(near_without_cone[missing], NO_PARTNER_IN_CONE, ABOVE_UPPER_BOUND)",
       "np.where(near_without_cone[missing], ABOVE_UPPER_BOUND, NO_PARTNER_IN_CONE)",
       "cone and bound swapped where both apply"),
    _m("pipe-05", "pipeline", COMPARISON, "status[missing] = NO_PARTNER_IN_CONE if cone else ABOVE_UPPER_BOUND",
       "status[missing] = ABOVE_UPPER_BOUND if cone else NO_PARTNER_IN_CONE", "cone and bound swapped where one applies"),
    _m("pipe-06", "pipeline", INPUTS, 'if preset.scenario == "symmetric":', 'if preset.scenario == "asymmetric":',
       "scale of the wrong scenario"),
    _m("pipe-07", "pipeline", INPUTS, "np.linalg.norm(points.max(axis=0) - points.min(axis=0))",
       "np.linalg.norm(points.max(axis=1) - points.min(axis=1))", "diagonal over the wrong axis"),
    _m("pipe-08", "pipeline", COMPARISON, 'source, _, target = direction.partition("_to_")',
       'target, _, source = direction.partition("_to_")', "a direction's source and target swapped"),
    _m("pipe-09", "pipeline", COMPARISON, "        _, upper = d.absolute_bounds(self.scale[\"diagonal\"])",
       "        upper, _ = d.absolute_bounds(self.scale[\"diagonal\"])", "the engine searches up to the lower bound"),
    _m("pipe-10", "pipeline", COMPARISON, "cone_angle=cone_angle, max_distance=upper,", "cone_angle=cone_angle, max_distance=None,",
       "the engine searches without the upper bound"),
    _m("pipe-11", "pipeline", COMPARISON, "        lower, upper = self.preset.distance.absolute_bounds(self.scale[\"diagonal\"])",
       "        lower, upper = self.preset.distance.absolute_bounds(1.0)",
       "the picture's vertex bounds ignore bounds_unit=diagonal"),
    _m("pipe-12", "pipeline", SUMMARY, '        r = results["actual_to_reference"]\n        options = dict(',
       '        r = list(results.values())[-1]\n        options = dict(', "verdict of the last direction measured"),
    _m("pipe-13", "pipeline", SUMMARY, 'summary["hausdorff"] = symmetric["max"]',
       'summary["hausdorff"] = directions["actual_to_reference"]["max"]', "Hausdorff of one direction only"),
    _m("pipe-14", "pipeline", SUMMARY, "            histogram_settings=preset.histogram,\n            on_surface=scale[\"on_surface\"],\n",
       "            histogram_settings=preset.histogram,\n", "statistics without the on-surface threshold"),
    _m("pipe-15", "pipeline", COMPARISON, "out += [(name, start, min(start + size, n)) for start in range(0, max(n, 1), size)]",
       "out += [(name, start, start + size) for start in range(0, max(n, 1), size)]", "last part runs past the end"),
    _m("pipe-16", "pipeline", COMPARISON, "        rows = self.order(name)[start:stop]\n        whole = results[name]",
       "        rows = np.arange(start, stop)\n        whole = results[name]", "parts placed in processing order"),
    _m("pipe-17", "pipeline", SUMMARY, 'options = dict(on_surface=scale["on_surface"], bounds=', "options = dict(bounds=",
       "verdict without the on-surface threshold"),
    # --- presets ----------------------------------------------------------------------------------------
    _m("presets-01", "presets", PRESETS, 'lower_bound: float | None = Field(None, ge=0,',
       'lower_bound: float | None = Field(None, gt=0,', "a lower bound of 0 refused"),
    _m("presets-02", "presets", PRESETS, "self.lower_bound >= self.upper_bound:", "self.lower_bound > self.upper_bound:",
       "equal lower and upper bounds accepted"),
    _m("presets-03", "presets", PRESETS, 'factor = diagonal if self.bounds_unit == "diagonal" else 1.0',
       'factor = diagonal if self.bounds_unit == "absolute" else 1.0', "bounds units swapped"),
    _m("presets-04", "presets", PRESETS, "None if self.upper_bound is None else self.upper_bound * factor,",
       "None if self.upper_bound is None else self.upper_bound,", "the upper bound's unit factor dropped"),
    _m("presets-05", "presets", PRESETS, "None, gt=0, lt=90, description=\"Half-angle", "None, gt=0, le=90, description=\"Half-angle",
       "a cone of 90 degrees accepted"),
    _m("presets-06", "presets", PRESETS, "if not 0 <= value <= 100:", "if not 0 < value <= 100:",
       "the 0th percentile refused"),
    _m("presets-07", "presets", PRESETS, "return sorted(set(values))", "return values", "percentiles neither sorted nor unique"),
    _m("presets-08", "presets", PRESETS, 'if value is not None and not value[0] < value[1]:\n            raise ValueError("histogram',
       'if value is not None and not value[0] <= value[1]:\n            raise ValueError("histogram',
       "an empty histogram range accepted"),
    _m("presets-09", "presets", PRESETS, "if not self.lower < self.upper:", "if not self.lower <= self.upper:",
       "an empty tolerance band accepted"),
    _m("presets-10", "presets", PRESETS, "min_share: float = Field(1.0,", "min_share: float = Field(0.99,",
       "default min_share 0.99"),
    _m("presets-11", "presets", PRESETS, "merged[key] = deep_merge(merged[key], value)", "merged[key] = copy.deepcopy(value)",
       "a nested override replaces the whole section"),
    _m("presets-12", "presets", PRESETS, '    base.pop("name", None)\n', "", "an extending preset inherits the base's name"),
    _m("presets-13", "presets", PRESETS, "expanded = deep_merge(expanded, overrides)", "expanded = deep_merge(overrides, expanded)",
       "overrides lose to the preset"),
    _m("presets-14", "presets", PRESETS, 'key, sep, raw = assignment.partition("=")', 'key, sep, raw = assignment.rpartition("=")',
       "--set splits at the last '='"),
    _m("presets-15", "presets", PRESETS, "self.tolerance.lower < value_range[1] and self.tolerance.upper > value_range[0]",
       "self.tolerance.lower <= value_range[1] and self.tolerance.upper >= value_range[0]",
       "a colour range that only touches the band accepted"),
    _m("presets-16", "presets", PRESETS, 'steps: Int = Field(16, ge=2,', 'steps: Int = Field(16, ge=1,',
       "a one-step colour scale accepted"),
    _m("presets-17", "presets", PRESETS, 'return "unknown key"', "return err[\"msg\"]", "unknown keys not named as such"),
    _m("presets-18", "presets", PRESETS, "if (self.count is None) == (self.density is None):",
       "if self.count is None and self.density is None:", "count and density both set accepted"),
    # --- colours ----------------------------------------------------------------------------------------
    _m("colours-01", "colours", COLORS, "pivot = max(band[0], low)  #", "pivot = 0.0  #",
       "tolerance colours lean to zero: +upper gets the first 'above' colour"),
    _m("colours-02", "colours", COLORS, "index = np.clip(bin_index(self.edges, values, self.pivot), 0, self.steps - 1)",
       "index = np.clip(np.searchsorted(self.edges, values, side=\"right\") - 1, 0, self.steps - 1)",
       "colour steps half-open upward (an edge value takes the step above)"),
    _m("colours-03", "colours", COLORS, "((rgb + 0.055) / 1.055) ** 2.4)", "((rgb + 0.055) / 1.055) ** 2.2)",
       "sRGB transfer with exponent 2.2"),
    _m("colours-04", "colours", COLORS, "xyz = linear @ m.T / np.array([0.95047, 1.0, 1.08883])", "xyz = linear @ m.T",
       "XYZ not normalised by the D65 white"),
    _m("colours-05", "colours", COLORS, "500 * (f[..., 0] - f[..., 1])", "500 * (f[..., 1] - f[..., 0])", "a* sign swapped"),
    _m("colours-06", "colours", COLORS, "xyz = linear @ m.T /", "xyz = linear @ m /", "RGB-to-XYZ matrix transposed"),
    _m("colours-07", "colours", COLORS, "if nearest.max() >= min_delta_e:", "if nearest.min() >= min_delta_e:",
       "neutral single colour only when every neutral is far"),
    _m("colours-08", "colours", COLORS, "return neutral[int(np.argmax(nearest))]", "return neutral[int(np.argmin(nearest))]",
       "the neutral nearest the scale chosen"),
    _m("colours-09", "colours", COLORS, "return np.asarray(cmap(lo + (hi - lo) * np.clip(t, 0, 1)))[:, :3]",
       "return np.asarray(cmap(np.clip(t, 0, 1)))[:, :3]", "a map's span ignored"),
    _m("colours-10", "colours", COLORS, "    if values[0] > low:\n", "    if values[0] >= low:\n",
       "range widened by a step where the first tick is exactly the low end"),
    _m("colours-11", "colours", COLORS, "        data_low = min(0.0, data_low)\n", "",
       "unsigned automatic range not from 0"),
    _m("colours-12", "colours", COLORS, "np.percentile(values, [1, 99])", "np.percentile(values, [5, 95])",
       "robust range from the 5th to the 95th percentile"),
    _m("colours-13", "colours", COLORS, "below, above = int((values < low).sum()), int((values > high).sum())",
       "below, above = int((values <= low).sum()), int((values >= high).sum())",
       "values exactly on the range's ends counted beyond it"),
    _m("colours-14", "colours", COLORS, "centers = (edges[:-1] + edges[1:]) / 2", "centers = edges[:-1]",
       "a step's colour taken at its lower edge"),
    _m("colours-15", "colours", COLORS, "counts[np.argmax(spans)] += max(out - counts.sum(), 0)",
       "counts[np.argmin(spans)] += max(out - counts.sum(), 0)", "left-over steps to the shorter side"),
    _m("colours-16", "colours", COLORS, "TOLERANCE_BELOW, TOLERANCE_ABOVE = (0.0, 0.32), (0.68, 1.0)",
       "TOLERANCE_BELOW, TOLERANCE_ABOVE = (0.32, 0.0), (0.68, 1.0)", "below-band colours run the wrong way"),
    _m("colours-17", "colours", COLORS, "lower, upper = max(band[0], low), min(band[1], high)",
       "lower, upper = band[0], band[1]", "band not clipped to the range"),
    _m("colours-18", "colours", COLORS, "if not high > low:", "if not high >= low:",
       "an empty range not padded"),
    _m("colours-19", "colours", MAPS, 'entry = MAPS.get(name) or MapEntry(name, "custom")', 'entry = MapEntry(name, "custom")',
       "our names not looked up"),
    _m("colours-20", "colours", MAPS, '"neutral": MapEntry("CET_L1", "neutral", (0.2, 0.85),',
       '"neutral": MapEntry("CET_L1", "neutral", (0.0, 1.0),', "neutral map spans black to white"),
    _m("colours-21", "colours", MAPS, '"diverging": MapEntry("CET_D1A", "diverging",', '"diverging": MapEntry("CET_R1", "diverging",',
       "diverging alias onto a rainbow"),
    # --- readers ----------------------------------------------------------------------------------------
    _m("readers-01", "readers", PLY, "        faces.append(_fan(polygons.items, polygons.lengths))\n",
       "        whole = _fan(polygons.items, polygons.lengths)\n"
       "        faces.append(whole[np.cumsum(polygons.lengths - 2) - (polygons.lengths - 2)] if faces else whole)\n",
       "issue16: PLY with strips and polygons: each polygon cut to its first triangle"),
    _m("readers-02", "readers", RAW, "[corners[base], corners[base + step], corners[base + step + 1]]",
       "[corners[base], corners[base + step + 1], corners[base + step]]", "fan triangles wound backwards"),
    _m("readers-03", "readers", RAW, "if len(lengths) and np.all(lengths == 3):", "if len(lengths) and np.all(lengths >= 3):",
       "polygons read as if triangles"),
    _m("readers-04", "readers", PLY, "triangles = np.column_stack([np.where(odd, b, a), np.where(odd, a, b), c])",
       "triangles = np.column_stack([a, b, c])", "strip winding not alternated"),
    _m("readers-05", "readers", PLY, "np.where(strips < 0, position + 1, 0)", "np.where(strips < 0, position, 0)",
       "a strip's restart one off (winding parity flips after -1)"),
    _m("readers-06", "readers", OBJ, "resolved = np.where(index > 0, index - 1, before + index)",
       "resolved = np.where(index > 0, index - 1, total + index)",
       "OBJ relative indices count back from the file's end"),
    _m("readers-07", "readers", OBJ, "few = np.flatnonzero(per_face < 3)", "few = np.flatnonzero(per_face < 2)",
       "an OBJ face of two corners accepted (and dropped)"),
    _m("readers-08", "readers", OBJ, "corners.min() < 1 or corners.max() > len(vertices)",
       "corners.min() < 0 or corners.max() > len(vertices)", "plain OBJ index 0 wraps to the last vertex"),
    _m("readers-09", "readers", PLY, "few = np.flatnonzero(polygons.lengths < 3)", "few = np.flatnonzero(polygons.lengths < 2)",
       "a PLY face of two corners accepted"),
    _m("readers-10", "readers", OFF, "if len(body_rows) > n_vertices + n_faces:",
       "if len(body_rows) > n_vertices + n_faces + 1:", "OFF: one row more than declared tolerated"),
    _m("readers-11", "readers", OFF, "~np.isin(colour, (0, 1, 3, 4))", "~np.isin(colour, (0, 1, 2, 3, 4))",
       "OFF: a face colour of 2 numbers accepted"),
    _m("readers-12", "readers", STL, "corners = numbers.reshape(count, 12)[:, 3:].reshape(-1, 3)",
       "corners = numbers.reshape(count, 12)[:, :9].reshape(-1, 3)", "ASCII STL: the normal read as the first corner"),
    _m("readers-13", "readers", OBJ, "vertices = numbers.reshape(listed, -1)[:, :3].copy()",
       "vertices = numbers.reshape(listed, -1)[:, -3:].copy()", "OBJ v with colours: the last three numbers read"),
    _m("readers-14", "readers", RAW, "unreferenced=int(len(vertices) - used.sum()))", "unreferenced=0)",
       "unreferenced vertices not counted"),
    _m("readers-15", "readers", OBJ, 'is_v = (c0 == ord("v")) & space1', 'is_v = (c0 == ord("v"))',
       "OBJ vt/vn lines counted as vertices"),
    _m("readers-16", "readers", OFF, "extras = 3 * bool(keyword.group(3)) + 2 * bool(keyword.group(1))",
       "extras = 3 * bool(keyword.group(3)) + 3 * bool(keyword.group(1))", "OFF: ST vertices with 3 texture numbers"),
    _m("readers-17", "readers", STL, "if len(data) < 84 + 50 * count:", "if len(data) < 84 + 50 * (count - 1):",
       "binary STL: one facet short tolerated"),
    _m("readers-18", "readers", TEXT, "data = data.replace(b\"\\r\\n\", b\"\\n\").replace(b\"\\r\", b\"\\n\")",
       "data = data.replace(b\"\\r\\n\", b\"\\n\")", "a lone CR not a line end"),
    # --- pseudonormals ----------------------------------------------------------------------------------
    _m("normals-01", "pseudonormals", NORMALS, "vsum[vid[t, k], j] += angle * fn[t, j]", "vsum[vid[t, k], j] += fn[t, j]",
       "issue16: vertex pseudonormal without its angle weights"),
    _m("normals-02", "pseudonormals", NORMALS, "vsum[vid[t, k], j] += angle * fn[t, j]",
       "vsum[vid[t, k], j] += length * fn[t, j]", "vertex pseudonormal area-weighted"),
    _m("normals-03", "pseudonormals", NORMALS, "esum[eid[t, k], j] += fn[t, j]", "esum[eid[t, k], j] += angle * fn[t, j]",
       "edge pseudonormal weighted by a corner angle"),
    _m("normals-04", "pseudonormals", NORMALS, "np.unique(pairs[:, 0] * nv + pairs[:, 1], return_inverse=True)",
       "np.unique(pairs[:, 0] + pairs[:, 1], return_inverse=True)", "edges keyed by the sum of their ends"),
    _m("normals-05", "pseudonormals", NORMALS, "nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x",
       "nx, ny, nz = e1y * e2z - e1z * e2y, e1x * e2z - e1z * e2x, e1x * e2y - e1y * e2x",
       "cross product's y component with the wrong sign"),
]
