"""Processing configuration: defaults in code, overrides from a TOML file (``--config``).

Sections map one to one to the stage option dataclasses: ``[preprocess]`` ->
:class:`~vgrav.pipeline.preprocess.prepared.PreprocessConfig`, ``[graph]`` ->
:class:`~vgrav.pipeline.joint.graph.GraphConfig`, ``[field]`` ->
:class:`~vgrav.pipeline.joint.field_setup.FieldConfig`, ``[solver]`` ->
:class:`~vgrav.pipeline.joint.solver.SolverConfig`, ``[map]`` -> :class:`MapConfig`, ``[staged]`` ->
:class:`~vgrav.pipeline.staged.config.StagedConfig` (the staged method, ``vgrav run --method
staged``). Unknown keys and values of the wrong type are errors naming the key (a typo must not be
silently ignored).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from vgrav.pipeline.joint.field_setup import FieldConfig
from vgrav.pipeline.joint.graph import GraphConfig
from vgrav.pipeline.joint.solver import SolverConfig
from vgrav.pipeline.preprocess.prepared import PreprocessConfig
from vgrav.pipeline.staged.config import StagedConfig
from vgrav.surveys.errors import ErrorCollector, InputError

__all__ = ["MapConfig", "RunConfig", "load_run_config"]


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
    """

    margin: float = 250.0
    constrained_fraction: float = 0.5
    accel_drift_sigma: float = 1e-4
    gyro_drift_sigma: float = 1e-3
    line_values: bool = True


@dataclass(frozen=True)
class RunConfig:
    # dataclasses.field spelled out: the section named "field" shadows it in the class body
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)
    graph: GraphConfig = dataclasses.field(default_factory=GraphConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    map: MapConfig = dataclasses.field(default_factory=MapConfig)
    staged: StagedConfig = dataclasses.field(default_factory=StagedConfig)


def _override(obj, table: dict, label: str, errors: ErrorCollector):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in table.items():
        if key not in fields:
            errors.add(f"{label}: unknown key {key!r} (known: {', '.join(sorted(fields))})")
            continue
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                errors.add(f"{label}.{key}: expected a table, got {value!r}")
                continue
            changes[key] = _override(current, value, f"{label}.{key}", errors)
        elif isinstance(current, tuple):
            if not isinstance(value, list) or len(value) != len(current):
                errors.add(f"{label}.{key}: expected a list of {len(current)} numbers, got "
                           f"{value!r}")
                continue
            changes[key] = tuple(float(v) for v in value)
        elif isinstance(current, bool):
            if not isinstance(value, bool):
                errors.add(f"{label}.{key}: expected true or false, got {value!r}")
                continue
            changes[key] = value
        elif isinstance(current, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                errors.add(f"{label}.{key}: expected a number, got {value!r}")
                continue
            changes[key] = type(current)(value)
        elif isinstance(current, str):
            if not isinstance(value, str):
                errors.add(f"{label}.{key}: expected a string, got {value!r}")
                continue
            changes[key] = value
        else:
            errors.add(f"{label}.{key}: cannot be set from a configuration file")
    return dataclasses.replace(obj, **changes) if changes else obj


def load_run_config(path: str | Path | None) -> RunConfig:
    """Defaults, overridden by the TOML file at ``path`` (if given)."""
    config = RunConfig()
    if path is None:
        return config
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: configuration file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    errors = ErrorCollector()
    config = _override(config, doc, str(path), errors)
    errors.raise_if_any()
    return config
