"""The survey QA report: crossovers, statistics, levelling, figures, report.html, summary.json.

:func:`build_report` works on any products folder that follows SURVEY_FORMAT.md. It reads the
products defensively (a missing product or summary key gives a "not available" line, never a
crash; malformed input raises :class:`InputError` naming file, row and value), computes the
crossovers when ``crossovers.csv`` is absent (or ``recompute=True``), writes ``crossovers.csv``,
updates the ``crossovers`` key of ``summary.json`` and writes ``report.html``, each atomically.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import COMPONENTS, UNITS, crossover_errors
from vgrav.pipeline.crossovers.crossings import along_track_distance, find_crossings
from vgrav.pipeline.crossovers.levelling import LevellingResult, apply_levelling, level_lines
from vgrav.reports import figures as figs
from vgrav.reports import html as H
from vgrav.reports.crossovers_csv import read_crossovers, write_crossovers
from vgrav.reports.products import (
    Products,
    finite_json,
    make_readable,
    project_track,
    read_products,
    track_crs,
)
from vgrav.reports.statistics import (
    coe_statistics,
    find_repeat_lines,
    flag_crossovers,
    line_statistics,
    repeat_line_statistics,
)
from vgrav.surveys.atomic import atomic_path
from vgrav.surveys.errors import InputError

__all__ = ["ReportResult", "build_report", "quality_statement", "DEFAULT_KINDS"]

log = logging.getLogger(__name__)

DEFAULT_KINDS = ("tack", "tie")
_SUMMARY_KEYS = {
    "survey": ("survey",),
    "software": ("software", "versions", "dependencies", "version"),
    "settings": ("settings", "processing", "config", "configuration", "options"),
    "solver": ("solver", "solve", "optimizer", "solution"),
    "timing": ("stage_seconds", "wall_time", "wall_times", "timing", "timings", "stage_times",
               "stages"),
    "rejected": ("rejected", "rejections", "outliers"),
}


@dataclass
class ReportResult:
    """What :func:`build_report` produced."""

    html_path: Path
    crossovers_path: Path | None
    summary_path: Path
    table: pd.DataFrame
    statistics: pd.DataFrame
    quality_statement: str
    crossovers_section: dict
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def quality_statement(stats: pd.DataFrame, n_crossings: int) -> tuple[str, bool]:
    """The plain sentence of quality, from the adjusted (else raw) dg crossovers.

    Returns the sentence and whether it is a positive statement (False: nothing to state).
    """
    for stage in ("adjusted", "raw"):
        if (stage, "dg") in stats.index and stats.loc[(stage, "dg"), "n"] > 0:
            row = stats.loc[(stage, "dg")]
            n = int(row["n"])
            text = f"Internal accuracy {row['internal_accuracy']:.2f} mGal from {n} crossovers"
            extras = []
            for comp in ("xi", "eta"):
                if (stage, comp) in stats.index and stats.loc[(stage, comp), "n"] > 0:
                    extras.append(f"{comp} {stats.loc[(stage, comp), 'internal_accuracy']:.2f}"
                                  " arcsec")
            if extras:
                text += f" ({', '.join(extras)})"
            if stage == "raw":
                text += "; raw per-line values, no adjusted solution available"
            return text + ".", True
    if n_crossings == 0:
        return "No crossovers: the internal accuracy cannot be estimated from this survey.", False
    return "No finite crossover errors: the internal accuracy cannot be estimated.", False


def _map_sigma_sentence(prod: Products) -> str:
    """The map's own uncertainty: median 1-sigma of dg, xi, eta over the nodes with values."""
    if prod.map is None:
        return ""
    parts = []
    for comp, unit in (("dg", "mGal"), ("xi", "arcsec"), ("eta", "arcsec")):
        sig = prod.map.bands.get(f"{comp}_sigma")
        val = prod.map.bands.get(comp)
        if sig is None or val is None:
            continue
        ok = np.isfinite(sig) & np.isfinite(val)
        if ok.any():
            parts.append(f"{comp} {np.median(sig[ok]):.2f} {unit}")
    if not parts:
        return ""
    return f"Map 1σ (median over the mapped nodes): {', '.join(parts)}."


def _pick(summary: Mapping, group: str):
    for key in _SUMMARY_KEYS[group]:
        if key in summary and summary[key] not in (None, {}, []):
            return key, summary[key]
    return None, None


def _line_kinds(prod: Products, notes: list[str]) -> pd.Series:
    """Kind of every track row (``unknown`` without lines.csv)."""
    track = prod.track
    if prod.lines is not None:
        kinds = dict(zip(prod.lines["line_id"].astype(str), prod.lines["kind"].astype(str),
                         strict=True))
        out = track["line_id"].astype("string").map(kinds)
        missing = sorted(set(track["line_id"].dropna().astype(str)) - set(kinds))
        if missing:
            notes.append(f"line(s) {', '.join(missing[:10])} of track.csv are not in "
                         f"{prod.lines_source}; they take no part in the crossovers")
        return out.fillna("unlisted").astype(str)
    if "kind" in track.columns:
        return track["kind"].astype("string").fillna("unknown").astype(str)
    notes.append("no lines.csv found: every labelled line takes part in the crossovers "
                 "(kinds unknown)")
    return pd.Series("unknown", index=track.index)


def _line_table(track: pd.DataFrame, kinds: pd.Series, selected: np.ndarray) -> pd.DataFrame:
    rows = []
    for line, sub in track.groupby(track["line_id"].astype("string"), sort=False):
        if pd.isna(line):
            continue
        xy = sub[["x", "y"]].to_numpy(float)
        length = float(np.nansum(np.hypot(*np.diff(xy, axis=0).T))) if len(sub) > 1 else 0.0
        rows.append({"line_id": str(line), "kind": kinds.loc[sub.index[0]],
                     "t_start": float(sub["t"].iloc[0]), "t_end": float(sub["t"].iloc[-1]),
                     "duration_min": (float(sub["t"].iloc[-1]) - float(sub["t"].iloc[0])) / 60,
                     "length_km": length / 1e3, "states": len(sub),
                     "crossover_line": bool(selected[sub.index].any())})
    return pd.DataFrame(rows).set_index("line_id") if rows else pd.DataFrame()


def _threshold_map(threshold) -> dict[str, float]:
    if threshold is None:
        return {}
    if isinstance(threshold, Mapping):
        return {str(k): float(v) for k, v in threshold.items() if v is not None}
    return {"dg": float(threshold)}


def _stats_json(stats: pd.DataFrame) -> dict:
    out: dict = {}
    for (stage, comp), row in stats.iterrows():
        out.setdefault(stage, {})[comp] = {k: (int(v) if k == "n" else float(v))
                                           for k, v in row.items()}
    return out


def _levelling_json(results: Mapping[str, LevellingResult]) -> dict:
    out = {}
    for comp, res in results.items():
        lines = {}
        for line, row in res.lines.iterrows():
            lines[str(line)] = {"offset": float(row["offset"]),
                                "offset_sigma": float(row["offset_sigma"]),
                                "drift": float(row["drift"]),
                                "drift_sigma": float(row["drift_sigma"]),
                                "n": int(row["n"]), "determined": bool(row["determined"])}
        out[comp] = {"mode": res.mode, "datum": res.datum, "n_used": res.n_used,
                     "sigma0": res.sigma0, "drift_unit": f"{UNITS.get(comp, '')}/"
                     f"{res.drift_unit}" if res.drift_unit else "", "lines": lines,
                     "notes": list(res.notes)}
    return out


def _read_or_find(prod: Products, *, recompute: bool, kinds: Sequence[str] | None,
                  options: dict, notes: list[str]):
    """The crossover table: from crossovers.csv or computed from the track."""
    path = prod.directory / "crossovers.csv"
    track = prod.track
    computed = False
    rejected = {}
    if track is None:
        if not path.exists():
            raise InputError(f"{prod.directory}: neither track.csv nor crossovers.csv found; "
                             "nothing to report on")
        notes.append("no track.csv: crossovers taken from crossovers.csv, no track figures")
        return read_crossovers(path), computed, rejected, None
    row_kind = _line_kinds(prod, notes)
    if kinds is None or (row_kind == "unknown").all():
        selected = track["line_id"].notna().to_numpy()
    else:
        selected = track["line_id"].notna().to_numpy() & row_kind.isin(list(kinds)).to_numpy()
    if path.exists() and not recompute:
        table = read_crossovers(path)
        notes.append("crossovers read from the existing crossovers.csv (recompute to refresh)")
    else:
        sel = track.loc[selected]
        cross = find_crossings(sel["t"], sel["x"], sel["y"], sel["line_id"],
                               lat=sel["lat"], lon=sel["lon"], **options)
        rejected = dict(cross.attrs.get("rejected", {}))
        stages = {}
        if prod.track_raw is not None:
            stages["raw"] = prod.track_raw
        if prod.track_adjusted is not None:
            # each line's own values (the joint solution's calibration), not the one map, which
            # agrees with itself at every crossing
            stages["adjusted"] = prod.track_adjusted
        else:
            stages["adjusted"] = track
        table = crossover_errors(cross, stages)
        computed = True
    return table, computed, rejected, (row_kind, selected)


def _ensure_xy(table: pd.DataFrame, crs) -> pd.DataFrame:
    if len(table) and ("x" not in table.columns or table["x"].isna().all()):
        table = project_track(table.rename(columns={}), crs)
    return table


def _raw_with_xy(prod: Products, crs) -> pd.DataFrame | None:
    raw = prod.track_raw
    if raw is None:
        return None
    if "lat" in raw.columns and "lon" in raw.columns and raw["lat"].notna().any():
        return project_track(raw, crs)
    out = raw.copy()
    from vgrav.pipeline.crossovers.coe import values_at

    pos = values_at(prod.track, out["line_id"], out["t"], ["x", "y"])
    out["x"], out["y"] = pos["x"], pos["y"]
    return out


def _files_table(directory: Path) -> pd.DataFrame:
    rows = []
    for p in sorted(directory.iterdir()):
        if p.is_file() and not p.name.startswith("."):
            st = p.stat()
            rows.append({"file": p.name, "size_kB": st.st_size / 1024.0,
                         "modified (UTC)": datetime.fromtimestamp(st.st_mtime, UTC)
                         .strftime("%Y-%m-%d %H:%M:%S")})
    return pd.DataFrame(rows).set_index("file") if rows else pd.DataFrame()


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for name in ("vgrav", "numpy", "pandas", "scipy", "matplotlib", "pyproj", "rasterio",
                 "pyvista"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    return out


def build_report(products_dir: str | os.PathLike, *, threshold: float | Mapping | None = None,
                 n_sigma: float = 3.0, lines: str | os.PathLike | pd.DataFrame | None = None,
                 kinds: Sequence[str] | None = DEFAULT_KINDS, recompute: bool = False,
                 min_angle: float = 10.0, min_dt: float = 60.0, self_crossings: bool = True,
                 ends: str = "include", min_speed: float = 0.2,
                 levelling_mode: str = "t", datum: str = "mean",
                 repeat_tolerance: float = 50.0, figures: bool = True, view3d: bool = True,
                 max_profiles: int = 3, profile_dpi: int = 80,
                 output: str | os.PathLike | None = None) -> ReportResult:
    """Build the QA report of a products folder.

    Parameters
    ----------
    products_dir : path
        The products folder (``vgrav run`` output).
    threshold : float or mapping, optional
        Crossover flag threshold: a number is the dg threshold in mGal; a mapping gives
        ``{"dg": mGal, "xi": arcsec, "eta": arcsec}``. Components without one are flagged at
        ``n_sigma`` robust standard deviations.
    lines : path or DataFrame, optional
        The line segmentation (lines.csv); default ``products_dir/lines.csv``, else the survey
        folder's lines.csv when ``products_dir`` is ``SURVEY/products``.
    kinds : sequence of str or None
        Line kinds that take part in crossovers; None: every labelled line.
    recompute : bool
        Recompute crossovers even if ``crossovers.csv`` exists (and overwrite it).
    min_angle, min_dt, self_crossings, ends, min_speed
        Crossover detection options (:func:`vgrav.pipeline.crossovers.crossings.find_crossings`).
    levelling_mode, datum
        Least-squares levelling of the raw values
        (:func:`vgrav.pipeline.crossovers.levelling.level_lines`).
    repeat_tolerance : float
        Distance (m) within which two lines count as repeats of one path.
    figures, view3d : bool
        Draw the figures; try the pyvista 3D view.
    max_profiles : int
        Detailed along-track profile figures for this many lines (those with the largest
        crossover errors); every line is in the stacked profile figures.
    output : path, optional
        Where to write the HTML (default ``products_dir/report.html``).

    Returns
    -------
    ReportResult
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    tick = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = now - tick[0]
        tick[0] = now

    directory = Path(products_dir)
    prod = read_products(directory, lines=lines)
    notes = list(prod.notes)
    crs = None
    if prod.track is not None:
        crs = track_crs(prod)
        prod.track = project_track(prod.track, crs)
    lap("read")

    options = {"min_angle": min_angle, "min_dt": min_dt, "self_crossings": self_crossings,
               "ends": ends, "min_speed": min_speed}
    table, computed, rejected, sel_info = _read_or_find(prod, recompute=recompute, kinds=kinds,
                                                        options=options, notes=notes)
    if crs is None and len(table):
        from pyproj import CRS

        lon_c = float(np.nanmean(table["lon"]))
        lat_c = float(np.nanmean(table["lat"]))
        crs = CRS.from_epsg((32600 if lat_c >= 0 else 32700) + int((lon_c + 180) // 6) % 60 + 1)
    if crs is not None:
        table = _ensure_xy(table, crs)
    xpath = directory / "crossovers.csv"
    if computed:
        write_crossovers(xpath, table)
    lap("crossovers")

    # statistics, levelling
    raw = table[table["stage"] == "raw"]
    adj = table[table["stage"] == "adjusted"]
    line_refs = None
    if prod.track is not None:
        g = prod.track.groupby(prod.track["line_id"].astype("string"))["t"]
        line_refs = {str(k): float(v) for k, v in ((g.min() + g.max()) / 2).items()}
    levelling: dict[str, LevellingResult] = {}
    stages_tables = [raw, adj]
    if len(raw):
        for comp in COMPONENTS:
            if np.isfinite(raw[f"coe_{comp}"]).any():
                levelling[comp] = level_lines(raw, component=comp, mode=levelling_mode,
                                              datum=datum, line_refs=line_refs)
        if levelling:
            stages_tables.insert(1, apply_levelling(raw, levelling))
    all_stages = pd.concat([t for t in stages_tables if len(t)], ignore_index=True) \
        if any(len(t) for t in stages_tables) else table.iloc[:0]
    stage_order = [s for s in ("raw", "levelled", "adjusted") if (all_stages["stage"] == s).any()]
    stats = coe_statistics(all_stages, stages=stage_order)
    n_crossings = int(table["crossing_id"].nunique()) if len(table) else 0
    statement, positive = quality_statement(stats, n_crossings)
    thresholds = _threshold_map(threshold)
    flag_stage = adj if len(adj) else raw
    flagged, used_thr = flag_crossovers(flag_stage, thresholds=thresholds, n_sigma=n_sigma)
    per_line = {}
    for stage_name, stab in (("raw", raw), ("adjusted", adj)):
        if len(stab):
            per_line[stage_name] = {
                comp: line_statistics(stab, component=comp, mode=levelling_mode,
                                      line_refs=line_refs,
                                      levelling=levelling.get(comp) if stage_name == "raw"
                                      else None)
                for comp in COMPONENTS if np.isfinite(stab[f"coe_{comp}"]).any()}
    repeats = pd.DataFrame()
    repeat_stats = pd.DataFrame()
    if prod.track is not None and sel_info is not None:
        sel_track = prod.track.loc[sel_info[1]]
        repeats = find_repeat_lines(sel_track, tolerance=repeat_tolerance)
        if len(repeats):
            stage_tracks = {"adjusted": sel_track}
            raw_xy = _raw_with_xy(prod, crs)
            if raw_xy is not None:
                stage_tracks = {"raw": raw_xy[raw_xy["line_id"].isin(sel_track["line_id"])],
                                **stage_tracks}
            repeat_stats = repeat_line_statistics(repeats, stage_tracks,
                                                  tolerance=repeat_tolerance)
    lap("statistics")

    # summary.json crossovers section
    section = {
        "generated": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "n_crossings": n_crossings,
        "n_touching": int(adj["touch"].sum()) if "touch" in adj.columns and len(adj) else 0,
        "n_self": int((adj["line_a"] == adj["line_b"]).sum()) if len(adj) else 0,
        "quality_statement": statement,
        "internal_accuracy": {comp: float(stats.loc[(s, comp), "internal_accuracy"])
                              for s in ("adjusted",) if s in stage_order
                              for comp in COMPONENTS},
        "units": dict(UNITS),
        "statistics": _stats_json(stats),
        "flagged": {"stage": "adjusted" if len(adj) else "raw", "n": len(flagged),
                    "thresholds": used_thr},
        "levelling": _levelling_json(levelling),
        "repeat_lines": [
            {"line_a": r.line_a, "line_b": r.line_b, "overlap_m": r.overlap_m,
             "separation_rms_m": r.separation_rms} for r in repeats.itertuples()],
        "rejected_candidates": rejected,
        "settings": {**options, "kinds": list(kinds) if kinds is not None else None,
                     "levelling_mode": levelling_mode, "datum": datum,
                     "computed": computed, "raw_source": prod.raw_source or None},
        "wall_time_s": None,
    }

    # figures
    figure_html: list[tuple[str, bytes, str, str]] = []   # (group, png, caption, alt)

    def add_fig(group: str, fig_or_png, caption: str, alt: str, dpi: int = 110) -> None:
        png = fig_or_png if isinstance(fig_or_png, bytes) else figs.to_png(fig_or_png, dpi=dpi)
        figure_html.append((group, png, caption, alt))

    crs_name = ""
    if crs is not None:
        try:
            crs_name = f"EPSG:{crs.to_epsg()}" if crs.to_epsg() else crs.name
        except Exception:  # a CRS without an EPSG code keeps its name
            crs_name = str(getattr(crs, "name", ""))
    track_xy = None
    if prod.track is not None:
        # a few thousand vertices draw the same line on a map as 30 000 (and 10x faster)
        step = max(len(prod.track) // 4000, 1)
        track_xy = (prod.track["x"].to_numpy()[::step], prod.track["y"].to_numpy()[::step])
    view3d_note = "3D view not requested"
    render = None
    if figures and view3d and prod.map is not None and prod.track is not None:
        # the 3D view renders in a child process while the other figures are drawn
        depth = prod.track["depth"].to_numpy(float)
        if not np.isfinite(depth).any():
            depth = -prod.track["h"].to_numpy(float)
        render = figs.Render3D(prod.map, (prod.track["x"].to_numpy(),
                                          prod.track["y"].to_numpy(), depth))
    elif figures and view3d:
        view3d_note = "3D view needs both map and track"
    if figures:
        if prod.map is not None:
            mx_xy = track_xy
            add_fig("maps", figs.map_figure(prod.map, track_xy=mx_xy, crs_name=crs_name),
                    f"Product maps from {prod.map.source}: gravity disturbance δg and deflections "
                    "ξ, η (top), their 1σ uncertainty (bottom), with the solved track (black). "
                    "Grey: no data.", "maps of dg, xi, eta and their sigmas")
        if len(table):
            add_fig("crossovers", figs.crossover_map_figure(table, track_xy=track_xy,
                                                            crs_name=crs_name),
                    "Crossover errors (earlier minus later pass) at the crossing points, raw "
                    "per-line values (left) and the joint adjusted solution (right), on one "
                    "colour scale per component.", "crossover error maps")
            add_fig("crossovers", figs.coe_histogram_figure(all_stages),
                    "Distribution of the crossover errors by stage: raw per-line values, the "
                    "same after x2sys-style least-squares levelling, and the joint solution.",
                    "crossover error histograms")
        if prod.sensors is not None and len(prod.sensors):
            units = {}
            sens = prod.summary.get("sensors")
            if isinstance(sens, Mapping) and isinstance(sens.get("units"), Mapping):
                units = {str(k): str(v) for k, v in sens["units"].items()}
            add_fig("sensors", figs.sensors_figure(prod.sensors, units=units),
                    "Estimated sensor errors over time (line) with their 1σ band. sensors.csv "
                    "holds SI values; accelerometer terms are shown in mGal, gyro terms in deg/h, "
                    "scale factors in ppm.", "sensor bias estimates")
        if prod.residuals is not None and len(prod.residuals):
            add_fig("sensors", figs.residuals_figure(prod.residuals),
                    "Normalized residuals (residual / σ) per sensor: accepted (blue) and rejected "
                    "(red) by the robust loss, against the standard normal density.",
                    "residual distributions")
        lap("figures")
        # profiles: every line in stacked figures (one per kind), the worst lines in detail
        if prod.track is not None and sel_info is not None:
            _profiles(prod, sel_info, adj, per_line, add_fig, notes, max_profiles=max_profiles,
                      dpi=profile_dpi)
        lap("profiles")
        if render is not None:
            png, view3d_note = render.result()
            if png is not None:
                add_fig("view3d", png, "3D view: the solved trajectory (black, depth exaggerated "
                        "5×) above the δg map surface (height and colour ∝ δg).",
                        "3D view of trajectory over the anomaly surface")
            lap("view3d_wait")
    else:
        view3d_note = "figures not requested"

    sections = _sections(prod, table, all_stages, stats, stage_order, statement, levelling,
                         per_line, flagged, used_thr, repeats, repeat_stats, rejected, options,
                         kinds, sel_info, figure_html, view3d_note, notes, n_sigma, thresholds,
                         crs_name, computed)
    title, kicker, meta = _header(prod, n_crossings)
    quality_cls = "quality" if positive else "quality warn"
    map_sigma = _map_sigma_sentence(prod)
    quality_html = (f"<div class=\"{quality_cls}\"><p class=\"statement\">{H.esc(statement)}</p>"
                    + (f"<p class=\"statement\">{H.esc(map_sigma)}</p>" if map_sigma else "")
                    + _quality_table(stats, stage_order, levelling)
                    + "<p class=\"meta\">Internal accuracy = rms of the crossover errors / √2 "
                      "(section 5): the repeatability of the survey at its crossings, not its "
                      "absolute accuracy. The map's 1σ includes what crossovers cannot see "
                      "(errors common to every line, such as the absolute level).</p></div>")
    versions = _versions()
    footer = (f"Generated {H.esc(section['generated'])} by vgrav {H.esc(versions['vgrav'])} "
              f"reports from <code>{H.esc(directory.resolve())}</code>. "
              + H.esc(", ".join(f"{k} {v}" for k, v in versions.items() if k != "vgrav")) + ".")
    doc = H.render_document(title=title, kicker=kicker, meta=meta, quality_html=quality_html,
                            sections=sections, footer=footer)
    html_path = Path(output) if output is not None else directory / "report.html"
    H.write_html(html_path, doc)
    lap("html")
    section["wall_time_s"] = time.perf_counter() - t_start
    summary_path = directory / "summary.json"
    _update_summary(summary_path, section)
    timings["total"] = time.perf_counter() - t_start
    log.info("report: %s (%d crossovers, %.1f s)", html_path, n_crossings, timings["total"])
    return ReportResult(html_path=html_path, crossovers_path=xpath if xpath.exists() else None,
                        summary_path=summary_path, table=all_stages, statistics=stats,
                        quality_statement=statement, crossovers_section=section,
                        timings=timings, notes=notes)


def _profiles(prod: Products, sel_info, adj: pd.DataFrame, per_line: Mapping, add_fig,
              notes: list[str], *, max_profiles: int, dpi: int) -> None:
    from vgrav.pipeline.crossovers.coe import values_at

    sel = prod.track.loc[sel_info[1]]
    kinds = sel_info[0].loc[sel.index]
    codes = pd.factorize(sel["line_id"].astype("string"))[0]
    order = np.lexsort((sel["t"].to_numpy(), codes))
    sel = sel.assign(dist=along_track_distance(sel["x"].to_numpy(float),
                                               sel["y"].to_numpy(float), codes, order))
    raw_tab = prod.track_raw
    groups: dict[str, list[str]] = {}
    for line in pd.unique(sel["line_id"].astype("string")):
        groups.setdefault(str(kinds[sel["line_id"] == line].iloc[0]), []).append(str(line))
    per_line_df, raw_df, marks = {}, {}, {}
    for kind_lines in groups.values():
        for line in kind_lines:
            ls = sel[sel["line_id"] == line]
            per_line_df[line] = ls
            if raw_tab is not None:
                vals = values_at(raw_tab, np.full(len(ls), line, dtype=object),
                                 ls["t"].to_numpy(), COMPONENTS)
                raw_df[line] = pd.DataFrame({"dist": ls["dist"].to_numpy(), **vals})
            if len(adj) and "dist_a" in adj.columns:
                d = np.concatenate([adj.loc[adj["line_a"] == line, "dist_a"],
                                    adj.loc[adj["line_b"] == line, "dist_b"]])
                # fractional row position of each crossover along the line
                marks[line] = np.interp(d, ls["dist"].to_numpy(), np.arange(len(ls)))
    for kind, kind_lines in groups.items():
        add_fig("profiles", figs.stacked_profiles_figure(
            [(n, per_line_df[n]) for n in kind_lines], raw=raw_df or None, crossings=marks,
            title=f"{kind} lines"),
            f"Profiles of all {len(kind_lines)} {kind} line(s), stacked in time order (bottom "
            "first), each relative to the median of its adjusted values: adjusted (green), raw "
            "per-line (orange, same reference: its separation is the raw line's error), "
            "crossovers (dots).", f"stacked profiles of the {kind} lines")
    # detail: the lines with the largest adjusted dg crossover rms (else raw)
    stage = "adjusted" if "adjusted" in per_line else next(iter(per_line), None)
    ranking = []
    if stage is not None and "dg" in per_line[stage]:
        ranking = per_line[stage]["dg"]["rms"].sort_values(ascending=False).index.tolist()
    ranking = [n for n in ranking if n in per_line_df] or list(per_line_df)
    for line in ranking[:max_profiles]:
        ls = per_line_df[line]
        kind = str(kinds.loc[ls.index[0]])
        crossing_marks = pd.DataFrame({"dist": np.interp(marks.get(line, []),
                                                         np.arange(len(ls)),
                                                         ls["dist"].to_numpy())})
        add_fig("profiles", figs.profile_figure(ls, raw=raw_df.get(line),
                                                crossings=crossing_marks,
                                                title=f"line {line} ({kind})"),
                f"Along-track profiles of line {line} ({kind}), one of the lines with the "
                f"largest {stage} crossover errors: adjusted values with 1σ band, raw per-line "
                "values for comparison; dotted lines mark crossovers.",
                f"profile of line {line}", dpi=dpi)
    if len(per_line_df) > max_profiles:
        notes.append(f"detailed profiles for {min(max_profiles, len(per_line_df))} of "
                     f"{len(per_line_df)} lines (largest crossover errors); all lines are in "
                     "the stacked profiles")


def _quality_table(stats: pd.DataFrame, stage_order: Sequence[str],
                   levelling: Mapping[str, LevellingResult]) -> str:
    """Internal accuracy of every stage at a glance (inside the quality box)."""
    if not len(stats):
        return ""
    labels = {"raw": "raw, each line on its own", "levelled": "raw + least-squares levelling",
              "adjusted": "adjusted (joint solution)"}
    rows = []
    for stage in stage_order:
        row = {"stage": labels.get(stage, stage), "crossovers": int(stats.loc[(stage, "dg"), "n"])}
        for comp in COMPONENTS:
            v = stats.loc[(stage, comp), "internal_accuracy"]
            if stage == "levelled" and comp in levelling and levelling[comp].dof <= 0:
                v = np.nan   # an exact fit says nothing about accuracy
            row[f"{comp} ({UNITS[comp]})"] = v
        rows.append(row)
    out = H.table(pd.DataFrame(rows).set_index("stage"),
                  formats={f"{c} ({UNITS[c]})": ".3f" for c in COMPONENTS})
    if "levelled" in stage_order and levelling:
        dof = min(r.dof for r in levelling.values())
        out += H.note(f"Levelling: {dof} degree(s) of freedom"
                      + (" — an exact fit, not shown." if dof <= 0 else
                         "; levelled errors are fit residuals and look better the smaller this "
                         "is."))
    return out


def _update_summary(path: Path, section: dict) -> None:
    """Replace the ``crossovers`` key of summary.json atomically, keeping every other key."""
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a JSON object at the top level")
    data["crossovers"] = finite_json(section)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        make_readable(tmp)


def _header(prod: Products, n_crossings: int) -> tuple[str, str, list[str]]:
    survey = prod.summary.get("survey")
    name = None
    if isinstance(survey, Mapping):
        name = survey.get("name")
    elif isinstance(survey, str):
        name = survey
    name = name or prod.summary.get("name") or prod.directory.resolve().parent.name
    meta = []
    info = dict(survey) if isinstance(survey, Mapping) else {}
    for key in ("time_origin", "ellipsoid", "method"):
        if key not in info and isinstance(prod.summary.get(key), str):
            info[key] = prod.summary[key]
    bits = [f"{k.replace('_', ' ')}: {info[k]}" for k in ("time_origin", "ellipsoid", "method")
            if k in info]
    if bits:
        meta.append(" · ".join(bits))
    if prod.track is not None:
        t = prod.track["t"]
        meta.append(f"{(t.iloc[-1] - t.iloc[0]) / 3600:.2f} h of solved track, {len(t)} states, "
                    f"{prod.track['line_id'].nunique()} lines, {n_crossings} crossovers")
    return f"Survey {name}: quality report", "vgrav · AUV vector gravity · QA", meta


def _sections(prod, table, all_stages, stats, stage_order, statement, levelling, per_line,
              flagged, used_thr, repeats, repeat_stats, rejected, options, kinds, sel_info,
              figure_html, view3d_note, notes, n_sigma, thresholds, crs_name, computed):
    S = []
    summary = prod.summary
    # 1 survey
    body = []
    _, survey = _pick(summary, "survey")
    if isinstance(survey, Mapping):
        body.append(H.kv_table(survey, caption="Survey"))
    elif isinstance(survey, str):
        body.append(H.kv_table({"name": survey, **{k: summary[k] for k in (
            "time_origin", "ellipsoid", "method", "lines_source", "format_version")
            if k in summary and not isinstance(summary[k], Mapping | list)}}, caption="Survey"))
    else:
        body.append(H.not_available("Survey description (summary.json 'survey')"))
    if prod.track is not None and sel_info is not None:
        lt = _line_table(prod.track, sel_info[0], sel_info[1])
        if len(lt):
            by_kind = lt.groupby("kind").agg(lines=("states", "size"),
                                             length_km=("length_km", "sum"),
                                             duration_h=("duration_min", lambda v: v.sum() / 60),
                                             in_crossovers=("crossover_line", "any"))
            body.append(H.table(by_kind, caption="Lines by kind",
                                formats={"length_km": ".2f", "duration_h": ".2f"},
                                headers={"length_km": "length (km)", "duration_h": "duration (h)",
                                         "in_crossovers": "in crossovers"}))
            x, y = prod.track["x"], prod.track["y"]
            body.append(H.kv_table({
                "solved states": len(prod.track),
                "time span (s)": f"{prod.track['t'].iloc[0]:.1f} – {prod.track['t'].iloc[-1]:.1f}",
                "area (km, E × N)": f"{(x.max() - x.min()) / 1e3:.2f} × "
                                    f"{(y.max() - y.min()) / 1e3:.2f}",
                "projection of the figures": crs_name or "not available",
                "line segmentation": prod.lines_source or "not available (no lines.csv)",
                "raw (per-line) values": prod.raw_source or "not available",
                "adjusted (per-line) values": prod.adjusted_source
                or "track.csv dg, xi, eta (the solution itself)",
            }, caption="Track"))
            body.append("<details><summary>All lines</summary>"
                        + H.table(lt, formats={"t_start": ".1f", "t_end": ".1f",
                                               "duration_min": ".1f", "length_km": ".3f"},
                                  headers={"t_start": "start (s)", "t_end": "end (s)",
                                           "duration_min": "duration (min)",
                                           "length_km": "length (km)",
                                           "crossover_line": "in crossovers"})
                        + "</details>")
    else:
        body.append(H.not_available("Track (track.csv)"))
    ft = _files_table(prod.directory)
    if len(ft):
        body.append("<details><summary>Product files</summary>"
                    + H.table(ft, formats={"size_kB": ".1f"}) + "</details>")
    S.append(H.Section("survey", "Survey summary", "".join(body)))

    # 2 settings
    body = []
    key, settings = _pick(summary, "settings")
    if isinstance(settings, Mapping):
        # one collapsible table per configuration section: a hundred rows at once hide the
        # rest of the report
        flat = {k: v for k, v in settings.items() if not isinstance(v, Mapping)}
        if flat:
            body.append(H.kv_table(flat, caption=f"Processing settings (summary.json '{key}')"))
        else:
            body.append(f"<p>Processing settings (summary.json '{H.esc(key)}'), by "
                        "configuration section:</p>")
        for name, section in settings.items():
            if isinstance(section, Mapping):
                body.append(f"<details><summary>[{H.esc(name)}]</summary>"
                            + H.kv_table(section, caption=f"[{name}]") + "</details>")
    else:
        body.append(H.not_available("Processing settings (summary.json)"))
    _, software = _pick(summary, "software")
    if isinstance(software, Mapping):
        body.append(H.kv_table(software, caption="Software and dependency versions of the run",
                               key_header="package", value_header="version"))
    elif software:
        body.append(H.kv_table({"version": software}, caption="Software of the run"))
    else:
        body.append(H.not_available("Software versions of the run (summary.json)"))
    body.append(H.kv_table({
        "line kinds in crossovers": ", ".join(kinds) if kinds is not None else "all lines",
        "minimum crossing angle (deg)": options["min_angle"],
        "minimum time between passes (s)": options["min_dt"],
        "self-crossings": options["self_crossings"],
        "crossings at line ends": options["ends"],
        "minimum speed (m/s)": options["min_speed"],
        "crossovers": "computed from track.csv" if computed else "read from crossovers.csv",
        "levelling model": {"c": "offset per line", "t": "offset + drift in time per line",
                            "d": "offset + drift in distance per line"}.get(
            next(iter(levelling.values())).mode if levelling else "t", "?"),
        "levelling datum": next(iter(levelling.values())).datum if levelling else "mean",
        "flag thresholds": ", ".join(
            f"{c} {v:.3g} {UNITS[c]}" + ("" if c in thresholds else f" ({n_sigma:g} robust σ)")
            for c, v in used_thr.items() if math.isfinite(v)) or "none",
    }, caption="Crossover analysis settings (this report)"))
    log_lines = summary.get("preprocess_log")
    if isinstance(log_lines, list) and log_lines:
        body.append("<p class=\"tcap\">Preprocessing log (summary.json 'preprocess_log')</p><ul>"
                    + "".join(f"<li>{H.esc(x)}</li>" for x in log_lines) + "</ul>")
    known = ({k for g in _SUMMARY_KEYS.values() for k in g}
             | {"crossovers", "name", "sensors", "preprocess_log", "time_origin", "ellipsoid",
                "method", "lines_source", "format_version"})
    other = {k: v for k, v in summary.items() if k not in known}
    if other:
        body.append("<details><summary>Other summary.json entries</summary>"
                    + H.kv_table(other) + "</details>")
    S.append(H.Section("settings", "Processing settings", "".join(body)))

    # 3 solver
    body = []
    key, solver = _pick(summary, "solver")
    if isinstance(solver, Mapping):
        body.append(H.kv_table({k: v for k, v in solver.items() if k != "rejected"},
                               caption=f"Solver statistics (summary.json '{key}')"))
    else:
        body.append(H.not_available("Solver statistics (summary.json)"))
    key, timing = _pick(summary, "timing")
    if isinstance(timing, Mapping):
        pairs = H.flatten(timing)
        num = [(k, v) for k, v in pairs if isinstance(v, int | float) and not isinstance(v, bool)]
        if num:
            tt = pd.DataFrame(num, columns=["stage", "wall time (s)"]).set_index("stage")
            total = float(tt["wall time (s)"].sum())
            tt["share (%)"] = 100.0 * tt["wall time (s)"] / total if total > 0 else np.nan
            body.append(H.table(tt, caption=f"Wall time per stage (summary.json '{key}')",
                                formats={"wall time (s)": ".2f", "share (%)": ".1f"}))
        else:
            body.append(H.kv_table(timing, caption="Wall time per stage"))
    else:
        body.append(H.not_available("Wall time per stage (summary.json)"))
    S.append(H.Section("solver", "Solver statistics", "".join(body)))

    # 4 rejected
    body = []
    rej = None
    if isinstance(solver, Mapping) and solver.get("rejected") not in (None, {}):
        rej = solver["rejected"]
    if rej is None:
        _, rej = _pick(summary, "rejected")
    if isinstance(rej, Mapping) and rej and all(isinstance(v, Mapping) for v in rej.values()):
        # one row per sensor: solved rows, rejected (screened before the solve + robust loss
        # or gate), and the lines that lost any
        tab = pd.DataFrame({
            sensor: {"rows": v.get("rows"), "rejected": v.get("rejected"),
                     "screened": v.get("screened"), "robust": v.get("robust"),
                     "by line": ", ".join(f"{k} {n}" for k, n in (v.get("by_line") or {}).items())
                     or "-"}
            for sensor, v in rej.items()}).T
        tab.index.name = "sensor"
        body.append(H.table(tab, caption="Rejected measurements reported by the run "
                                         "(summary.json 'rejected')"))
    elif isinstance(rej, Mapping):
        body.append(H.kv_table(rej, caption="Rejected measurements reported by the run",
                               key_header="sensor", value_header="rejected"))
    res = prod.residuals
    if res is not None and len(res):
        g = res.groupby(res["sensor"].astype(str))
        by_sensor = pd.DataFrame({"measurements": g.size(), "rejected": g["rejected"].sum()})
        by_sensor["rejected (%)"] = 100.0 * by_sensor["rejected"] / by_sensor["measurements"]
        z = res.loc[~res["rejected"], ["sensor", "normalized"]]
        by_sensor["rms normalized (accepted)"] = z.groupby(z["sensor"].astype(str))[
            "normalized"].apply(lambda v: float(np.sqrt(np.nanmean(np.square(v)))))
        body.append(H.table(by_sensor, caption="Residuals by sensor (residuals.csv)",
                            formats={"rejected (%)": ".2f", "rms normalized (accepted)": ".2f"}))
        rr = res[res["rejected"]]
        if len(rr):
            lines_col = rr["line_id"].astype("string").fillna("(none)")
            by_line = pd.crosstab(lines_col, rr["sensor"].astype(str))
            by_line.index.name = "line_id"
            body.append("<details><summary>Rejected measurements by line and sensor</summary>"
                        + H.table(by_line) + "</details>")
    elif rej is None:
        body.append(H.not_available("Rejected measurements (summary.json or residuals.csv)"))
    S.append(H.Section("rejected", "Rejected measurements", "".join(body)))

    # 5 crossovers
    body = [f"<p><b>{H.esc(statement)}</b></p>"]
    if len(stats):
        st = stats.copy()
        st.insert(0, "unit", [UNITS.get(c, "") for _, c in st.index])
        body.append(H.table(st, caption="Crossover errors by stage and component "
                                        "(COE = earlier pass minus later pass)",
                            headers={"median_abs": "median |coe|",
                                     "internal_accuracy": "internal accuracy (rms/√2)"}))
        if "raw" in stage_order and "adjusted" in stage_order:
            imp = []
            for c in COMPONENTS:
                r, a = stats.loc[("raw", c), "rms"], stats.loc[("adjusted", c), "rms"]
                lv = stats.loc[("levelled", c), "rms"] if ("levelled", c) in stats.index else np.nan
                dof = levelling[c].dof if c in levelling else 0
                if dof <= 0:
                    lv = np.nan   # an exact fit: the residuals say nothing
                imp.append({"component": c, "unit": UNITS[c], "raw rms": r,
                            "levelled rms": lv, "levelling dof": dof, "adjusted rms": a,
                            "adjusted / raw": a / r if r > 0 else np.nan,
                            "adjusted / levelled": a / lv if lv > 0 else np.nan})
            body.append(H.table(pd.DataFrame(imp).set_index("component"),
                                caption="Joint solution against per-line processing and classical "
                                        "levelling", formats={"adjusted / raw": ".2f",
                                                              "adjusted / levelled": ".2f"}))
            body.append(H.note("Levelled crossover errors are residuals of a least-squares fit "
                               "to the same crossovers, so they look better than independent "
                               "errors would, the more so the fewer the degrees of freedom "
                               "(dof = crossovers − estimated line parameters)."))
    else:
        body.append(H.not_available("Crossover statistics", "no crossovers"))
    if rejected:
        body.append(H.kv_table({k.replace("_", " "): v for k, v in rejected.items()},
                               caption="Candidate crossings not used", key_header="reason",
                               value_header="count"))
    for stage_name, comps in per_line.items():
        for comp, lt in comps.items():
            unit = UNITS[comp]
            cap = (f"Per-line crossover errors, {stage_name}, {comp} ({unit}): mean of 'this "
                   "line minus the other', and the line's error relative to the network from "
                   "least-squares levelling (bias: offset model; drift: offset + drift model, "
                   f"{unit} per hour)")
            tab = H.table(lt, caption=cap, headers={
                "n_self": "self", "max_abs": "max |coe|", "bias_sigma": "bias σ",
                "drift": f"drift ({unit}/h)", "drift_sigma": "drift σ",
                "drift_determined": "drift determined"})
            main_stage = "adjusted" if "adjusted" in per_line else stage_name
            if stage_name == main_stage and comp == "dg":
                body.append(tab)
                if len(lt) and not lt["drift_determined"].any():
                    body.append(H.note(
                        "No line drift is determined on its own: on straight lines at constant "
                        "speed a planar trend over the area is indistinguishable from line "
                        "drifts (docs/reports.md, levelling); the drifts shown are the "
                        "minimum-norm solution, the biases are determined."))
            else:
                body.append(f"<details><summary>Per line: {H.esc(stage_name)}, "
                            f"{H.esc(comp)}</summary>{tab}</details>")
    if levelling:
        rows = []
        for comp, res_l in levelling.items():
            for line, r in res_l.lines.iterrows():
                rows.append({"component": comp, "line_id": line, "offset": r["offset"],
                             "offset σ": r["offset_sigma"], "drift (/h)": r["drift"],
                             "drift σ": r["drift_sigma"], "n": int(r["n"]),
                             "determined": bool(r["determined"])})
        lev = pd.DataFrame(rows).set_index(["component", "line_id"])
        extra = "; ".join(n for r in levelling.values() for n in r.notes)
        body.append("<details><summary>Least-squares levelling of the raw values (x2sys-style): "
                    "corrections per line</summary>"
                    + H.table(lev, caption="Estimated line errors (subtract to level); datum: "
                                           f"{next(iter(levelling.values())).datum}")
                    + (H.note(extra) if extra else "") + "</details>")
    thr_txt = ", ".join(f"|coe_{c}| > {v:.3g} {UNITS[c]}" for c, v in used_thr.items()
                        if math.isfinite(v))
    if len(flagged):
        cols = [c for c in ("line_a", "line_b", "t_a", "t_b", "lat", "lon", "coe_dg", "coe_xi",
                            "coe_eta", "angle", "flags") if c in flagged.columns]
        ft = flagged[cols].copy()
        ft["_order"] = -flagged["coe_dg"].abs()
        ft = ft.sort_values("_order").drop(columns="_order").reset_index(drop=True)
        body.append(H.table(ft, caption=f"Flagged crossovers ({len(flagged)}; {thr_txt})",
                            index=False, max_rows=50,
                            formats={"t_a": ".1f", "t_b": ".1f", "lat": ".6f", "lon": ".6f",
                                     "angle": ".0f"}))
    else:
        body.append(f"<p>No crossover exceeds the flag thresholds ({H.esc(thr_txt or 'none')})."
                    "</p>")
    if len(repeats):
        rp = repeats.set_index(["line_a", "line_b"])
        body.append(H.table(rp, caption="Repeated lines (same nominal path)",
                            formats={"overlap_m": ".0f", "overlap_fraction": ".2f",
                                     "separation_rms": ".1f"},
                            headers={"overlap_m": "common stretch (m)",
                                     "overlap_fraction": "of the shorter line",
                                     "separation_rms": "separation rms (m)"}))
        if len(repeat_stats):
            rs = repeat_stats.set_index(["line_a", "line_b", "stage", "component"])
            body.append(H.table(rs, caption="Repeat-line differences (earlier minus later line, "
                                            "at every state of the common stretch)",
                                headers={"median_abs": "median |diff|",
                                         "internal_accuracy": "rms/√2"}))
    else:
        body.append("<p>No repeated lines (no two lines follow the same path within "
                    f"{H.esc('the repeat tolerance')}).</p>")
    if len(table) and "touch" in table.columns:
        adj_t = table[table["stage"] == table["stage"].iloc[-1]]
        body.append(H.note(f"{int(adj_t['touch'].sum())} crossover(s) lie at a line end "
                           "(touching, not crossing); "
                           f"{int((adj_t['line_a'] == adj_t['line_b']).sum())} are "
                           "self-crossings."))
    S.append(H.Section("crossovers", "Crossover statistics", "".join(body)))

    # 6 figures
    body = []
    groups = {"maps": "Maps", "crossovers": "Crossover errors", "sensors": "Sensors",
              "view3d": "3D view"}
    number = 0

    def numbered(group: str) -> list[str]:
        nonlocal number
        out = []
        for grp, png, caption, alt in figure_html:
            if grp == group:
                number += 1
                out.append(H.figure(png, caption=caption, alt=alt, number=number))
        return out

    for g, title in groups.items():
        items = numbered(g)
        if items:
            body.append(f"<h3>{H.esc(title)}</h3>" + "".join(items))
        elif g == "maps":
            body.append(f"<h3>Maps</h3>{H.not_available('Product maps (map.tif / map.csv)')}")
        elif g == "sensors":
            body.append("<h3>Sensors</h3>"
                        + H.not_available("Sensor estimates (sensors.csv) or residuals "
                                          "(residuals.csv)"))
        elif g == "view3d":
            body.append(f"<h3>3D view</h3>{H.not_available('3D view', view3d_note)}")
    profiles = numbered("profiles")
    if profiles:
        body.append("<h3>Along-track profiles</h3>" + "".join(profiles))
    S.append(H.Section("figures", "Figures", "".join(body)))

    # 7 notes
    items = [
        "COE = value on line_a minus value on line_b, line_a being the earlier pass; dg in mGal, "
        "xi and eta in arcseconds (positive when the plumb-line zenith lies north / east of the "
        "ellipsoid normal).",
        "raw: each line processed on its own; levelled: raw after least-squares offset (+ drift) "
        "per line; adjusted: the joint factor-graph solution"
        + (f" — each line's own along-track values with the joint solution's sensor "
           f"calibration ({prod.adjusted_source}), since the joint map agrees with itself at "
           f"every crossing" if prod.track_adjusted is not None else "")
        + ". All stages at the same crossings.",
        "std is the sample standard deviation (n − 1); rms = √(mean of squares); internal "
        "accuracy = rms/√2 assumes both passes have independent errors of equal size, so errors "
        "common to both passes (a map-wide offset, a smooth field error) do not show in it.",
        "Per-line bias and drift: least-squares line errors relative to the network (mean "
        "datum: the biases of connected lines sum to zero).",
        *notes,
    ]
    S.append(H.Section("notes", "Notes and definitions",
                       "<ul>" + "".join(f"<li>{H.esc(i)}</li>" for i in items) + "</ul>"))
    return S
