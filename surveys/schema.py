"""The survey.toml schema (SURVEY_FORMAT.md, version 1.1): sections, keys, types, units, defaults.

Every section becomes a frozen dataclass. :func:`parse_config` checks a parsed TOML document
against the schema and reports every problem it finds, each naming the key in dotted form
(``survey.toml: [imu].gyro_arw = "x": expected a number (deg/sqrt(h))``).

Required and optional keys
--------------------------
Every key that describes the physical set-up (noise levels, lever arms, mounting rotation, the
time origin, the ellipsoid) is required: a silently assumed default for those would be a likely
source of wrong results. Keys with an obvious default are optional: the table file names
(``imu.csv``, ``depth.csv``, ``dvl.csv``, ``gnss.csv``; the same table in Parquet is accepted in
place of any of them), ``[survey].water_density`` (1027 kg/m^3), ``[survey].sea_surface_height``
(0 m), ``[survey].reference_depth`` ("mean"), ``[depth].quantity`` ("depth"), the v1.1
reference field (``[survey].reference_field`` with its ``reference_field_length``, both or
neither) and the whole ``[products]`` section (250 m grid, CRS "auto"). ``[[gravity_tie]]`` is
optional and repeatable; within a tie every key is required except the optional deflection
(xi, eta, deflection_sigma).
"""

from __future__ import annotations

import datetime as _dt
import difflib
import itertools
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.folder_files import name_problem
from vgrav.surveys.validate import key_range_problems

__all__ = [
    "ELLIPSOID_NAMES", "IMU_KINDS", "DEPTH_QUANTITIES",
    "SurveySection", "ImuSection", "DepthSection", "DvlSection", "GnssSection",
    "GravityTie", "ProductsSection", "SurveyConfig",
]

SOURCE = "survey.toml"

ELLIPSOID_NAMES = ("PZ-90.11", "WGS84", "GRS80")
IMU_KINDS = ("increments", "rates", "redundant")
DEPTH_QUANTITIES = ("depth", "pressure")
TABLE_SUFFIXES = (".csv", ".parquet")

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SurveySection:
    """``[survey]``: metadata and earth-model choices.

    Attributes
    ----------
    name : str
    time_origin : datetime.datetime
        Aware UTC instant; every ``t`` is SI seconds since it.
    ellipsoid : str
        One of :data:`ELLIPSOID_NAMES`.
    water_density : float
        kg/m^3, for the water-layer gravity effect.
    sea_surface_height : float or Path or SeaSurfaceTable or SeaSurfaceSeries
        m above the ellipsoid: a number, or (in a loaded :class:`~vgrav.surveys.reader.Survey`)
        the loaded table of the CSV file named in the toml: a
        :class:`~vgrav.surveys.tables.SeaSurfaceTable` (``lon, lat, ssh``: a surface in space)
        or a :class:`~vgrav.surveys.tables.SeaSurfaceSeries` (``t, ssh``: the sea level in
        time); a :class:`~pathlib.Path` before the reader loads it.
    reference_depth : float or "mean"
        Depth of the product map surface in metres (positive down), or "mean" (mean depth of the
        survey lines).
    reference_field : None or Path or ReferenceFieldTable
        v1.1, optional: prior knowledge of the field on the product map surface (a
        :class:`~vgrav.surveys.tables.ReferenceFieldTable` once loaded).
    reference_field_length : float or None
        m: correlation length of the reference field's errors (given with reference_field).
    """

    name: str
    time_origin: _dt.datetime
    ellipsoid: str
    water_density: float = 1027.0
    sea_surface_height: Any = 0.0
    reference_depth: float | Literal["mean"] = "mean"
    reference_field: Any = None
    reference_field_length: float | None = None


@dataclass(frozen=True)
class ImuSection:
    """``[imu]``: the IMU table and its noise description.

    Units: ``gyro_arw`` deg/sqrt(h); ``gyro_bias_sigma`` and ``gyro_bias_instability`` deg/h;
    ``accel_vrw`` mGal/sqrt(Hz); ``accel_bias_sigma`` and ``accel_bias_instability`` mGal;
    ``*_time`` s; ``accel_scale_sigma`` ppm. All 1 sigma, all positive.

    Optional (an extension of SURVEY_FORMAT.md version 1, see docs/survey_folder.md): the bias
    random walk ``gyro_bias_random_walk`` deg/h/sqrt(h), ``accel_bias_random_walk``
    mGal/sqrt(h) (default 0), and the 1-sigma linear bias drift rate ``gyro_bias_drift`` deg/h/h,
    ``accel_bias_drift`` mGal/h (default None: the processing configuration's figure). Zero or
    positive.
    """

    file: str
    kind: str
    gyro_arw: float
    gyro_bias_sigma: float
    gyro_bias_instability: float
    gyro_bias_time: float
    accel_vrw: float
    accel_bias_sigma: float
    accel_bias_instability: float
    accel_bias_time: float
    accel_scale_sigma: float
    gyro_bias_random_walk: float = 0.0
    gyro_bias_drift: float | None = None
    accel_bias_random_walk: float = 0.0
    accel_bias_drift: float | None = None


@dataclass(frozen=True)
class DepthSection:
    """``[depth]``: ``quantity`` is "depth" (m, positive down) or "pressure" (dbar, sea pressure);
    ``lever_arm`` m in the body frame (FRD); ``sigma`` m (1 sigma white noise)."""

    file: str
    quantity: str
    lever_arm: Vec3
    sigma: float


@dataclass(frozen=True)
class DvlSection:
    """``[dvl]``: ``lever_arm`` m (body FRD), ``rotation`` [roll, pitch, yaw] deg (Z-Y-X, DVL
    frame to body), ``sigma`` m/s per axis, ``scale_sigma`` relative (dimensionless)."""

    file: str
    lever_arm: Vec3
    rotation: Vec3
    sigma: float
    scale_sigma: float


@dataclass(frozen=True)
class GnssSection:
    """``[gnss]``: ``lever_arm`` m (body FRD) from the IMU reference point to the antenna."""

    file: str
    lever_arm: Vec3


@dataclass(frozen=True)
class GravityTie:
    """One ``[[gravity_tie]]``: the vehicle at rest from ``t_start`` to ``t_end`` (s) at a point
    (``lat``, ``lon`` deg, ``h`` m) of known absolute ``gravity`` (mGal, 1 sigma ``sigma``).

    Optional (an extension of SURVEY_FORMAT.md version 1, docs/survey_folder.md): the deflection
    of the vertical at the point, ``xi`` and ``eta`` (arcsec, SURVEY_FORMAT.md's signs) with
    ``deflection_sigma`` (arcsec, 1 sigma per component), all three or none."""

    t_start: float
    t_end: float
    gravity: float
    sigma: float
    lat: float
    lon: float
    h: float
    xi: float | None = None
    eta: float | None = None
    deflection_sigma: float | None = None


@dataclass(frozen=True)
class ProductsSection:
    """``[products]``: ``grid_spacing`` m; ``crs`` "auto" (UTM zone of the survey centre) or an
    EPSG code (int) of a projected CRS."""

    grid_spacing: float = 250.0
    crs: str | int = "auto"


@dataclass(frozen=True)
class SurveyConfig:
    """The whole survey.toml, one attribute per section."""

    survey: SurveySection
    imu: ImuSection
    depth: DepthSection
    dvl: DvlSection
    gnss: GnssSection
    gravity_ties: tuple[GravityTie, ...] = ()
    products: ProductsSection = field(default_factory=ProductsSection)


# --------------------------------------------------------------------------------------------
# value parsers: each returns the parsed value or raises _Bad(reason)


class _Bad(Exception):
    """A key's value does not fit its type; the text says what was expected."""


_MISSING = object()


#: Characters of a survey.toml string shown in a message.
_SHOW_MAX = 80


def _show(value: Any, depth: int = 0) -> str:
    """The value as the user wrote it in TOML (strings quoted)."""
    if isinstance(value, str):
        if len(value) > _SHOW_MAX:  # a long string is shown by its start and length
            return f"{json.dumps(value[:_SHOW_MAX - 20], ensure_ascii=False)}... " \
                   f"({len(value)} characters)"
        return json.dumps(value, ensure_ascii=False)  # escapes quotes and newlines
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, _dt.datetime | _dt.date | _dt.time):
        return value.isoformat()
    if isinstance(value, list):
        if depth > 2:
            return "[...]"
        if len(value) > 6:
            return "[" + ", ".join(_show(v, depth + 1) for v in value[:3]) + \
                f", ... ({len(value)} items)]"
        return "[" + ", ".join(_show(v, depth + 1) for v in value) + "]"
    if isinstance(value, dict):
        return "{...}"
    if isinstance(value, int) and abs(value) >= 10**21:  # no 4000-digit integers in a message
        digits = str(abs(value))
        return f"{'-' * (value < 0)}{digits[:6]}... ({len(digits)} digits)"
    return repr(value)


def _number(value: Any, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Bad(f"expected a number ({unit})" if unit else "expected a number")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond the float range
        x = math.inf
    if not math.isfinite(x):
        raise _Bad("must be finite")
    return x


def _positive(unit: str) -> Callable[[Any], float]:
    def parse(value: Any) -> float:
        x = _number(value, unit)
        if x <= 0.0:
            raise _Bad(f"must be positive ({unit})")
        return x
    return parse


def _non_negative(unit: str) -> Callable[[Any], float]:
    def parse(value: Any) -> float:
        x = _number(value, unit)
        if x < 0.0:
            raise _Bad(f"must be zero or positive ({unit})")
        return x
    return parse


def _any_number(unit: str) -> Callable[[Any], float]:
    return lambda value: _number(value, unit)


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise _Bad("expected a string")
    if not value.strip():
        raise _Bad("must not be empty")
    return value


def _choice(choices: tuple[str, ...]) -> Callable[[Any], str]:
    def parse(value: Any) -> str:
        allowed = " | ".join(choices)
        if not isinstance(value, str):
            raise _Bad(f"expected one of {allowed}")
        if value not in choices:
            close = [c for c in choices if c.lower().replace("-", "") ==
                     value.lower().replace("-", "").strip()]
            hint = f" (did you mean \"{close[0]}\"?)" if close else ""
            raise _Bad(f"expected one of {allowed}{hint}")
        return value
    return parse


def _inside(name: str) -> str:
    """``name`` if it can name a file inside the survey folder (no absolute path, no "..")."""
    why = name_problem(name)
    if why is not None:
        raise _Bad(why)
    return name


def _table_file(value: Any) -> str:
    name = _text(value)
    if Path(name).suffix.lower() not in TABLE_SUFFIXES:
        raise _Bad("expected a .csv or .parquet file name")
    return _inside(name)


def _vec3(unit: str) -> Callable[[Any], Vec3]:
    def parse(value: Any) -> Vec3:
        if not isinstance(value, list) or len(value) != 3:
            raise _Bad(f"expected 3 numbers [x, y, z] ({unit})")
        try:
            return tuple(_number(v, unit) for v in value)  # type: ignore[return-value]
        except _Bad as exc:
            raise _Bad(f"expected 3 finite numbers [x, y, z] ({unit})") from exc
    return parse


def _time_origin(value: Any) -> _dt.datetime:
    expected = 'expected an ISO 8601 UTC instant, e.g. "2026-06-01T00:00:00Z"'
    if isinstance(value, str):
        try:
            value = _dt.datetime.fromisoformat(value.strip())
        except ValueError as exc:
            raise _Bad(expected) from exc
    if not isinstance(value, _dt.datetime):
        raise _Bad(expected)
    if value.tzinfo is None or value.utcoffset() is None:
        raise _Bad(expected + " (no time zone given: append Z for UTC)")
    return value.astimezone(_dt.UTC)


def _sea_surface_height(value: Any) -> float | Path:
    if isinstance(value, str):
        name = _text(value)
        if Path(name).suffix.lower() not in TABLE_SUFFIXES:
            raise _Bad("expected a number (m) or a .csv/.parquet file with lon, lat, ssh or "
                       "t, ssh")
        return Path(_inside(name))
    return _number(value, "m, or a CSV path with lon, lat, ssh or t, ssh")


def _reference_field(value: Any) -> Path:
    name = _text(value)
    if Path(name).suffix.lower() not in TABLE_SUFFIXES:
        raise _Bad("expected a .csv or .parquet file with lon, lat, dg, xi, eta, dg_sigma, "
                   "xi_sigma, eta_sigma")
    return Path(_inside(name))


def _reference_depth(value: Any) -> float | str:
    if isinstance(value, str):
        if value == "mean":
            return value
        raise _Bad('expected "mean" or a depth in metres (positive down)')
    x = _number(value, 'm, positive down, or "mean"')
    if x < 0.0:
        raise _Bad("must be >= 0 (m below the sea surface, positive down)")
    return x


def _crs(value: Any) -> str | int:
    if isinstance(value, str):
        text = value.strip()
        if text == "auto":
            return "auto"
        if text.upper().startswith("EPSG:") and text[5:].strip().isdigit():
            return _epsg(int(text[5:]))
        raise _Bad('expected "auto" or an EPSG code (32636 or "EPSG:32636")')
    if isinstance(value, int) and not isinstance(value, bool):
        return _epsg(value)
    raise _Bad('expected "auto" or an EPSG code (32636 or "EPSG:32636")')


def _epsg(code: int) -> int:
    import pyproj  # heavy: only when a CRS is actually given

    if not 0 < code < 2**31:
        raise _Bad("unknown EPSG code")
    try:
        crs = pyproj.CRS.from_epsg(code)
    except pyproj.exceptions.CRSError as exc:
        raise _Bad("unknown EPSG code") from exc
    if not crs.is_projected:
        raise _Bad(f"EPSG:{code} ({crs.name}) is not a projected CRS (the map grid is in metres)")
    return code


@dataclass(frozen=True)
class _Key:
    name: str
    parse: Callable[[Any], Any]
    default: Any = _MISSING  # _MISSING: the key is required


def _section_keys() -> dict[str, tuple[_Key, ...]]:
    pos = _positive
    nonneg = _non_negative
    return {
        "survey": (
            _Key("name", _text),
            _Key("time_origin", _time_origin),
            _Key("ellipsoid", _choice(ELLIPSOID_NAMES)),
            _Key("water_density", pos("kg/m^3"), 1027.0),
            _Key("sea_surface_height", _sea_surface_height, 0.0),
            _Key("reference_depth", _reference_depth, "mean"),
            _Key("reference_field", _reference_field, None),
            _Key("reference_field_length", pos("m"), None),
        ),
        "imu": (
            _Key("file", _table_file, "imu.csv"),
            _Key("kind", _choice(IMU_KINDS)),
            _Key("gyro_arw", pos("deg/sqrt(h)")),
            _Key("gyro_bias_sigma", pos("deg/h")),
            _Key("gyro_bias_instability", pos("deg/h")),
            _Key("gyro_bias_time", pos("s")),
            _Key("accel_vrw", pos("mGal/sqrt(Hz)")),
            _Key("accel_bias_sigma", pos("mGal")),
            _Key("accel_bias_instability", pos("mGal")),
            _Key("accel_bias_time", pos("s")),
            _Key("accel_scale_sigma", pos("ppm")),
            _Key("gyro_bias_random_walk", nonneg("deg/h/sqrt(h)"), 0.0),
            _Key("gyro_bias_drift", nonneg("deg/h/h"), None),
            _Key("accel_bias_random_walk", nonneg("mGal/sqrt(h)"), 0.0),
            _Key("accel_bias_drift", nonneg("mGal/h"), None),
        ),
        "depth": (
            _Key("file", _table_file, "depth.csv"),
            _Key("quantity", _choice(DEPTH_QUANTITIES), "depth"),
            _Key("lever_arm", _vec3("m")),
            _Key("sigma", pos("m")),
        ),
        "dvl": (
            _Key("file", _table_file, "dvl.csv"),
            _Key("lever_arm", _vec3("m")),
            _Key("rotation", _vec3("deg, [roll, pitch, yaw]")),
            _Key("sigma", pos("m/s")),
            _Key("scale_sigma", pos("relative")),
        ),
        "gnss": (
            _Key("file", _table_file, "gnss.csv"),
            _Key("lever_arm", _vec3("m")),
        ),
        "gravity_tie": (
            _Key("t_start", _any_number("s")),
            _Key("t_end", _any_number("s")),
            _Key("gravity", pos("mGal")),
            _Key("sigma", pos("mGal")),
            _Key("lat", _any_number("deg")),
            _Key("lon", _any_number("deg")),
            _Key("h", _any_number("m")),
            _Key("xi", _any_number("arcsec"), None),
            _Key("eta", _any_number("arcsec"), None),
            _Key("deflection_sigma", pos("arcsec"), None),
        ),
        "products": (
            _Key("grid_spacing", pos("m"), 250.0),
            _Key("crs", _crs, "auto"),
        ),
    }


SECTION_KEYS = _section_keys()
REQUIRED_SECTIONS = ("survey", "imu", "depth", "dvl", "gnss")
OPTIONAL_SECTIONS = ("gravity_tie", "products")


def _parse_section(name: str, label: str, body: Any, errors: ErrorCollector) -> dict[str, Any]:
    """Parse one section's keys; invalid or missing values become None (an error is recorded)."""
    keys = SECTION_KEYS[name]
    values: dict[str, Any] = {}
    if not isinstance(body, dict):
        errors.add(f"{SOURCE}: {label} = {_show(body)}: expected a table (section)")
        body = {}
    known = {k.name for k in keys}
    for key in body:
        if key not in known:
            close = difflib.get_close_matches(str(key), sorted(known), n=1)
            hint = (f"did you mean {close[0]}?" if close else
                    f"allowed: {', '.join(sorted(known))}")
            errors.add(f"{SOURCE}: unknown key {label}.{key} ({hint})")
    for k in keys:
        if k.name not in body:
            if k.default is _MISSING:
                errors.add(f"{SOURCE}: missing required key {label}.{k.name}")
                values[k.name] = None
            else:
                values[k.name] = k.default
            continue
        raw = body[k.name]
        try:
            values[k.name] = k.parse(raw)
        except _Bad as exc:
            errors.add(f"{SOURCE}: {label}.{k.name} = {_show(raw)}: {exc}")
            values[k.name] = None
    return values


def _plausibility(values: Mapping[str, dict[str, Any]], ties: list[dict[str, Any]],
                  opts: CheckOptions, doubts: list[str]) -> None:
    """Range checks that catch unit mistakes in the toml (reported as doubts, see reader)."""
    lo, hi = opts.water_density_range
    rho = values["survey"].get("water_density")
    if rho is not None and not lo <= rho <= hi:
        doubts.append(f"{SOURCE}: [survey].water_density = {rho!r}: outside the plausible range "
                      f"[{lo:g}, {hi:g}] kg/m^3 (units?)")
    ssh = values["survey"].get("sea_surface_height")
    if isinstance(ssh, float) and abs(ssh) > opts.max_abs_ssh:
        doubts.append(f"{SOURCE}: [survey].sea_surface_height = {ssh!r}: |ssh| above "
                      f"{opts.max_abs_ssh:g} m is implausible (m above the ellipsoid)")
    for section in ("depth", "dvl", "gnss"):
        arm = values[section].get("lever_arm")
        if arm is not None and max(abs(a) for a in arm) > opts.max_lever_arm:
            doubts.append(f"{SOURCE}: [{section}].lever_arm = {_show(list(arm))}: a component "
                          f"above {opts.max_lever_arm:g} m is implausible (lever arms are in m)")
    doubts += key_range_problems(values, ties, opts, source=SOURCE)
    glo, ghi = opts.gravity_range_mgal
    for i, tie in enumerate(ties, start=1):
        g = tie.get("gravity")
        if g is not None and not glo <= g <= ghi:
            hint = " (looks like m/s^2; give mGal)" if 9.0 < g < 10.5 else ""
            doubts.append(f"{SOURCE}: [[gravity_tie]][{i}].gravity = {g!r}: outside the "
                          f"plausible range [{glo:g}, {ghi:g}] mGal{hint}")


def _check_ties(ties: list[dict[str, Any]], errors: ErrorCollector) -> None:
    for i, tie in enumerate(ties, start=1):
        label = f"[[gravity_tie]][{i}]"
        t0, t1 = tie.get("t_start"), tie.get("t_end")
        if t0 is not None and t1 is not None and t1 <= t0:
            errors.add(f"{SOURCE}: {label}.t_end = {t1!r}: must be after t_start = {t0!r}")
        given = [key for key in ("xi", "eta", "deflection_sigma") if tie.get(key) is not None]
        if given and len(given) < 3:
            missing = [k for k in ("xi", "eta", "deflection_sigma") if k not in given]
            errors.add(f"{SOURCE}: {label}.{given[0]} = {tie[given[0]]!r}: a tie's deflection "
                       f"needs xi, eta and deflection_sigma together (missing "
                       f"{', '.join(missing)})")
        lat, lon = tie.get("lat"), tie.get("lon")
        if lat is not None and not -90.0 <= lat <= 90.0:
            errors.add(f"{SOURCE}: {label}.lat = {lat!r}: must be in [-90, 90] deg")
        if lon is not None and not -180.0 <= lon <= 360.0:
            errors.add(f"{SOURCE}: {label}.lon = {lon!r}: must be in [-180, 360] deg")
    spans = sorted((t["t_start"], t["t_end"], i) for i, t in enumerate(ties, start=1)
                   if t.get("t_start") is not None and t.get("t_end") is not None)
    for (a0, a1, ia), (b0, _b1, ib) in itertools.pairwise(spans):
        if b0 < a1:
            errors.add(f"{SOURCE}: [[gravity_tie]][{ib}].t_start = {b0!r}: overlaps "
                       f"[[gravity_tie]][{ia}] ({a0!r} .. {a1!r})")


def _check_reference_field(body: Any, errors: ErrorCollector) -> None:
    """``reference_field`` and ``reference_field_length`` come together (SURVEY_FORMAT.md v1.1:
    the prior's errors need their correlation length)."""
    if not isinstance(body, dict):
        return
    given = [k for k in ("reference_field", "reference_field_length") if k in body]
    if len(given) == 1:
        other = ("reference_field_length" if given[0] == "reference_field"
                 else "reference_field")
        errors.add(f"{SOURCE}: [survey].{given[0]} = {_show(body[given[0]])}: needs "
                   f"[survey].{other} too ("
                   + ("the correlation length of its errors, m)" if other.endswith("length")
                      else "the file it describes)"))


def parse_config(doc: Mapping[str, Any], *, errors: ErrorCollector,
                 doubts: list[str] | None = None,
                 options: CheckOptions | None = None) -> tuple[SurveyConfig | None, dict]:
    """Check a parsed survey.toml against the schema.

    Parameters
    ----------
    doc : mapping
        The document as returned by :func:`tomllib.loads`.
    errors : ErrorCollector
        Receives one message per problem (unknown section or key, missing required key, wrong
        type, value out of its domain).
    doubts : list of str, optional
        Receives plausibility problems (values that are valid but probably in the wrong unit);
        the reader treats them as errors in strict mode and as warnings otherwise.
    options : CheckOptions, optional
        Plausibility thresholds.

    Returns
    -------
    config : SurveyConfig or None
        None if any error was recorded.
    partial : dict
        Section name -> {key: value or None}: what could be parsed, so that the reader can still
        check the tables (file names, IMU kind, depth quantity) when other keys are wrong.
    """
    opts = options or CheckOptions()
    doubts = [] if doubts is None else doubts
    n_before = len(errors.messages)
    for key, body in doc.items():
        if key not in SECTION_KEYS:
            if isinstance(body, dict):
                errors.add(f"{SOURCE}: unknown section [{key}] (allowed: "
                           f"{', '.join(f'[{s}]' for s in REQUIRED_SECTIONS)}, [[gravity_tie]], "
                           f"[products])")
            else:
                errors.add(f"{SOURCE}: unknown key {key} = {_show(body)} outside any section")
    partial: dict[str, Any] = {}
    for name in REQUIRED_SECTIONS:
        if name not in doc:
            errors.add(f"{SOURCE}: missing required section [{name}]")
            # defaults (file names) still let the reader check the tables
            partial[name] = _parse_section(name, f"[{name}]", {}, ErrorCollector())
        else:
            partial[name] = _parse_section(name, f"[{name}]", doc[name], errors)
    partial["products"] = _parse_section("products", "[products]", doc.get("products", {}),
                                         errors)
    raw_ties = doc.get("gravity_tie", [])
    if isinstance(raw_ties, dict):  # a single [gravity_tie] table: accept it as one tie
        raw_ties = [raw_ties]
    ties: list[dict[str, Any]] = []
    if not isinstance(raw_ties, list):
        errors.add(f"{SOURCE}: gravity_tie = {_show(raw_ties)}: expected [[gravity_tie]] tables")
    else:
        for i, body in enumerate(raw_ties, start=1):
            ties.append(_parse_section("gravity_tie", f"[[gravity_tie]][{i}]", body, errors))
        _check_ties(ties, errors)
    partial["gravity_tie"] = ties
    _check_reference_field(doc.get("survey"), errors)
    _plausibility(partial, ties, opts, doubts)
    if len(errors.messages) > n_before:
        return None, partial
    config = SurveyConfig(
        survey=SurveySection(**partial["survey"]),
        imu=ImuSection(**partial["imu"]),
        depth=DepthSection(**partial["depth"]),
        dvl=DvlSection(**partial["dvl"]),
        gnss=GnssSection(**partial["gnss"]),
        gravity_ties=tuple(GravityTie(**t) for t in ties),
        products=ProductsSection(**partial["products"]),
    )
    return config, partial


