"""Work-size limits: one set of limits, checked before anything is allocated, by every entry point."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from services import limits, pipeline, presets
from services.errors import AbstandInputError, PresetError
from services.limits import Limits, OverLimit


def test_a_count_over_max_samples_is_refused_naming_the_key_the_value_and_the_limit():
    with pytest.raises(OverLimit) as caught:
        presets.resolve("asymmetric", {"sampling": {"count": 10**12}}, limits=Limits())
    (error,) = caught.value.errors
    assert error["loc"] == "sampling.count" and error["value"] == 10**12 and error["limit"] == 50_000_000
    assert "1000000000000" in str(caught.value) and "50000000" in str(caught.value)
    assert "ABSTAND_MAX_SAMPLES" in str(caught.value)


@pytest.mark.parametrize("written", [1e12, 200000.0, 3e8])
def test_integers_written_as_json_floats_are_refused_as_not_integers(written):
    document = json.loads(json.dumps({"sampling": {"count": written}}))
    with pytest.raises(PresetError) as caught:
        presets.resolve("asymmetric", document)
    assert caught.value.errors[0]["loc"] == "sampling.count"
    assert "must be an integer" in caught.value.errors[0]["msg"]


def test_glyphs_polygon_budget_and_percentiles_over_their_limits_are_each_named():
    small = Limits(max_glyphs=10, max_polygon_budget=5000, max_percentiles=2)
    overrides = {"glyphs": {"count": 11}, "export": {"polygon_budget": 5001},
                 "statistics": {"percentiles": [1, 2, 3]}}
    with pytest.raises(OverLimit) as caught:
        presets.resolve("asymmetric", overrides, limits=small)
    found = {e["loc"]: (e["value"], e["limit"]) for e in caught.value.errors}
    assert found == {"glyphs.count": (11, 10), "export.polygon_budget": (5001, 5000),
                     "statistics.percentiles": (3, 2)}


def test_values_at_the_limits_are_accepted():
    at = Limits(max_samples=1000, max_glyphs=10, max_polygon_budget=5000, max_percentiles=3)
    resolved = presets.resolve("asymmetric", {"sampling": {"count": 1000}, "glyphs": {"count": 10},
                                              "export": {"polygon_budget": 5000},
                                              "statistics": {"percentiles": [1, 2, 3]}}, limits=at)
    assert resolved.sampling.count == 1000


def test_the_limits_are_read_from_the_abstand_environment(monkeypatch):
    monkeypatch.setenv("ABSTAND_MAX_SAMPLES", "1000")
    with pytest.raises(OverLimit, match="over the limit of 1000"):
        presets.resolve("asymmetric", {"sampling": {"count": 1001}})
    monkeypatch.setenv("ABSTAND_MAX_SAMPLES", "lots")
    with pytest.raises(AbstandInputError, match="ABSTAND_MAX_SAMPLES"):
        limits.current()


def test_the_service_settings_carry_the_same_limits(monkeypatch):
    from services.jobs.settings import Settings

    monkeypatch.setenv("ABSTAND_MAX_GLYPHS", "7")
    settings = Settings()
    assert isinstance(settings, Limits) and settings.max_glyphs == 7 and settings.max_samples == 50_000_000


def test_the_default_job_memory_limit_is_a_fraction_of_the_machines_memory():
    assert 0 < Limits().max_job_bytes < limits.machine_memory()


def test_the_memory_estimate_refuses_a_job_with_the_estimate_in_the_message():
    tight = Limits(max_job_bytes=10_000_000)
    with pytest.raises(OverLimit) as caught:
        presets.resolve("asymmetric", {"sampling": {"count": 200_000}, "export": {"formats": []}}, limits=tight)
    (error,) = caught.value.errors
    assert error["estimate"] == 200_000 * limits.BYTES_PER_SAMPLE > 10_000_000
    assert "estimated 0.03 GB" in str(caught.value) and "ABSTAND_MAX_JOB_BYTES" in str(caught.value)


def test_both_directions_count_the_samples_of_both_surfaces_in_the_estimate():
    one = presets.resolve("asymmetric", {"export": {"formats": []}})
    both = presets.resolve("asymmetric", {"export": {"formats": []}, "directions": "both"})
    count = one.sampling.count
    assert limits.estimate_job_bytes(one, {r: count for r in limits.sampled_roles(one)}) * 2 == \
        limits.estimate_job_bytes(both, {r: count for r in limits.sampled_roles(both)})


@pytest.fixture()
def cube_pair(cube, write_obj):
    vertices, faces = cube
    return write_obj("reference.obj", vertices, faces), write_obj("actual.obj", vertices * 1.01, faces)


def test_a_density_that_resolves_to_too_many_samples_is_refused_as_a_preset_error_before_sampling(
        cube_pair, monkeypatch):
    def no_sampling(*args, **kwargs):
        raise AssertionError("sampled although the count is over the limit")

    monkeypatch.setattr(pipeline.inputs, "sample_surface", no_sampling)  # where prepare looks it up
    preset = presets.resolve("asymmetric", {"sampling": {"count": None, "density": 1e9}})
    with pytest.raises(OverLimit) as caught:  # a PresetError: the worker fails it as invalid-preset
        pipeline.prepare(*cube_pair, preset, limits=Limits())
    (error,) = caught.value.errors
    # the unit cube scaled by 1.01 has area 6 * 1.01**2
    assert error["loc"] == "sampling.density" and error["value"] == 6_120_600_000
    assert isinstance(caught.value, PresetError) and "1000000000.0 per unit area" in error["msg"]


def test_a_density_within_the_sample_limit_still_meets_the_memory_limit_before_sampling(cube_pair):
    preset = presets.resolve("asymmetric", {"sampling": {"count": None, "density": 1e6},
                                            "export": {"formats": []}})
    with pytest.raises(OverLimit, match="estimated .* GB") as caught:
        pipeline.prepare(*cube_pair, preset, limits=Limits(max_job_bytes=100_000_000))
    assert caught.value.errors[0]["estimate"] > 100_000_000


def test_a_density_within_every_limit_samples_as_before(cube_pair):
    preset = presets.resolve("asymmetric", {"sampling": {"count": None, "density": 100.0},
                                            "export": {"formats": []}})
    comparison = pipeline.prepare(*cube_pair, preset, limits=Limits())
    assert len(comparison.samples["actual"]) == 613  # ceil(100 * 6 * 1.01**2)


def test_the_cli_refuses_a_count_over_the_limit_with_exit_2_and_one_line(cube_pair, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", *map(str, cube_pair), "--set", "sampling.count=3e8",
         "--out", str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert run.returncode == 2 and run.stderr.strip().count("\n") == 0
    assert "sampling.count: must be an integer" in run.stderr
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", *map(str, cube_pair), "--set", "sampling.count=300000000",
         "--out", str(tmp_path / "out")], capture_output=True, text=True, check=False)
    assert run.returncode == 2 and run.stderr.strip().count("\n") == 0
    assert "300000000 samples per direction is over the limit of 50000000" in run.stderr
    assert not (tmp_path / "out" / "summary.json").exists()


# --- presets over the service are names or objects --------------------------------------------------


def test_a_string_that_is_no_built_in_gets_the_same_answer_whether_or_not_such_a_file_exists(tmp_path):
    path = tmp_path / "secret.json"
    path.write_text(json.dumps({"database_password": "x"}))
    with pytest.raises(PresetError) as existing:
        presets.resolve(str(path), files=False)
    path.unlink()
    with pytest.raises(PresetError) as missing:
        presets.resolve(str(path), files=False)
    assert str(existing.value) == str(missing.value) and existing.value.errors == missing.value.errors
    assert "database_password" not in str(existing.value) and "file" not in str(existing.value)


def test_file_presets_stay_a_cli_feature(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"extends": "asymmetric", "sampling": {"count": 1234}}))
    assert presets.resolve(str(path)).sampling.count == 1234


# --- JSON depth -----------------------------------------------------------------------------------


def nested(depth: int) -> str:
    return '{"a": ' * depth + "1" + "}" * depth


def test_json_depth_counts_arrays_and_objects_but_not_brackets_in_strings():
    assert limits.json_depth('{"a": [1, {"b": "[[[{{"}], "c": "\\"]"}') == 3
    assert limits.json_depth("12") == 0 and limits.json_depth(nested(100_000)) == 100_000


def test_json_at_the_depth_limit_parses_and_one_level_deeper_is_refused():
    assert limits.loads(nested(32), "x")
    with pytest.raises(limits.TooDeep, match="33 levels deep, over the limit of 32"):
        limits.loads(nested(33), "x")


def test_a_hundred_thousand_levels_are_refused_quickly():
    clock = time.perf_counter()
    with pytest.raises(limits.TooDeep):
        limits.loads(nested(100_000).encode(), "the request body")
    assert time.perf_counter() - clock < 1.0


def test_a_deep_preset_file_or_document_is_a_preset_error_not_a_recursion_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text(nested(5000))
    with pytest.raises(PresetError, match="levels deep"):
        presets.resolve(str(path))
    deep: dict = {}
    node = deep
    for _ in range(5000):
        node["a"] = {}
        node = node["a"]
    with pytest.raises(PresetError, match="levels deep"):
        presets.resolve({"extends": "asymmetric", "sampling": deep})
    with pytest.raises(PresetError, match="levels deep"):
        presets.resolve("asymmetric", {"sampling": deep})


def test_the_cli_refuses_a_density_that_gives_too_many_samples_with_exit_2_and_one_line(cube_pair, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", *map(str, cube_pair), "--set", "sampling.count=null",
         "--set", "sampling.density=1e9", "--out", str(tmp_path / "out")], capture_output=True, text=True,
        check=False)
    assert run.returncode == 2 and run.stderr.strip().count("\n") == 0, run.stderr
    assert "sampling.density: 6120600000 samples per direction" in run.stderr


@pytest.mark.parametrize("key, length", [("legend.title", 201), ("legend.units", 41), ("name", 201),
                                         ("description", 2001)])
def test_texts_drawn_or_stored_with_every_result_are_bounded(key, length):
    section, _, field = key.rpartition(".")
    document = {"extends": "asymmetric"}
    (document.setdefault(section, {}) if section else document)[field] = "x" * length
    with pytest.raises(PresetError) as caught:
        presets.resolve(document)
    assert caught.value.errors[0]["loc"] == key and "at most" in caught.value.errors[0]["msg"]
