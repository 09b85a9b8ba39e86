"""Comparisons against scans too large to hold: read, measured and counted a chunk at a time (issue 13).

:func:`compare` is :func:`services.pipeline.run_comparison` with the streamed run (:mod:`.run`) where
:func:`wants_streaming` says so. This package sits above the pipeline (it measures through
``Comparison.measure_points``), so the pipeline does not call it: the entry points (the CLI) call
:func:`compare`.
"""

from __future__ import annotations

from services.streaming.policy import wants_streaming
from services.streaming.run import compare, run_streamed

__all__ = ["compare", "run_streamed", "wants_streaming"]
