"""Trends: the individuals chart, the Western Electric rules and Cpk (services/jobs/trends.py) against
hand-computed series and a plain loop written from the rules' text, and GET /v1/trends on an index of
two tenants (SQLite)."""

from __future__ import annotations

import random
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.jobs import spec, trends
from services.jobs.index import open_index, rows
from services.jobs.settings import Settings

T0 = datetime(2026, 12, 1, tzinfo=timezone.utc)


def test_sigma_is_the_mean_moving_range_over_1_128():
    assert trends.moving_range_sigma(np.array([1.0, 3.0, 2.0, 6.0])) == pytest.approx((2 + 1 + 4) / 3 / 1.128,
                                                                                   rel=1e-15)
    drawn = trends.chart(np.array([1.0, 2.0, 3.0]))
    assert drawn.centre == 2.0 and drawn.sigma == pytest.approx(1 / 1.128, rel=1e-15)
    assert (drawn.lower, drawn.upper) == pytest.approx((2 - 3 / 1.128, 2 + 3 / 1.128), rel=1e-15)
    assert drawn.violations == [[], [], []]


def test_each_rule_fires_where_a_hand_count_says_and_not_on_a_line():
    # centre 0, sigma 1; per point, the hand count (see the module docstring for the rules)
    x = [0.2, 2.5, 0.1, 2.1, -0.5, 1.5, 1.2, 0.3, 1.1, 1.3, 0.4, 0.6, 0.7, -2.0, 3.0, -3.2, -2.5]
    expected = {
        3: ["we2"],   # 2.5 and 2.1 beyond 2 sigma in [2.5, 0.1, 2.1]; 2.5 alone before (1 of [0.2, 2.5])
        9: ["we3"],   # 1.5, 1.2, 1.1, 1.3 beyond 1 sigma in the 5 ending here
        12: ["we4"],  # 1.5 ... 0.7: 8 in a row above the centre (the -0.5 before them ends the run before)
        13: [],       # -2.0 is on the 2-sigma line: not beyond it
        14: [],       # 3.0 is on the 3-sigma limit: not a violation of rule 1
        15: ["we1"],  # -3.2: beyond 3 sigma; below 2 sigma only it of [-2.0, 3.0, -3.2]
        16: ["we2"],  # -3.2 and -2.5 beyond 2 sigma below, 2 of [3.0, -3.2, -2.5]
    }
    got = trends.western_electric(np.array(x), 0.0, 1.0)
    assert got == [expected.get(i, []) for i in range(len(x))]
    below = trends.western_electric(-np.array(x), 0.0, 1.0)  # the mirror image breaks the same rules below
    assert below == got


def plain_rules(x: list[float], centre: float, sigma: float) -> list[list[str]]:
    """The rules as their text reads, one point and one window at a time (the oracle)."""
    out = []
    for i in range(len(x)):
        found = []
        for name, needed, window, k in (("we1", 1, 1, 3), ("we2", 2, 3, 2), ("we3", 4, 5, 1), ("we4", 8, 8, 0)):
            for sign in (1, -1):
                side = [sign * (v - centre) > k * sigma for v in x[max(0, i - window + 1):i + 1]]
                if side[-1] and sum(side) >= needed:
                    found.append(name)
                    break
        out.append(found)
    return out


def test_the_rules_agree_with_a_plain_loop_on_random_series_with_drifts():
    rng = random.Random(5)
    for case in range(300):
        n = rng.randrange(1, 40)
        x = [rng.gauss(0, 1) + (rng.uniform(-3, 3) if i > n // 2 and case % 2 else 0) for i in range(n)]
        if case % 7 == 0:  # values on the lines, exactly
            x = [float(rng.choice([-3, -2, -1, 0, 1, 2, 3])) for _ in range(n)]
        drawn = trends.chart(np.array(x))
        if drawn.sigma:
            assert drawn.violations == plain_rules(x, drawn.centre, drawn.sigma), x
        centre, sigma = rng.uniform(-1, 1), rng.choice([0.5, 1.0, 2.0])
        assert trends.western_electric(np.array(x), centre, sigma) == plain_rules(x, centre, sigma)


def test_edges_no_points_one_point_and_zero_sigma():
    assert trends.chart(np.array([])) == trends.Chart(None, None, None, None, [])
    assert trends.chart(np.array([0.7])) == trends.Chart(0.7, None, None, None, [[]])
    flat = trends.chart(np.full(12, 0.1))  # a zero moving range: limits on the centre line, nothing beyond
    assert flat.sigma == 0.0 and flat.violations == [[]] * 12
    assert trends.cpk("mean", flat.centre, flat.sigma, {"lower": -1.0, "upper": 1.0}) is None
    assert trends.cpk("mean", 0.5, None, {"lower": -1.0, "upper": 1.0}) is None


def test_cpk_against_the_band_by_the_sides_a_metric_can_cross():
    band = trends.tolerance_of("mean", -0.1, 0.1, 0.95)
    assert band == {"lower": -0.1, "upper": 0.1}
    assert trends.cpk("mean", 0.04, 0.01, band) == pytest.approx((0.1 - 0.04) / 0.03)  # a magnitude: upper side
    raised = trends.tolerance_of("p90", 0.01, 0.1, None)  # a lower limit above 0 can be crossed
    assert trends.cpk("p90", 0.02, 0.01, raised) == pytest.approx(0.01 / 0.03)
    share = trends.tolerance_of("share_in_tolerance", -0.1, 0.1, 0.95)
    assert share == {"lower": 0.95, "upper": 1.0}
    assert trends.cpk("share_in_tolerance", 0.98, 0.01, share) == pytest.approx(1.0)
    assert trends.tolerance_of("rms", None, None, None) is None and trends.cpk("rms", 0.1, 0.01, None) is None
    assert trends.tolerance_of("share_in_tolerance", -0.1, 0.1, None) is None


def ended_row(tenant: str, i: int, part: str, mean: float, band=(-0.1, 0.1)) -> dict:
    at = T0 + timedelta(seconds=10 * i)
    job = {"tenant": tenant, "id": spec.new_job_id(at.timestamp()), "created_at": at.isoformat(timespec="milliseconds"),
           "spec": {"labels": {"part": part}}}
    return {**rows.from_accepted(job), "state": "succeeded", "mean": mean, "max_deviation": 4 * mean,
            "tolerance_lower": band[0] if band else None, "tolerance_upper": band[1] if band else None,
            "min_share": 0.95 if band else None}


@pytest.fixture()
def api(tmp_path):
    from api.app import create_app

    url = f"sqlite:///{tmp_path / 'index.sqlite3'}"
    index = open_index(url)
    settings = Settings(database_url=url, storage_url=f"file://{tmp_path / 'store'}", broker_url="memory://",
                        api_keys="key-a:tenant-a,key-b:tenant-b")
    with TestClient(create_app(settings)) as client:
        yield client, index


def test_the_route_answers_the_chart_of_a_label_and_another_tenant_sees_none_of_it(api):
    from api.trends import Trend

    client, index = api
    means = [0.02, 0.03, 0.025, 0.035, 0.09]
    made = [ended_row("tenant-a", i, "P-1", m) for i, m in enumerate(means)]
    other = [ended_row("tenant-b", i, "P-1", 0.5) for i in range(3)] + [ended_row("tenant-a", 9, "P-2", 0.01)]
    queued = dict(ended_row("tenant-a", 10, "P-1", 0.0), state="queued", mean=None)
    index.put_many(made + other + [queued])
    a = {"Authorization": "Bearer key-a"}
    response = client.get("/v1/trends", params={"label.part": "P-1", "metric": "mean"}, headers=a)
    assert response.status_code == 200, response.text
    body = Trend.model_validate(response.json()).model_dump(mode="json")
    assert body == response.json()  # the documented model, exactly
    assert [p["job_id"] for p in body["points"]] == [r["id"] for r in made]
    assert [p["value"] for p in body["points"]] == means
    assert body["points"][0]["time"] == "2026-12-01T00:00:00.000+00:00"
    centre = sum(means) / 5
    sigma = (0.01 + 0.005 + 0.01 + 0.055) / 4 / 1.128
    assert body["centre"] == pytest.approx(centre) and body["sigma"] == pytest.approx(sigma)
    assert body["limits"] == pytest.approx({"lower": centre - 3 * sigma, "upper": centre + 3 * sigma})
    assert body["tolerance"] == {"lower": -0.1, "upper": 0.1}
    assert body["cpk"] == pytest.approx((0.1 - centre) / (3 * sigma))
    assert body["count"] == 5 and body["label"] == {"part": "P-1"} and body["metric"] == "mean"
    maxima = client.get("/v1/trends", params={"label.part": "P-1", "metric": "max", "limit": 2}, headers=a).json()
    assert [p["value"] for p in maxima["points"]] == [4 * 0.035, 4 * 0.09]  # the newest points, oldest first
    assert maxima["tolerance"] == {"lower": -0.1, "upper": 0.1}
    b = client.get("/v1/trends", params={"label.part": "P-1", "metric": "mean"},
                   headers={"Authorization": "Bearer key-b"}).json()
    assert [p["value"] for p in b["points"]] == [0.5, 0.5, 0.5] and b["sigma"] == 0.0 and b["cpk"] is None
    none = client.get("/v1/trends", params={"label.part": "P-2", "metric": "mean"},
                      headers={"Authorization": "Bearer key-b"}).json()
    assert none["count"] == 0 and none["points"] == [] and none["centre"] is None and none["limits"] is None
    share = client.get("/v1/trends", params={"label.part": "P-1", "metric": "share_in_tolerance"}, headers=a).json()
    assert share["count"] == 0 and share["tolerance"] is None  # no job has a share: no points


def test_the_route_refuses_a_trend_without_a_label_or_with_an_unknown_metric(api):
    client, _ = api
    a = {"Authorization": "Bearer key-a"}
    for params in ({"metric": "mean"}, {"label.part": "P-1", "metric": "median"}, {"label.part": "P-1"},
                   {"label.": "x", "metric": "mean"}, {"label.part": "P-1", "metric": "mean", "limit": 0}):
        response = client.get("/v1/trends", params=params, headers=a)
        assert response.status_code == 422, (params, response.text)
        assert response.headers["content-type"].startswith("application/problem+json")
    assert client.get("/v1/trends", params={"label.part": "P-1", "metric": "mean"}).status_code == 401


def test_the_openapi_document_types_the_trend():
    from api.app import create_app

    document = create_app(Settings(storage_url="file:///tmp/none", broker_url="memory://")).openapi()
    answer = document["paths"]["/v1/trends"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert answer == {"$ref": "#/components/schemas/Trend"}
    trend = document["components"]["schemas"]["Trend"]
    assert set(trend["required"]) >= {"label", "metric", "points", "centre", "sigma", "limits", "cpk", "tolerance",
                                      "count"}
    point = document["components"]["schemas"]["TrendPoint"]["properties"]
    assert point["violations"]["items"]["enum"] == list(trends.RULES)


def test_a_row_from_a_manifest_holds_every_trend_figure_and_its_band():
    """What the worker writes at a job's end and `abstand index rebuild` writes from the manifest alike."""
    from services.jobs import manifests

    job = {"tenant": "t", "id": spec.new_job_id(), "created_at": spec.now(), "spec": {"labels": {"part": "P-1"}}}
    summary = {"directions": {"actual_to_reference": {"max": 0.3, "mean": 0.1, "rms": 0.15, "p90": 0.25}},
               "verdict": {"pass": True, "share_in_tolerance": 0.97, "lower": -0.2, "upper": 0.4, "min_share": 0.95}}
    row = rows.from_manifest(manifests.build_manifest(job, "succeeded", started_at=spec.now(), summary=summary))
    assert {name: row[name] for name in trends.METRICS.values()} == {
        "p90": 0.25, "max_deviation": 0.3, "mean": 0.1, "rms": 0.15, "share_in_tolerance": 0.97}
    assert (row["tolerance_lower"], row["tolerance_upper"], row["min_share"]) == (-0.2, 0.4, 0.95)
    bare = rows.from_manifest(manifests.build_manifest(job, "succeeded", started_at=spec.now(), summary={
        "directions": {"actual_to_reference": {"max": 0.3, "mean": 0.1, "rms": 0.15, "p90": 0.25}}}))
    assert bare["share_in_tolerance"] is None and bare["tolerance_lower"] is None and bare["p90"] == 0.25


def test_a_callback_gets_the_events_it_lists_and_the_job_s_end_by_default():
    from pydantic import ValidationError

    from services.jobs.spec import JobSpec, subscribed

    url = "https://receiver.example/hook"
    default = JobSpec(reference="t/a.obj", actual="t/b.obj", callback_url=url).model_dump(mode="json")
    assert [subscribed(default, e) for e in spec.EVENTS] == [True, True, True, False]
    alarm_only = JobSpec(reference="t/a.obj", actual="t/b.obj", callback_url=url,
                         callback_events=["trend.alarm"]).model_dump(mode="json")
    assert [subscribed(alarm_only, e) for e in spec.EVENTS] == [False, False, False, True]
    older = {"callback_url": url}  # a job accepted before callback_events existed
    assert subscribed(older, "job.failed") and not subscribed(older, "trend.alarm")
    assert not subscribed({"callback_url": None, "callback_events": ["trend.alarm"]}, "trend.alarm")
    for events in ([], ["job.started"]):
        with pytest.raises(ValidationError):
            JobSpec(reference="t/a.obj", actual="t/b.obj", callback_url=url, callback_events=events)
