"""Simulation scenarios: the TOML schema of ``vgrav simulate``, every key typed, with units.

A scenario describes one survey to simulate: where (area, ellipsoid), the line pattern, how the
vehicle moves, where it surfaces and where it is tied to known gravity, the sensors with their
error models, and the buried bodies that make the gravity field. Every key has a default that
follows the source's carrier (the TSL AUV: 2.5 knots, 300 m, the sensor figures of its redundant
IMU), so a scenario file only states what differs.

Units are those of the key's documentation (degrees, metres, seconds, mGal, arcsec, ppm, deg/h);
they are converted to SI where the models need them. Unknown keys, wrong types and values out of
range raise :class:`~vgrav.surveys.errors.InputError`, one line per problem, each naming the file,
the ``[section] key`` and the value. The sections themselves are
:mod:`vgrav.surveys.scenario_sections`.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.scenario_sections import (
    REFERENCE_COMPONENTS,
    Area,
    DepthSpec,
    DvlSpec,
    FieldSpec,
    GnssSpec,
    GravityTies,
    ImuFault,
    ImuSpec,
    Lines,
    Motion,
    OutputOptions,
    PointMass,
    Prism,
    Products,
    RandomBodies,
    ReferenceFieldSpec,
    ScenarioInfo,
    Sea,
    Surfacing,
    Waves,
)

__all__ = [
    "Scenario", "load_scenario", "parse_scenario", "bundled_scenarios", "resolve_scenario",
    "schema_markdown",
]

_SECTIONS: dict[str, type] = {
    "scenario": ScenarioInfo, "output": OutputOptions, "area": Area, "lines": Lines,
    "motion": Motion, "waves": Waves, "sea": Sea, "surfacing": Surfacing,
    "gravity_ties": GravityTies, "imu": ImuSpec, "depth": DepthSpec, "dvl": DvlSpec,
    "gnss": GnssSpec, "products": Products, "field": FieldSpec,
    "reference_field": ReferenceFieldSpec,
}
_LISTS: dict[tuple[str, str], type] = {
    ("imu", "fault"): ImuFault, ("field", "prism"): Prism, ("field", "point_mass"): PointMass,
}
_TABLES: dict[tuple[str, str], type] = {("field", "random"): RandomBodies}
#: survey.toml [imu] keys that may be overridden by [imu.declared].
DECLARED_IMU_KEYS = ("gyro_arw", "gyro_bias_sigma", "gyro_bias_instability", "gyro_bias_time",
                     "gyro_bias_random_walk", "gyro_bias_drift",
                     "accel_vrw", "accel_bias_sigma", "accel_bias_instability",
                     "accel_bias_time", "accel_bias_random_walk", "accel_bias_drift",
                     "accel_scale_sigma")


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario (immutable). Sections are the ``[section]`` tables."""

    scenario: ScenarioInfo = field(default_factory=ScenarioInfo)
    output: OutputOptions = field(default_factory=OutputOptions)
    area: Area = field(default_factory=Area)
    lines: Lines = field(default_factory=Lines)
    motion: Motion = field(default_factory=Motion)
    waves: Waves = field(default_factory=Waves)
    sea: Sea = field(default_factory=Sea)
    surfacing: Surfacing = field(default_factory=Surfacing)
    gravity_ties: GravityTies = field(default_factory=GravityTies)
    imu: ImuSpec = field(default_factory=ImuSpec)
    depth: DepthSpec = field(default_factory=DepthSpec)
    dvl: DvlSpec = field(default_factory=DvlSpec)
    gnss: GnssSpec = field(default_factory=GnssSpec)
    products: Products = field(default_factory=Products)
    # before ``field``: the class attribute ``field`` shadows dataclasses.field below it
    reference_field: ReferenceFieldSpec = field(default_factory=ReferenceFieldSpec)
    field: FieldSpec = field(default_factory=FieldSpec)
    source: str = "<scenario>"

    def replace(self, **sections: Any) -> Scenario:
        """A copy with some sections replaced; ``section={key: value}`` updates keys of one
        (nested tables such as ``field={"random": {"count": 3}}`` likewise)."""
        def update(obj: Any, value: Any) -> Any:
            if isinstance(value, dict) and dataclasses.is_dataclass(obj):
                return dataclasses.replace(obj, **{k: update(getattr(obj, k), v)
                                                   for k, v in value.items()})
            return value
        return dataclasses.replace(self, **{name: update(getattr(self, name), value)
                                            for name, value in sections.items()})

    def ideal(self) -> Scenario:
        """The same survey with perfect sensors: every noise, bias, scale and mounting error,
        dropout, spike, outlier and fault set to zero (the motion and field are unchanged)."""
        imu = {f.name: 0.0 for f in fields(ImuSpec)
               if f.name.startswith(("gyro_", "accel_")) and not f.name.endswith("_time")}
        return self.replace(
            imu={**imu, "fault": ()},
            depth={"sigma": 0.0, "spike_probability": 0.0, "bias_sigma": 0.0,
                   "drift_sigma": 0.0},
            dvl={"sigma": 0.0, "scale_sigma": 0.0, "misalignment_sigma": 0.0,
                 "dropout_fraction": 0.0},
            gnss={"sigma_horizontal": 0.0, "sigma_vertical": 0.0, "sigma_velocity": 0.0,
                  "outlier_probability": 0.0},
            gravity_ties={"sigma": 0.0},
        )

    def noise_only(self) -> Scenario:
        """The same survey with every systematic sensor error switched off and the white noise
        kept: IMU biases (initial, Gauss-Markov, random walk, drift), scale factors,
        misalignments, nonlinearity and faults, DVL scale and mounting errors, depth spikes,
        offset and drift and GNSS outliers are zero; ARW, VRW and the depth, DVL and GNSS
        noise are unchanged. This is the survey whose result is the noise-only floor of a
        method."""
        imu = {f.name: 0.0 for f in fields(ImuSpec)
               if f.name.startswith(("gyro_", "accel_")) and not f.name.endswith("_time")
               and f.name not in ("gyro_arw", "accel_vrw")}
        return self.replace(
            imu={**imu, "fault": ()},
            depth={"spike_probability": 0.0, "bias_sigma": 0.0, "drift_sigma": 0.0},
            dvl={"scale_sigma": 0.0, "misalignment_sigma": 0.0},
            gnss={"outlier_probability": 0.0},
        )

    def scaled(self, duration_scale: float) -> Scenario:
        """Shorten or lengthen the survey: line lengths, tie and surface durations times
        ``duration_scale`` (spacings, depth, speed and sensors unchanged)."""
        if not (duration_scale > 0 and math.isfinite(duration_scale)):
            raise InputError(f"duration scale = {duration_scale!r}: expected a positive number")
        if duration_scale == 1.0:
            return self
        k = duration_scale
        return self.replace(
            lines={"tack_length": self.lines.tack_length * k,
                   "tie_length": self.lines.tie_length * k},
            gravity_ties={"duration": self.gravity_ties.duration * k},
            surfacing={"duration": self.surfacing.duration * k},
        )

    @property
    def tie_depth(self) -> float:
        """IMU depth during the gravity ties (m)."""
        d = self.gravity_ties.depth
        return self.motion.float_depth if d is None else float(d)

    def line_depth(self, kind: str, index: int) -> float:
        """IMU depth (m) of the ``index``-th (from 0) line of ``kind`` ("tack" or "tie"):
        ``[lines] tack_depths`` / ``tie_depths`` cycled, else ``[motion] depth``."""
        depths = self.lines.tack_depths if kind == "tack" else self.lines.tie_depths
        return float(depths[index % len(depths)]) if depths else self.motion.depth

    @property
    def line_depths(self) -> tuple[float, ...]:
        """The depths of every tack and tie line (m), tacks first."""
        ln = self.lines
        return (tuple(self.line_depth("tack", i) for i in range(ln.tack_count))
                + tuple(self.line_depth("tie", j) for j in range(ln.tie_count)))


# --------------------------------------------------------------------------------------------
# Parsing


def _type_name(ann: Any) -> str:
    return {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
            "tuple": "an array of 3 numbers", "float | str": "a number or \"mean\"",
            "float | None": "a number", "tuple[float, ...]": "an array of numbers",
            "tuple[str, ...]": "an array of strings",
            "tuple[tuple[float, float, float], ...]": "an array of [a, b, c] number triples"
            }.get(str(ann), str(ann))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _convert(value: Any, ann: str, where: str, errors: ErrorCollector) -> Any:
    """Convert one TOML value to the annotated type, or record why it cannot be."""
    bad = object()
    out: Any = bad
    if ann in ("float", "float | None"):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out = float(value)
    elif ann == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            out = int(value)
    elif ann == "bool":
        if isinstance(value, bool):
            out = value
    elif ann == "str":
        if isinstance(value, str):
            out = value
    elif ann == "float | str":
        if isinstance(value, str) and value == "mean":
            out = value
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out = float(value)
    elif ann == "tuple":
        if (isinstance(value, list) and len(value) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            out = tuple(float(v) for v in value)
    elif ann == "tuple[float, ...]":
        if isinstance(value, list) and all(_is_number(v) for v in value):
            out = tuple(float(v) for v in value)
    elif ann == "tuple[str, ...]":
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            out = tuple(value)
    elif ann == "tuple[tuple[float, float, float], ...]":
        if isinstance(value, list) and all(isinstance(row, list) and len(row) == 3
                                           and all(_is_number(v) for v in row) for row in value):
            out = tuple(tuple(float(v) for v in row) for row in value)
    if out is bad:
        errors.add(f"{where} = {value!r}: expected {_type_name(ann)}")
        return None
    if not _finite(out):
        errors.add(f"{where} = {value!r}: expected a finite number")
        return None
    return out


def _finite(value: Any) -> bool:
    if isinstance(value, tuple):
        return all(_finite(v) for v in value)
    return not isinstance(value, float) or math.isfinite(value)


def _check_range(value: Any, meta: dict, where: str, errors: ErrorCollector) -> None:
    if meta.get("choices") and value not in meta["choices"]:
        choices = ", ".join(repr(c) for c in meta["choices"])
        errors.add(f"{where} = {value!r}: expected one of {choices}")
        return
    if isinstance(value, tuple):  # arrays of numbers: every element in range
        for v in value:
            if isinstance(v, float):
                _check_range(v, {**meta, "choices": None}, where, errors)
        return
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    if meta.get("positive") and not value > 0:
        errors.add(f"{where} = {value!r}: expected a positive number")
    if meta.get("minimum") is not None and value < meta["minimum"]:
        errors.add(f"{where} = {value!r}: expected at least {meta['minimum']}")
    if meta.get("maximum") is not None and value > meta["maximum"]:
        errors.add(f"{where} = {value!r}: expected at most {meta['maximum']}")


def _parse_table(cls: type, table: Any, label: str, src: str, errors: ErrorCollector,
                 section: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, recording every problem."""
    if not isinstance(table, dict):
        errors.add(f"{src}: {label} = {table!r}: expected a table")
        return cls()
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{src}: {label} {key}"
        f = known.get(key)
        if f is None:
            errors.add(f"{src}: {label} unknown key {key!r}")
            continue
        sub = (section, key)
        if sub in _LISTS:
            if not isinstance(value, list):
                errors.add(f"{where} = {value!r}: expected an array of tables [[{section}.{key}]]")
                continue
            kwargs[key] = tuple(_parse_table(_LISTS[sub], item, f"[[{section}.{key}]] #{i + 1}",
                                             src, errors, f"{section}.{key}")
                                for i, item in enumerate(value))
            continue
        if sub in _TABLES:
            kwargs[key] = _parse_table(_TABLES[sub], value, f"[{section}.{key}]", src, errors,
                                       f"{section}.{key}")
            continue
        if (section, key) == ("imu", "declared"):
            kwargs[key] = _parse_declared(value, src, errors)
            continue
        converted = _convert(value, str(f.type), where, errors)
        if converted is None:
            continue
        _check_range(converted, f.metadata, where, errors)
        kwargs[key] = converted
    return cls(**kwargs)


def _parse_declared(value: Any, src: str, errors: ErrorCollector) -> dict:
    if not isinstance(value, dict):
        errors.add(f"{src}: [imu] declared = {value!r}: expected a table")
        return {}
    out = {}
    for key, v in value.items():
        where = f"{src}: [imu.declared] {key}"
        if key not in DECLARED_IMU_KEYS:
            errors.add(f"{src}: [imu.declared] unknown key {key!r}")
            continue
        conv = _convert(v, "float", where, errors)
        if conv is not None:
            if conv < 0:
                errors.add(f"{where} = {v!r}: expected at least 0")
            out[key] = conv
    return out


def parse_scenario(data: dict, *, source: str = "<scenario>", name: str = "") -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML) and return a :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The TOML document.
    source : str
        File name used in error messages.
    name : str
        Default survey name when ``[scenario] name`` is not given.

    Raises
    ------
    InputError
        Every problem found, one line each (unknown section or key, wrong type, value out of
        range, inconsistent combination).
    """
    errors = ErrorCollector()
    sections: dict[str, Any] = {}
    for key, table in data.items():
        cls = _SECTIONS.get(key)
        if cls is None:
            errors.add(f"{source}: unknown section [{key}]")
            continue
        sections[key] = _parse_table(cls, table, f"[{key}]", source, errors, key)
    sc = Scenario(**sections, source=source)
    if not sc.scenario.name:
        sc = sc.replace(scenario={"name": name or "simulated"})
    _check_consistency(sc, errors)
    errors.raise_if_any()
    return sc


def _divides(rate: float, imu_rate: float) -> bool:
    n = imu_rate / rate
    return abs(n - round(n)) < 1e-9 * n and round(n) >= 1


def _check_consistency(sc: Scenario, errors: ErrorCollector) -> None:
    """Checks that involve more than one key."""
    src = sc.source
    try:
        t0 = _dt.datetime.fromisoformat(sc.scenario.time_origin.replace("Z", "+00:00"))
        if t0.utcoffset() != _dt.timedelta(0):
            errors.add(f"{src}: [scenario] time_origin = {sc.scenario.time_origin!r}: "
                       "expected a UTC instant (ending in Z or +00:00)")
    except ValueError:
        errors.add(f"{src}: [scenario] time_origin = {sc.scenario.time_origin!r}: expected an "
                   "ISO 8601 UTC instant such as 2026-06-01T00:00:00Z")
    imu_rate = sc.imu.rate
    for section, key, rate in (("output", "truth_rate", sc.output.truth_rate),
                               ("output", "sensors_rate", sc.output.sensors_rate),
                               ("depth", "rate", sc.depth.rate), ("dvl", "rate", sc.dvl.rate),
                               ("gnss", "rate", sc.gnss.rate)):
        if rate > 0 and not _divides(rate, imu_rate):
            errors.add(f"{src}: [{section}] {key} = {rate!r}: must divide [imu] rate = "
                       f"{imu_rate!r} (a whole number of IMU samples per sample)")
    if sc.motion.depth >= sc.area.water_depth:
        errors.add(f"{src}: [motion] depth = {sc.motion.depth!r}: must be above the sea floor "
                   f"([area] water_depth = {sc.area.water_depth!r})")
    for key in ("tack_depths", "tie_depths"):
        for d in getattr(sc.lines, key):
            if d >= sc.area.water_depth:
                errors.add(f"{src}: [lines] {key} = {list(getattr(sc.lines, key))!r}: {d!r} m "
                           f"is not above the sea floor ([area] water_depth = "
                           f"{sc.area.water_depth!r})")
    for i, (amp, period, _phase) in enumerate(sc.sea.tides):
        if amp < 0.0 or period <= 0.0:
            errors.add(f"{src}: [sea] tides #{i + 1} = {[amp, period, _phase]!r}: expected "
                       "[amplitude >= 0 (m), period > 0 (h), phase (deg)]")
    comps = sc.reference_field.components
    bad = [c for c in comps if c not in REFERENCE_COMPONENTS]
    if bad or not comps or len(set(comps)) != len(comps):
        errors.add(f"{src}: [reference_field] components = {list(comps)!r}: expected one or "
                   f"more of {', '.join(REFERENCE_COMPONENTS)}, each once")
    if sc.tie_depth >= sc.area.water_depth:
        errors.add(f"{src}: [gravity_ties] depth = {sc.tie_depth!r}: below the sea floor")
    rd = sc.scenario.reference_depth
    if isinstance(rd, float) and not 0.0 <= rd < sc.area.water_depth:
        errors.add(f"{src}: [scenario] reference_depth = {rd!r}: expected \"mean\" or a depth "
                   f"between 0 and the sea floor ({sc.area.water_depth!r} m)")
    crs = sc.products.crs
    if crs != "auto" and not (crs.upper().startswith("EPSG:") and crs[5:].isdigit()):
        errors.add(f"{src}: [products] crs = {crs!r}: expected \"auto\" or \"EPSG:<code>\"")
    floor = sc.area.water_depth
    for i, p in enumerate(sc.field.prism):
        where = f"{src}: [[field.prism]] #{i + 1}"
        if not p.east_max > p.east_min:
            errors.add(f"{where} east_max = {p.east_max!r}: must exceed east_min = "
                       f"{p.east_min!r}")
        if not p.north_max > p.north_min:
            errors.add(f"{where} north_max = {p.north_max!r}: must exceed north_min = "
                       f"{p.north_min!r}")
        if not p.bottom > p.top:
            errors.add(f"{where} bottom = {p.bottom!r}: must be deeper than top = {p.top!r}")
        if not p.top > floor:
            errors.add(f"{where} top = {p.top!r}: must be below the sea floor "
                       f"([area] water_depth = {floor!r})")
    for i, m in enumerate(sc.field.point_mass):
        if not m.depth - m.radius > floor:
            errors.add(f"{src}: [[field.point_mass]] #{i + 1} depth = {m.depth!r}: the sphere "
                       f"(radius {m.radius!r}) must lie below the sea floor ({floor!r} m)")
    r = sc.field.random
    if r.depth_max < r.depth_min:
        errors.add(f"{src}: [field.random] depth_max = {r.depth_max!r}: must not be shallower "
                   f"than depth_min = {r.depth_min!r}")
    if r.size_max < r.size_min:
        errors.add(f"{src}: [field.random] size_max = {r.size_max!r}: must not be smaller than "
                   f"size_min = {r.size_min!r}")
    triad = {"gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"}
    redundant = {f"gyro_{i}" for i in range(1, 7)} | {f"accel_{i}" for i in range(1, 7)}
    for i, fault in enumerate(sc.imu.fault):
        where = f"{src}: [[imu.fault]] #{i + 1}"
        if fault.kind == "gap":
            continue
        allowed = redundant if sc.imu.kind == "redundant" else triad
        if fault.sensor not in allowed:
            errors.add(f"{where} sensor = {fault.sensor!r}: expected one of "
                       f"{', '.join(sorted(allowed))} for imu kind {sc.imu.kind!r}")
    if sc.dvl.max_altitude <= sc.dvl.min_altitude:
        errors.add(f"{src}: [dvl] max_altitude = {sc.dvl.max_altitude!r}: must exceed "
                   f"min_altitude = {sc.dvl.min_altitude!r}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (see :func:`parse_scenario`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the scenario ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    return parse_scenario(data, source=str(path), name=path.stem)


def bundled_scenarios() -> dict[str, Path]:
    """The scenarios shipped with vgrav: ``{name: path}``."""
    root = resources.files("vgrav.surveys") / "scenarios"
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def resolve_scenario(spec: str | Path) -> Scenario:
    """Load a scenario given as a path or as the name of a bundled one (``demo``)."""
    path = Path(spec)
    # a folder is never a scenario: ``vgrav simulate demo demo`` leaves a folder ./demo, which
    # must not hide the bundled ``demo`` afterwards
    if path.suffix == ".toml" or path.is_file():
        if not path.exists():
            bundled = bundled_scenarios()
            if path.stem in bundled and path.parent.name in ("surveys", "scenarios"):
                return load_scenario(bundled[path.stem])
        return load_scenario(path)
    bundled = bundled_scenarios()
    if str(spec) in bundled:
        return load_scenario(bundled[str(spec)])
    raise InputError(f"scenario {str(spec)!r}: no such file, and not a bundled scenario "
                     f"(bundled: {', '.join(sorted(bundled))})")


def schema_markdown() -> str:
    """Markdown tables of every scenario key: name, default, unit, meaning (for the docs)."""
    def fmt_default(f: dataclasses.Field) -> str:
        if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            value = f.default_factory()  # type: ignore[misc]
            if isinstance(value, (dict, tuple)) and not value:
                return "(none)"
            if dataclasses.is_dataclass(value):
                return "(table)"
        else:
            value = f.default
        if value is None:
            return "(see meaning)"
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return f'"{value}"'
        if isinstance(value, tuple):
            return "[" + ", ".join(f'"{v}"' if isinstance(v, str) else f"{v:g}"
                                   for v in value) + "]"
        if isinstance(value, float):
            return f"{value:.6g}"
        return str(value)

    def table(title: str, cls: type) -> list[str]:
        out = [f"### `{title}`", "", (cls.__doc__ or "").split(":", 1)[-1].strip(), "",
               "| key | default | unit | meaning |", "| --- | --- | --- | --- |"]
        for f in fields(cls):
            meaning = f.metadata.get("doc", "")
            if f.metadata.get("choices"):
                meaning += " (" + " \\| ".join(f"`{c}`" for c in f.metadata["choices"]) + ")"
            out.append(f"| `{f.name}` | {fmt_default(f)} | {f.metadata.get('unit', '')} "
                       f"| {meaning} |")
        return [*out, ""]

    lines: list[str] = []
    for name, cls in _SECTIONS.items():
        lines += table(f"[{name}]", cls)
        for (sec, key), sub in {**_LISTS, **_TABLES}.items():
            if sec == name:
                bracket = f"[[{sec}.{key}]]" if (sec, key) in _LISTS else f"[{sec}.{key}]"
                lines += table(bracket, sub)
    return "\n".join(lines)
