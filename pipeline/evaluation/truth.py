"""A simulated survey's truth folder (``truth/``, docs/scenarios.md): the true trajectory, the
field along it, the true map and the true sensor errors, read and checked (:func:`read_truth`)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vgrav.surveys.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Truth", "TruthMap", "read_lines", "read_table", "read_truth"]


@dataclass(frozen=True, eq=False)
class TruthMap:
    """truth/map.csv as a regular grid: ``values[name][iy, ix]`` at ``(x[ix], y[iy])``."""

    x: np.ndarray
    y: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    values: Mapping[str, np.ndarray]

    def interpolate(self, x, y) -> dict[str, np.ndarray]:
        """Bilinear interpolation at points (x, y) in the map's CRS; NaN outside the grid."""
        from scipy.interpolate import RegularGridInterpolator

        pts = np.column_stack([np.asarray(y, float).ravel(), np.asarray(x, float).ravel()])
        out = {}
        for name, grid_values in self.values.items():
            f = RegularGridInterpolator((self.y, self.x), grid_values, method="linear",
                                        bounds_error=False, fill_value=np.nan)
            out[name] = f(pts)
        return out


@dataclass(frozen=True, eq=False)
class Truth:
    """The truth/ folder of a simulated survey (SURVEY_FORMAT.md)."""

    directory: Path
    trajectory: pd.DataFrame
    track_field: pd.DataFrame
    map: TruthMap
    sensors: pd.DataFrame | None = None


def read_table(directory: Path, stem: str, columns: tuple[str, ...], *, required: bool = True,
               sorted_t: bool = True, text_columns: tuple[str, ...] = ()
               ) -> pd.DataFrame | None:
    """Read ``stem``.csv or ``stem``.parquet with the given columns, numeric unless text."""
    import pandas as pd

    csv, parquet = directory / f"{stem}.csv", directory / f"{stem}.parquet"
    if csv.is_file() and parquet.is_file():
        raise InputError(f"{directory}: both {csv.name} and {parquet.name} exist; keep one")
    path = csv if csv.is_file() else parquet if parquet.is_file() else None
    if path is None:
        if required:
            raise InputError(f"{csv}: missing")
        return None
    try:
        frame = (pd.read_csv(path, dtype={c: str for c in text_columns}) if path is csv
                 else pd.read_parquet(path))
    except Exception as exc:  # any reader failure is bad input, reported with its file
        raise InputError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    if required and frame.empty:
        raise InputError(f"{path}: no rows")
    problems = []
    for name in frame.columns:
        col = frame[name]
        if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
            continue
        if name not in columns or name in text_columns:
            continue
        as_num = pd.to_numeric(col, errors="coerce")
        bad = as_num.isna() & col.notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            problems.append(f"{path} row {i + 1}, column {name}: {col.iloc[i]!r} is not a number")
        else:
            frame[name] = as_num.astype(float)
    if problems:
        raise InputError(problems)
    if sorted_t and "t" in frame.columns and len(frame) > 1:
        dt = np.diff(frame["t"].to_numpy(float))
        if not np.all(dt > 0):
            i = int(np.flatnonzero(~(dt > 0))[0]) + 1
            raise InputError(f"{path} row {i + 1}: t={frame['t'].iloc[i]!r} is not after "
                             f"t={frame['t'].iloc[i - 1]!r} (t must be strictly increasing)")
    return frame


def _truth_map(path_dir: Path) -> TruthMap:
    from vgrav.surveys.columns import TRUTH_MAP

    frame = read_table(path_dir, "map", TRUTH_MAP, sorted_t=False)
    name = f"{path_dir / 'map.csv'}"
    x = frame["x"].to_numpy(float)
    y = frame["y"].to_numpy(float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError(f"{name}: x and y must be finite on every row")
    xs, ix = np.unique(x, return_inverse=True)
    ys, iy = np.unique(y, return_inverse=True)
    if xs.size < 2 or ys.size < 2:
        raise InputError(f"{name}: a regular grid needs at least 2 distinct x and 2 distinct y, "
                         f"found {xs.size} and {ys.size}")
    count = np.zeros((ys.size, xs.size), dtype=int)
    np.add.at(count, (iy, ix), 1)
    if np.any(count != 1):
        dup = np.argwhere(count > 1)
        hole = np.argwhere(count == 0)
        detail = (f"node x={xs[dup[0][1]]!r}, y={ys[dup[0][0]]!r} appears "
                  f"{count[tuple(dup[0])]} times" if dup.size else
                  f"node x={xs[hole[0][1]]!r}, y={ys[hole[0][0]]!r} is missing")
        raise InputError(f"{name}: not a complete regular grid of {xs.size} x {ys.size} nodes "
                         f"({detail})")

    def grid_of(col: str) -> np.ndarray:
        out = np.empty((ys.size, xs.size))
        out[iy, ix] = frame[col].to_numpy(float)
        return out

    return TruthMap(x=xs, y=ys, lon=grid_of("lon"), lat=grid_of("lat"),
                    values={c: grid_of(c) for c in ("dg", "xi", "eta")})


def read_truth(truth_dir: str | os.PathLike) -> Truth:
    """Read truth/trajectory, truth/track_field, truth/map (required) and truth/sensors.

    Each table may be CSV or Parquet. Raises :class:`InputError` naming the file for a missing
    file or column, a non-numeric cell, unsorted times or a map that is not a complete grid.
    """
    from vgrav.surveys.columns import TRUTH_TRACK_FIELD, TRUTH_TRAJECTORY

    directory = Path(truth_dir)
    if not directory.is_dir():
        raise InputError(f"{directory}: truth folder not found")
    trajectory = read_table(directory, "trajectory", TRUTH_TRAJECTORY)
    track_field = read_table(directory, "track_field", TRUTH_TRACK_FIELD)
    truth_map = _truth_map(directory)
    sensors = read_table(directory, "sensors", ("t",), required=False)
    return Truth(directory=directory, trajectory=trajectory, track_field=track_field,
                 map=truth_map, sensors=sensors)


def read_lines(*folders: Path | None) -> pd.DataFrame | None:
    """lines.csv (or .parquet) of the first of ``folders`` that has one (a products folder,
    then its survey folder); None if none has."""
    from vgrav.surveys.columns import LINES

    for folder in folders:
        if folder is None:
            continue
        frame = read_table(folder, "lines", LINES, required=False, sorted_t=False,
                           text_columns=("line_id", "kind"))
        if frame is not None:
            return frame
    return None
