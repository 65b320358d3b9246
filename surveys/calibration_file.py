"""calibration.toml: the IMU calibration (SURVEY_FORMAT.md, version 1).

One table per sensor block, ``[accel]`` and ``[gyro]``, each with N entries per array:

``axes``
    (N, 3) unit vectors in the body frame (FRD), the sensitive axis of each sensor.
``scale``
    (N,) output per input unit (positive).
``bias``
    (N,) in input units: m/s^2 (accelerometers) or rad/s (gyros).
``nonlinearity``
    (N,) per input unit: the coefficient a3 of the calibration model (source eq. 13).

``scale``, ``bias`` and ``nonlinearity`` may be omitted (1, 0, 0). Axes within
``axis_tolerance`` of unit length are normalised; others are an error.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vgrav.surveys.atomic import atomic_path
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.toml_file import MAX_TOML_BYTES, load_toml

__all__ = ["SensorBlockCalibration", "Calibration", "read_calibration", "write_calibration"]

BLOCKS = ("accel", "gyro")
_KEYS = ("axes", "scale", "bias", "nonlinearity")
_DEFAULTS = {"scale": 1.0, "bias": 0.0, "nonlinearity": 0.0}


def _readonly(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)  # always a copy: the caller keeps its own array
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class SensorBlockCalibration:
    """Calibration of one block of N single-axis sensors.

    Attributes
    ----------
    axes : (N, 3) unit vectors, body frame FRD.
    scale : (N,) output per input unit.
    bias : (N,) input units (m/s^2 or rad/s).
    nonlinearity : (N,) per input unit (a3).
    """

    axes: np.ndarray
    scale: np.ndarray
    bias: np.ndarray
    nonlinearity: np.ndarray

    def __post_init__(self) -> None:
        axes = _readonly(self.axes)
        if axes.ndim != 2 or axes.shape[1] != 3 or axes.shape[0] < 1:
            raise ValueError(f"axes must have shape (N, 3), got {axes.shape}")
        object.__setattr__(self, "axes", axes)
        for name in ("scale", "bias", "nonlinearity"):
            a = _readonly(getattr(self, name))
            if a.shape != (axes.shape[0],):
                raise ValueError(f"{name} must have shape ({axes.shape[0]},), got {a.shape}")
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return len(self.scale)


@dataclass(frozen=True, eq=False)
class Calibration:
    """The accelerometer and gyro blocks of calibration.toml."""

    accel: SensorBlockCalibration
    gyro: SensorBlockCalibration


def _numbers(value: Any) -> list[float] | None:
    if not isinstance(value, list):
        return None
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            return None
        out.append(float(v))
    return out


def _block(name: str, body: Any, display: str, errors: ErrorCollector,
           tol: float) -> SensorBlockCalibration | None:
    if not isinstance(body, dict):
        errors.add(f"{display}: {name} = ...: expected a table [{name}]")
        return None
    n_before = len(errors.messages)
    for key in body:
        if key not in _KEYS:
            errors.add(f"{display}: unknown key [{name}].{key} (allowed: {', '.join(_KEYS)})")
    axes = None
    if "axes" not in body:
        errors.add(f"{display}: missing required key [{name}].axes")
    else:
        raw = body["axes"]
        rows = [_numbers(r) for r in raw] if isinstance(raw, list) and raw else None
        if rows is None or any(r is None or len(r) != 3 for r in rows):
            errors.add(f"{display}: [{name}].axes: expected a non-empty list of [ex, ey, ez] "
                       "unit vectors (finite numbers)")
        else:
            axes = np.array(rows)
            norms = np.linalg.norm(axes, axis=1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > tol)
            for i in bad:
                errors.add(f"{display}: [{name}].axes[{i + 1}] = {rows[i]}: not a unit vector "
                           f"(norm {norms[i]:.6g})")
            axes = None if len(bad) else axes / norms[:, None]
    arrays = {}
    for key in ("scale", "bias", "nonlinearity"):
        if key not in body:
            arrays[key] = None
            continue
        vals = _numbers(body[key])
        if vals is None:
            errors.add(f"{display}: [{name}].{key}: expected a list of finite numbers")
        elif axes is not None and len(vals) != len(axes):
            errors.add(f"{display}: [{name}].{key} has {len(vals)} entries, [{name}].axes "
                       f"has {len(axes)}")
        else:
            arrays[key] = np.array(vals)
    scale = arrays.get("scale")
    if scale is not None:
        for i in np.flatnonzero(scale <= 0):
            errors.add(f"{display}: [{name}].scale[{i + 1}] = {float(scale[i])!r}: must be "
                       "positive (output per input unit)")
    if len(errors.messages) > n_before or axes is None:
        return None
    n = len(axes)
    return SensorBlockCalibration(
        axes, *(arrays[k] if arrays.get(k) is not None else np.full(n, _DEFAULTS[k])
                for k in ("scale", "bias", "nonlinearity")))


def load_calibration(path: Path, errors: ErrorCollector, *, display: str | None = None,
                     axis_tolerance: float = 1e-3,
                     max_bytes: int = MAX_TOML_BYTES) -> Calibration | None:
    """Like :func:`read_calibration`, adding problems to ``errors`` instead of raising.

    Only a regular file of at most ``max_bytes`` bytes is read (:func:`load_toml`)."""
    display = display or Path(path).name
    doc = load_toml(Path(path), display, errors, max_bytes=max_bytes)
    if doc is None:
        return None
    n_before = len(errors.messages)
    for key in doc:
        if key not in BLOCKS:
            errors.add(f"{display}: unknown section [{key}] (allowed: [accel], [gyro])")
    blocks = {}
    for name in BLOCKS:
        if name not in doc:
            errors.add(f"{display}: missing section [{name}]")
        else:
            blocks[name] = _block(name, doc[name], display, errors, axis_tolerance)
    if len(errors.messages) > n_before:
        return None
    return Calibration(blocks["accel"], blocks["gyro"])


def read_calibration(path: str | os.PathLike, *, axis_tolerance: float = 1e-3) -> Calibration:
    """Read calibration.toml.

    Parameters
    ----------
    path : path-like
    axis_tolerance : float
        Largest accepted | |axis| - 1 |; accepted axes are normalised.

    Raises
    ------
    InputError
        One line per problem, naming the file and the key.
    """
    errors = ErrorCollector()
    try:
        cal = load_calibration(Path(path), errors, axis_tolerance=axis_tolerance)
    except OSError as exc:
        errors.add(f"{path}: cannot read ({exc.strerror or exc})")
        cal = None
    errors.raise_if_any()
    assert cal is not None
    return cal


def write_calibration(path: str | os.PathLike, cal: Calibration) -> None:
    """Write ``cal`` as calibration.toml, atomically; floats round-trip exactly."""
    import tomli_w

    doc = {name: {"axes": getattr(cal, name).axes.tolist(),
                  "scale": getattr(cal, name).scale.tolist(),
                  "bias": getattr(cal, name).bias.tolist(),
                  "nonlinearity": getattr(cal, name).nonlinearity.tolist()}
           for name in BLOCKS}
    text = ("# IMU calibration (SURVEY_FORMAT.md version 1): axes are unit vectors in the body\n"
            "# frame (FRD); scale output per input unit; bias in m/s^2 (accel) or rad/s (gyro);\n"
            "# nonlinearity per input unit (a3).\n" + tomli_w.dumps(doc))
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
