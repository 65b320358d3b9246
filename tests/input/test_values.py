"""Value plausibility: every table column and every numeric survey.toml key has a range with a
unit; so do the options of the processing configuration.

Issue 13's cases: one velocity increment of 1e300 m/s (``check`` 0, ``run`` exit 1 with a vague
message), ``[imu].accel_scale_sigma = 1e300`` (accepted). Table limits and toml ranges are
plausibility problems: errors by default, warnings with ``--lenient``, each threshold a
CheckOptions field.
"""

from __future__ import annotations

import dataclasses

import pytest
from input_cli import assert_input_error, check_and_run, vgrav
from survey_edits import SMALL_SURVEY, copy_small, set_cell, set_toml

from vgrav.pipeline.config import load_run_config
from vgrav.surveys.check_options import KEY_RANGES, CheckOptions
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.schema import SECTION_KEYS

#: (id, file, data row, column, value, message, CheckOptions that accept it)
CELLS = [
    ("dvel 1e300", "imu.csv", 300, "dvel_y", "1e300",
     "imu.csv row 300 (line 301): dvel_y = 1e+300 m/s over the 0.1 s interval is 1e+301 "
     "m/s^2, beyond 100 m/s^2, more than an AUV's motion gives an accelerometer: not a "
     "reading",
     CheckOptions(max_specific_force=1e302)),
    ("dvel 15 m/s per row", "imu.csv", 12, "dvel_x", "-15",
     "imu.csv row 12 (line 13): dvel_x = -15 m/s over the 0.1 s interval is 150 m/s^2",
     CheckOptions(max_specific_force=200)),
    ("dtheta 0.5 rad per row", "imu.csv", 40, "dtheta_z", "0.5",
     "imu.csv row 40 (line 41): dtheta_z = 0.5 rad over the 0.1 s interval is 5 rad/s, beyond "
     "3 rad/s, more than an AUV's motion gives a gyro: not a reading",
     CheckOptions(max_angular_rate=10)),
    ("depth below a vacuum", "depth.csv", 60, "depth", "-50",
     "depth.csv row 60 (line 61): depth = -50 m is below -10.5 m: sea pressure cannot be below "
     "a vacuum at the sensor", CheckOptions(min_sea_pressure=-60)),
    ("one depth beyond the ocean", "depth.csv", 61, "depth", "1e300",
     "depth.csv row 61 (line 62): depth = 1e+300 m is beyond the deepest ocean (11500 m)",
     CheckOptions(max_depth=1e301)),
    ("DVL velocity 1e6", "dvl.csv", 30, "vx", "1e6",
     "dvl.csv row 30 (line 31): vx = 1e+06 m/s is beyond 50 m/s: faster than any DVL reads",
     CheckOptions(max_velocity=2e6)),
    ("DVL sigma", "dvl.csv", 3, "sigma", "1e4",
     "dvl.csv row 3 (line 4): sigma = 10000 m/s is beyond 10 m/s: no 1-sigma of this sensor",
     CheckOptions(max_velocity_sigma=1e5)),
    ("GNSS height", "gnss.csv", 5, "h", "1e7",
     "gnss.csv row 5 (line 6): h = 1e+07 m is beyond +-10000 m: no antenna at the sea surface",
     CheckOptions(max_gnss_height=1e8)),
    ("GNSS sigma", "gnss.csv", 2, "sigma_up", "1e100",
     "gnss.csv row 2 (line 3): sigma_up = 1e+100 m is beyond 10000 m",
     CheckOptions(max_position_sigma=1e101)),
    ("GNSS velocity", "gnss.csv", 4, "v_north", "-300",
     "gnss.csv row 4 (line 5): v_north = -300 m/s is beyond 50 m/s",
     CheckOptions(max_velocity=500)),
    ("GNSS velocity sigma", "gnss.csv", 4, "sigma_v", "1e3",
     "gnss.csv row 4 (line 5): sigma_v = 1000 m/s is beyond 10 m/s",
     CheckOptions(max_velocity_sigma=1e4)),
]


@pytest.mark.parametrize("file, row, column, value, message, accepting",
                         [c[1:] for c in CELLS], ids=[c[0] for c in CELLS])
def test_a_cell_beyond_its_limit_names_the_row(tmp_path, file, row, column, value, message,
                                               accepting):
    folder = copy_small(tmp_path)
    set_cell(folder / file, row, column, value)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, message, files=(file,))
        assert len(result.errors) == 1
    # a plausibility problem: a warning with --lenient, and its threshold turns it off
    survey = load_survey(folder, strict=False)
    warnings = [str(w) for w in survey.warnings if w.code == "plausibility"]
    assert len(warnings) == 1 and warnings[0].startswith(message)
    survey = load_survey(folder, options=accepting)
    assert not [w for w in survey.warnings if w.code == "plausibility"]


def test_many_rows_beyond_the_ocean_are_a_unit_problem_not_a_list(tmp_path):
    folder = copy_small(tmp_path)
    for row in range(50, 70):
        set_cell(folder / "depth.csv", row, "depth", "15000")
    with pytest.raises(InputError) as info:
        load_survey(folder)
    assert info.value.messages == ["depth.csv: |depth| up to 15000 m is beyond the deepest ocean "
                                   "(cm or mm?)"]


def test_rows_beyond_a_limit_are_counted_after_five(tmp_path):
    folder = copy_small(tmp_path)
    for row in range(10, 18):
        set_cell(folder / "dvl.csv", row, "sigma", "20")
    with pytest.raises(InputError) as info:
        load_survey(folder)
    assert len(info.value.messages) == 6
    assert info.value.messages[-1] == "dvl.csv: ... and 3 more rows with sigma beyond its limit"


def test_a_unit_doubt_is_not_repeated_row_by_row(tmp_path):
    """DVL in cm/s: the median says so once; the rows beyond 50 m/s are not listed."""
    folder = copy_small(tmp_path)
    from survey_edits import map_column
    for c in ("vx", "vy", "vz"):
        map_column(folder / "dvl.csv", c, lambda v: v * 100)
    with pytest.raises(InputError) as info:
        load_survey(folder)
    assert len(info.value.messages) == 1 and "cm/s or mm/s" in info.value.messages[0]


def _toml_value(key: str, lo: float, hi: float) -> str:
    """A TOML value beyond the range, by a wide margin."""
    if key == "dvl.rotation":
        return "[0.0, 0.0, 400.0]"
    return repr(hi * 10.0 + 1.0)


@pytest.mark.parametrize("dotted", sorted(KEY_RANGES))
def test_every_ranged_toml_key_refuses_a_value_beyond_it(tmp_path, dotted):
    lo, hi, unit = KEY_RANGES[dotted]
    section, _, key = dotted.partition(".")
    folder = copy_small(tmp_path)
    value = _toml_value(dotted, lo, hi)
    if section == "gravity_tie" and key in ("xi", "eta", "deflection_sigma"):
        for k in ("xi", "eta", "deflection_sigma"):
            set_toml(folder / "survey.toml", section, k, "1.0")
    if dotted == "survey.reference_field_length":  # comes with the file it describes
        (folder / "ref.csv").write_text("lon,lat,dg,xi,eta,dg_sigma,xi_sigma,eta_sigma\n"
                                        "29.5,59.95,1.0,,,0.5,,\n")
        set_toml(folder / "survey.toml", "survey", "reference_field", '"ref.csv"')
    set_toml(folder / "survey.toml", section, key, value)
    label = "[[gravity_tie]][1]" if section == "gravity_tie" else f"[{section}]"
    with pytest.raises(InputError) as info:
        load_survey(folder)
    assert info.value.messages == [f"survey.toml: {label}.{key} = {value}: outside the "
                                   f"plausible range [{lo:g}, {hi:g}] {unit}"]
    # the documented range is an option
    wide = CheckOptions(key_ranges={**KEY_RANGES, dotted: (lo, hi * 100.0, unit)})
    load_survey(folder, options=wide)


def test_the_issue_case_accel_scale_sigma_1e300(tmp_path):
    folder = copy_small(tmp_path)
    set_toml(folder / "survey.toml", "imu", "accel_scale_sigma", "1e300")
    assert_input_error(vgrav("check", folder), "survey.toml: [imu].accel_scale_sigma = 1e+300: "
                       "outside the plausible range [0.001, 100000] ppm")


def test_every_numeric_toml_key_has_a_range():
    """A new numeric key must come with a range (here, or an option of its own)."""
    own = {"survey.water_density", "survey.sea_surface_height", "depth.lever_arm",
           "dvl.lever_arm", "gnss.lever_arm", "gravity_tie.gravity", "gravity_tie.lat",
           "gravity_tie.lon", "gravity_tie.t_start", "gravity_tie.t_end"}
    text = {"survey.name", "survey.time_origin", "survey.ellipsoid", "survey.reference_field",
            "imu.file", "imu.kind", "depth.file", "depth.quantity", "dvl.file", "gnss.file",
            "products.crs"}
    keys = {f"{section}.{k.name}" for section, ks in SECTION_KEYS.items() for k in ks}
    assert keys - text - own - set(KEY_RANGES) == set()
    assert set(KEY_RANGES) <= keys


def test_small_survey_values_are_within_every_range():
    survey = load_survey(SMALL_SURVEY)
    assert not survey.warnings


# ---------------------------------------------------------------------------------------------
# the processing configuration


@pytest.mark.parametrize("text, message", [
    ("[graph]\nzupt_sigma = 0.0\n", "graph.zupt_sigma: must be positive (a sigma of 0 is a "
     "prior without any uncertainty), got 0.0"),
    ("[field]\nlevel_sigma = [50.0, -1.0, 50.0]\n", "field.level_sigma: must be zero or "
     "positive, got -1.0"),
    ("[field]\nlevel_sigma = [50.0, \"x\", 50.0]\n", "field.level_sigma: expected a list of "
     "3 numbers, got [50.0, 'x', 50.0]"),
    ("[solver]\nmax_iterations = 2.5\n", "solver.max_iterations: expected an integer, got 2.5"),
    ("[solver]\nmax_iterations = 0\n", "solver.max_iterations: must be in [1, 10000], got 0"),
    ("[solver]\nlinear_solver = \"lu\"\n", "solver.linear_solver: expected one of ldl, auto, "
     "cholesky, qr, got 'lu'"),
    ("[preprocess]\nkeyframe_interval = nan\n", "preprocess.keyframe_interval: must be finite, "
     "got nan"),
    ("[preprocess]\ngap_factor = 1.0\n", "preprocess.gap_factor: must be in (1, 1e+06], got "
     "1.0"),
    ("[map]\nconstrained_fraction = 1.5\n", "map.constrained_fraction: must be in (0, 1], got "
     "1.5"),
    ("[graph.gnss_loss]\nkind = \"l1\"\n", "graph.gnss_loss.kind: expected one of none, huber, "
     "cauchy, got 'l1'"),
    ("[staged]\nlevelling_mode = \"x\"\n", "staged.levelling_mode: expected one of c, t, d, "
     "none, got 'x'"),
    ("[staged.ekf]\ninitial_tilt_sigma = 1e400\n", "staged.ekf.initial_tilt_sigma: must be "
     "finite, got inf"),
])
def test_config_values_out_of_range(tmp_path, text, message):
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages == [f"{path}.{message}"]


def test_config_zero_where_zero_means_off(tmp_path):
    """Zero is accepted where the default is zero (off) and for a drift sigma (no drift)."""
    path = tmp_path / "run.toml"
    path.write_text("[graph]\nsea_level_sigma = 0.0\nsea_level_series_sigma = 0\n[map]\n"
                    "accel_drift_sigma = 0.0\n[staged]\ncv_splits = 0\nspline_damping = 0\n"
                    "[solver]\nmax_iterations = 3\n")
    cfg = load_run_config(path)
    assert cfg.map.accel_drift_sigma == 0.0 and cfg.staged.cv_splits == 0
    assert cfg.solver.max_iterations == 3 and isinstance(cfg.solver.max_iterations, int)
    # the sea-level process off (0: none, although the default is positive)
    assert cfg.graph.sea_level_sigma == 0.0 and cfg.graph.sea_level_series_sigma == 0.0


@pytest.mark.parametrize("pattern, message", [
    ("T", "expected a pattern of the line number such as 'T{:02d}', got 'T'"),
    ("{x}", "expected a pattern of the line number such as 'T{:02d}', got '{x}'"),
    ("{:999999999d}", "expected a pattern of the line number such as 'T{:02d}', got "
     "'{:999999999d}'"),
])
def test_config_line_id_patterns(tmp_path, pattern, message):
    """The id patterns of detected lines (main's table of strings) format the line number:
    an id without the number, a field that fails late or a 1 GB id are refused."""
    path = tmp_path / "run.toml"
    path.write_text(f'[preprocess.segmentation.ids]\ntack = "{pattern}"\n')
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages == [f"{path}.preprocess.segmentation.ids.tack: {message}"]


def test_config_line_id_patterns_known_and_distinct(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[preprocess.segmentation.ids]\ntack = "L{:03d}"\ntie = "L{}"\n'
                    'ferry = "F{}"\n')
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages == [
        f"{path}.preprocess.segmentation.ids: unknown key 'ferry' (known: surface, tack, tie, "
        "transit, turn)"]
    path.write_text('[preprocess.segmentation.ids]\ntack = "L{:03d}"\ntie = "L{:03d}"\n')
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages[0].startswith(f"{path}.preprocess.segmentation.ids: two kinds "
                                             "give the same id (L001, L001,")
    path.write_text('[preprocess.segmentation.ids]\ntack = "L{:03d}"\n')
    assert load_run_config(path).preprocess.segmentation.ids["tack"] == "L{:03d}"


@pytest.mark.parametrize("text, message", [
    ('{"settings": {"graph": {"zupt_sigma": 0}}}', "graph.zupt_sigma: must be positive"),
    ('{"solver": {"max_iterations": 1.5}}', "solver.max_iterations: expected an integer"),
    ('{"map": {"margin": NaN}}', "map.margin: must be finite, got nan"),
    ('{"map": {"margin": -Infinity}}', "map.margin: must be finite, got -inf"),
])
def test_config_json_is_checked_as_toml(tmp_path, text, message):
    """A JSON configuration (a run's summary.json, main's round trip) passes the same checks."""
    path = tmp_path / "summary.json"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert len(info.value.messages) == 1
    assert info.value.messages[0].startswith(f"{path}.{message}")


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000, "not valid JSON: RecursionError"),
    ("1" * 5000, "not valid JSON: ValueError"),
    ('"settings"', "expected a JSON object of configuration tables"),
    ("{", "line 1: not valid JSON"),
])
def test_config_json_pathological(tmp_path, text, message):
    path = tmp_path / "summary.json"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert len(info.value.messages) == 1 and message in info.value.messages[0]


def test_template_and_summary_json_pass_the_checks(tmp_path):
    """``vgrav config --template`` writes only values the checks accept; a run of the small
    survey with it, and a rerun with ``--config`` its summary.json, both process."""
    import json

    template = tmp_path / "run.toml"
    assert vgrav("config", "--template", "--out", template).code == 0
    folder = copy_small(tmp_path)
    first = vgrav("run", folder, "--out", tmp_path / "p1", "--no-report", "--config", template)
    assert first.code == 0, first.err
    summary = tmp_path / "p1" / "summary.json"
    second = vgrav("run", folder, "--out", tmp_path / "p2", "--no-report", "--config", summary)
    assert second.code == 0, second.err
    settings = [json.loads((tmp_path / p / "summary.json").read_text())["settings"]
                for p in ("p1", "p2")]
    assert settings[0] == settings[1]


# ---------------------------------------------------------------------------------------------
# the field model's options ([field], main's field-model branch) and the sea-level process


@pytest.mark.parametrize("text, message", [
    ("[field]\nsource_layers = [1.0, 1.0, 4.0]\n", "field.source_layers: expected (spacing, "
     "depth) pairs, flattened: an even count of numbers, got [1.0, 1.0, 4.0]"),
    ("[field]\nsource_layers = [1.0, 0.0]\nsource_sigma = [10.0]\n", "field.source_layers: "
     "must be in (0, 100], got 0.0"),
    ("[field]\nsource_layers = [0.01, 1.0]\nsource_sigma = [10.0]\n", "field.source_layers: a "
     "layer spacing must be at least 0.1 grid spacings (the sources grow with its inverse "
     "square), got 0.01"),
    ("[field]\nsource_layers = []\n", "field.source_layers: expected a list of 1 to 16 "
     "numbers, got []"),
    ("[field]\nsource_layers = [1.0, 1.0]\n", "field.source_sigma: expected one sigma per "
     "source layer (1 in source_layers [1.0, 1.0]), got [10.0, 10.0]"),
    ("[field]\nsource_sigma = [10.0, 0.0]\n", "field.source_sigma: must be positive (a sigma "
     "of 0 is a prior without any uncertainty), got 0.0"),
    ("[field]\nlevel_sigma = [50.0, 50.0]\n", "field.level_sigma: expected a list of 3 "
     "numbers, got [50.0, 50.0]"),
    ("[field]\nknot_spacing = 0.0\n", "field.knot_spacing: must be in [0.01, 100], got 0.0"),
    ("[field]\nwhite_density = 0.0\n", "field.white_density: must be in (0, 1000], got 0.0"),
    ("[field]\nresidual_length = -1.0\n", "field.residual_length: must be in (0, 1000], got "
     "-1.0"),
    ("[field]\noutside_sigma = 0\n", "field.outside_sigma: must be positive"),
    ("[field]\ngradient_sigma = inf\n", "field.gradient_sigma: must be finite, got inf"),
    ("[field]\nfit_statistics = 1\n", "field.fit_statistics: expected true or false, got 1"),
    ("[field]\nstatistics_from = \"crossovers\"\n", "field.statistics_from: expected one of "
     "evidence, knots, got 'crossovers'"),
    ("[field]\nevidence_prior_centre = \"data\"\n", "field.evidence_prior_centre: expected "
     "one of configuration, knots, got 'data'"),
    ("[field]\nfirst_solve_iterations = 0\n", "field.first_solve_iterations: must be in [1, "
     "10000], got 0"),
    ("[field]\nmax_fit_knots = 1000000\n", "field.max_fit_knots: must be in [2, 5000], got "
     "1000000"),
    ("[field]\nreference_max_points = 2.5\n", "field.reference_max_points: expected an "
     "integer, got 2.5"),
    ("[field]\nsource_spacing = 1.0\n", "field: unknown key 'source_spacing' (known: "
     "evidence_max_cost_change, evidence_prior_centre, first_solve_iterations, "
     "fit_statistics, gradient_sigma, "
     "hyper_log_sigma, knot_noise_sigma, knot_spacing, level_sigma, max_fit_knots, "
     "outside_sigma, reference_max_points, residual_length, residual_sigma, source_layers, "
     "source_margin, source_sigma, statistics_from, statistics_uncertainty, white_density)"),
    ("field = 3\n", "field: expected a table, got 3"),
    ("[graph]\nsea_level_step = 0.001\n", "graph.sea_level_step: must be in [1, 1e+06], got "
     "0.001"),
    ("[graph]\nsea_level_period = 0.0\n", "graph.sea_level_period: must be in (0, 1e+08], got "
     "0.0"),
    ("[graph]\nsea_level_quality = -1.0\n", "graph.sea_level_quality: must be in (0, 1e+06], "
     "got -1.0"),
    ("[graph]\nzupt_vertical_sigma = 0.0\n", "graph.zupt_vertical_sigma: must be positive"),
    # keys the field model removed are unknown now (a typo must not be silently ignored)
    ("[graph]\nfield_sigma_enu = [1.0, 1.0, 1.0]\n", "graph: unknown key 'field_sigma_enu'"),
    ("[map]\ndepth_tolerance = 20.0\n", "map: unknown key 'depth_tolerance'"),
])
def test_field_model_options_out_of_range(tmp_path, text, message):
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert len(info.value.messages) == 1, info.value.messages
    assert info.value.messages[0].startswith(f"{path}.{message}"), info.value.messages


def test_field_layers_of_any_count(tmp_path):
    """One layer, or three, each with its sigma; the lists are compared only when both are
    valid (a bad source_layers is one message, not a second one about source_sigma)."""
    path = tmp_path / "run.toml"
    path.write_text("[field]\nsource_layers = [2, 1.5]\nsource_sigma = [5]\n")
    cfg = load_run_config(path).field
    assert cfg.source_layers == (2.0, 1.5) and cfg.source_sigma == (5.0,)
    assert cfg.layer_specs(250.0) == [(500.0, 375.0)]
    path.write_text("[field]\nsource_layers = [1, 1, 2, 2, 4, 4]\nsource_sigma = [10, 8, 6]\n")
    assert len(load_run_config(path).field.layer_specs(100.0)) == 3
    path.write_text("[field]\nsource_layers = [1, 1, -4, 4]\nsource_sigma = [10]\n")
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages == [f"{path}.field.source_layers: must be in (0, 100], got -4.0"]


def test_field_options_in_json(tmp_path):
    """summary.json's settings hold the lists as JSON arrays: the same checks."""
    path = tmp_path / "summary.json"
    path.write_text('{"settings": {"field": {"source_layers": [1, 1, 4, 4, 8, 8], '
                    '"source_sigma": [10, 10]}}}')
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert info.value.messages == [f"{path}.field.source_sigma: expected one sigma per source "
                                   "layer (3 in source_layers [1.0, 1.0, 4.0, 4.0, 8.0, 8.0]), "
                                   "got [10.0, 10.0]"]


def _numeric_leaves(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        dotted = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from _numeric_leaves(value, dotted + ".")
        elif isinstance(value, tuple) or (isinstance(value, int | float)
                                          and not isinstance(value, bool)):
            yield dotted, value


def _leaf_toml(dotted: str, value) -> str:
    *tables, key = dotted.split(".")
    return f"[{'.'.join(tables)}]\n{key} = {value}\n"


LEAVES = list(_numeric_leaves(load_run_config(None)))


@pytest.mark.parametrize("dotted, default", LEAVES, ids=[d for d, _ in LEAVES])
def test_every_numeric_option_refuses_negative_and_nan(tmp_path, dotted, default):
    """Every numeric option of every section ([field] included) is checked: a negative value
    and NaN are errors naming the key; its default passes."""
    path = tmp_path / "run.toml"
    n = len(default) if isinstance(default, tuple) else None
    for bad in ("-1", "nan"):
        if n is not None:
            value = "[" + ", ".join([bad] * n) + "]"
        elif isinstance(default, int) and bad == "nan":
            continue  # an integer option refuses a float as such (test above)
        else:
            value = bad
        path.write_text(_leaf_toml(dotted, value))
        with pytest.raises(InputError) as info:
            load_run_config(path)
        assert any(m.startswith(f"{path}.{dotted}: ") for m in info.value.messages), \
            info.value.messages
    text = ("[" + ", ".join(map(repr, default)) + "]") if n is not None else repr(default)
    path.write_text(_leaf_toml(dotted, text))
    load_run_config(path)


def test_template_holds_every_field_key_at_its_default(tmp_path):
    """``vgrav config --template`` writes [field] with every key; it loads back as the
    defaults."""
    import tomllib

    from vgrav.pipeline.config import RunConfig, template
    from vgrav.pipeline.joint.field_setup import FieldConfig

    text = template()
    doc = tomllib.loads(text)
    assert set(doc["field"]) == {f.name for f in dataclasses.fields(FieldConfig)}
    path = tmp_path / "run.toml"
    path.write_text(text)
    assert load_run_config(path) == RunConfig()
