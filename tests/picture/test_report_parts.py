"""The report's parts on made-up data: the callouts' choice (closed cases), reference points, the HTML's tables."""

from __future__ import annotations

import numpy as np

from services.distance.engine import DistanceResult
from services.picture.report.callouts import reference_point_callouts, worst_callouts
from services.picture.report.html import Content, render_html
from services.presets import ReferencePoint
from services.results import KEPT, DirectionResult
from services.surface.sampling import Samples


def _direction(points: np.ndarray, distance: np.ndarray, status: np.ndarray | None = None) -> DirectionResult:
    n = len(points)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    samples = Samples(points, normals, np.zeros(n, dtype=np.int64), n)
    result = DistanceResult(distance, points.copy(), np.zeros(n, dtype=np.int64))
    return DirectionResult("actual_to_reference", samples, result,
                           np.full(n, KEPT, dtype=np.uint8) if status is None else status)


def test_worst_callouts_take_one_per_spot_and_skip_excluded_samples():
    # three clusters on the x axis at 0, 10, 20; the worst of each is known; one excluded sample is worse still
    x = np.concatenate([np.linspace(-0.5, 0.5, 11) + c for c in (0.0, 10.0, 20.0)] + [[5.0]])
    points = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    distance = np.concatenate([np.linspace(0.1, 0.2, 11), -np.linspace(0.1, 0.5, 11), np.linspace(0.1, 0.3, 11),
                               [9.0]])
    status = np.full(len(x), KEPT, dtype=np.uint8)
    status[-1] = KEPT + 1  # excluded: never a callout
    chosen = worst_callouts({"actual_to_reference": _direction(points, distance, status)}, 5, radius=2.0)
    assert [c.value for c in chosen] == [-0.5, 0.3, 0.2]  # one per cluster, worst first; then nothing is free
    assert [c.sample for c in chosen] == [21, 32, 10] and [c.number for c in chosen] == [1, 2, 3]
    assert [c.text for c in chosen] == ["1  -0.5", "2  +0.3", "3  +0.2"]
    # a radius smaller than the spacing: the next worst of the same cluster comes in
    near = worst_callouts({"actual_to_reference": _direction(points, distance, status)}, 2, radius=0.05)
    assert [c.sample for c in near] == [21, 20]


def test_a_reference_point_callout_takes_the_nearest_counted_sample():
    points = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    status = np.array([KEPT, KEPT + 1, KEPT], dtype=np.uint8)  # the nearest sample to B is excluded
    r = _direction(points, np.array([0.01, 0.5, -0.03]), status)
    refs = [ReferencePoint(name="A", reference=(0.1, 0, 0), actual=(0.1, 0, 0)),
            ReferencePoint(name="B", reference=(1.2, 0, 0), actual=(1.2, 0, 0))]
    a, b = reference_point_callouts({"actual_to_reference": r}, refs, first_number=4)
    assert (a.number, a.name, a.kind, a.sample, a.value) == (4, "A", "reference_point", 0, 0.01)
    assert (b.number, b.name, b.sample, b.value) == (5, "B", 2, -0.03)
    assert np.isclose(a.offset, 0.1) and np.isclose(b.offset, 0.8) and a.point == (0.1, 0.0, 0.0)


def test_the_html_shows_regions_and_the_alignment_pose_when_the_summary_has_them():
    summary = {"preset": {"name": "custom"}, "scenario": "asymmetric", "versions": {"abstand": "9"},
               "inputs": {"reference": {"name": "nominal.stl", "sha256": "ab" * 32}},
               "directions": {"actual_to_reference": {"count": 3, "min": 0.0, "p50": 0.1, "p75": 0.2, "p90": 0.3,
                                                      "max": 0.4, "mean": 0.15, "rms": 0.2, "std": 0.1}},
               "warnings": ["input <x> has 3 boundary edges"],
               "regions": [{"name": "bore <A>", "area": 3.5, "count": 12, "min": -0.01, "mean": 0.01, "max": 0.031,
                            "rms": 0.02, "share_in_tolerance": 1.0, "verdict": {"pass": True, "outcome": "pass"}},
                           {"name": "flange", "area": 9.0, "count": 40, "min": 0.0, "mean": 0.1, "max": 0.2,
                            "rms": 0.12, "share_in_tolerance": 0.5, "verdict": {"pass": False, "outcome": "fail"}}],
               "alignment": {"mode": "best_fit", "rotation_deg": [1.0, 2.0, 3.0], "translation": [0.5, 0, 0],
                             "transform": [[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}
    content = Content(summary=summary, title="t <1>", labels={"part": "P&1"}, generated="now", views=[],
                      legend_png=b"", histogram_png=b"", callouts=[])
    html = render_html(content, interactive=False)
    assert "input &lt;x&gt; has 3 boundary edges" in html
    assert "<h2>Regions</h2>" in html and "bore &lt;A&gt;" in html and "0.031" in html
    flange = html[html.index("<td>flange</td>"):]
    assert flange.index("fail") < flange.index("</tr>")  # each region's own verdict, on its row
    assert "<h2>Sign-off</h2>" in html and "Signature" in html and "Inspected by" in html
    assert "<h2>Alignment pose</h2>" in html and "+0.500000000" in html
    assert "P&amp;1" in html and "t &lt;1&gt;" in html and "No tolerance band set" in html
    assert "<script" not in html and "<model-viewer" not in html  # the print rendering has no viewer
    without = render_html(Content(summary={**summary, "regions": None, "alignment": {"mode": "none"}}, title="t",
                                  labels={}, generated="now", views=[], legend_png=b"", histogram_png=b"",
                                  callouts=[]), interactive=True)
    assert "Regions" not in without and "Alignment pose" not in without and "<model-viewer" not in without
