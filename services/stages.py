"""The stages of a comparison and of a job, and the progress callback that reports them.

The pipeline reports ``COMPARISON_STAGES``; a job adds ``fetching`` before and ``uploading`` after.
``alignment`` (moving the actual into the reference frame) is a stage only when the preset aligns
(``alignment.mode`` not ``none``), ``exporting`` only when it exports.
"""

from __future__ import annotations

from collections.abc import Callable

Progress = Callable[[str, float], None]
"""``progress(stage, fraction)``: ``stage`` is one of the stage names, ``fraction`` in [0, 1] of it."""

COMPARISON_STAGES = ("loading", "alignment", "sampling", "distances", "statistics", "exporting")
JOB_STAGES = ("fetching",) + COMPARISON_STAGES + ("uploading",)
# Share of the whole job each stage stands for, for an overall fraction; distances dominate.
STAGE_WEIGHTS = {"fetching": 0.05, "loading": 0.1, "alignment": 0.2, "sampling": 0.1, "distances": 0.5,
                 "statistics": 0.05, "exporting": 0.15, "uploading": 0.05}


def no_progress(stage: str, fraction: float) -> None:
    """A progress callback that reports nowhere."""


def job_stages(exporting: bool | None, aligning: bool | None = None) -> tuple[str, ...]:
    """The stages a job goes through, with or without ``exporting`` and ``alignment`` (None: not known yet,
    taken as without)."""
    return tuple(name for name in JOB_STAGES
                 if (name != "exporting" or exporting) and (name != "alignment" or aligning))


def overall_fraction(stage: str, fraction: float, stages: tuple[str, ...]) -> float:
    """Fraction of the whole job done, ``stage`` being ``fraction`` done, given the stages this job runs."""
    weights = [STAGE_WEIGHTS.get(name, 0.05) for name in stages]
    index = stages.index(stage) if stage in stages else 0
    done = sum(weights[:index]) + weights[index] * min(max(fraction, 0.0), 1.0)
    return round(done / sum(weights), 4)
