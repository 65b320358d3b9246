"""Scenario schema: defaults from the source, every error path named, bundled scenarios."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from vgrav.surveys.errors import InputError
from vgrav.surveys.scenario import (
    Scenario,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
    resolve_scenario,
    schema_markdown,
)
from vgrav.surveys.scenario_sections import KNOTS

DOCS = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"


def _messages(data: dict) -> list[str]:
    with pytest.raises(InputError) as exc:
        parse_scenario(data, source="s.toml")
    return exc.value.messages


def test_defaults_follow_the_source():
    sc = parse_scenario({}, name="x")
    assert sc.scenario.name == "x"
    assert sc.scenario.ellipsoid == "PZ-90.11"
    assert sc.motion.speed == pytest.approx(2.5 * 1852 / 3600)
    assert sc.motion.speed == pytest.approx(2.5 * KNOTS)
    assert sc.motion.depth == 300.0
    imu = sc.imu
    assert (imu.gyro_arw, imu.gyro_bias_sigma, imu.gyro_bias_instability,
            imu.gyro_bias_time) == (0.002, 0.01, 0.003, 3600.0)
    assert (imu.accel_vrw, imu.accel_bias_sigma, imu.accel_bias_drift,
            imu.accel_bias_random_walk, imu.accel_scale_sigma) == (1.0, 10.0, 10.0, 2.0, 20.0)
    assert imu.cone_half_angle == pytest.approx(54.7356, abs=1e-4)
    assert (sc.dvl.sigma, sc.dvl.scale_sigma, sc.dvl.misalignment_sigma) == (0.003, 0.001, 0.5)
    assert sc.depth.sigma == 0.01
    assert (sc.gnss.sigma_horizontal, sc.gnss.sigma_vertical, sc.gnss.rate) == (3.0, 5.0, 1.0)
    assert sc.gravity_ties.sigma == 0.05 and sc.gravity_ties.start and sc.gravity_ties.end


def test_unknown_keys_and_sections_are_named():
    msgs = _messages({"imu": {"gyro_arv": 0.1}, "sensors": {}, "field": {"prism": [{"tops": 1}]}})
    assert any("[imu] unknown key 'gyro_arv'" in m for m in msgs)
    assert any("unknown section [sensors]" in m for m in msgs)
    assert any("[[field.prism]] #1 unknown key 'tops'" in m for m in msgs)
    assert all(m.startswith("s.toml: ") for m in msgs)


def test_types_ranges_and_choices_all_reported_at_once():
    msgs = _messages({"imu": {"rate": "fast", "gyro_arw": -1.0, "kind": "triad"},
                      "motion": {"speed": 0.0}, "depth": {"lever_arm": [1, 2]},
                      "gravity_ties": {"start": 1}, "lines": {"tack_count": 2.5}})
    joined = "\n".join(msgs)
    assert "[imu] rate = 'fast': expected a number" in joined
    assert "[imu] gyro_arw = -1.0: expected at least 0.0" in joined
    assert "[imu] kind = 'triad': expected one of 'increments', 'rates', 'redundant'" in joined
    assert "[motion] speed = 0.0: expected a positive number" in joined
    assert "[depth] lever_arm = [1, 2]: expected an array of 3 numbers" in joined
    assert "[gravity_ties] start = 1: expected true or false" in joined
    assert "[lines] tack_count = 2.5: expected an integer" in joined
    assert len(msgs) == 7


def test_consistency_checks():
    msgs = _messages({
        "scenario": {"time_origin": "2026-06-01T00:00:00+03:00", "reference_depth": 900.0},
        "imu": {"rate": 100.0, "fault": [{"kind": "step", "sensor": "gyro_4"}]},
        "dvl": {"rate": 3.0, "min_altitude": 10.0, "max_altitude": 5.0},
        "motion": {"depth": 500.0},
        "products": {"crs": "UTM"},
        "field": {"prism": [{"east_min": 0, "east_max": -1, "north_min": 0, "north_max": 1,
                             "top": 100, "bottom": 50, "density": 1}],
                  "point_mass": [{"east": 0, "north": 0, "depth": 450, "radius": 100,
                                  "density": 1}]},
    })
    joined = "\n".join(msgs)
    for part in ("expected a UTC instant", "reference_depth = 900.0",
                 "[dvl] rate = 3.0: must divide [imu] rate = 100.0",
                 "[motion] depth = 500.0: must be above the sea floor",
                 "[products] crs = 'UTM'", "east_max = -1.0: must exceed east_min",
                 "bottom = 50.0: must be deeper than top", "top = 100.0: must be below the sea",
                 "[[field.point_mass]] #1 depth = 450.0", "sensor = 'gyro_4'",
                 "[dvl] max_altitude = 5.0: must exceed min_altitude"):
        assert part in joined, part
    assert "not an ISO" not in joined
    assert "ISO 8601" in "\n".join(_messages({"scenario": {"time_origin": "yesterday"}}))


def test_redundant_fault_sensor_names():
    sc = parse_scenario({"imu": {"kind": "redundant", "fault": [
        {"kind": "step", "sensor": "gyro_3", "t_start": 10.0, "magnitude": 0.5},
        {"kind": "gap", "t_start": 5.0, "duration": 0.2}]}})
    assert [f.kind for f in sc.imu.fault] == ["step", "gap"]
    assert any("sensor = 'gyro_x'" in m for m in _messages(
        {"imu": {"kind": "redundant", "fault": [{"kind": "ramp", "sensor": "gyro_x"}]}}))


def test_declared_overrides_only_survey_keys():
    sc = parse_scenario({"imu": {"declared": {"accel_bias_instability": 5.0}}})
    assert sc.imu.declared == {"accel_bias_instability": 5.0}
    assert any("[imu.declared] unknown key 'accel_nonlinearity_sigma'" in m
               for m in _messages({"imu": {"declared": {"accel_nonlinearity_sigma": 1.0}}}))


def test_noise_only_keeps_the_white_noise():
    sc = resolve_scenario("tsl-reference")
    floor = sc.noise_only()
    assert floor.imu.gyro_arw == sc.imu.gyro_arw and floor.imu.accel_vrw == sc.imu.accel_vrw
    assert floor.depth.sigma == sc.depth.sigma and floor.dvl.sigma == sc.dvl.sigma
    assert floor.gnss.sigma_horizontal == sc.gnss.sigma_horizontal
    for key in ("gyro_bias_sigma", "gyro_bias_instability", "accel_bias_sigma",
                "accel_bias_random_walk", "accel_bias_drift", "accel_scale_sigma"):
        assert getattr(floor.imu, key) == 0.0, key
    assert floor.dvl.scale_sigma == 0.0 and floor.dvl.misalignment_sigma == 0.0
    assert sc.imu.accel_bias_drift > 0.0  # the original is unchanged


def test_ideal_and_scaled():
    sc = resolve_scenario("tsl-reference")
    ideal = sc.ideal()
    for f in dataclasses.fields(ideal.imu):
        if f.name.startswith(("gyro_", "accel_")) and not f.name.endswith("_time"):
            assert getattr(ideal.imu, f.name) == 0.0, f.name
    assert ideal.dvl.sigma == ideal.dvl.scale_sigma == ideal.dvl.misalignment_sigma == 0.0
    assert ideal.dvl.dropout_fraction == ideal.depth.sigma == ideal.gnss.sigma_vertical == 0.0
    assert ideal.motion == sc.motion and ideal.field == sc.field
    half = sc.scaled(0.5)
    assert half.lines.tack_length == sc.lines.tack_length / 2
    assert half.gravity_ties.duration == sc.gravity_ties.duration / 2
    assert half.lines.tack_spacing == sc.lines.tack_spacing
    assert sc.scaled(1.0) is sc
    nested = sc.replace(field={"random": {"count": 3}}, imu={"rate": 100.0})
    assert nested.field.random.count == 3 and nested.field.prism == sc.field.prism
    assert nested.imu.rate == 100.0 and nested.imu.gyro_arw == sc.imu.gyro_arw
    with pytest.raises(InputError):
        sc.scaled(0.0)


def test_bundled_scenarios_load_and_resolve(tmp_path):
    names = bundled_scenarios()
    assert {"demo", "tsl-reference"} <= set(names)
    for name in names:
        sc = resolve_scenario(name)
        assert isinstance(sc, Scenario)
    assert resolve_scenario("surveys/demo.toml").scenario.name == "demo"
    tsl = resolve_scenario("tsl-reference")
    assert tsl.imu.rate == 200.0 and tsl.motion.depth == 300.0
    with pytest.raises(InputError, match="not a bundled scenario"):
        resolve_scenario("no-such-scenario")
    bad = tmp_path / "bad.toml"
    bad.write_text("[imu\nrate = 1", encoding="utf-8")
    with pytest.raises(InputError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(InputError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_a_folder_named_like_a_bundled_scenario_does_not_hide_it(tmp_path, monkeypatch):
    # ``vgrav simulate demo demo`` leaves ./demo; ``vgrav demo`` afterwards must still work
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo").mkdir()
    assert resolve_scenario("demo").scenario.name == "demo"
    # a scenario file in the working folder still wins over nothing
    (tmp_path / "mine").write_text('[scenario]\nname = "mine"\n', encoding="utf-8")
    assert resolve_scenario("mine").scenario.name == "mine"


def test_docs_list_every_key():
    text = DOCS.read_text(encoding="utf-8")
    table = schema_markdown()
    for line in table.splitlines():
        if line.startswith("| `"):
            key = line.split("`")[1]
            assert f"`{key}`" in text, key
    assert table in text, "docs/scenarios.md is out of date: paste schema_markdown()"
