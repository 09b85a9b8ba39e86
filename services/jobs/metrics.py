"""Service metrics, counted in Redis by every process and read at scrape time (``GET /metrics``).

The API and the workers are separate processes, often on separate hosts: prometheus_client's
multiprocess mode needs one shared folder, which pods do not have. So each event adds to one Redis hash
(``abstand:metrics``, HINCRBYFLOAT is atomic), and the API turns that hash, the queue length and the
running set into Prometheus text when scraped. Counters survive process restarts; a Redis flush
resets them, which Prometheus reads as a counter reset.
"""

from __future__ import annotations

import json
import logging
import math

log = logging.getLogger("abstand.metrics")
# Stage durations (s): from a tenth of a second to the default soft limit.
BUCKETS = (0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, math.inf)
STAGE_HISTOGRAM = "abstand_stage_duration_seconds"
HELP = {
    "abstand_jobs_submitted_total": ("counter", "Jobs accepted by the API."),
    "abstand_jobs_finished_total": ("counter", "Jobs that reached a terminal state, by state."),
    "abstand_job_failures_total": ("counter", "Failed jobs by error type."),
    "abstand_exports_finished_total": ("counter", "Succeeded jobs' exports written after the job's end, by outcome "
                                                  "(stored, failed) and failure type."),
    "abstand_webhook_deliveries_total": ("counter", "Webhook attempts by outcome (delivered, retried, failed)."),
    "abstand_parts_measured_total": ("counter", "Parts of shared (split) jobs measured, by the job's worker or a "
                                                "helper."),
    STAGE_HISTOGRAM: ("histogram", "Duration of each stage of succeeded jobs."),
}


def field(name: str, **labels: str) -> str:
    """The hash field of one series: its name and its labels as sorted JSON."""
    return name + json.dumps(labels, sort_keys=True)


def count(live, name: str, amount: float = 1.0, **labels: str) -> None:
    record(live, {field(name, **labels): amount})


def record(live, increments: dict[str, float]) -> None:
    """Add ``increments``; metrics never fail the job or the request that counts them."""
    try:
        live.add_metrics(increments)
    except Exception as exc:  # noqa: BLE001 - Redis down: a lost count beats a failed job
        log.warning("metrics not recorded: %s", exc)


def observations(name: str, value: float, **labels: str) -> dict[str, float]:
    """Increments for one histogram observation (cumulative buckets, as Prometheus exposes them)."""
    out = {field(name + "_bucket", le=_le(bound), **labels): 1.0 for bound in BUCKETS if value <= bound}
    out[field(name + "_sum", **labels)] = value
    out[field(name + "_count", **labels)] = 1.0
    return out


def job_ended(live, manifest: dict) -> None:
    """Count a job that reached its terminal state: state, failure type, and stage durations."""
    increments = {field("abstand_jobs_finished_total", state=manifest["state"]): 1.0}
    if manifest.get("error"):
        increments[field("abstand_job_failures_total", type=manifest["error"].get("type", "unknown"))] = 1.0
    if manifest["state"] == "succeeded":
        for stage, seconds in (manifest.get("timings") or {}).items():
            for key, amount in observations(STAGE_HISTOGRAM, float(seconds), stage=stage).items():
                increments[key] = increments.get(key, 0.0) + amount
    record(live, increments)


def exports_ended(live, manifest: dict) -> None:
    """Count a succeeded job's exports that ended (stored or failed), and the durations of their stages."""
    error = manifest.get("exports_error") or {}
    increments = {field("abstand_exports_finished_total", outcome=manifest["exports"],
                        type=error.get("type", "")): 1.0}
    if manifest["exports"] == "stored":
        timings = manifest.get("timings") or {}
        for stage in ("exporting", "exports_uploading", "exports_total"):
            for key, amount in observations(STAGE_HISTOGRAM, float(timings.get(stage, 0.0)), stage=stage).items():
                increments[key] = increments.get(key, 0.0) + amount
    record(live, increments)


def _le(bound: float) -> str:
    return "+Inf" if math.isinf(bound) else repr(bound)


def exposition(live, queues: list[str], indexed: dict[tuple[str, str], int] | None = None,
               webhooks: dict[tuple[str, str], int] | None = None,
               stored: dict[tuple[str, str], int] | None = None) -> bytes:
    """The Prometheus text for the values in Redis, the queue depths and the running jobs, and the
    results index's counts of jobs and of webhook outcomes by tenant and state (None: not shown, the
    index being unreachable)."""
    from prometheus_client import CollectorRegistry, generate_latest
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

    values = live.metrics()
    series: dict[str, list[tuple[dict, float]]] = {}
    for key, value in values.items():
        name, _, labels = key.partition("{")
        series.setdefault(name, []).append((json.loads("{" + labels), value))

    class Snapshot:
        def collect(self):
            for name, (kind, text) in HELP.items():
                if kind == "counter":
                    names = _label_names(series.get(name, []))
                    family = CounterMetricFamily(name.removesuffix("_total"), text, labels=names)
                    for labels, value in sorted(series.get(name, []), key=lambda s: sorted(s[0].items())):
                        family.add_metric([labels.get(k, "") for k in names], value)
                    yield family
                else:
                    yield _histogram(HistogramMetricFamily, name, text, series)
            depth = GaugeMetricFamily("abstand_queue_depth", "Jobs waiting in the broker queue.", labels=["queue"])
            for queue in queues:
                length = live.queue_length(queue)
                if length is not None:
                    depth.add_metric([queue], length)
            yield depth
            yield GaugeMetricFamily("abstand_jobs_running", "Jobs running now (holding a worker).",
                                    value=len(live.running()))
            for name, text, counts in (
                    ("abstand_jobs", "Jobs in the results index, by tenant and state.", indexed),
                    ("abstand_webhooks", "Jobs' webhook outcomes in the results index, by tenant and state.",
                     webhooks),
                    ("abstand_stored_bytes", "Bytes of job artifacts in the store by tenant and kind (samples, "
                     "exports, records), from the results index.", stored)):
                if counts is not None:
                    second = "kind" if name == "abstand_stored_bytes" else "state"
                    family = GaugeMetricFamily(name, text, labels=["tenant", second])
                    for (tenant, value), n in sorted(counts.items()):
                        family.add_metric([tenant, value], n)
                    yield family

    registry = CollectorRegistry(auto_describe=False)
    registry.register(Snapshot())
    return generate_latest(registry)


def _label_names(items) -> list[str]:
    return sorted({k for labels, _ in items for k in labels})


def _histogram(cls, name, text, series):
    family = cls(name, text, labels=["stage"])
    stages = sorted({labels["stage"] for labels, _ in series.get(name + "_count", [])})
    for stage in stages:
        buckets = {labels["le"]: value for labels, value in series.get(name + "_bucket", [])
                   if labels["stage"] == stage}
        total = next(v for labels, v in series[name + "_sum"] if labels["stage"] == stage)
        family.add_metric([stage], [(_le(b), buckets.get(_le(b), 0.0)) for b in BUCKETS], total)
    return family
