"""Fixture test data: the folder format, its reader and writer, and the fixture simulator.

A fixture folder holds one calibration session of one sensor block (docs/calibration.md)::

    FIXTURE/
      fixture.toml    header: [fixture], [site], optional [errors]
      readings.csv    test, orientation_deg, beta_deg, one column per sensor
      truth.toml      optional, simulated sessions only: the true parameters

``readings.csv`` has one row per turn-angle test j = 1..N and block orientation (0 or 180 deg);
each sensor column holds that sensor's mean output over the reading, in ``output_unit``.
Angles are degrees in the header and the table, fixture errors arcseconds (one sigma). The
fixture simulator that writes such folders is :mod:`vgrav.surveys.fixture_simulate`.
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
from vgrav.surveys.fixture_checks import (
    MGAL,
    FixtureChecks,
    check_readings,
    check_site_gravity,
    fixture_file,
)
from vgrav.surveys.folder_files import read_bounded_text
from vgrav.surveys.toml_file import load_toml

__all__ = [
    "FIXTURE_FILE",
    "READINGS_FILE",
    "TRUTH_FILE",
    "FixtureData",
    "read_fixture",
    "read_truth",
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
    "gravity_mgal": ("magnitude", MGAL),   # relative to |n| once the site gravity is known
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
    magnitude's source ("formula (9)", "measured" or "earth rate"). ``warnings`` are the
    plausibility findings that do not stop the calibration
    (:mod:`vgrav.surveys.fixture_checks`), one line each.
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
    warnings: tuple[str, ...] = ()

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


def _parse_header(doc: dict, display: str, errors: ErrorCollector,
                  checks: FixtureChecks) -> dict | None:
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
    elif alpha < checks.min_alpha_deg:
        hint = (f" ({alpha:g} rad would be {math.degrees(alpha):.4g} deg: given in radians?)"
                if alpha < math.pi / 2 else "")
        errors.add(f"{display}: [fixture].alpha_deg = {alpha!r}: a spindle tilt below "
                   f"{checks.min_alpha_deg:g} deg leaves the axes' spindle components "
                   f"undetermined{hint}; give the tilt in degrees")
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
        elif len(vals) >= 5 and 0.0 < max(abs(v) for v in vals) <= 2.0 * math.pi:
            errors.add(f"{display}: [fixture].turn_angles_deg = {raw!r}: all within "
                       f"+-{2 * math.pi:.4f}: given in radians? (expected degrees over the full "
                       "circle)")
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
    out["height_given"] = _num(h) if "height_m" in site else None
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
    out["gravity_sigma"] = None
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
                if key == "gravity_mgal":
                    if kind == "gyro":
                        errors.add(f"{display}: [errors].gravity_mgal: only for accelerometer "
                                   "fixtures (the gyro reference, the Earth rate, is exact)")
                    out["gravity_sigma"] = v * factor       # m/s^2, made relative below
                    continue
                kw[name] = v * factor
            out["errors"] = kw
    if len(errors.messages) > n_before:
        return None
    return out


def _read_readings(path: Path, display: str, header: dict, errors: ErrorCollector,
                   limit: int):
    import io

    beta_deg = header["beta_deg"]
    n_turns = beta_deg.size
    try:
        text = read_bounded_text(path, limit, display, errors)
    except OSError as exc:
        errors.add(f"{display}: cannot read ({exc.strerror or exc})")
        return None
    if text is None:
        return None
    rows = list(csv.reader(io.StringIO(text, newline="")))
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
            rad = abs(b - math.radians(beta_deg[j - 1])) < 1e-6 and b != 0.0
            errors.add(f"{display} row {r}, column beta_deg: {b!r} differs from test {j}'s "
                       f"turn angle {beta_deg[j - 1]:.9g} deg in fixture.toml"
                       + (" (it is that angle in radians: give degrees)" if rad else ""))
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


def read_fixture(path: str | os.PathLike, *, checks: FixtureChecks | None = None) -> FixtureData:
    """Read a fixture folder and check its plausibility.

    Both files must be regular files inside the folder (a link pointing out of it is an
    error), of bounded size (``checks.max_header_bytes``, ``checks.max_readings_bytes``). The
    plausibility checks of :mod:`vgrav.surveys.fixture_checks` run on the header and the
    readings: what makes the calibration wrong is an error, the rest goes to
    :attr:`FixtureData.warnings`.

    Raises
    ------
    InputError
        One line per problem, naming the file, the row or key, and the value.
    """
    checks = checks or FixtureChecks()
    root = Path(path)
    errors = ErrorCollector()
    warnings: list[str] = []
    if not root.is_dir():
        raise InputError(f"{root}: not a fixture folder (expected a directory with "
                         f"{FIXTURE_FILE} and {READINGS_FILE})")
    head_path = root / FIXTURE_FILE
    found = fixture_file(root, FIXTURE_FILE, checks.max_header_bytes, errors)
    errors.raise_if_any()
    if found is None:
        raise InputError(f"{head_path}: missing (the fixture header)")
    doc = load_toml(found, str(head_path), errors)
    header = _parse_header(doc, str(head_path), errors, checks) if doc is not None else None
    errors.raise_if_any()
    read_path = root / READINGS_FILE
    found = fixture_file(root, READINGS_FILE, checks.max_readings_bytes, errors)
    errors.raise_if_any()
    if found is None:
        raise InputError(f"{read_path}: missing (the fixture readings)")
    result = _read_readings(found, str(read_path), header, errors, checks.max_readings_bytes)
    errors.raise_if_any()
    sensors, u0, u180 = result
    kind = header["kind"]
    lat, h = header["latitude_deg"], header["height_m"]
    site = {"latitude_deg": lat, "height_m": h,
            "meridian_alignment": header.get("meridian_alignment")}
    gravity_sigma = header["gravity_sigma"]
    if kind == "accel":
        from vgrav.factors.earth.normal_gravity import fixture_gravity

        g9 = float(fixture_gravity(lat, h))
        if header.get("gravity") is not None:
            magnitude, site["magnitude_from"] = header["gravity"], "measured ([site].gravity)"
            site["gravity"] = header["gravity"]
            default_sigma = checks.measured_gravity_sigma_mgal
        else:
            magnitude = g9
            site["magnitude_from"] = "formula (9) at the site latitude and height"
            default_sigma = checks.normal_gravity_sigma_mgal
        if gravity_sigma is None:
            gravity_sigma = default_sigma * MGAL
            site["gravity_sigma_from"] = "default"
        else:
            site["gravity_sigma_from"] = "[errors].gravity_mgal"
        note = (f"a gravity error of {gravity_sigma / MGAL:g} mGal "
                f"({site['gravity_sigma_from']})" if header["errors"] is not None
                else "nothing (no [errors] table)")
        check_site_gravity(str(head_path), header.get("gravity"), lat, header["height_given"],
                           checks, errors, warnings, g9, note)
        site["gravity_sigma_mgal"] = gravity_sigma / MGAL
    else:
        magnitude = header.get("earth_rate") or fm.EARTH_RATE
        site["magnitude_from"] = "Earth rate"
        gravity_sigma = 0.0
    site["magnitude"] = magnitude
    fixture_errors = None
    if header["errors"] is not None:
        fixture_errors = fm.FixtureErrors(**header["errors"], magnitude=gravity_sigma / magnitude)
    alpha = math.radians(header["alpha_deg"])
    check_readings(str(read_path), kind, sensors, u0, u180, header["output_unit"], magnitude,
                   alpha, checks, errors, warnings)
    errors.raise_if_any()
    design = fm.FixtureDesign(kind=kind, alpha=alpha,
                              beta=np.radians(header["beta_deg"]), magnitude=magnitude,
                              latitude=math.radians(lat), duration=header["duration"],
                              block_to_fixture=header["block_to_fixture"])
    return FixtureData(design=design, sensors=sensors, u0=u0, u180=u180,
                       output_unit=header["output_unit"], site=site, errors=fixture_errors,
                       path=root, warnings=tuple(warnings))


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
        skip = ("delta_psi", "delta_phi") if d.kind == "accel" else ("magnitude",)
        doc["errors"] = {key: getattr(data.errors, name) * (d.magnitude if name == "magnitude"
                                                            else 1.0) / factor
                         for key, (name, factor) in ERROR_KEYS.items() if name not in skip}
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
