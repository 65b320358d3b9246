"""Fixture test data: the folder format, its reader and writer, and the fixture simulator.

A fixture folder holds one calibration session of one sensor block (docs/calibration.md)::

    FIXTURE/
      fixture.toml    header: [fixture], [site], optional [errors]
      readings.csv    test, orientation_deg, beta_deg, one column per sensor
      truth.toml      optional, simulated sessions only: the true parameters

``readings.csv`` has one row per turn-angle test j = 1..N and block orientation (0 or 180 deg);
each sensor column holds that sensor's mean output over the reading, in ``output_unit``.
Angles are degrees in the header and the table, fixture errors arcseconds (one sigma).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vgrav.surveys import fixture_model as fm
from vgrav.surveys.atomic import atomic_dir
from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.toml_file import load_toml

__all__ = [
    "FIXTURE_FILE",
    "READINGS_FILE",
    "TRUTH_FILE",
    "FixtureData",
    "default_truth",
    "read_fixture",
    "read_truth",
    "simulate_fixture",
    "write_fixture",
]

FIXTURE_FILE = "fixture.toml"
READINGS_FILE = "readings.csv"
TRUTH_FILE = "truth.toml"
FORMAT_VERSION = 1
INPUT_UNITS = {"accel": "m/s^2", "gyro": "rad/s"}
FIXED_COLUMNS = ("test", "orientation_deg", "beta_deg")
BETA_TOLERANCE_DEG = 1e-6

#: [errors] keys: (FixtureErrors field, factor from the file's unit to the field's unit).
ERROR_KEYS = {
    "theta_x_arcsec": ("theta_x", fm.ARCSEC),
    "theta_y_arcsec": ("theta_y", fm.ARCSEC),
    "delta_alpha_arcsec": ("delta_alpha", fm.ARCSEC),
    "delta_beta_arcsec": ("delta_beta", fm.ARCSEC),
    "meridian_arcsec": ("delta_psi", fm.ARCSEC),
    "latitude_arcsec": ("delta_phi", fm.ARCSEC),
    "zero_signal": ("zero_signal", 1.0),
    "readout": ("readout", 1.0),
    "quantum": ("quantum", 1.0),
    "timing_s": ("timing", 1.0),
}
FIXTURE_KEYS = ("format_version", "kind", "alpha_deg", "n_turns", "turn_angles_deg",
                "reading_duration_s", "output_unit", "sensors", "block_to_fixture",
                "orientations_deg")
SITE_KEYS = ("latitude_deg", "height_m", "gravity", "earth_rate", "meridian_alignment")


@dataclass(frozen=True, eq=False)
class FixtureData:
    """One fixture session: the design, the error statistics and the readings.

    ``u0`` and ``u180`` (N, M) are the readings in orientation 0 and 180; ``errors`` is None when
    the header has no [errors] table. ``site`` keeps latitude_deg, height_m and the reference
    magnitude's source ("formula (9)", "measured" or "earth rate").
    """

    design: fm.FixtureDesign
    sensors: tuple[str, ...]
    u0: np.ndarray
    u180: np.ndarray
    output_unit: str
    site: dict[str, Any]
    errors: fm.FixtureErrors | None = None
    path: Path | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return self.design.kind

    @property
    def input_unit(self) -> str:
        return INPUT_UNITS[self.design.kind]


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _parse_header(doc: dict, display: str, errors: ErrorCollector) -> dict | None:
    n_before = len(errors.messages)
    for key in doc:
        if key not in ("fixture", "site", "errors"):
            errors.add(f"{display}: unknown section [{key}] (allowed: [fixture], [site], "
                       "[errors])")
    fx = doc.get("fixture")
    site = doc.get("site")
    if not isinstance(fx, dict):
        errors.add(f"{display}: missing section [fixture]")
        fx = {}
    if not isinstance(site, dict):
        errors.add(f"{display}: missing section [site]")
        site = {}
    for key in fx:
        if key not in FIXTURE_KEYS:
            errors.add(f"{display}: unknown key [fixture].{key} (allowed: "
                       f"{', '.join(FIXTURE_KEYS)})")
    for key in site:
        if key not in SITE_KEYS:
            errors.add(f"{display}: unknown key [site].{key} (allowed: {', '.join(SITE_KEYS)})")
    out: dict[str, Any] = {}
    version = fx.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        errors.add(f"{display}: [fixture].format_version = {version!r}: this reader knows "
                   f"version {FORMAT_VERSION}")
    kind = fx.get("kind")
    if kind not in fm.KINDS:
        errors.add(f"{display}: [fixture].kind = {kind!r}: expected \"accel\" or \"gyro\"")
    out["kind"] = kind
    alpha = _num(fx.get("alpha_deg"))
    if alpha is None or not 0.0 < alpha < 90.0:
        errors.add(f"{display}: [fixture].alpha_deg = {fx.get('alpha_deg')!r}: expected the "
                   "spindle tilt in degrees, 0 < alpha_deg < 90")
    out["alpha_deg"] = alpha
    has_n, has_list = "n_turns" in fx, "turn_angles_deg" in fx
    beta = None
    if has_n == has_list:
        errors.add(f"{display}: [fixture]: give exactly one of n_turns (uniform turn angles, "
                   "formula (8)) or turn_angles_deg")
    elif has_n:
        n = fx["n_turns"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            errors.add(f"{display}: [fixture].n_turns = {n!r}: expected a positive integer")
        else:
            beta = np.degrees(fm.turn_angles(n))
    else:
        raw = fx["turn_angles_deg"]
        vals = [_num(v) for v in raw] if isinstance(raw, list) and raw else None
        if vals is None or any(v is None for v in vals):
            errors.add(f"{display}: [fixture].turn_angles_deg: expected a non-empty list of "
                       "angles in degrees")
        elif len(set(vals)) != len(vals):
            errors.add(f"{display}: [fixture].turn_angles_deg: angles repeat ({raw!r})")
        else:
            beta = np.array(vals, dtype=float)
    out["beta_deg"] = beta
    dur = _num(fx.get("reading_duration_s"))
    if dur is None or dur <= 0:
        errors.add(f"{display}: [fixture].reading_duration_s = "
                   f"{fx.get('reading_duration_s')!r}: expected a positive duration in s")
    out["duration"] = dur
    unit = fx.get("output_unit", INPUT_UNITS.get(kind, ""))
    if not isinstance(unit, str) or not unit:
        errors.add(f"{display}: [fixture].output_unit = {unit!r}: expected a unit name")
    out["output_unit"] = unit
    orient = fx.get("orientations_deg", [0, 180])
    if orient != [0, 180]:
        errors.add(f"{display}: [fixture].orientations_deg = {orient!r}: the method needs "
                   "exactly [0, 180]")
    sensors = fx.get("sensors")
    if sensors is not None and (not isinstance(sensors, list) or not sensors
                                or not all(isinstance(s, str) and s for s in sensors)
                                or len(set(sensors)) != len(sensors)):
        errors.add(f"{display}: [fixture].sensors = {sensors!r}: expected a list of distinct "
                   "column names")
        sensors = None
    out["sensors"] = sensors
    a = fx.get("block_to_fixture")
    if a is None:
        out["block_to_fixture"] = fm.BLOCK_TO_FIXTURE.copy()
    else:
        rows = [[_num(v) for v in r] if isinstance(r, list) else None for r in a] \
            if isinstance(a, list) else None
        ok = (rows is not None and len(rows) == 3
              and all(r is not None and len(r) == 3 and None not in r for r in rows))
        if ok:
            mat = np.array(rows, dtype=float)
            ok = (np.allclose(mat @ mat.T, np.eye(3), atol=1e-9)
                  and abs(np.linalg.det(mat) - 1.0) < 1e-9)
        if not ok:
            errors.add(f"{display}: [fixture].block_to_fixture = {a!r}: expected a 3x3 proper "
                       "rotation matrix (rows of numbers)")
        else:
            out["block_to_fixture"] = mat
    lat = _num(site.get("latitude_deg"))
    if lat is None or not -90.0 <= lat <= 90.0:
        errors.add(f"{display}: [site].latitude_deg = {site.get('latitude_deg')!r}: expected "
                   "the geodetic latitude in degrees")
    out["latitude_deg"] = lat
    h = site.get("height_m", 0.0)
    if _num(h) is None:
        errors.add(f"{display}: [site].height_m = {h!r}: expected metres")
    out["height_m"] = _num(h)
    for key, lo, hi in (("gravity", 9.7, 9.9), ("earth_rate", 7.0e-5, 7.5e-5)):
        if key in site:
            v = _num(site[key])
            if v is None or not lo < v < hi:
                errors.add(f"{display}: [site].{key} = {site[key]!r}: expected a value between "
                           f"{lo} and {hi} ({'m/s^2' if key == 'gravity' else 'rad/s'})")
            out[key] = v
    if "meridian_alignment" in site and not isinstance(site["meridian_alignment"], str):
        errors.add(f"{display}: [site].meridian_alignment = {site['meridian_alignment']!r}: "
                   "expected text (how the base was set into the meridian)")
    out["meridian_alignment"] = site.get("meridian_alignment")
    errs = doc.get("errors")
    out["errors"] = None
    if errs is not None:
        if not isinstance(errs, dict):
            errors.add(f"{display}: [errors] must be a table")
        else:
            kw = {}
            for key, value in errs.items():
                if key not in ERROR_KEYS:
                    errors.add(f"{display}: unknown key [errors].{key} (allowed: "
                               f"{', '.join(ERROR_KEYS)})")
                    continue
                v = _num(value)
                if v is None or v < 0:
                    errors.add(f"{display}: [errors].{key} = {value!r}: expected a one-sigma "
                               "value >= 0")
                    continue
                name, factor = ERROR_KEYS[key]
                kw[name] = v * factor
            out["errors"] = fm.FixtureErrors(**kw)
    if len(errors.messages) > n_before:
        return None
    return out


def _read_readings(path: Path, display: str, header: dict, errors: ErrorCollector):
    beta_deg = header["beta_deg"]
    n_turns = beta_deg.size
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        errors.add(f"{display}: cannot read ({exc.strerror or exc})")
        return None
    except UnicodeDecodeError:
        errors.add(f"{display}: not UTF-8 text")
        return None
    if not rows:
        errors.add(f"{display}: empty file (expected a header row)")
        return None
    head = [c.strip() for c in rows[0]]
    n_before = len(errors.messages)
    if tuple(head[:3]) != FIXED_COLUMNS:
        errors.add(f"{display} row 1: the first columns must be {', '.join(FIXED_COLUMNS)}, "
                   f"got {', '.join(head[:3]) or 'nothing'}")
        return None
    if len(set(head)) != len(head):
        errors.add(f"{display} row 1: repeated column names")
        return None
    sensors = header["sensors"] or head[3:]
    if not sensors:
        errors.add(f"{display} row 1: no sensor columns after {', '.join(FIXED_COLUMNS)}")
        return None
    for s in sensors:
        if s not in head[3:]:
            errors.add(f"{display} row 1: sensor column {s!r} named in fixture.toml "
                       "[fixture].sensors is missing")
    if len(errors.messages) > n_before:
        return None
    idx = [head.index(s) for s in sensors]
    u = np.full((2, n_turns, len(sensors)), np.nan)
    seen = np.zeros((2, n_turns), dtype=int)
    for r, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(head):
            errors.add(f"{display} row {r}: {len(row)} fields, header has {len(head)}")
            continue
        cell = {name: row[k].strip() for k, name in enumerate(head)}
        try:
            j = int(cell["test"])
        except ValueError:
            errors.add(f"{display} row {r}, column test: {cell['test']!r} is not an integer")
            continue
        if not 1 <= j <= n_turns:
            errors.add(f"{display} row {r}, column test: {j} outside 1..{n_turns} "
                       f"(fixture.toml has {n_turns} turn angles)")
            continue
        o = cell["orientation_deg"]
        if o not in ("0", "180", "0.0", "180.0"):
            errors.add(f"{display} row {r}, column orientation_deg: {o!r}: expected 0 or 180")
            continue
        oi = 0 if float(o) == 0.0 else 1
        try:
            b = float(cell["beta_deg"])
        except ValueError:
            errors.add(f"{display} row {r}, column beta_deg: {cell['beta_deg']!r} is not a "
                       "number")
            continue
        if abs((b - beta_deg[j - 1] + 180.0) % 360.0 - 180.0) > BETA_TOLERANCE_DEG:
            errors.add(f"{display} row {r}, column beta_deg: {b!r} differs from test {j}'s "
                       f"turn angle {beta_deg[j - 1]:.9g} deg in fixture.toml")
            continue
        seen[oi, j - 1] += 1
        for k, (name, col) in enumerate(zip(sensors, idx, strict=True)):
            try:
                v = float(row[col])
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                errors.add(f"{display} row {r}, column {name}: {row[col]!r} is not a finite "
                           "number")
            u[oi, j - 1, k] = v
    for oi, o in enumerate((0, 180)):
        for j in range(n_turns):
            if seen[oi, j] == 0:
                errors.add(f"{display}: no row for test {j + 1}, orientation_deg {o}")
            elif seen[oi, j] > 1:
                errors.add(f"{display}: {seen[oi, j]} rows for test {j + 1}, orientation_deg "
                           f"{o} (expected one)")
    if len(errors.messages) > n_before:
        return None
    return tuple(sensors), u[0], u[1]


def read_fixture(path: str | os.PathLike) -> FixtureData:
    """Read a fixture folder.

    Raises
    ------
    InputError
        One line per problem, naming the file, the row or key, and the value.
    """
    root = Path(path)
    errors = ErrorCollector()
    if not root.is_dir():
        raise InputError(f"{root}: not a fixture folder (expected a directory with "
                         f"{FIXTURE_FILE} and {READINGS_FILE})")
    head_path = root / FIXTURE_FILE
    if not head_path.is_file():
        raise InputError(f"{head_path}: missing (the fixture header)")
    doc = load_toml(head_path, str(head_path), errors)
    header = _parse_header(doc, str(head_path), errors) if doc is not None else None
    errors.raise_if_any()
    read_path = root / READINGS_FILE
    if not read_path.is_file():
        raise InputError(f"{read_path}: missing (the fixture readings)")
    result = _read_readings(read_path, str(read_path), header, errors)
    errors.raise_if_any()
    sensors, u0, u180 = result
    kind = header["kind"]
    lat, h = header["latitude_deg"], header["height_m"]
    site = {"latitude_deg": lat, "height_m": h,
            "meridian_alignment": header.get("meridian_alignment")}
    if kind == "accel":
        if header.get("gravity") is not None:
            magnitude, site["magnitude_from"] = header["gravity"], "measured ([site].gravity)"
        else:
            from vgrav.factors.earth.normal_gravity import fixture_gravity

            magnitude = float(fixture_gravity(lat, h))
            site["magnitude_from"] = "formula (9) at the site latitude and height"
    else:
        magnitude = header.get("earth_rate") or fm.EARTH_RATE
        site["magnitude_from"] = "Earth rate"
    site["magnitude"] = magnitude
    design = fm.FixtureDesign(kind=kind, alpha=math.radians(header["alpha_deg"]),
                              beta=np.radians(header["beta_deg"]), magnitude=magnitude,
                              latitude=math.radians(lat), duration=header["duration"],
                              block_to_fixture=header["block_to_fixture"])
    return FixtureData(design=design, sensors=sensors, u0=u0, u180=u180,
                       output_unit=header["output_unit"], site=site, errors=header["errors"],
                       path=root)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
def _header_doc(data: FixtureData) -> dict:
    d = data.design
    beta_deg = np.degrees(d.beta)
    fx: dict[str, Any] = {"format_version": FORMAT_VERSION, "kind": d.kind,
                          "alpha_deg": math.degrees(d.alpha)}
    if np.allclose(beta_deg, np.degrees(fm.turn_angles(d.n_turns)), atol=1e-12, rtol=0):
        fx["n_turns"] = d.n_turns
    else:
        fx["turn_angles_deg"] = beta_deg.tolist()
    fx.update({"reading_duration_s": d.duration, "output_unit": data.output_unit,
               "orientations_deg": [0, 180], "sensors": list(data.sensors),
               "block_to_fixture": d.block_to_fixture.tolist()})
    site: dict[str, Any] = {"latitude_deg": data.site["latitude_deg"],
                            "height_m": data.site.get("height_m", 0.0)}
    if data.site.get("gravity") is not None:
        site["gravity"] = data.site["gravity"]
    if data.site.get("meridian_alignment"):
        site["meridian_alignment"] = data.site["meridian_alignment"]
    doc = {"fixture": fx, "site": site}
    if data.errors is not None:
        doc["errors"] = {key: getattr(data.errors, name) / factor
                         for key, (name, factor) in ERROR_KEYS.items()
                         if d.kind == "gyro" or name not in ("delta_psi", "delta_phi")}
    return doc


def _write_readings(path: Path, data: FixtureData) -> None:
    beta_deg = np.degrees(data.design.beta)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([*FIXED_COLUMNS, *data.sensors])
        for o, u in ((0, data.u0), (180, data.u180)):
            for j in range(data.design.n_turns):
                w.writerow([j + 1, o, format(float(beta_deg[j]), ".12g"),
                            *(repr(float(v)) for v in u[j])])


def write_fixture(path: str | os.PathLike, data: FixtureData, *,
                  truth: fm.BlockParameters | None = None, realised: dict | None = None) -> None:
    """Write a fixture folder atomically (and truth.toml when ``truth`` is given)."""
    import tomli_w

    with atomic_dir(path) as tmp:
        (tmp / FIXTURE_FILE).write_text(
            "# Fixture calibration session (vgrav docs/calibration.md, format version 1)\n"
            + tomli_w.dumps(_header_doc(data)), encoding="utf-8")
        _write_readings(tmp / READINGS_FILE, data)
        if truth is not None:
            doc = {"truth": {"kind": data.kind, "axes": truth.axes.tolist(),
                             "scale": truth.scale.tolist(), "bias": truth.bias.tolist(),
                             "nonlinearity": truth.nonlinearity.tolist()}}
            if realised:
                doc["realised_errors"] = {k: (np.asarray(v).tolist() if np.ndim(v) else float(v))
                                          for k, v in realised.items()}
            (tmp / TRUTH_FILE).write_text(
                "# True parameters of a simulated fixture session (block frame axes; scale\n"
                "# output per input unit; bias input units; nonlinearity per input unit);\n"
                "# realised fixture errors in rad.\n" + tomli_w.dumps(doc), encoding="utf-8")


def read_truth(path: str | os.PathLike) -> fm.BlockParameters:
    """The true parameters of a simulated fixture folder (truth.toml)."""
    p = Path(path)
    p = p / TRUTH_FILE if p.is_dir() else p
    errors = ErrorCollector()
    doc = load_toml(p, str(p), errors)
    errors.raise_if_any()
    t = doc.get("truth") if doc else None
    if not isinstance(t, dict) or any(k not in t for k in ("axes", "scale", "bias",
                                                            "nonlinearity")):
        raise InputError(f"{p}: expected a [truth] table with axes, scale, bias, nonlinearity")
    return fm.BlockParameters(axes=np.array(t["axes"], dtype=float), scale=t["scale"],
                              bias=t["bias"], nonlinearity=t["nonlinearity"])


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------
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
                     write_errors: bool = True) -> tuple[FixtureData, fm.BlockParameters]:
    """Simulate one fixture session (both orientations) and optionally write it as a folder.

    Defaults are the source's conditions (:func:`vgrav.surveys.fixture_model.source_errors`,
    alpha 40 deg for accelerometers and 39 deg for gyros, 10 s / 100 s readings). ``seed`` seeds
    the truth (when not given) and every error draw. The header's [errors] table records the
    one-sigma errors used (omit with ``write_errors=False``).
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
    design = fm.FixtureDesign.uniform(kind, math.radians(alpha_deg), n_turns, magnitude,
                                      latitude=math.radians(latitude_deg), duration=duration)
    u0, u180, realised = fm.simulate_readings(design, truth, errors, rng)
    sensors = tuple(f"{kind}_{i + 1}" for i in range(truth.n_sensors))
    site = {"latitude_deg": latitude_deg, "height_m": height_m}
    if kind == "gyro":
        site["meridian_alignment"] = "simulated: polar-aligned base"
    data = FixtureData(design=design, sensors=sensors, u0=u0, u180=u180,
                       output_unit=INPUT_UNITS[kind], site=site,
                       errors=errors if write_errors else None)
    if out_dir is not None:
        write_fixture(out_dir, data, truth=truth, realised=realised)
        data = FixtureData(design=design, sensors=sensors, u0=u0, u180=u180,
                           output_unit=data.output_unit, site=site, errors=data.errors,
                           path=Path(out_dir))
    return data, truth
