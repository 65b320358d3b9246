"""Processing configuration: defaults in code, overrides from a TOML file (``--config``).

Sections map one to one to the stage option dataclasses: ``[preprocess]`` ->
:class:`~vgrav.pipeline.preprocess.prepared.PreprocessConfig`, ``[graph]`` ->
:class:`~vgrav.pipeline.joint.graph.GraphConfig`, ``[field]`` ->
:class:`~vgrav.pipeline.joint.field_setup.FieldConfig`, ``[solver]`` ->
:class:`~vgrav.pipeline.joint.solver.SolverConfig`, ``[map]`` -> :class:`MapConfig`, ``[staged]`` ->
:class:`~vgrav.pipeline.staged.config.StagedConfig` (the staged method, ``vgrav run --method
staged``). Unknown keys, values of the wrong type and values out of range (negative,
non-finite, a zero sigma, an unknown choice) are errors naming the key (a typo must not be
silently ignored).

The ``settings`` block of a run's summary.json is this configuration as JSON: ``--config``
accepts a summary.json (or any JSON file holding the tables) as well as TOML, and loads it back
unchanged. ``vgrav config --template`` writes every key with its default and its description
as a commented TOML file to start from; ``vgrav config --from products/summary.json`` writes a
run's settings as TOML.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from vgrav.pipeline.joint.field_setup import FieldConfig
from vgrav.pipeline.joint.graph import GraphConfig
from vgrav.pipeline.joint.solver import SolverConfig
from vgrav.pipeline.preprocess.prepared import PreprocessConfig
from vgrav.pipeline.staged.config import StagedConfig
from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.folder_files import read_bounded

__all__ = ["MAX_CONFIG_BYTES", "MAX_SUMMARY_BYTES", "MapConfig", "RunConfig", "add_arguments",
           "config_toml", "load_run_config", "main", "template"]

#: Bytes: a larger TOML configuration file is refused unread (the example of docs/processing.md
#: is 200 bytes, every option set is about 5 kB).
MAX_CONFIG_BYTES = 2**20
#: Bytes: the same for a JSON one, a run's summary.json, which grows with the lines, gaps and
#: solver iterations (12 kB for the small survey, 24 kB for the demo).
MAX_SUMMARY_BYTES = 16 * 2**20


@dataclass(frozen=True)
class MapConfig:
    """Map product settings.

    Parameters
    ----------
    margin : float
        Grid margin around the survey lines (m).
    constrained_fraction : float
        A node counts as constrained by the data (written to map.csv, not NaN in map.tif) when
        the data reduce its dg variance to below this fraction of its prior variance.
    accel_drift_sigma : float
        Prior sigma of a linear accelerometer bias drift, (m/s^2)/h (the source's figure for
        quartz pendulous accelerometers: 1e-4).
    gyro_drift_sigma : float
        Prior sigma of a linear gyro bias drift, (deg/h)/h.
    line_values : bool
        Also write each line's own along-track values to track.csv (``dg_raw``... from the
        staged method's navigation, ``dg_line``... with the joint solution's biases and attitude;
        :mod:`vgrav.pipeline.staged.line_values`) for the crossover QA.
    parallel_line_values : bool
        Compute the raw line values (the filter, the smoother and the along-track stage) in a
        forked child process beside the joint solve, on a second core (on a first run it also
        compiles the filter's kernels there). Off, or where fork is not available, they are
        computed after the solve.
    """

    margin: float = 250.0
    constrained_fraction: float = 0.5
    accel_drift_sigma: float = 1e-4
    gyro_drift_sigma: float = 1e-3
    line_values: bool = True
    parallel_line_values: bool = True


@dataclass(frozen=True)
class RunConfig:
    # dataclasses.field spelled out: the section named "field" shadows it in the class body
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)
    graph: GraphConfig = dataclasses.field(default_factory=GraphConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    map: MapConfig = dataclasses.field(default_factory=MapConfig)
    staged: StagedConfig = dataclasses.field(default_factory=StagedConfig)


#: Choices of the string options (the stage modules raise on anything else, late).
_CHOICES = {
    "solver.linear_solver": ("ldl", "auto", "cholesky", "qr"),
    "field.statistics_from": ("evidence", "knots"),
    "field.evidence_prior_centre": ("configuration", "knots"),
    "graph.dvl_loss.kind": ("none", "huber", "cauchy"),
    "graph.depth_loss.kind": ("none", "huber", "cauchy"),
    "graph.gnss_loss.kind": ("none", "huber", "cauchy"),
    "staged.levelling_mode": ("c", "t", "d", "none"),
    "staged.along_track.lines": ("survey", "all"),
}

#: Options whose range is narrower than "zero or positive": (low, high, low allowed), units as
#: in the dataclass docstrings.
_RANGES = {
    "preprocess.keyframe_interval": (0.0, 3600.0, False),  # s
    "preprocess.resample_rate": (0.0, 1e4, False),  # Hz
    "preprocess.gap_factor": (1.0, 1e6, False),  # a gap is longer than the nominal step
    "map.constrained_fraction": (0.0, 1.0, False),
    "solver.max_iterations": (1, 10_000, True),
    # above 1 a step predicted to miss the tolerance would skip its factorisation
    "solver.reuse_factor_fraction": (0.0, 1.0, True),
    "graph.bias_epoch": (0.0, 1e8, False),  # s
    "graph.epoch_turn": (0.0, 360.0, False),  # deg
    "graph.dvl_loss.k": (0.0, 1e3, False),  # sigmas
    "graph.depth_loss.k": (0.0, 1e3, False),
    "graph.gnss_loss.k": (0.0, 1e3, False),
    "staged.ekf.gate": (0.0, 1e6, False),  # sigmas
    "staged.sensors_interval": (0.0, 1e8, False),  # s
    # the sea-level process (a damped oscillator): a period and a quality factor divide; a
    # knot per second at most (a step of 1 ms is 3.6 million knots an hour)
    "graph.sea_level_period": (0.0, 1e8, False),  # s
    "graph.sea_level_quality": (0.0, 1e6, False),
    "graph.sea_level_step": (1.0, 1e6, True),  # s
    # [field], in product-grid spacings: each layer's (spacing, depth); a depth of 0 puts a
    # source at the deepest datum (an infinite kernel); the spacing's lower end is checked
    # by _check_layers
    "field.source_layers": (0.0, 100.0, False),
    "field.source_margin": (0.0, 100.0, True),  # layer depths
    # knots: 1/100 of the grid spacing already makes 25 times the default's knots and dense
    # kernel rows
    "field.knot_spacing": (0.01, 100.0, True),
    "field.white_density": (0.0, 1e3, False),  # mGal sqrt(s): a zero slack is singular
    "field.residual_length": (0.0, 1e3, False),  # shallowest layer depths
    "field.hyper_log_sigma": (0.0, 100.0, False),  # natural log
    "field.first_solve_iterations": (1, 10_000, True),
    # the fit holds a few dense n x n matrices (5000: 200 MB each) and costs n^3 per step
    "field.max_fit_knots": (2, 5000, True),
    "field.reference_max_points": (1, 100_000, True),
}

#: Sigmas whose 0 means "off" although the default is positive (the sea-level process is left
#: out of the graph).
_ZERO_MEANS_OFF = {"graph.sea_level_sigma", "graph.sea_level_series_sigma",
                   "graph.gyro_scale_sigma", "graph.gyro_misalignment_sigma",
                   "graph.accel_misalignment_sigma"}

#: Lists of any length (at most the second number): the field model's layers, flattened
#: (spacing, depth) pairs, and one source sigma per layer; their agreement is checked by
#: :func:`_check_layers`.
_VARIABLE_LENGTH = {"field.source_layers": 2 * 8, "field.source_sigma": 8}

#: Source layers no finer than this many product-grid spacings: the count of sources (and the
#: dense kernel, knots x 3 x sources) grows with the inverse square of the spacing, 100-fold
#: at a tenth of the grid.
MIN_SOURCE_SPACING = 0.1


def _check_range(path: str, name: str, default, value, errors: ErrorCollector,
                 label: str) -> bool:
    """The value of a numeric option: finite, zero or positive (every option is a magnitude, a
    count or a threshold), positive for a sigma whose default is (a zero sigma is an infinitely
    sure prior; ``*drift_sigma`` may be 0: no drift), and within :data:`_RANGES`."""
    if not math.isfinite(value):
        errors.add(f"{label}: must be finite, got {value!r}")
        return False
    if path in _RANGES:
        lo, hi, closed = _RANGES[path]
        if not ((lo <= value if closed else lo < value) and value <= hi):
            errors.add(f"{label}: must be in {'[' if closed else '('}{lo:g}, {hi:g}], got "
                       f"{value!r}")
            return False
        return True
    if value < 0:
        errors.add(f"{label}: must be zero or positive, got {value!r}")
        return False
    if "sigma" in name and "drift" not in name and default > 0 and value == 0 and \
            path not in _ZERO_MEANS_OFF:
        errors.add(f"{label}: must be positive (a sigma of 0 is a prior without any "
                   f"uncertainty), got {value!r}")
        return False
    return True


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _float(value) -> float:
    try:
        return float(value)
    except OverflowError:  # an integer beyond the float range
        return math.inf


def _check_layers(field, where: str, errors: ErrorCollector) -> None:
    """``[field]``: ``source_layers`` is (spacing, depth) pairs, flattened, each spacing at
    least :data:`MIN_SOURCE_SPACING` grid spacings, and ``source_sigma`` has one sigma per
    layer (both lists may be set apart, so they are compared after the override)."""
    layers, sigmas = field.source_layers, field.source_sigma
    if len(layers) % 2:
        errors.add(f"{where}.source_layers: expected (spacing, depth) pairs, flattened: an even "
                   f"count of numbers, got {list(layers)!r}")
        return
    fine = [s for s in layers[::2] if s < MIN_SOURCE_SPACING]
    if fine:
        errors.add(f"{where}.source_layers: a layer spacing must be at least "
                   f"{MIN_SOURCE_SPACING:g} grid spacings (the sources grow with its inverse "
                   f"square), got {fine[0]!r}")
    if len(sigmas) != len(layers) // 2:
        errors.add(f"{where}.source_sigma: expected one sigma per source layer "
                   f"({len(layers) // 2} in source_layers {list(layers)!r}), got "
                   f"{list(sigmas)!r}")


def _override(obj, table: dict, label: str, errors: ErrorCollector, path: str = ""):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    n_before = len(errors.messages)
    for key, value in table.items():
        if key not in fields:
            errors.add(f"{label}: unknown key {key!r} (known: {', '.join(sorted(fields))})")
            continue
        current = getattr(obj, key)
        dotted = f"{path}.{key}" if path else key
        where = f"{label}.{key}"
        if value is None and (current is None or _optional(fields[key])):
            changes[key] = None   # JSON null (summary.json) for an unset optional value
            continue
        if current is None and _optional(fields[key]):
            changes[key] = value
            continue
        if isinstance(current, dict):
            if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
                errors.add(f"{where}: expected a table of strings, got {value!r}")
                continue
            merged = {**current, **{str(k): v for k, v in value.items()}}
            if _check_formats(current, value, merged, errors, where):
                changes[key] = merged
            continue
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                errors.add(f"{where}: expected a table, got {value!r}")
                continue
            changes[key] = _override(current, value, where, errors, dotted)
        elif isinstance(current, tuple):
            most = _VARIABLE_LENGTH.get(dotted)
            if most is not None:
                if not isinstance(value, list) or not 1 <= len(value) <= most or \
                        not all(_number(v) for v in value):
                    errors.add(f"{where}: expected a list of 1 to {most} numbers, got "
                               f"{value!r}")
                    continue
            elif not isinstance(value, list) or len(value) != len(current) or \
                    not all(_number(v) for v in value):
                errors.add(f"{where}: expected a list of {len(current)} numbers, got "
                           f"{value!r}")
                continue
            # a longer list (source_layers) takes the last default's rule for the rest
            if all(_check_range(dotted, key, current[min(i, len(current) - 1)], _float(v),
                                errors, where) for i, v in enumerate(value)):
                changes[key] = tuple(float(v) for v in value)
        elif isinstance(current, bool):
            if not isinstance(value, bool):
                errors.add(f"{where}: expected true or false, got {value!r}")
                continue
            changes[key] = value
        elif isinstance(current, int):
            if not _number(value) or (isinstance(value, float) and not value.is_integer()):
                errors.add(f"{where}: expected an integer, got {value!r}")
                continue
            if isinstance(value, float) and not math.isfinite(value):
                errors.add(f"{where}: must be finite, got {value!r}")
                continue
            if _check_range(dotted, key, current, int(value), errors, where):
                changes[key] = int(value)
        elif isinstance(current, float):
            if not _number(value):
                errors.add(f"{where}: expected a number, got {value!r}")
                continue
            number = _float(value)
            if _check_range(dotted, key, current, number, errors, where):
                changes[key] = number
        elif isinstance(current, str):
            if not isinstance(value, str):
                errors.add(f"{where}: expected a string, got {value!r}")
                continue
            choices = _CHOICES.get(dotted)
            if choices is not None and value not in choices:
                errors.add(f"{where}: expected one of {', '.join(choices)}, got {value!r}")
                continue
            changes[key] = value
        else:
            errors.add(f"{where}: cannot be set from a configuration file")
    out = dataclasses.replace(obj, **changes) if changes else obj
    if path == "field" and len(errors.messages) == n_before:
        _check_layers(out, label, errors)
    return out


def _check_formats(current: dict, value: dict, merged: dict, errors: ErrorCollector,
                   label: str) -> bool:
    """A table of id formats (``preprocess.segmentation.ids``): known keys only, each a
    ``str.format`` pattern of the 1-based number of at most 64 characters giving distinct ids
    (``"T"`` would name every tack alike, ``"{x}"`` fail late, ``"{:999999999d}"`` take 1 GB)."""
    ok = True
    for k, v in value.items():
        if k not in current:
            errors.add(f"{label}: unknown key {k!r} (known: {', '.join(sorted(current))})")
            ok = False
            continue
        first = second = None
        if len(v) <= 64 and not re.search(r"\{[^}]*\d{3}", v):  # no '{:999999999d}'
            try:
                first, second = v.format(1), v.format(2)
            except (IndexError, KeyError, ValueError, AttributeError, TypeError):
                pass
        if first is None or first == second or not first.strip() or len(first) > 64:
            errors.add(f"{label}.{k}: expected a pattern of the line number such as "
                       f"{current[k]!r}, got {v!r}")
            ok = False
    if ok:
        firsts = [v.format(1) for v in merged.values()]
        if len(set(firsts)) < len(firsts):
            errors.add(f"{label}: two kinds give the same id ({', '.join(firsts)})")
            ok = False
    return ok


def _optional(f: dataclasses.Field) -> bool:
    return "None" in str(f.type)


def load_run_config(path: str | Path | None) -> RunConfig:
    """Defaults, overridden by the file at ``path`` (if given).

    A ``.json`` file is a run's summary.json (its ``settings`` block is used) or a JSON object
    of the tables; anything else is read as TOML. The file must be a regular file of at most
    :data:`MAX_CONFIG_BYTES` (JSON: :data:`MAX_SUMMARY_BYTES`; a named pipe or a device is
    never read from); every key must
    exist, have the type of its default, be finite, and lie in its range: zero or positive, a
    sigma positive, the ranges of :data:`_RANGES` and the choices of :data:`_CHOICES`. Every
    problem is reported, one line each.

    Raises
    ------
    InputError
    """
    config = RunConfig()
    if path is None:
        return config
    path = Path(path)
    try:
        data, why = read_bounded(path, MAX_SUMMARY_BYTES if path.suffix.lower() == ".json"
                                 else MAX_CONFIG_BYTES)
    except FileNotFoundError:
        raise InputError(f"{path}: configuration file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if data is None:
        raise InputError(f"{path}: {why}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text: {exc}") from None
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path} line {exc.lineno}: not valid JSON: {exc.msg}") from None
        except (RecursionError, ValueError) as exc:  # deep nesting, a 5000-digit integer
            raise InputError(f"{path}: not valid JSON: {type(exc).__name__}") from None
        if isinstance(doc, dict) and isinstance(doc.get("settings"), dict):
            doc = doc["settings"]
        if not isinstance(doc, dict):
            raise InputError(f"{path}: expected a JSON object of configuration tables")
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: not valid TOML: {exc}") from None
        except (RecursionError, ValueError) as exc:  # deep nesting, a 5000-digit integer
            raise InputError(f"{path}: not valid TOML: {type(exc).__name__}") from None
    errors = ErrorCollector()
    config = _override(config, doc, str(path), errors)
    errors.raise_if_any()
    return config


# --------------------------------------------------------------------------------------------
# the template and the command


def _field_docs(cls) -> dict[str, str]:
    """One-line description of every field of a configuration dataclass: from its numpydoc
    ``Parameters`` / ``Attributes`` section, else from the comment beside or above it."""
    docs: dict[str, str] = {}
    doc = inspect.getdoc(cls) or ""
    lines = doc.splitlines()
    names = {f.name for f in dataclasses.fields(cls)}
    for i, line in enumerate(lines):
        m = re.match(r"^(\w+(?:\s*,\s*\w+)*)\s*:\s*(.*)$", line)
        if not m:
            continue
        desc = []
        for nxt in lines[i + 1:]:
            if not nxt.startswith("    ") or not nxt.strip():
                break
            desc.append(nxt.strip())
        text = " ".join(desc) or m.group(2)
        for name in re.split(r"\s*,\s*", m.group(1)):
            if name in names and name not in docs:
                docs[name] = text
    try:
        source = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        source = []
    above: list[str] = []
    for line in source:
        stripped = line.strip()
        if stripped.startswith("#"):
            above.append(stripped.lstrip("# "))
            continue
        m = re.match(r"^(\w+)\s*:[^=]*=.*?(?:#\s*(.*))?$", stripped)
        if m and m.group(1) in names and m.group(1) not in docs:
            text = m.group(2) or " ".join(above)
            if text:
                docs[m.group(1)] = text
        above = []
    return docs


def _toml_value(value) -> str:
    import tomli_w

    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def _wrap(text: str, width: int = 96) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width=width) or [""]


def _emit(obj, label: str, out: list[str], *, commented: bool) -> None:
    docs = _field_docs(type(obj))
    subtables = []
    out.append(f"[{label}]")
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value) or isinstance(value, dict):
            subtables.append((f.name, value))
            continue
        if commented:
            for line in _wrap(docs.get(f.name, "")):
                if line:
                    out.append(f"# {line}")
        if value is None:
            out.append(f"# {f.name} = (not set: no TOML value; leave it out for the default)")
        else:
            out.append(f"{f.name} = {_toml_value(_jsonable_value(value))}")
    out.append("")
    for name, value in subtables:
        if commented and docs.get(name):
            out += [f"# [{label}.{name}]: {line}" for line in _wrap(docs[name], 80)]
        if isinstance(value, dict):
            out.append(f"[{label}.{name}]")
            out += [f"{k} = {_toml_value(v)}" for k, v in value.items()]
            out.append("")
        else:
            _emit(value, f"{label}.{name}", out, commented=commented)


def _jsonable_value(value):
    return list(value) if isinstance(value, tuple) else value


def config_toml(config: RunConfig | None = None, *, commented: bool = True) -> str:
    """The configuration as TOML, every key with its value (and its description)."""
    config = RunConfig() if config is None else config
    out = ["# vgrav processing configuration (vgrav run SURVEY --config FILE).",
           "# Every key is optional: delete what you do not change. Units as in the comments.",
           ""] if commented else []
    for f in dataclasses.fields(config):
        _emit(getattr(config, f.name), f.name, out, commented=commented)
    return "\n".join(out).rstrip() + "\n"


def template() -> str:
    """The commented template: every key at its default, with its description."""
    return config_toml(RunConfig(), commented=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--template", action="store_true",
                      help="every key at its default, with its description")
    what.add_argument("--from", dest="from_path", metavar="CONFIG_OR_SUMMARY", type=Path,
                      help="the settings of a run's summary.json (or any --config file) as TOML")
    parser.add_argument("--out", type=Path, default=None, metavar="PATH",
                        help="write here instead of standard output (refuses to overwrite)")


def main(args: argparse.Namespace) -> int:
    if args.template:
        text = template()
    else:
        text = config_toml(load_run_config(args.from_path), commented=True)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    if args.out.exists():
        raise InputError(f"{args.out}: exists; choose another file (nothing overwritten)")
    from vgrav.surveys.atomic import atomic_path

    with atomic_path(args.out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    print(f"configuration: {args.out}")
    return 0
