"""``GET /v1/trends``: one label's series over the archive as a control chart, from the results index.

The series is the tenant's succeeded jobs with that label (``label.part=4711``), oldest first, one point
per job; the chart, its rules and Cpk are :mod:`services.jobs.trends`'. The index is rebuilt from the
manifests, so a trend survives Redis and the index's own loss.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from services.jobs import trends

from .deps import ERRORS, CreatedWindow, created_window, get_runtime, tenant
from .listing import index_errors, label_filter
from .problems import Problem

router = APIRouter(prefix="/v1", tags=["trends"])
Metric = Literal["p90", "max", "mean", "rms", "share_in_tolerance"]  # services.jobs.trends.METRICS
Rule = Literal["we1", "we2", "we3", "we4"]  # services.jobs.trends.RULES


class TrendPoint(BaseModel):
    job_id: str
    time: str = Field(description="The job's created_at (ISO 8601, UTC).")
    value: float
    violations: list[Rule] = Field(description="The Western Electric rules this point violates.")


class Band(BaseModel):
    lower: float
    upper: float


class Trend(BaseModel):
    label: dict[str, str] = Field(description="The label filter of the series.")
    metric: Metric
    points: list[TrendPoint] = Field(description="Oldest first.")
    centre: float | None = Field(description="Centre line: the mean of the points (null without points).")
    sigma: float | None = Field(description="Individuals chart: mean moving range / 1.128 (null with fewer "
                                            "than 2 points).")
    limits: Band | None = Field(description="centre -/+ 3 sigma (null without a sigma).")
    cpk: float | None = Field(description="Against `tolerance`; null without a band or with a sigma of 0.")
    tolerance: Band | None = Field(description="The band of the newest job with a verdict: [lower, upper] for a "
                                               "distance metric, [min_share, 1] for share_in_tolerance.")
    count: int


@router.get("/trends", response_model=Trend, responses=ERRORS, summary="A label's series as a control chart",
            description="The series over time of your succeeded jobs with a label (`label.<key>=<value>`, e.g. "
                        "`?label.part=4711&metric=p90`; at least one is required, 422 without; several must all "
                        "match), the last `limit` points, oldest "
                        "first: an individuals control chart (centre line = mean, sigma = mean moving range / "
                        "1.128, limits at 3 sigma), the Western Electric rules violated at each point (`we1`: "
                        "beyond 3 sigma; `we2`: 2 of 3 beyond 2 sigma on one side; `we3`: 4 of 5 beyond 1 sigma "
                        "on one side; `we4`: 8 in a row on one side; a point on a limit is not beyond it) and Cpk "
                        "against the jobs' tolerance band. Metrics of the actual -> reference direction: `p90`, "
                        "`max`, `mean`, `rms` of |d|; `share_in_tolerance` of the verdict.")
def get_trend(request: Request, tenant: str = Depends(tenant),
              metric: Metric = Query(..., description="The figure each point shows."),  # noqa: B008
              created: CreatedWindow = Depends(created_window),  # noqa: B008
              limit: int = Query(1000, ge=1, le=10_000, description="At most this many points, the newest.")
              ) -> JSONResponse:
    label = label_filter(request)
    if not label:
        raise Problem("invalid-request", "a trend is the series of one label: add label.<key>=<value>, e.g. "
                      "label.part=4711", errors=[{"loc": "label", "msg": "no label.<key>=<value> given"}])
    index = index_errors(lambda: get_runtime(request).index)
    found = index_errors(index.trend, tenant, trends.METRICS[metric], labels=label,
                         created_after=created.after, created_before=created.before, limit=limit)
    # already Trend's shape (tests/service/test_trends.py validates it): not validated a second time
    return JSONResponse(trends.document(label, metric, found))
