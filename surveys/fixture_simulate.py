"""The fixture simulator: a plausible sensor block and one simulated calibration session.

:func:`simulate_fixture` draws the readings of both fixture programs with
:func:`vgrav.surveys.fixture_model.simulate_readings` and writes them as a fixture folder
(:mod:`vgrav.surveys.fixture`) with its truth.toml; the defaults are the source's conditions.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from vgrav.surveys import fixture_model as fm
from vgrav.surveys.fixture import INPUT_UNITS, FixtureData, write_fixture
from vgrav.surveys.fixture_checks import MGAL, FixtureChecks

__all__ = ["default_truth", "simulate_fixture"]


def default_truth(kind: str, rng: np.random.Generator, *, n_sensors: int = 6,
                  misalignment: float = 0.1 * math.pi / 180) -> fm.BlockParameters:
    """A plausible block: the 54.7 deg cone with random misalignment (rad, per component),
    scale factors 1 +- 1e-3, biases (accel 1e-3 m/s^2, gyro 0.05 deg/h) and non-linearities
    (accel 1e-6 per m/s^2, i.e. 1e-5 g/g^2; gyro 1 per rad/s)."""
    axes = fm.cone_axes(n_sensors)
    axes = axes + rng.normal(0.0, misalignment, axes.shape)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    scale = 1.0 + rng.normal(0.0, 1e-3, n_sensors)
    if kind == "accel":
        bias, nonlin = rng.normal(0.0, 1e-3, n_sensors), rng.normal(0.0, 1e-6, n_sensors)
    else:
        bias = rng.normal(0.0, 0.05 * math.radians(1.0) / 3600.0, n_sensors)
        nonlin = rng.normal(0.0, 1.0, n_sensors)
    return fm.BlockParameters(axes=axes, scale=scale, bias=bias, nonlinearity=nonlin)


def simulate_fixture(out_dir: str | os.PathLike | None = None, *, kind: str = "accel",
                     n_turns: int = 12, alpha_deg: float | None = None,
                     latitude_deg: float = fm.SOURCE_LATITUDE_DEG,
                     height_m: float = fm.SOURCE_HEIGHT_M, duration: float | None = None,
                     truth: fm.BlockParameters | None = None,
                     errors: fm.FixtureErrors | None = None, seed: int = 0,
                     write_errors: bool = True, gravity_anomaly_mgal: float = 0.0,
                     site_gravity: float | None = None,
                     output_scale: float = 1.0, output_unit: str | None = None,
                     ) -> tuple[FixtureData, fm.BlockParameters]:
    """Simulate one fixture session (both orientations) and optionally write it as a folder.

    Defaults are the source's conditions (:func:`vgrav.surveys.fixture_model.source_errors`,
    alpha 40 deg for accelerometers and 39 deg for gyros, 10 s / 100 s readings). ``seed`` seeds
    the truth (when not given) and every error draw. The header's [errors] table records the
    one-sigma errors used (omit with ``write_errors=False``).

    ``gravity_anomaly_mgal`` makes the fixture's true gravity differ from formula (9) (the
    header still states no ``[site].gravity`` unless ``site_gravity``, m/s^2, is given: what a
    user who relies on (9) writes); the draws of ``errors.magnitude`` come on top.
    ``output_scale`` multiplies the readings and ``output_unit`` names their unit (default the
    input unit): to write sessions in other units, or mislabelled ones.
    """
    from vgrav.factors.earth.normal_gravity import fixture_gravity

    if kind not in fm.KINDS:
        raise ValueError(f"kind must be one of {fm.KINDS}, got {kind!r}")
    rng = np.random.default_rng(seed)
    if truth is None:
        truth = default_truth(kind, rng)
    if errors is None:
        errors = fm.source_errors(kind)
    if alpha_deg is None:
        alpha_deg = 40.0 if kind == "accel" else 39.0
    if duration is None:
        duration = 10.0 if kind == "accel" else 100.0
    magnitude = float(fixture_gravity(latitude_deg, height_m)) if kind == "accel" \
        else fm.EARTH_RATE
    stated = site_gravity if (kind == "accel" and site_gravity is not None) else magnitude
    true_design = fm.FixtureDesign.uniform(
        kind, math.radians(alpha_deg), n_turns,
        magnitude + (gravity_anomaly_mgal * MGAL if kind == "accel" else 0.0),
        latitude=math.radians(latitude_deg), duration=duration)
    design = dataclasses.replace(true_design, magnitude=stated)
    if kind == "accel" and gravity_anomaly_mgal != 0.0 and errors.magnitude == 0.0:
        # The simulated user does not know the anomaly: the header declares what a session
        # relying on formula (9) assumes by default.
        written = dataclasses.replace(
            errors, magnitude=FixtureChecks().normal_gravity_sigma_mgal * MGAL / stated)
    else:
        written = errors
    u0, u180, realised = fm.simulate_readings(true_design, truth, errors, rng)
    u0, u180 = u0 * output_scale, u180 * output_scale
    sensors = tuple(f"{kind}_{i + 1}" for i in range(truth.n_sensors))
    site = {"latitude_deg": latitude_deg, "height_m": height_m}
    if kind == "accel" and site_gravity is not None:
        site["gravity"] = site_gravity
    if kind == "gyro":
        site["meridian_alignment"] = "simulated: polar-aligned base"
    unit = output_unit or INPUT_UNITS[kind]
    data = FixtureData(design=design, sensors=sensors, u0=u0, u180=u180,
                       output_unit=unit, site=site, errors=written if write_errors else None)
    if out_dir is not None:
        write_fixture(out_dir, data, truth=truth, realised=realised)
        data = dataclasses.replace(data, path=Path(out_dir))
    return data, truth
