"""Compare products with a simulated survey's truth: map, track and sensor errors.

``vgrav evaluate SURVEY_OR_PRODUCTS [--truth DIR] [--json PATH]`` reads a products folder (or a
survey folder's ``products/``) and the survey's ``truth/`` folder, prints a table of errors
(product minus truth: rms, mean, max |error| and the consistency rms(error / sigma)) and writes
them to ``evaluation.json`` in the products folder (or ``--json PATH``). The keys are documented
in docs/products.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vgrav.surveys.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

    from vgrav.pipeline.products.reader import Products

__all__ = [
    "EVALUATION_JSON",
    "Truth",
    "TruthMap",
    "add_arguments",
    "error_stats",
    "evaluate",
    "cover_states",
    "main",
    "nodes_near",
    "read_truth",
    "resolve_inputs",
    "wrap_degrees",
]

EVALUATION_JSON = "evaluation.json"
#: Version of the evaluation.json layout.
EVALUATION_FORMAT_VERSION = 1

ARCSEC_PER_DEG = 3600.0
#: Default tolerance between the truth map's x/y and its lon/lat projected in the product CRS (m).
DEFAULT_CRS_TOLERANCE_M = 1.0

UNITS = {
    "map": {"dg": "mGal", "xi": "arcsec", "eta": "arcsec"},
    "position": "m", "velocity": "m/s", "attitude": "arcsec",
    "field": {"dg": "mGal", "xi": "arcsec", "eta": "arcsec"},
}


# --------------------------------------------------------------------------------------------
# Statistics


def error_stats(error, sigma=None) -> dict[str, Any]:
    """Summary statistics of an error sample.

    Parameters
    ----------
    error : array_like
        Errors (estimate minus truth); NaN entries are ignored.
    sigma : array_like, optional
        The estimate's 1-sigma uncertainty, same shape. Entries that are NaN or not positive are
        left out of the consistency figure.

    Returns
    -------
    dict
        ``n`` (finite errors), ``mean``, ``rms``, ``max_abs``, ``rms_normalized``
        (rms(error / sigma): about 1 for an honest sigma; None without sigma) and
        ``n_normalized`` (errors with a usable sigma). Statistics of an empty sample are None.
    """
    err = np.asarray(error, dtype=float).ravel()
    ok = np.isfinite(err)
    e = err[ok]
    out: dict[str, Any] = {"n": int(e.size), "mean": None, "rms": None, "max_abs": None,
                           "rms_normalized": None, "n_normalized": 0}
    if e.size:
        out["mean"] = float(np.mean(e))
        out["rms"] = float(np.sqrt(np.mean(e * e)))
        out["max_abs"] = float(np.max(np.abs(e)))
    if sigma is not None:
        sig = np.asarray(sigma, dtype=float).ravel()
        use = ok & np.isfinite(sig) & (sig > 0)
        if use.any():
            z = err[use] / sig[use]
            out["rms_normalized"] = float(np.sqrt(np.mean(z * z)))
            out["n_normalized"] = int(use.sum())
    return out


def _horizontal_stats(d_east, d_north, sigma_east, sigma_north) -> dict[str, Any]:
    """Statistics of the horizontal error vector; consistency over both components."""
    d_east = np.asarray(d_east, float)
    d_north = np.asarray(d_north, float)
    # Length of the error vector: its rms is sqrt(mean(d_east^2 + d_north^2)).
    out = error_stats(np.hypot(d_east, d_north))
    z = np.concatenate([d_east / np.asarray(sigma_east, float),
                        d_north / np.asarray(sigma_north, float)])
    sig = np.concatenate([np.asarray(sigma_east, float), np.asarray(sigma_north, float)])
    use = np.isfinite(z) & (sig > 0)
    out["rms_normalized"] = float(np.sqrt(np.mean(z[use] ** 2))) if use.any() else None
    out["n_normalized"] = int(use.sum())
    return out


def wrap_degrees(angle_deg):
    """Reduce angles (degrees) to [-180, 180): the difference of two headings across north."""
    return (np.asarray(angle_deg, dtype=float) + 180.0) % 360.0 - 180.0


# --------------------------------------------------------------------------------------------
# Truth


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


def _read_table(directory: Path, stem: str, columns: tuple[str, ...], *, required: bool = True,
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

    frame = _read_table(path_dir, "map", TRUTH_MAP, sorted_t=False)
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
    trajectory = _read_table(directory, "trajectory", TRUTH_TRAJECTORY)
    track_field = _read_table(directory, "track_field", TRUTH_TRACK_FIELD)
    truth_map = _truth_map(directory)
    sensors = _read_table(directory, "sensors", ("t",), required=False)
    return Truth(directory=directory, trajectory=trajectory, track_field=track_field,
                 map=truth_map, sensors=sensors)


def _check_truth_crs(truth_map: TruthMap, grid, tolerance_m: float, where: Path) -> float:
    """Max distance between the truth map's x/y and its lon/lat projected with the product CRS."""
    px, py = grid.to_xy(truth_map.lon.ravel(), truth_map.lat.ravel())
    xx, yy = np.meshgrid(truth_map.x, truth_map.y)
    dist = np.hypot(np.asarray(px) - xx.ravel(), np.asarray(py) - yy.ravel())
    worst = float(np.nanmax(dist))
    if not worst <= tolerance_m:
        raise InputError(
            f"{where / 'map.csv'}: x/y differ from lon/lat projected in the product CRS "
            f"({grid.crs.name}) by up to {worst:.3f} m (tolerance {tolerance_m} m); the truth map "
            "must be in the product CRS")
    return worst


# --------------------------------------------------------------------------------------------
# Evaluation


def _interp_times(t_query, t_truth, values, *, angle: bool = False, lon: bool = False):
    """Linear interpolation in time; angles (deg) are unwrapped first and wrapped back."""
    v = np.asarray(values, float)
    if angle or lon:
        v = np.unwrap(v, period=360.0)
    out = np.interp(t_query, t_truth, v)
    if angle:
        out = np.mod(out, 360.0)
    elif lon:
        out = wrap_degrees(out)
    return out


def _inside(t, t_truth) -> np.ndarray:
    return (t >= t_truth[0]) & (t <= t_truth[-1])


def nodes_near(grid, x, y, distance: float) -> np.ndarray:
    """Flat mask of the grid nodes within ``distance`` (m, inclusive) of any point (x, y).

    With the points a survey's tack states this is the area "the tacks cover" of the map
    statistics (``distance`` one grid spacing by default).
    """
    from scipy.spatial import cKDTree

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size == 0:
        return np.zeros(grid.n_nodes, bool)
    xn, yn = grid.node_xy()
    # The bound is exclusive in cKDTree: widen it by a hair so a node exactly at the distance
    # counts.
    dist, _ = cKDTree(np.column_stack([x, y])).query(
        np.column_stack([xn, yn]), distance_upper_bound=distance * (1 + 1e-12) + 1e-9)
    return np.isfinite(dist)


def _map_section(products: Products, truth: Truth, *, cover_distance_m: float,
                 cover_mask_states: np.ndarray) -> dict[str, Any]:
    mp = products.map
    grid = mp.grid
    xn, yn = grid.node_xy()
    constrained = mp.constrained.ravel()
    truth_at_nodes = truth.map.interpolate(xn, yn)
    in_truth = np.isfinite(truth_at_nodes["dg"])

    track = products.track
    states = cover_mask_states & np.isfinite(track["lat"].to_numpy(float))
    tx, ty = grid.to_xy(track["lon"].to_numpy(float)[states],
                        track["lat"].to_numpy(float)[states])
    covered = nodes_near(grid, tx, ty, cover_distance_m)

    def region(mask: np.ndarray) -> dict[str, Any]:
        use = mask & in_truth
        out: dict[str, Any] = {"n_nodes": int(mask.sum()),
                               "n_outside_truth": int((mask & ~in_truth).sum())}
        for comp in ("dg", "xi", "eta"):
            err = mp.band(comp).ravel()[use] - truth_at_nodes[comp][use]
            out[comp] = error_stats(err, mp.band(f"{comp}_sigma").ravel()[use])
        return out

    return {
        "cover_distance_m": float(cover_distance_m),
        "n_cover_states": int(states.sum()),
        "constrained": region(constrained),
        "covered": region(constrained & covered),
    }


def _track_section(products: Products, truth: Truth) -> dict[str, Any]:
    from vgrav.factors.earth.geodesy import ecef_to_enu, geodetic_to_ecef
    from vgrav.surveys.columns import TRACK

    track = products.track
    t = track["t"].to_numpy(float)
    traj = truth.trajectory
    tt = traj["t"].to_numpy(float)
    use = _inside(t, tt)
    tq = t[use]
    col = {c: track[c].to_numpy(float)[use] for c in TRACK if c != "line_id"}

    lat_t = _interp_times(tq, tt, traj["lat"])
    lon_t = _interp_times(tq, tt, traj["lon"], lon=True)
    h_t = _interp_times(tq, tt, traj["h"])
    r_p = geodetic_to_ecef(col["lat"], col["lon"], col["h"], products.ellipsoid)
    r_t = geodetic_to_ecef(lat_t, lon_t, h_t, products.ellipsoid)
    d_enu = ecef_to_enu(r_p - r_t, lat_t, lon_t)

    position = {
        "east": error_stats(d_enu[:, 0], col["sigma_east"]),
        "north": error_stats(d_enu[:, 1], col["sigma_north"]),
        "up": error_stats(d_enu[:, 2], col["sigma_up"]),
        "horizontal": _horizontal_stats(d_enu[:, 0], d_enu[:, 1], col["sigma_east"],
                                        col["sigma_north"]),
    }
    velocity = {
        axis: error_stats(col[f"v_{axis}"] - _interp_times(tq, tt, traj[f"v_{axis}"]))
        for axis in ("east", "north", "up")
    }
    attitude = {
        angle: error_stats(ARCSEC_PER_DEG * wrap_degrees(
            col[angle] - _interp_times(tq, tt, traj[angle], angle=True)))
        for angle in ("roll", "pitch", "heading")
    }

    tf = truth.track_field
    tft = tf["t"].to_numpy(float)
    use_f = _inside(t, tft)
    field = {}
    for comp in ("dg", "xi", "eta"):
        err = track[comp].to_numpy(float)[use_f] - np.interp(t[use_f], tft,
                                                               tf[comp].to_numpy(float))
        field[comp] = error_stats(err, track[f"{comp}_sigma"].to_numpy(float)[use_f])

    return {
        "n_states": int(t.size),
        "n_outside_truth": int((~use).sum()),
        "position": position,
        "velocity": velocity,
        "attitude": attitude,
        "field": field,
    }


def _sensors_section(products: Products, truth: Truth) -> dict[str, Any]:
    import pandas as pd

    if truth.sensors is None:
        return {}
    est = products.sensors
    ts = truth.sensors
    names = [c for c in est.columns if c != "t" and not c.endswith("_sigma")
             and c in ts.columns and pd.api.types.is_numeric_dtype(ts[c])]
    t = est["t"].to_numpy(float)
    tt = ts["t"].to_numpy(float)
    if tt.size == 0:
        return {}
    # one truth row: constant true values over the whole survey
    use = np.ones(t.shape, bool) if tt.size == 1 else _inside(t, tt)

    def true_at(column: str) -> np.ndarray:
        values = ts[column].to_numpy(float)
        return (np.full(int(use.sum()), values[0]) if tt.size == 1
                else np.interp(t[use], tt, values))

    out = {}
    for name in names:
        true = true_at(name)
        axis = _ACCEL_BIAS_AXES.get(name)
        scale_col = f"accel_scale_{name[-1]}"
        if axis is not None and scale_col in ts.columns:
            true = _effective_accel_bias(true, true_at(scale_col), axis, t[use], truth,
                                         products.ellipsoid)
        err = est[name].to_numpy(float)[use] - true
        sigma_col = f"{name}_sigma"
        sigma = est[sigma_col].to_numpy(float)[use] if sigma_col in est.columns else None
        out[name] = error_stats(err, sigma)
    return out


_ACCEL_BIAS_AXES = {"accel_bias_x": 0, "accel_bias_y": 1, "accel_bias_z": 2}


def _effective_accel_bias(bias, scale, axis: int, t, truth: Truth, ellipsoid) -> np.ndarray:
    """The accelerometer bias a processor without scale-factor states estimates (m/s^2).

    The simulated sensor outputs ``K (f + b)`` (docs/scenarios.md). A processor that takes
    the output at its nominal scale 1 sees ``f + K b + (K - 1) f``: the scale error times the
    specific force is a bias of its own. Along a gravimeter's vertical that is ``(K - 1) g``,
    20 ppm of g = 20 mGal, and since g hardly changes over a survey (about 90 mGal between the
    surface and 300 m) no estimator can tell the two apart. The comparison is therefore with
    ``K b + (K - 1) f_b``, ``f_b`` the specific force at rest on the true attitude, normal
    gravity at the true position (the vehicle's accelerations, well under 0.1 % of g on the
    lines, change it by far less than the bias sigmas).
    """
    from vgrav.factors.earth.normal_gravity import normal_gravity_magnitude
    from vgrav.factors.earth.rotations import rot_nb_from_euler

    traj = truth.trajectory
    tt = traj["t"].to_numpy(float)
    lat = _interp_times(t, tt, traj["lat"])
    h = _interp_times(t, tt, traj["h"])
    roll = _interp_times(t, tt, traj["roll"], angle=True)
    pitch = _interp_times(t, tt, traj["pitch"], angle=True)
    heading = _interp_times(t, tt, traj["heading"], angle=True)
    gamma = normal_gravity_magnitude(lat, h, ellipsoid)
    # at rest f = -g: in NED (0, 0, -gamma); body axes through R_nb^T
    rot_nb = rot_nb_from_euler(roll, pitch, heading)
    f_axis = -gamma * rot_nb[:, 2, axis]
    return scale * bias + (scale - 1.0) * f_axis


def cover_states(products: Products, lines: pd.DataFrame | None) -> tuple[np.ndarray, str]:
    """States whose time lies on a ``tack`` line of ``lines`` (else all states)."""
    t = products.track["t"].to_numpy(float)
    if lines is not None:
        tacks = lines[lines["kind"].astype(str) == "tack"]
        mask = np.zeros(t.shape, bool)
        for t0, t1 in zip(tacks["t_start"].to_numpy(float), tacks["t_end"].to_numpy(float),
                          strict=True):
            mask |= (t >= t0) & (t <= t1)
        if mask.any():
            return mask, "tack"
    return np.ones(t.shape, bool), "all"


def evaluate(products: Products, truth: Truth, *, cover_distance_m: float | None = None,
             lines: pd.DataFrame | None = None,
             crs_tolerance_m: float = DEFAULT_CRS_TOLERANCE_M) -> dict[str, Any]:
    """Errors of the products against the truth (product minus truth everywhere).

    Parameters
    ----------
    products : Products
        From :func:`~vgrav.pipeline.products.reader.read_products`.
    truth : Truth
        From :func:`read_truth`.
    cover_distance_m : float, optional
        A node belongs to "the area the tacks cover" when it lies within this distance (m, in
        the product grid) of a solved state on a tack line. Default: one grid spacing.
    lines : DataFrame, optional
        Line segmentation (``line_id, t_start, t_end, kind``). States inside a ``tack`` line
        define the covered area; without lines (or without any state on a tack) all states do.
    crs_tolerance_m : float
        Largest accepted difference between the truth map's x/y and its lon/lat projected in the
        product CRS (m).

    Returns
    -------
    dict
        The evaluation.json content (keys in docs/products.md).
    """
    grid = products.map.grid
    if cover_distance_m is None:
        cover_distance_m = grid.spacing
    if not (math.isfinite(cover_distance_m) and cover_distance_m >= 0):
        raise InputError(f"cover distance must be a non-negative number of metres, got "
                         f"{cover_distance_m!r}")
    crs_offset = _check_truth_crs(truth.map, grid, crs_tolerance_m, truth.directory)
    states, basis = cover_states(products, lines)
    map_section = _map_section(products, truth, cover_distance_m=cover_distance_m,
                               cover_mask_states=states)
    map_section["cover_lines"] = basis
    map_section["truth_crs_offset_m"] = crs_offset
    return {
        "format_version": EVALUATION_FORMAT_VERSION,
        "products": str(products.directory),
        "truth": str(truth.directory),
        "survey": _survey_name(products.summary),
        "units": UNITS,
        "map": map_section,
        "track": _track_section(products, truth),
        "sensors": _sensors_section(products, truth),
    }


def _survey_name(summary: Mapping[str, Any]) -> str | None:
    survey = summary.get("survey")
    if isinstance(survey, Mapping):
        survey = survey.get("name")
    if survey is None:
        survey = summary.get("name")
    return None if survey is None else str(survey)


# --------------------------------------------------------------------------------------------
# Command line


def resolve_inputs(target: str | os.PathLike, truth: str | os.PathLike | None = None,
                   json_path: str | os.PathLike | None = None
                   ) -> tuple[Path, Path, Path, Path | None]:
    """Find (products folder, truth folder, evaluation.json path, survey folder or None).

    ``target`` is a products folder (it holds summary.json or map.tif) or a survey folder (it
    holds survey.toml; its products are in ``products/``). Without ``truth``, the survey's
    ``truth/`` is used (for a products folder: the truth/ of the survey folder around it).
    """
    target = Path(target)
    if not target.exists():
        raise InputError(f"{target}: no such folder")
    if not target.is_dir():
        raise InputError(f"{target}: not a folder (give a survey or products folder)")
    survey: Path | None = None
    if (target / "summary.json").exists() or (target / "map.tif").exists():
        products = target
        if (target.parent / "survey.toml").is_file():
            survey = target.parent
    elif (target / "survey.toml").is_file():
        survey = target
        products = target / "products"
        if not products.is_dir():
            raise InputError(f"{target}: survey folder has no products/ folder "
                             f"(run `vgrav run {target}` first)")
    else:
        raise InputError(f"{target}: neither a products folder (no summary.json or map.tif) "
                         "nor a survey folder (no survey.toml)")
    if truth is None:
        if survey is None or not (survey / "truth").is_dir():
            raise InputError(f"{target}: no --truth given and no truth/ folder in the survey "
                             "folder (only simulated surveys have one)")
        truth_dir = survey / "truth"
    else:
        truth_dir = Path(truth)
        if not truth_dir.is_dir():
            raise InputError(f"--truth {truth_dir}: no such folder")
    out = Path(json_path) if json_path is not None else products / EVALUATION_JSON
    return products, truth_dir, out, survey


def _read_lines(products: Path, survey: Path | None) -> pd.DataFrame | None:
    from vgrav.surveys.columns import LINES

    for folder in (products, survey):
        if folder is None:
            continue
        frame = _read_table(folder, "lines", LINES, required=False, sorted_t=False,
                            text_columns=("line_id", "kind"))
        if frame is not None:
            return frame
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="SURVEY_OR_PRODUCTS",
                        help="a products folder, or a survey folder (its products/ is used)")
    parser.add_argument("--truth", metavar="DIR", default=None,
                        help="truth folder (default: SURVEY/truth)")
    parser.add_argument("--json", metavar="PATH", default=None, dest="json_path",
                        help="where to write the evaluation (default: PRODUCTS/evaluation.json)")
    parser.add_argument("--cover-distance", metavar="M", type=float, default=None,
                        help="nodes within this distance (m) of a tack state form the covered "
                             "area (default: one grid spacing)")


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def _print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"vgrav evaluate: {result.get('survey') or result['products']}",
                  caption="error = product - truth; z = error / sigma")
    for name, justify in (("quantity", "left"), ("unit", "left"), ("n", "right"),
                          ("mean", "right"), ("rms", "right"), ("max |err|", "right"),
                          ("rms(z)", "right")):
        table.add_column(name, justify=justify, no_wrap=True)

    def row(label: str, unit: str, s: dict[str, Any], *, end: bool = False) -> None:
        table.add_row(label, unit, _fmt(s["n"]), _fmt(s["mean"]), _fmt(s["rms"]),
                      _fmt(s["max_abs"]), _fmt(s["rms_normalized"]), end_section=end)

    m = result["map"]
    for region in ("constrained", "covered"):
        comps = ("dg", "xi", "eta")
        for i, comp in enumerate(comps):
            row(f"map {region} {comp}", UNITS["map"][comp], m[region][comp],
                end=i == len(comps) - 1)
    tr = result["track"]
    for key in ("east", "north", "up", "horizontal"):
        row(f"position {key}", "m", tr["position"][key], end=key == "horizontal")
    for key in ("east", "north", "up"):
        row(f"velocity {key}", "m/s", tr["velocity"][key], end=key == "up")
    for key in ("roll", "pitch", "heading"):
        row(f"attitude {key}", "arcsec", tr["attitude"][key], end=key == "heading")
    for key in ("dg", "xi", "eta"):
        row(f"track {key}", UNITS["field"][key], tr["field"][key], end=key == "eta")
    for name, s in result["sensors"].items():
        unit, factor = _sensor_display_unit(name)
        shown = {**s, **{k: None if s[k] is None else s[k] * factor
                         for k in ("mean", "rms", "max_abs")}}
        row(name, unit, shown)
    # a pipe or a narrow terminal would otherwise fold the quantity names away
    console = Console()
    Console(width=max(console.width, 110)).print(table)


def _sensor_display_unit(name: str) -> tuple[str, float]:
    """Unit and factor from SI (evaluation.json keeps SI) for the on-screen table."""
    if name.startswith("accel_bias"):
        return "mGal", 1e5
    if name.startswith("gyro_bias"):
        return "deg/h", math.degrees(1.0) * 3600.0
    if "scale" in name:
        return "ppm", 1e6
    return "", 1.0


def main(args: argparse.Namespace) -> int:
    from vgrav.pipeline.products.reader import read_products
    from vgrav.surveys.atomic import atomic_path

    products_dir, truth_dir, json_out, survey = resolve_inputs(args.target, args.truth,
                                                               args.json_path)
    products = read_products(products_dir)
    truth = read_truth(truth_dir)
    lines = _read_lines(products_dir, survey)
    result = evaluate(products, truth, cover_distance_m=args.cover_distance, lines=lines)
    with atomic_path(json_out) as tmp:
        tmp.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    _print_table(result)
    print(f"evaluation written to {json_out}")
    return 0
