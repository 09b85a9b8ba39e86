"""Presets: built-ins resolve, unknown keys are named, overrides merge, --set parses JSON."""

import json

import pytest

from services import presets
from services.errors import PresetError


def test_every_builtin_resolves_and_names_itself():
    names = presets.builtin_names()
    assert {"asymmetric", "symmetric", "scan-alignment", "tolerance"} <= set(names)
    for name in names:
        assert presets.resolve(name).name == name


def test_asymmetric_is_one_sided_and_signed_symmetric_is_both_ways():
    asym, sym = presets.resolve("asymmetric"), presets.resolve("symmetric")
    assert (asym.directions, asym.distance.signed, asym.scenario) == ("actual_to_reference", True, "asymmetric")
    assert (sym.directions, sym.scenario) == ("both", "symmetric")


def test_user_preset_extends_a_builtin_and_overrides_single_keys():
    resolved = presets.resolve({"extends": "symmetric", "sampling": {"count": 1234}})
    assert resolved.sampling.count == 1234
    assert resolved.directions == "both"  # inherited
    assert resolved.sampling.seed == presets.resolve("symmetric").sampling.seed


def test_extension_chain_through_builtins():
    # scan-alignment extends symmetric: its upper bound and the parent's directions both hold.
    resolved = presets.resolve("scan-alignment")
    assert resolved.directions == "both" and resolved.distance.upper_bound is not None


@pytest.mark.parametrize(
    "document, where",
    [
        ({"samplng": {"count": 10}}, "samplng"),
        ({"sampling": {"cont": 10}}, "sampling.cont"),
        ({"distance": {"mode": "nearest"}}, "distance.mode"),
        ({"distance": {"cone_angle": 120}}, "distance.cone_angle"),
        ({"histogram": {"range": [1, 0]}}, "histogram.range"),
    ],
)
def test_a_bad_key_or_value_is_an_error_naming_it(document, where):
    with pytest.raises(PresetError) as caught:
        presets.resolve({"extends": "asymmetric", **document})
    assert where in str(caught.value)
    assert any(error["loc"].startswith(where) for error in caught.value.errors)


def test_non_euclidean_metric_needs_samples_mode():
    with pytest.raises(PresetError, match="mode='samples'"):
        presets.resolve("asymmetric", {"distance": {"metric": "maximum"}})
    assert presets.resolve("asymmetric", {"distance": {"metric": "maximum", "mode": "samples"}}).distance.metric == "maximum"


def test_count_and_density_are_alternatives():
    with pytest.raises(PresetError, match="exactly one"):
        presets.resolve("asymmetric", {"sampling": {"density": 10.0}})
    assert presets.resolve("asymmetric", {"sampling": {"density": 10.0, "count": None}}).sampling.density == 10.0


def test_unknown_builtin_and_missing_file_are_clear():
    with pytest.raises(PresetError, match="asymmetric"):
        presets.resolve("no-such-preset")
    with pytest.raises(PresetError, match="extends itself|unknown preset"):
        presets.resolve({"extends": "nope"})


def test_a_preset_file_is_read_and_bad_json_is_named(tmp_path):
    good = tmp_path / "mine.json"
    good.write_text(json.dumps({"extends": "asymmetric", "histogram": {"bins": 7}}))
    assert presets.resolve(str(good)).histogram.bins == 7
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(PresetError, match="bad.json: not valid JSON"):
        presets.resolve(str(bad))


def test_unsupported_version_is_refused():
    with pytest.raises(PresetError, match="version"):
        presets.resolve({"version": 2, "extends": "asymmetric"})


def test_set_reads_json_where_it_parses_else_strings():
    overrides = presets.parse_set(
        ["sampling.count=1000000", "distance.signed=false", "distance.cone_angle=null", "histogram.range=[0, 0.5]",
         "legend.title=Abweichung"]
    )
    assert overrides == {
        "sampling": {"count": 1000000},
        "distance": {"signed": False, "cone_angle": None},
        "histogram": {"range": [0, 0.5]},
        "legend": {"title": "Abweichung"},
    }
    with pytest.raises(PresetError, match="KEY=VALUE"):
        presets.parse_set(["sampling.count"])


def test_json_schema_is_published_and_forbids_unknown_keys():
    schema = presets.json_schema()
    assert schema["additionalProperties"] is False
    assert "sampling" in schema["properties"] and "extends" in schema["properties"]
    assert schema["$defs"]["Sampling"]["additionalProperties"] is False


def test_infinite_or_nan_values_are_refused_up_front():
    for overrides in ({"distance": {"upper_bound": float("inf")}}, {"sampling": {"density": float("nan"), "count": None}}):
        with pytest.raises(PresetError, match="finite"):
            presets.resolve("asymmetric", overrides)


def test_the_tolerance_map_needs_a_band_that_its_range_overlaps():
    with pytest.raises(PresetError, match="tolerance.lower/upper"):
        presets.resolve("asymmetric", {"color": {"map": "tolerance"}})
    with pytest.raises(PresetError, match="overlap"):
        presets.resolve("tolerance", {"tolerance": {"lower": -0.01, "upper": 0.01}, "color": {"range": [0.02, 0.05]}})
