"""Fixture folder format: writer, reader (with input errors), simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgrav.factors.earth.normal_gravity import fixture_gravity
from vgrav.pipeline.calibration.estimator import estimate_block
from vgrav.surveys import fixture as fx
from vgrav.surveys import fixture_simulate as fsim
from vgrav.surveys.errors import InputError
from vgrav.surveys.fixture_model import ARCSEC, EARTH_RATE, FixtureErrors, source_errors


@pytest.fixture
def accel_dir(tmp_path):
    out = tmp_path / "accel"
    fsim.simulate_fixture(out, kind="accel", n_turns=12, seed=4)
    return out


def test_round_trip_is_exact(accel_dir):
    data = fx.read_fixture(accel_dir)
    again = fx.read_fixture(accel_dir)
    assert data.kind == "accel" and data.sensors == tuple(f"accel_{i}" for i in range(1, 7))
    assert data.design.n_turns == 12 and math.degrees(data.design.alpha) == pytest.approx(40.0)
    assert data.design.magnitude == pytest.approx(float(fixture_gravity(55.75, 150.0)), abs=0)
    assert data.site["magnitude_from"].startswith("formula (9)")
    sim, truth = fsim.simulate_fixture(None, kind="accel", n_turns=12, seed=4)
    np.testing.assert_array_equal(data.u0, sim.u0)
    np.testing.assert_array_equal(data.u180, sim.u180)
    np.testing.assert_array_equal(again.u0, data.u0)
    assert data.errors == source_errors("accel")
    t = fx.read_truth(accel_dir)
    np.testing.assert_array_equal(t.axes, truth.axes)
    np.testing.assert_array_equal(t.bias, truth.bias)
    # Writing what was read reproduces the same folder content.
    fx.write_fixture(accel_dir.parent / "copy", data)
    copy = fx.read_fixture(accel_dir.parent / "copy")
    np.testing.assert_array_equal(copy.u180, data.u180)
    assert (accel_dir / fx.READINGS_FILE).read_text() == \
        (accel_dir.parent / "copy" / fx.READINGS_FILE).read_text()


def test_gyro_session_and_rows_in_any_order(tmp_path):
    out = tmp_path / "gyro"
    data, truth = fsim.simulate_fixture(out, kind="gyro", n_turns=8, seed=2,
                                      errors=FixtureErrors())
    lines = (out / fx.READINGS_FILE).read_text().splitlines()
    (out / fx.READINGS_FILE).write_text("\n".join([lines[0], *reversed(lines[1:])]) + "\n")
    back = fx.read_fixture(out)
    assert back.design.magnitude == EARTH_RATE and back.input_unit == "rad/s"
    np.testing.assert_array_equal(back.u0, data.u0)
    est = estimate_block(back.design, back.u0, back.u180)
    np.testing.assert_allclose(est.params.axes, truth.axes, atol=1e-12)


def _edit(path, old, new):
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new))


@pytest.mark.parametrize(("old", "new", "needle"), [
    ('kind = "accel"', 'kind = "magnetometer"', "[fixture].kind = 'magnetometer'"),
    ("alpha_deg = 40.0", "alpha_deg = 95.0", "[fixture].alpha_deg = 95.0"),
    ("n_turns = 12", "n_turns = 0", "[fixture].n_turns = 0"),
    ("n_turns = 12", "", "exactly one of n_turns"),
    ("reading_duration_s = 10.0", "reading_duration_s = -1", "reading_duration_s = -1"),
    ("latitude_deg = 55.75", "latitude_deg = 'north'", "[site].latitude_deg = 'north'"),
    ("[site]", "[site]\ncolour = 3", "unknown key [site].colour"),
    ("delta_beta_arcsec = 1.0", "delta_beta_arcsec = -1.0", "[errors].delta_beta_arcsec = -1.0"),
    ("delta_beta_arcsec = 1.0", "delta_beeta = 1.0", "unknown key [errors].delta_beeta"),
    ('    "accel_6",\n', '    "accel_6",\n    "accel_7",\n', "sensor column 'accel_7'"),
])
def test_header_errors_name_file_key_and_value(accel_dir, old, new, needle):
    _edit(accel_dir / fx.FIXTURE_FILE, old, new)
    with pytest.raises(InputError) as exc:
        fx.read_fixture(accel_dir)
    text = "\n".join(exc.value.messages)
    assert needle in text
    assert all("fixture.toml" in m or "readings.csv" in m for m in exc.value.messages)


def test_readings_errors_name_row_column_and_value(accel_dir):
    path = accel_dir / fx.READINGS_FILE
    lines = path.read_text().splitlines()
    cells = lines[3].split(",")
    cells[5] = "oops"                                  # row 4, column accel_3
    lines[3] = ",".join(cells)
    cells = lines[5].split(",")
    cells[2] = "31.0"                                  # row 6: beta of test 5 is 120 deg
    lines[5] = ",".join(cells)
    cells = lines[7].split(",")
    cells[1] = "90"                                    # row 8: bad orientation
    lines[7] = ",".join(cells)
    del lines[20]                                      # drops test 8 at orientation 180
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as exc:
        fx.read_fixture(accel_dir)
    msgs = exc.value.messages
    assert any("row 4, column accel_3: 'oops'" in m for m in msgs), msgs
    assert any("row 6, column beta_deg: 31.0 differs from test 5's turn angle 120" in m
               for m in msgs), msgs
    assert any("row 8, column orientation_deg: '90'" in m for m in msgs), msgs
    assert any("no row for test 8, orientation_deg 180" in m for m in msgs), msgs


def test_missing_files(tmp_path):
    with pytest.raises(InputError, match="not a fixture folder"):
        fx.read_fixture(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"fixture.toml: missing"):
        fx.read_fixture(tmp_path / "empty")


def test_simulator_is_seeded(tmp_path):
    a, ta = fsim.simulate_fixture(None, kind="gyro", seed=11)
    b, tb = fsim.simulate_fixture(None, kind="gyro", seed=11)
    c, _ = fsim.simulate_fixture(None, kind="gyro", seed=12)
    np.testing.assert_array_equal(a.u0, b.u0)
    np.testing.assert_array_equal(ta.axes, tb.axes)
    assert not np.array_equal(a.u0, c.u0)
    # Gyro readings are pulse counts of 0.6 arcsec over 100 s.
    counts = a.u0 * a.design.duration / (0.6 * ARCSEC)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
