"""survey.toml schema: types, units, defaults, allowed values, one message per problem."""

from __future__ import annotations

import copy
import datetime as dt
import tomllib
from pathlib import Path

import pytest
from survey_edits import SMALL_SURVEY

from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.schema import (
    DepthSection,
    GravityTie,
    ImuSection,
    ProductsSection,
    SurveyConfig,
    SurveySection,
    parse_config,
)

BASE = tomllib.loads((SMALL_SURVEY / "survey.toml").read_text())


def parse(doc, **kw):
    errors, doubts = ErrorCollector(), []
    config, _ = parse_config(doc, errors=errors, doubts=doubts, **kw)
    return config, errors.messages, doubts


def edited(section: str, key: str, value=..., *, tie: int | None = None):
    doc = copy.deepcopy(BASE)
    body = doc[section][tie] if tie is not None else doc[section]
    if value is ...:
        del body[key]
    else:
        body[key] = value
    return doc


def test_valid_config_types_and_values():
    config, errors, doubts = parse(BASE)
    assert errors == [] and doubts == []
    assert isinstance(config, SurveyConfig)
    assert isinstance(config.survey, SurveySection) and isinstance(config.imu, ImuSection)
    assert config.survey.time_origin == dt.datetime(2026, 6, 1, 6, 0, tzinfo=dt.UTC)
    assert config.survey.time_origin.tzinfo is dt.UTC
    assert config.depth == DepthSection("depth.csv", "depth", (0.5, 0.0, 0.1), 0.01)
    assert config.gravity_ties == (GravityTie(0.0, 8.0, 981921.37, 0.05, 59.95, 29.5, 18.0),)
    with pytest.raises(AttributeError):
        config.imu.gyro_arw = 1.0  # frozen


def test_defaults_of_optional_keys():
    doc = copy.deepcopy(BASE)
    for key in ("water_density", "sea_surface_height", "reference_depth"):
        del doc["survey"][key]
    for section in ("imu", "depth", "dvl", "gnss"):
        del doc[section]["file"]
    del doc["depth"]["quantity"]
    del doc["products"]
    del doc["gravity_tie"]
    config, errors, _ = parse(doc)
    assert errors == []
    assert config.survey.water_density == 1027.0
    assert config.survey.sea_surface_height == 0.0
    assert config.survey.reference_depth == "mean"
    assert (config.imu.file, config.depth.file, config.dvl.file, config.gnss.file) == (
        "imu.csv", "depth.csv", "dvl.csv", "gnss.csv")
    assert config.depth.quantity == "depth"
    assert config.products == ProductsSection(250.0, "auto")
    assert config.gravity_ties == ()


@pytest.mark.parametrize("value, expected", [
    ("2026-06-01T03:00:00+03:00", dt.datetime(2026, 6, 1, 0, 0, tzinfo=dt.UTC)),
    ("2026-06-01T00:00:00.250Z", dt.datetime(2026, 6, 1, 0, 0, 0, 250000, tzinfo=dt.UTC)),
    (dt.datetime(2026, 6, 1, tzinfo=dt.UTC), dt.datetime(2026, 6, 1, tzinfo=dt.UTC)),
])
def test_time_origin_forms(value, expected):
    config, errors, _ = parse(edited("survey", "time_origin", value))
    assert errors == []
    assert config.survey.time_origin == expected
    assert config.survey.time_origin.utcoffset() == dt.timedelta(0)


def test_native_toml_datetime():
    text = (SMALL_SURVEY / "survey.toml").read_text().replace(
        'time_origin = "2026-06-01T06:00:00Z"', "time_origin = 2026-06-01T06:00:00Z")
    config, errors, _ = parse(tomllib.loads(text))
    assert errors == [] and config.survey.time_origin.hour == 6


def test_other_accepted_values():
    cases = [
        (("survey", "sea_surface_height", 12), 12.0),
        (("survey", "reference_depth", 35), 35.0),
        (("survey", "ellipsoid", "GRS80"), "GRS80"),
        (("imu", "kind", "rates"), "rates"),
        (("depth", "quantity", "pressure"), "pressure"),
    ]
    for (section, key, value), expected in cases:
        config, errors, _ = parse(edited(section, key, value))
        assert errors == []
        assert getattr(getattr(config, section), key) == expected
    config, errors, _ = parse(edited("survey", "sea_surface_height", "ssh/ssh.csv"))
    assert errors == [] and config.survey.sea_surface_height == Path("ssh/ssh.csv")
    config, errors, _ = parse(edited("products", "crs", "EPSG:32635"))
    assert errors == [] and config.products.crs == 32635
    config, errors, _ = parse(edited("products", "crs", 32635))
    assert errors == [] and config.products.crs == 32635


def test_single_gravity_tie_table_is_one_tie():
    doc = copy.deepcopy(BASE)
    doc["gravity_tie"] = doc["gravity_tie"][0]
    config, errors, _ = parse(doc)
    assert errors == [] and len(config.gravity_ties) == 1


#: (section, key, value (... = delete), tie index, the one expected message)
ERRORS = [
    ("survey", "name", ..., None, "survey.toml: missing required key [survey].name"),
    ("survey", "name", 5, None, "survey.toml: [survey].name = 5: expected a string"),
    ("survey", "name", "  ", None, 'survey.toml: [survey].name = "  ": must not be empty'),
    ("survey", "time_origin", "2026-06-01T00:00:00", None,
     'survey.toml: [survey].time_origin = "2026-06-01T00:00:00": expected an ISO 8601 UTC '
     'instant, e.g. "2026-06-01T00:00:00Z" (no time zone given: append Z for UTC)'),
    ("survey", "time_origin", "June 1st", None,
     'survey.toml: [survey].time_origin = "June 1st": expected an ISO 8601 UTC instant, '
     'e.g. "2026-06-01T00:00:00Z"'),
    ("survey", "time_origin", dt.date(2026, 6, 1), None,
     'survey.toml: [survey].time_origin = 2026-06-01: expected an ISO 8601 UTC instant, '
     'e.g. "2026-06-01T00:00:00Z"'),
    ("survey", "ellipsoid", "wgs84", None,
     'survey.toml: [survey].ellipsoid = "wgs84": expected one of PZ-90.11 | WGS84 | GRS80 '
     '(did you mean "WGS84"?)'),
    ("survey", "ellipsoid", "Krassowsky", None,
     'survey.toml: [survey].ellipsoid = "Krassowsky": expected one of PZ-90.11 | WGS84 | GRS80'),
    ("survey", "water_density", -1.0, None,
     "survey.toml: [survey].water_density = -1.0: must be positive (kg/m^3)"),
    ("survey", "water_density", True, None,
     "survey.toml: [survey].water_density = true: expected a number (kg/m^3)"),
    ("survey", "sea_surface_height", "ssh.txt", None,
     'survey.toml: [survey].sea_surface_height = "ssh.txt": expected a number (m) or a '
     '.csv/.parquet file with lon, lat, ssh or t, ssh'),
    ("survey", "sea_surface_height", [1, 2], None,
     "survey.toml: [survey].sea_surface_height = [1, 2]: expected a number (m, or a CSV path "
     "with lon, lat, ssh or t, ssh)"),
    ("survey", "reference_depth", "median", None,
     'survey.toml: [survey].reference_depth = "median": expected "mean" or a depth in metres '
     '(positive down)'),
    ("survey", "reference_depth", -5.0, None,
     "survey.toml: [survey].reference_depth = -5.0: must be >= 0 (m below the sea surface, "
     "positive down)"),
    ("imu", "kind", "increment", None,
     'survey.toml: [imu].kind = "increment": expected one of increments | rates | redundant'),
    ("imu", "file", "imu.txt", None,
     'survey.toml: [imu].file = "imu.txt": expected a .csv or .parquet file name'),
    ("imu", "gyro_arw", "0.002", None,
     'survey.toml: [imu].gyro_arw = "0.002": expected a number (deg/sqrt(h))'),
    ("imu", "accel_vrw", 0, None, "survey.toml: [imu].accel_vrw = 0: must be positive "
     "(mGal/sqrt(Hz))"),
    ("imu", "accel_bias_time", float("inf"), None,
     "survey.toml: [imu].accel_bias_time = inf: must be finite"),
    ("imu", "accel_scale_sigma", ..., None,
     "survey.toml: missing required key [imu].accel_scale_sigma"),
    ("imu", "gyro_arww", 0.002, None,
     "survey.toml: unknown key [imu].gyro_arww (did you mean gyro_arw?)"),
    ("depth", "lever_arm", [0.5, 0.0], None,
     "survey.toml: [depth].lever_arm = [0.5, 0.0]: expected 3 numbers [x, y, z] (m)"),
    ("depth", "lever_arm", [0.5, "a", 0.1], None,
     'survey.toml: [depth].lever_arm = [0.5, "a", 0.1]: expected 3 finite numbers [x, y, z] '
     '(m)'),
    ("depth", "quantity", "pressures", None,
     'survey.toml: [depth].quantity = "pressures": expected one of depth | pressure'),
    ("depth", "sigma", -0.01, None, "survey.toml: [depth].sigma = -0.01: must be positive (m)"),
    ("dvl", "rotation", 45.0, None,
     "survey.toml: [dvl].rotation = 45.0: expected 3 numbers [x, y, z] (deg, [roll, pitch, "
     "yaw])"),
    ("dvl", "scale_sigma", ..., None, "survey.toml: missing required key [dvl].scale_sigma"),
    ("gnss", "lever_arm", ..., None, "survey.toml: missing required key [gnss].lever_arm"),
    ("gnss", "antenna", "x", None, "survey.toml: unknown key [gnss].antenna (allowed: file, "
     "lever_arm)"),
    ("gravity_tie", "sigma", 0.0, 0,
     "survey.toml: [[gravity_tie]][1].sigma = 0.0: must be positive (mGal)"),
    ("gravity_tie", "t_end", -1.0, 0,
     "survey.toml: [[gravity_tie]][1].t_end = -1.0: must be after t_start = 0.0"),
    ("gravity_tie", "lat", 100.0, 0,
     "survey.toml: [[gravity_tie]][1].lat = 100.0: must be in [-90, 90] deg"),
    ("gravity_tie", "lon", -190.0, 0,
     "survey.toml: [[gravity_tie]][1].lon = -190.0: must be in [-180, 360] deg"),
    ("gravity_tie", "h", ..., 0, "survey.toml: missing required key [[gravity_tie]][1].h"),
    ("gravity_tie", "xi", 2.0, 0,
     "survey.toml: [[gravity_tie]][1].xi = 2.0: a tie's deflection needs xi, eta and "
     "deflection_sigma together (missing eta, deflection_sigma)"),
    ("gravity_tie", "deflection_sigma", 0.0, 0,
     "survey.toml: [[gravity_tie]][1].deflection_sigma = 0.0: must be positive (arcsec)"),
    ("gravity_tie", "g", 1.0, 0,
     "survey.toml: unknown key [[gravity_tie]][1].g (allowed: deflection_sigma, eta, gravity, h, "
     "lat, lon, sigma, t_end, t_start, xi)"),
    ("products", "grid_spacing", -250.0, None,
     "survey.toml: [products].grid_spacing = -250.0: must be positive (m)"),
    ("products", "crs", "utm", None,
     'survey.toml: [products].crs = "utm": expected "auto" or an EPSG code (32636 or '
     '"EPSG:32636")'),
    ("products", "crs", 4326, None,
     "survey.toml: [products].crs = 4326: EPSG:4326 (WGS 84) is not a projected CRS (the map "
     "grid is in metres)"),
    ("products", "crs", 999999, None, "survey.toml: [products].crs = 999999: unknown EPSG code"),
]


@pytest.mark.parametrize("section, key, value, tie, message", ERRORS,
                         ids=[f"{e[0]}.{e[1]}={e[2]!r}" for e in ERRORS])
def test_each_schema_error(section, key, value, tie, message):
    config, errors, _ = parse(edited(section, key, value, tie=tie))
    assert config is None
    assert errors == [message]


def test_sections_missing_unknown_or_wrong_type():
    doc = copy.deepcopy(BASE)
    del doc["dvl"]
    doc["imu"] = 3
    doc["extra"] = {"a": 1}
    doc["name"] = "loose"
    doc["gravity_tie"] = "none"
    _, errors, _ = parse(doc)
    assert "survey.toml: missing required section [dvl]" in errors
    assert "survey.toml: [imu] = 3: expected a table (section)" in errors
    assert any(m.startswith("survey.toml: unknown section [extra]") for m in errors)
    assert 'survey.toml: unknown key name = "loose" outside any section' in errors
    assert 'survey.toml: gravity_tie = "none": expected [[gravity_tie]] tables' in errors


def test_overlapping_gravity_ties():
    doc = copy.deepcopy(BASE)
    second = dict(doc["gravity_tie"][0], t_start=5.0, t_end=20.0)
    doc["gravity_tie"].append(second)
    _, errors, _ = parse(doc)
    assert errors == ["survey.toml: [[gravity_tie]][2].t_start = 5.0: overlaps "
                      "[[gravity_tie]][1] (0.0 .. 8.0)"]


def test_all_problems_reported_together():
    doc = copy.deepcopy(BASE)
    doc["imu"]["gyro_arw"] = "x"
    doc["dvl"]["sigma"] = -1
    del doc["survey"]["ellipsoid"]
    _, errors, _ = parse(doc)
    assert len(errors) == 3


@pytest.mark.parametrize("section, key, value, fragment", [
    ("survey", "water_density", 1.027, "[survey].water_density = 1.027: outside the plausible "
     "range [950, 1100] kg/m^3 (units?)"),
    ("survey", "sea_surface_height", 1850.0, "[survey].sea_surface_height = 1850.0: |ssh| above "
     "200 m is implausible (m above the ellipsoid)"),
    ("depth", "lever_arm", [500.0, 0.0, 100.0], "[depth].lever_arm = [500.0, 0.0, 100.0]: a "
     "component above 30 m is implausible (lever arms are in m)"),
    ("gravity_tie", "gravity", 9.81921, "[[gravity_tie]][1].gravity = 9.81921: outside the "
     "plausible range [970000, 990000] mGal (looks like m/s^2; give mGal)"),
])
def test_plausibility_doubts(section, key, value, fragment):
    doc = edited(section, key, value, tie=0 if section == "gravity_tie" else None)
    config, errors, doubts = parse(doc)
    assert errors == [] and config is not None
    assert doubts == ["survey.toml: " + fragment]
    _, _, doubts = parse(doc, options=CheckOptions(water_density_range=(0.5, 2000.0),
                                                   max_abs_ssh=5000.0, max_lever_arm=1000.0,
                                                   gravity_range_mgal=(1.0, 1e7)))
    assert doubts == []
