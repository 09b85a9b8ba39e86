"""One comparison, start to finish: load, sample, measure, summarise, export.

This is the single code path for a comparison: the CLI calls it with a local folder and a progress
bar, the worker with a temporary folder that it then uploads. Nothing here knows which one it is.

The package's topics: :mod:`.comparison` (:class:`Comparison`, the one dispatcher of the engine, and the
samples' status rules), :mod:`.inputs` (:func:`prepare`: load, align, sample), :mod:`.summary` (statistics,
bounds, verdict, regions), :mod:`.kernels` (compiling the kernels ahead of a run) and :mod:`.run`
(:func:`run_comparison`). The names other modules use are imported here; a test that replaces a function a
module calls replaces it in that module (``services.pipeline.run.kernels_compiled``).
"""

from __future__ import annotations

from services.pipeline.comparison import Caches, Comparison, Measure, Part, measure_here
from services.pipeline.comparison import _status as _status
from services.pipeline.inputs import prepare, tessellation
from services.pipeline.kernels import _warm_up as _warm_up
from services.pipeline.kernels import kernels_compiled, warm_up_kernels
from services.pipeline.run import (
    Measured,
    draw_exports,
    measure_comparison,
    run_comparison,
    sample_names,
    write_samples,
)
from services.pipeline.summary import POSE_SIGMA, deflection, region_areas
from services.pipeline.summary import _versions as _versions

__all__ = [
    "POSE_SIGMA",
    "Caches",
    "Comparison",
    "Measure",
    "Measured",
    "Part",
    "deflection",
    "draw_exports",
    "kernels_compiled",
    "measure_comparison",
    "measure_here",
    "prepare",
    "region_areas",
    "run_comparison",
    "sample_names",
    "tessellation",
    "warm_up_kernels",
    "write_samples",
]
