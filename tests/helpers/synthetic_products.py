"""A synthetic products folder with known answers, for the report tests and benchmark.

The survey: ``n_tacks`` east-west tacks joined by semicircular turns (kind ``turn``), then
``n_ties`` north-south tie lines across all tacks (with a transit between), optionally a repeat of
the first tack and a surfacing period (kind ``surface``). States every ``dt`` seconds at ``speed``
m/s and 300 m depth, positions given in UTM and converted to lat/lon with pyproj.

The field: two buried point masses (dg, xi, eta consistent with the contract's sign conventions)
plus, when ``linear_field=True``, a field linear in x and y only (then linear interpolation along
the track is exact and crossover errors are exactly the line errors).

* adjusted along-track values = truth + white noise (``noise_adjusted``);
* raw values (columns ``dg_raw, xi_raw, eta_raw``) = truth + offset_L + drift_L * (t - t_mid_L)
  + white noise (``noise_raw``), offsets and drifts from ``line_errors`` (returned).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

G = 6.674e-11
GAMMA = 9.81
ARCSEC = np.pi / 180.0 / 3600.0


@dataclass
class SyntheticSurvey:
    directory: Path
    crs: str
    track: pd.DataFrame
    lines: pd.DataFrame
    line_errors: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)


def truth_field(x, y, *, linear: bool = False, x0: float = 500_000.0, y0: float = 4_800_000.0):
    """dg (mGal), xi, eta (arcsec) at projected x, y (m), 300 m above the sources' reference."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if linear:
        dg = 5.0 + 2e-3 * (x - x0) - 1e-3 * (y - y0)
        xi = 1.0 + 4e-4 * (y - y0)
        eta = -2.0 + 3e-4 * (x - x0)
        return dg, xi, eta
    dg = np.zeros_like(x)
    gn = np.zeros_like(x)
    ge = np.zeros_like(x)
    for mx, my, depth, mass in ((x0 + 1200, y0 + 900, 900.0, 4e11), (x0 + 3000, y0 + 300, 1400.0,
                                                                  -6e11)):
        dx, dy = x - mx, y - my
        r3 = (dx * dx + dy * dy + depth * depth) ** 1.5
        dg += G * mass * depth / r3
        ge += -G * mass * dx / r3
        gn += -G * mass * dy / r3
    # contract: delta_g_north = -|gamma| xi, delta_g_east = -|gamma| eta
    return dg * 1e5, -gn / GAMMA / ARCSEC, -ge / GAMMA / ARCSEC


def _segment_line(x0, y0, x1, y1, speed, dt):
    length = np.hypot(x1 - x0, y1 - y0)
    n = max(int(np.floor(length / (speed * dt))), 1)
    s = np.arange(n) / n
    return x0 + s * (x1 - x0), y0 + s * (y1 - y0)


def _arc(cx, cy, r, a0, a1, speed, dt):
    n = max(int(np.floor(abs(a1 - a0) * r / (speed * dt))), 2)
    a = a0 + (a1 - a0) * np.arange(n) / n
    return cx + r * np.cos(a), cy + r * np.sin(a)


def make_products(directory, *, n_tacks: int = 3, n_ties: int = 1, tack_length: float = 3000.0,
                  spacing: float = 500.0, speed: float = 1.3, dt: float = 1.0,
                  repeat_first: bool = True, surface: bool = True, linear_field: bool = False,
                  noise_adjusted: float = 0.05, noise_raw: float = 0.05,
                  line_errors: dict | None = None, seed: int = 7, write_map: bool = True,
                  write_tif: bool = True, write_sensors: bool = True,
                  write_residuals: bool = True, write_summary: bool = True,
                  write_lines: bool = True, grid_spacing: float = 100.0,
                  epsg: int = 32636) -> SyntheticSurvey:
    """Write a synthetic products folder into ``directory`` and return what was put in it."""
    from pyproj import Transformer

    rng = np.random.default_rng(seed)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    x0, y0 = 500_000.0, 4_800_000.0
    pieces: list[tuple[str, str, np.ndarray, np.ndarray]] = []
    for k in range(n_tacks):
        yk = y0 + k * spacing
        if k % 2 == 0:
            px, py = _segment_line(x0, yk, x0 + tack_length, yk, speed, dt)
        else:
            px, py = _segment_line(x0 + tack_length, yk, x0, yk, speed, dt)
        pieces.append((f"T{k + 1:02d}", "tack", px, py))
        if k < n_tacks - 1:
            r = spacing / 2
            if k % 2 == 0:
                ax, ay = _arc(x0 + tack_length, yk + r, r, -np.pi / 2, np.pi / 2, speed, dt)
            else:
                ax, ay = _arc(x0, yk + r, r, -np.pi / 2, -3 * np.pi / 2, speed, dt)
            pieces.append((f"U{k + 1:02d}", "turn", ax, ay))
    y_top = y0 + (n_tacks - 1) * spacing
    margin = 200.0
    for k in range(n_ties):
        xk = x0 + tack_length * (k + 1) / (n_ties + 1)
        north = k % 2 == 1
        ya, yb = (y0 - margin, y_top + margin) if north else (y_top + margin, y0 - margin)
        px, py = _segment_line(pieces[-1][2][-1], pieces[-1][3][-1], xk, ya, speed, dt)
        pieces.append((f"X{k + 1:02d}", "transit", px, py))
        tx, ty = _segment_line(xk, ya, xk, yb, speed, dt)
        pieces.append((f"L{k + 1:02d}", "tie", tx, ty))
    if surface:
        last_x, last_y = pieces[-1][2][-1], pieces[-1][3][-1]
        n_s = int(300 / dt)
        sx = last_x + rng.normal(0, 0.3, n_s)
        sy = last_y + rng.normal(0, 0.3, n_s)
        pieces.append(("S01", "surface", sx, sy))
    if repeat_first:
        last_x, last_y = pieces[-1][2][-1], pieces[-1][3][-1]
        px, py = _segment_line(last_x, last_y, x0, y0 + 3.0, speed, dt)
        pieces.append(("X99", "transit", px, py))
        # the repeat follows tack 1 three metres to the north, in the same direction
        px, py = _segment_line(x0, y0 + 3.0, x0 + tack_length, y0 + 3.0, speed, dt)
        pieces.append(("T01R", "tack", px, py))

    ids, kinds, xs, ys = [], [], [], []
    for name, kind, px, py in pieces:
        ids += [name] * px.size
        kinds += [kind] * px.size
        xs.append(px)
        ys.append(py)
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    n = x.size
    t = 600.0 + dt * np.arange(n)
    ids = np.array(ids, dtype=object)
    kinds_arr = np.array(kinds, dtype=object)
    tr = Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    lon, lat = tr.transform(x, y)
    lines_rows = []
    for name in pd.unique(ids):
        m = ids == name
        lines_rows.append((name, float(t[m][0]), float(t[m][-1]),
                           str(kinds_arr[np.flatnonzero(m)[0]])))
    lines = pd.DataFrame(lines_rows, columns=["line_id", "t_start", "t_end", "kind"])

    dg, xi, eta = truth_field(x, y, linear=linear_field)
    if line_errors is None:
        line_errors = {}
        for row in lines.itertuples():
            line_errors[row.line_id] = {
                "dg": (float(rng.normal(0, 1.5)), float(rng.normal(0, 2.0))),     # mGal, mGal/h
                "xi": (float(rng.normal(0, 1.0)), float(rng.normal(0, 1.0))),     # arcsec, /h
                "eta": (float(rng.normal(0, 1.0)), float(rng.normal(0, 1.0))),
            }
    mid = dict(zip(lines.line_id, 0.5 * (lines.t_start + lines.t_end), strict=True))
    tmid = np.array([mid[i] for i in ids])
    raw = {}
    truth = {"dg": dg, "xi": xi, "eta": eta}
    for c in ("dg", "xi", "eta"):
        off = np.array([line_errors.get(i, {}).get(c, (0.0, 0.0))[0] for i in ids])
        drift = np.array([line_errors.get(i, {}).get(c, (0.0, 0.0))[1] for i in ids])
        raw[c] = truth[c] + off + drift * (t - tmid) / 3600.0 + rng.normal(0, noise_raw, n)
    heading = np.degrees(np.arctan2(np.gradient(x), np.gradient(y))) % 360.0
    track = pd.DataFrame({
        "t": t, "line_id": ids, "lat": lat, "lon": lon,
        "h": -300.0 + rng.normal(0, 0.05, n), "depth": 300.0 + rng.normal(0, 0.05, n),
        "v_east": np.gradient(x, t), "v_north": np.gradient(y, t), "v_up": np.zeros(n),
        "roll": rng.normal(0, 0.2, n), "pitch": rng.normal(0, 0.2, n), "heading": heading,
        "dg": dg + rng.normal(0, noise_adjusted, n),
        "xi": xi + rng.normal(0, noise_adjusted, n),
        "eta": eta + rng.normal(0, noise_adjusted, n),
        "sigma_east": np.full(n, 1.5), "sigma_north": np.full(n, 1.5), "sigma_up": np.full(n, 0.02),
        "dg_sigma": np.full(n, 0.12), "xi_sigma": np.full(n, 0.4), "eta_sigma": np.full(n, 0.4),
        "dg_raw": raw["dg"], "xi_raw": raw["xi"], "eta_raw": raw["eta"],
    })
    if surface:
        s = ids == "S01"
        track.loc[s, ["depth", "h"]] = [0.2, 0.0]
    track.to_csv(directory / "track.csv", index=False, float_format="%.12g")
    if write_lines:
        lines.to_csv(directory / "lines.csv", index=False)

    if write_map:
        _write_map(directory, x, y, grid_spacing, epsg, linear_field, rng, write_tif)
    if write_sensors:
        ts = np.arange(t[0], t[-1], 10.0)
        hours = (ts - ts[0]) / 3600.0
        sensors = pd.DataFrame({"t": ts})
        # SI units, as the products contract says (m/s^2, rad/s, dimensionless)
        for ax, b0 in zip("xyz", (8.0, -5.0, 12.0), strict=True):
            sensors[f"accel_bias_{ax}"] = (b0 + 3.0 * hours) * 1e-5
            sensors[f"accel_bias_{ax}_sigma"] = (10.0 / np.sqrt(1.0 + 20.0 * hours) + 0.5) * 1e-5
        deg_h = np.pi / 180.0 / 3600.0
        for ax, b0 in zip("xyz", (0.004, -0.002, 0.006), strict=True):
            sensors[f"gyro_bias_{ax}"] = (b0 + 0.0005 * np.sin(hours)) * deg_h
            sensors[f"gyro_bias_{ax}_sigma"] = np.full(ts.size, 0.001 * deg_h)
        sensors["dvl_scale"] = 1e-3 + 0.0 * hours
        sensors["dvl_scale_sigma"] = np.full(ts.size, 1e-4)
        sensors.to_csv(directory / "sensors.csv", index=False, float_format="%.12g")
    if write_residuals:
        rows = []
        for sensor, rate, scale in (("dvl", 1.0, 0.003), ("depth", 1.0, 0.01), ("gnss", 0.1, 3.0)):
            tr_s = t[:: max(int(1 / (rate * dt)), 1)]
            if sensor == "gnss":
                tr_s = t[ids == "S01"] if surface else tr_s[:10]
            z = rng.normal(0, 1, tr_s.size)
            rej = np.zeros(tr_s.size, dtype=int)
            if tr_s.size > 10:
                out = rng.choice(tr_s.size, size=max(tr_s.size // 200, 2), replace=False)
                z[out] = rng.choice([-1, 1], out.size) * rng.uniform(6, 12, out.size)
                rej[out] = 1
            line = pd.Series(ids).reindex(np.searchsorted(t, tr_s)).to_numpy()
            rows.append(pd.DataFrame({"t": tr_s, "sensor": sensor, "line_id": line,
                                      "residual": z * scale, "normalized": z, "rejected": rej}))
        pd.concat(rows).sort_values("t").to_csv(directory / "residuals.csv", index=False,
                                                 float_format="%.8g")
    if write_summary:
        summary = {
            "survey": {"name": "synthetic-test", "time_origin": "2026-06-01T00:00:00Z",
                       "ellipsoid": "PZ-90.11"},
            "software": {"vgrav": "0.1.0", "numpy": np.__version__, "pandas": pd.__version__},
            "settings": {"keyframe_interval_s": dt, "grid_spacing_m": grid_spacing,
                         "robust": "huber"},
            "solver": {"method": "Levenberg-Marquardt", "iterations": 7, "converged": True,
                       "final_error": 1234.5, "n_variables": 40000, "n_factors": 120000,
                       "rejected": {"dvl": 12, "depth": 3, "gnss": 1}},
            "stages": {"load": 0.8, "preprocess": 2.1, "solve": 31.0, "covariance": 5.5,
                       "products": 1.2},
        }
        (directory / "summary.json").write_text(json.dumps(summary, indent=2))
    return SyntheticSurvey(directory=directory, crs=f"EPSG:{epsg}", track=track, lines=lines,
                           line_errors=line_errors)


def _write_map(directory, x, y, spacing, epsg, linear, rng, write_tif):
    from pyproj import Transformer

    pad = 300.0
    gx = np.arange(np.floor((x.min() - pad) / spacing) * spacing, x.max() + pad, spacing)
    gy = np.arange(np.floor((y.min() - pad) / spacing) * spacing, y.max() + pad, spacing)
    X, Y = np.meshgrid(gx, gy)
    dg, xi, eta = truth_field(X, Y, linear=linear)
    # sigma grows with distance from the nearest state (a crude stand-in for the solver's)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.column_stack([x, y])).query(np.column_stack([X.ravel(), Y.ravel()]))
    d = d.reshape(X.shape)
    dg_sigma = 0.1 + 0.002 * d
    ang_sigma = 0.3 + 0.004 * d
    bands = {"dg": dg + rng.normal(0, 0.05, X.shape), "xi": xi, "eta": eta,
             "dg_sigma": dg_sigma, "xi_sigma": ang_sigma, "eta_sigma": ang_sigma}
    mask = d > 600.0
    for b in bands.values():
        b[mask] = np.nan
    tr = Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    lon, lat = tr.transform(X, Y)
    keep = ~mask
    table = pd.DataFrame({"x": X[keep], "y": Y[keep], "lon": lon[keep], "lat": lat[keep],
                          **{k: v[keep] for k, v in bands.items()}})
    table.to_csv(directory / "map.csv", index=False, float_format="%.8g")
    if not write_tif:
        return
    import rasterio
    from rasterio.transform import from_origin

    units = {"dg": "mGal", "xi": "arcsec", "eta": "arcsec", "dg_sigma": "mGal",
             "xi_sigma": "arcsec", "eta_sigma": "arcsec"}
    transform = from_origin(gx[0] - spacing / 2, gy[-1] + spacing / 2, spacing, spacing)
    with rasterio.open(directory / "map.tif", "w", driver="GTiff", width=gx.size,
                       height=gy.size, count=6, dtype="float32", crs=f"EPSG:{epsg}",
                       transform=transform, nodata=np.nan) as dst:
        for i, (name, band) in enumerate(bands.items(), start=1):
            dst.write(band[::-1].astype(np.float32), i)
            dst.set_band_description(i, name)
            dst.update_tags(i, units=units[name])
        dst.update_tags(reference_depth_m="300.0", ellipsoid="PZ-90.11",
                        time_origin="2026-06-01T00:00:00Z")


SMALL = {"n_tacks": 4, "n_ties": 2, "tack_length": 1500.0, "spacing": 400.0, "dt": 2.0}
_SHARED: dict = {}


def shared_full_report(tmp_path_factory):
    """One full report (figures, the 3D view when pyvista works) per test session.

    test_report.py and test_report_browser.py read it; neither modifies it.
    """
    if "result" not in _SHARED:
        from vgrav.reports.report import build_report

        d = tmp_path_factory.mktemp("full-report")
        survey = make_products(d, **SMALL)
        _SHARED["result"] = (survey, build_report(d, max_profiles=2))
    return _SHARED["result"]
