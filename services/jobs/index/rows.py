"""Index rows from the store's records, and listed jobs from index rows: pure functions, no database.

A row made from a manifest is the same whether the worker wrote it as the job ended or
``abstand index rebuild`` read the manifest later, which is what makes a rebuilt index list the same.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np

from services.jobs.batches import max_deviation
from services.jobs.kinds import BIT, KINDS, artifact_kind

EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)
MS = timedelta(milliseconds=1)
# the summary figures a row keeps (and a trend may show), and the verdict's band
FIGURES = ("max_deviation", "mean", "rms", "p90", "share_in_tolerance")
BAND = ("tolerance_lower", "tolerance_upper", "min_share")


def to_ms(iso: str | datetime | None) -> int | None:
    """Milliseconds since the epoch of an ISO 8601 time (naive = UTC); exact for millisecond times."""
    if iso is None:
        return None
    at = datetime.fromisoformat(iso) if isinstance(iso, str) else iso
    if at.tzinfo is None:
        at = at.replace(tzinfo=timezone.utc)
    return (at - EPOCH) // MS


def to_iso(ms: int | None) -> str | None:
    """The ISO string the service writes (``services.jobs.now``: UTC, milliseconds) for ``ms``."""
    return None if ms is None else (EPOCH + ms * MS).isoformat(timespec="milliseconds")


def iso_times(ms: list[int | None]) -> list[str | None]:
    """:func:`to_iso` of each of ``ms``, all at once (numpy's formatting of milliseconds, the same text)."""
    if not ms:
        return []
    text = np.datetime_as_string(np.array([0 if at is None else at for at in ms], dtype="datetime64[ms]"), unit="ms")
    return [None if at is None else f"{formatted}+00:00" for at, formatted in zip(ms, text.tolist(), strict=True)]


def figures(summary: dict | None) -> dict[str, float | None]:
    """max_deviation (the largest absolute distance), mean, rms and p90 (of |d|) of the actual ->
    reference direction (else of the first direction measured), and the verdict's share in tolerance and
    band; None where the summary has none."""
    directions = (summary or {}).get("directions") or {}
    stats = directions.get("actual_to_reference") or next(iter(directions.values()), None) or {}
    verdict = (summary or {}).get("verdict") or {}
    return {"max_deviation": max_deviation(summary), "mean": stats.get("mean"), "rms": stats.get("rms"),
            "p90": stats.get("p90"), "share_in_tolerance": verdict.get("share_in_tolerance"),
            "tolerance_lower": verdict.get("lower"), "tolerance_upper": verdict.get("upper"),
            "min_share": verdict.get("min_share")}


def from_accepted(job: dict) -> dict:
    """The row of a job as the API accepted it (``job.json``): queued."""
    return {"tenant": job["tenant"], "id": job["id"], "state": "queued", "created_ms": to_ms(job.get("created_at")),
            "started_ms": None, "finished_ms": None, "attempts": None,
            "labels": dict((job.get("spec") or {}).get("labels") or {}), "passed": None, "verdict": None,
            "error": None, "purged": 0, **dict.fromkeys(FIGURES + BAND),
            **{f"{kind}_bytes": None for kind in KINDS}}


def from_manifest(manifest: dict) -> dict:
    """The row of a job that ended, from its manifest alone."""
    summary = manifest.get("summary")
    verdict = (summary or {}).get("verdict")
    return {"tenant": manifest["tenant"], "id": manifest["id"], "state": manifest["state"],
            "created_ms": to_ms(manifest.get("created_at")), "started_ms": to_ms(manifest.get("started_at")),
            "finished_ms": to_ms(manifest.get("finished_at")), "attempts": manifest.get("attempts"),
            "labels": dict(manifest.get("labels") or {}),
            "passed": None if verdict is None else bool(verdict.get("pass")), "verdict": verdict,
            "error": manifest.get("error"), **figures(summary), **stored(manifest)}


def stored(manifest: dict) -> dict:
    """The bytes of the job's artifacts by kind (``<kind>_bytes``) and the purged kinds as bits."""
    sizes = dict.fromkeys(KINDS, 0)
    for item in manifest.get("artifacts") or []:
        sizes[artifact_kind(item["name"])] += item.get("size") or 0
    return {"purged": sum(BIT[kind] for kind in manifest.get("purged") or []),
            **{f"{kind}_bytes": size for kind, size in sizes.items()}}


def listed(row) -> dict:
    """A listed job (the fields of ``GET /v1/jobs``' items) from an index row.

    A succeeded job's progress is complete, as its status from the manifest says; the live progress of
    a queued or running job is not in the index (the listing asks the live state for those).
    """
    done = row["state"] == "succeeded"
    return {"id": row["id"], "state": row["state"], "labels": row["labels"] or {},
            "created_at": to_iso(row["created_ms"]), "started_at": to_iso(row["started_ms"]),
            "finished_at": to_iso(row["finished_ms"]), "attempts": row["attempts"],
            "progress": {"stage": "uploading", "fraction": 1.0, "overall": 1.0} if done else None,
            "verdict": row["verdict"], "error": row["error"]}
