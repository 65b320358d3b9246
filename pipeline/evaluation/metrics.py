"""Errors of a products folder against a simulation's truth: map, track and sensor errors, with
the consistency rms(error / sigma) of each (:func:`evaluate`; the evaluation.json keys are
documented in docs/products.md)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from vgrav.pipeline.evaluation.truth import Truth, TruthMap
from vgrav.surveys.errors import InputError

if TYPE_CHECKING:
    from pathlib import Path

    import pandas as pd

    from vgrav.pipeline.products.reader import Products

__all__ = [
    "UNITS",
    "cover_states",
    "error_stats",
    "evaluate",
    "nodes_near",
    "wrap_degrees",
]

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
# Evaluation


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

    level_info = (products.summary or {}).get("field_model", {}).get("level", {})

    def region(mask: np.ndarray, *, split: bool = False) -> dict[str, Any]:
        use = mask & in_truth
        out: dict[str, Any] = {"n_nodes": int(mask.sum()),
                               "n_outside_truth": int((mask & ~in_truth).sum())}
        for comp in ("dg", "xi", "eta"):
            err = mp.band(comp).ravel()[use] - truth_at_nodes[comp][use]
            out[comp] = error_stats(err, mp.band(f"{comp}_sigma").ravel()[use])
            if split:
                out[comp].update(_level_and_relative(err, mp, comp, use, level_info.get(comp)))
        return out

    return {
        "cover_distance_m": float(cover_distance_m),
        "n_cover_states": int(states.sum()),
        "constrained": region(constrained),
        "covered": region(constrained & covered, split=True),
    }


def _level_and_relative(err: np.ndarray, mp, comp: str, use: np.ndarray,
                        level: Mapping | None) -> dict[str, Any]:
    """The error's mean (the level) against the products' level sigma, and the demeaned
    errors against the relative sigmas (map.csv), where the products state them."""
    finite = np.isfinite(err)
    out: dict[str, Any] = {"level_error": None, "level_sigma": None, "level_z": None,
                           "relative": None}
    if not finite.any():
        return out
    mean = float(np.mean(err[finite]))
    out["level_error"] = mean
    if level and level.get("sigma"):
        out["level_sigma"] = float(level["sigma"])
        out["level_z"] = mean / float(level["sigma"])
    rel_sigma = None
    bands = getattr(mp, "extra_bands", None) or {}
    if f"{comp}_rel_sigma" in bands:
        rel_sigma = np.asarray(bands[f"{comp}_rel_sigma"], float).ravel()[use]
    out["relative"] = error_stats(err - mean, rel_sigma)
    return out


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
            if scale_col in est.columns:
                # the products estimate the scale as a state: their bias is the output's
                # offset K b (the simulated output is K (f + b))
                true = true_at(scale_col) * true
            else:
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
