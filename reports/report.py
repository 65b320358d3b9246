"""The survey QA report: crossovers, statistics, levelling, figures, report.html, summary.json.

:func:`build_report` works on any products folder that follows SURVEY_FORMAT.md. It reads the
products defensively (a missing product or summary key gives a "not available" line, never a
crash; malformed input raises :class:`InputError` naming file, row and value), computes the
crossovers when ``crossovers.csv`` is absent (or ``recompute=True``), writes ``crossovers.csv``,
updates the ``crossovers`` key of ``summary.json`` and writes ``report.html``, each atomically.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import COMPONENTS, UNITS, crossover_errors
from vgrav.pipeline.crossovers.crossings import along_track_distance, find_crossings
from vgrav.pipeline.crossovers.levelling import LevellingResult, apply_levelling, level_lines
from vgrav.reports import figures as figs
from vgrav.reports import html as H
from vgrav.reports import view3d as v3d
from vgrav.reports.crossovers_csv import read_crossovers, write_crossovers
from vgrav.reports.holdout import holdout
from vgrav.reports.products import (
    Products,
    finite_json,
    make_readable,
    project_track,
    read_products,
    track_crs,
)
from vgrav.reports.quality import QAThresholds, map_sigma_sentence, quality_statement
from vgrav.reports.sections import build_sections, header, quality_table
from vgrav.reports.statistics import (
    coe_statistics,
    find_repeat_lines,
    flag_crossovers,
    line_statistics,
    repeat_line_statistics,
)
from vgrav.surveys.atomic import atomic_path
from vgrav.surveys.errors import InputError

__all__ = ["DEFAULT_KINDS", "QAThresholds", "ReportResult", "build_report",
           "quality_statement"]

log = logging.getLogger(__name__)

DEFAULT_KINDS = ("tack", "tie")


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


def _line_kinds(prod: Products, notes: list[str]) -> pd.Series:
    """Kind of every track row (``unknown`` without lines.csv)."""
    track = prod.track
    if prod.lines is not None:
        kinds = dict(zip(prod.lines["line_id"].astype(str), prod.lines["kind"].astype(str),
                         strict=True))
        out = track["line_id"].astype("string").map(kinds)
        missing = sorted(set(pd.unique(track["line_id"].dropna().astype(str))) - set(kinds))
        if missing:
            notes.append(f"line(s) {', '.join(missing[:10])} of track.csv are not in "
                         f"{prod.lines_source}; they take no part in the crossovers")
        return out.fillna("unlisted").astype(str)
    if "kind" in track.columns:
        return track["kind"].astype("string").fillna("unknown").astype(str)
    notes.append("no lines.csv found: every labelled line takes part in the crossovers "
                 "(kinds unknown)")
    return pd.Series("unknown", index=track.index)


def _n_crossings(table: pd.DataFrame) -> int:
    """Distinct crossings between different lines (self-crossings measure no line error)."""
    if not len(table):
        return 0
    other = table["line_a"].astype(str) != table["line_b"].astype(str)
    return int(table.loc[other, "crossing_id"].nunique())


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
                 output: str | os.PathLike | None = None,
                 qa: QAThresholds | None = None, progress=None) -> ReportResult:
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
    qa = qa or QAThresholds()
    timings: dict[str, float] = {}
    tick = [time.perf_counter()]
    steps = ("read", "crossovers", "statistics", "figures", "profiles", "holdout", "render",
             "html")

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = now - tick[0]
        tick[0] = now
        if progress is not None and name in steps:
            progress(steps.index(name) + 1, len(steps), name)

    directory = Path(products_dir)
    prod = read_products(directory, lines=lines)
    notes = list(prod.notes)
    crs = None
    if prod.track is not None:
        crs = track_crs(prod)
        prod.track = project_track(prod.track, crs)
    lap("read")

    # figures: the ones that need no crossover statistics start drawing now, in worker
    # processes, while the parent computes the statistics
    pool = figs.FigurePool()
    figure_html: list[tuple[str, bytes, str, str]] = []   # (group, png, caption, alt)

    def add_fig(group: str, job, caption: str, alt: str, dpi: int = figs.DPI) -> None:
        """``job``: PNG bytes, or ``(function name in figures, args, kwargs)``: drawn in a
        worker process from now on (figs.FigurePool)."""
        if isinstance(job, bytes):
            figure_html.append((group, job, caption, alt))
            return
        name, args, kwargs = job
        figure_html.append((group, pool.submit((name, args, kwargs, dpi)), caption, alt))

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
        html_dir = Path(output).parent if output is not None else directory
        render = v3d.Render3D(prod.map, (prod.track["x"].to_numpy(),
                                          prod.track["y"].to_numpy(), depth),
                               vtk_path=html_dir / "view3d.vtm",
                               reference_depth=prod.map.scalars.get("reference_depth_m",
                                                                    float("nan")))
    elif figures and view3d:
        view3d_note = "3D view needs both map and track"
    if figures:
        if prod.map is not None:
            mx_xy = track_xy
            add_fig("maps", ("map_figure", (prod.map,), {"track_xy": mx_xy,
                                                          "crs_name": crs_name}),
                    f"Product maps from {prod.map.source}: gravity disturbance δg and deflections "
                    "ξ, η (top), their 1σ uncertainty (bottom), with the solved track (black). "
                    "Grey: no data.", "maps of dg, xi, eta and their sigmas")
        if prod.sensors is not None and len(prod.sensors):
            units = {}
            sens = prod.summary.get("sensors")
            if isinstance(sens, Mapping) and isinstance(sens.get("units"), Mapping):
                units = {str(k): str(v) for k, v in sens["units"].items()}
            add_fig("sensors", ("sensors_figure", (prod.sensors,), {"units": units}),
                    "Estimated sensor errors over time (line) with their 1σ band. sensors.csv "
                    "holds SI values (summary.json 'units'); accelerometer terms are shown in "
                    "mGal, gyro terms in deg/h, misalignments in arcsec, scale factors as their "
                    "error in ppm (K − 1 for a factor K).", "sensor bias estimates")
        if prod.residuals is not None and len(prod.residuals):
            add_fig("sensors", ("residuals_figure", (prod.residuals,), {}),
                    "Normalized residuals (residual / σ) per sensor: accepted (blue) and rejected "
                    "(red) by the robust loss, against the standard normal density.",
                    "residual distributions")

    options = {"min_angle": min_angle, "min_dt": min_dt, "self_crossings": self_crossings,
               "ends": ends, "min_speed": min_speed}
    table, computed, rejected, sel_info = _read_or_find(prod, recompute=recompute, kinds=kinds,
                                                        options=options, notes=notes)
    if crs is None and len(table):
        from pyproj import CRS

        lon_c = float(np.nanmean(table["lon"]))
        lat_c = float(np.nanmean(table["lat"]))
        from vgrav.factors.earth.geodesy import utm_epsg

        crs = CRS.from_epsg(utm_epsg(lon_c, lat_c))
        crs_name = f"EPSG:{crs.to_epsg()}"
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
    for comp, res in levelling.items():
        if res.dof < qa.min_dof and ("levelled", comp) in stats.index:
            # fit residuals at (nearly) no degrees of freedom: zero by construction, not shown
            stats.loc[("levelled", comp), [c for c in stats.columns if c != "n"]] = np.nan
    n_crossings = _n_crossings(table)
    thresholds = _threshold_map(threshold)
    per_line = {}
    for stage_name, stab in (("raw", raw), ("adjusted", adj)):
        if len(stab):
            per_line[stage_name] = {
                comp: line_statistics(stab, component=comp, mode=levelling_mode,
                                      line_refs=line_refs,
                                      levelling=levelling.get(comp) if stage_name == "raw"
                                      else None)
                for comp in COMPONENTS if np.isfinite(stab[f"coe_{comp}"]).any()}
    lap("statistics")

    # the figures that need the crossover statistics go to the workers now; the hold-out, the
    # flags and the repeat lines (which no figure needs) are computed while they draw: on a
    # loaded machine the report process gets a fraction of a core, and workers that wait for
    # their next figure give their share away
    if figures:
        if len(table):
            add_fig("crossovers", ("crossover_map_figure", (table,),
                                   {"track_xy": track_xy, "crs_name": crs_name}),
                    "Crossover errors (earlier minus later pass) at the crossing points, raw "
                    "per-line values (left) and the joint adjusted solution (right), on one "
                    "colour scale per component.", "crossover error maps")
            add_fig("crossovers", ("coe_histogram_figure", (all_stages,), {}),
                    "Distribution of the crossover errors by stage: raw per-line values, the "
                    "same after x2sys-style least-squares levelling, and the joint solution.",
                    "crossover error histograms")
        lap("figures")
        # profiles: every line in stacked figures (one per kind), the worst lines in detail
        if prod.track is not None and sel_info is not None:
            _profiles(prod, sel_info, adj, per_line, add_fig, notes, max_profiles=max_profiles,
                      dpi=profile_dpi)
        lap("profiles")

    held = {}
    if len(raw):
        held = holdout(raw, mode=qa.holdout_mode, line_refs=line_refs)
    statement, positive = quality_statement(stats, n_crossings, holdout=held, thresholds=qa)
    # flags on the errors that carry information: levelled (with enough degrees of freedom),
    # else raw; the joint solution's adjusted errors are small by construction
    lev_ok = [t for t in stages_tables if len(t) and (t["stage"] == "levelled").all()]
    if lev_ok and levelling and min(r.dof for r in levelling.values()) >= qa.min_dof:
        flag_stage = lev_ok[0]
    else:
        flag_stage = raw if len(raw) else adj
    flag_stage = flag_stage[flag_stage["line_a"].astype(str) != flag_stage["line_b"].astype(str)]\
        if len(flag_stage) else flag_stage
    flagged, used_thr = flag_crossovers(flag_stage, thresholds=thresholds, n_sigma=n_sigma,
                                        min_count=qa.min_crossovers)
    repeats = pd.DataFrame()
    repeat_stats = pd.DataFrame()
    if prod.track is not None and sel_info is not None:
        sel_track = prod.track.loc[sel_info[1]]
        repeats = find_repeat_lines(sel_track, tolerance=repeat_tolerance)
        if len(repeats):
            stage_tracks = {"adjusted": sel_track}
            raw_xy = _raw_with_xy(prod, crs)
            if raw_xy is not None:
                # isin against the few line names, not every row's (0.15 s on an 8 h track)
                keep = raw_xy["line_id"].isin(pd.unique(sel_track["line_id"]))
                stage_tracks = {"raw": raw_xy[keep], **stage_tracks}
            repeat_stats = repeat_line_statistics(repeats, stage_tracks,
                                                  tolerance=repeat_tolerance)
    lap("holdout")

    # summary.json crossovers section
    section = {
        "n_crossings": n_crossings,
        "n_touching": int(adj["touch"].sum()) if "touch" in adj.columns and len(adj) else 0,
        "n_self": int((adj["line_a"] == adj["line_b"]).sum()) if len(adj) else 0,
        "quality_statement": statement,
        "internal_accuracy": {comp: float(stats.loc[(s, comp), "internal_accuracy"])
                              for s in ("adjusted",) if s in stage_order
                              for comp in COMPONENTS},
        "internal_accuracy_note": "rms/sqrt(2) of the adjusted crossover errors: in a joint "
                                  "solution small by construction, not an accuracy",
        "holdout": {c: {"n": h.n, "n_crossings": int(h.d["crossing_id"].nunique())
                        if len(h.d) else 0, "rms": h.rms, "accuracy": h.accuracy,
                        "n_lines": h.n_lines, "n_lines_skipped": h.n_lines_skipped,
                        "mode": qa.holdout_mode} for c, h in held.items()},
        "qa_thresholds": dataclasses.asdict(qa),
        "units": dict(UNITS),
        "statistics": _stats_json(stats),
        "flagged": {"stage": str(flag_stage["stage"].iloc[0]) if len(flag_stage) else None,
                    "n": len(flagged),
                    "thresholds": used_thr},
        "levelling": _levelling_json(levelling),
        "repeat_lines": [
            {"line_a": r.line_a, "line_b": r.line_b, "overlap_m": r.overlap_m,
             "separation_rms_m": r.separation_rms} for r in repeats.itertuples()],
        "rejected_candidates": rejected,
        "settings": {**options, "kinds": list(kinds) if kinds is not None else None,
                     "levelling_mode": levelling_mode, "datum": datum,
                     "computed": computed, "raw_source": prod.raw_source or None},
    }

    if figures:
        pngs = pool.results()
        figure_html[:] = [(g, pngs[p] if isinstance(p, int) else p, c, a)
                          for g, p, c, a in figure_html]
        lap("render")
        if render is not None:
            png, view3d_note = render.result()
            if png is not None:
                add_fig("view3d", png, "3D view: the solved trajectory (black, depth exaggerated "
                        "5×) above the δg map surface (height and colour ∝ δg). The same scene "
                        "with the deflection arrows, in true coordinates, is view3d.vtm "
                        "(ParaView: File > Open).",
                        "3D view of trajectory over the anomaly surface")
            lap("view3d_wait")
    else:
        view3d_note = "figures not requested"

    sections = build_sections(prod, table, all_stages, stats, stage_order, statement,
                              levelling, per_line, flagged, used_thr, repeats, repeat_stats,
                              rejected, options, kinds, sel_info, figure_html, view3d_note, notes,
                              n_sigma, thresholds, crs_name, computed, holdout=held, qa=qa)
    from vgrav.reports.fdi import fdi_sections  # redundant IMU: the fault detection
    sections[-1:-1] = fdi_sections(directory, prod.summary, figures=figures)
    title, kicker, meta = header(prod, n_crossings)
    quality_cls = "quality" if positive else "quality warn"
    map_sigma = map_sigma_sentence(prod)
    quality_html = (f"<div class=\"{quality_cls}\"><p class=\"statement\">{H.esc(statement)}</p>"
                    + (f"<p class=\"statement\">{H.esc(map_sigma)}</p>" if map_sigma else "")
                    + quality_table(stats, stage_order, levelling, holdout=held, qa=qa)
                    + "<p class=\"meta\">Hold-out accuracy (section 5): every crossing predicted "
                      "from the other lines, levelled without the line itself, and the line's "
                      "offset from its other crossings; rms / √2 of those misclosures. The "
                      "adjusted crossover errors of the joint solution are small by "
                      "construction (both passes read the same map nodes) and are no accuracy. "
                      "No crossover measure sees errors common to every line (the absolute "
                      "level): the map's level 1σ states them.</p></div>")
    versions = _versions()
    footer = (f"Made by vgrav {H.esc(versions['vgrav'])} reports. "
              + H.esc(", ".join(f"{k} {v}" for k, v in versions.items() if k != "vgrav")) + ".")
    doc = H.render_document(title=title, kicker=kicker, meta=meta, quality_html=quality_html,
                            sections=sections, footer=footer)
    html_path = Path(output) if output is not None else directory / "report.html"
    H.write_html(html_path, doc)
    lap("html")
    timings["total"] = time.perf_counter() - t_start
    summary_path = directory / "summary.json"
    _update_summary(summary_path, section, timings)
    log.info("report: %s (%d crossovers, %.1f s)", html_path.name, n_crossings,
             timings["total"])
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
        add_fig("profiles", ("stacked_profiles_figure",
                             ([(n, per_line_df[n]) for n in kind_lines],),
                             {"raw": raw_df or None, "crossings": marks,
                              "title": f"{kind} lines"}),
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
        add_fig("profiles", ("profile_figure", (ls,),
                             {"raw": raw_df.get(line), "crossings": crossing_marks,
                              "title": f"line {line} ({kind})"}),
                f"Along-track profiles of line {line} ({kind}), one of the lines with the "
                f"largest {stage} crossover errors: adjusted values with 1σ band, raw per-line "
                "values for comparison; dotted lines mark crossovers.",
                f"profile of line {line}", dpi=dpi)
    if len(per_line_df) > max_profiles:
        notes.append(f"detailed profiles for {min(max_profiles, len(per_line_df))} of "
                     f"{len(per_line_df)} lines (largest crossover errors); all lines are in "
                     "the stacked profiles")


def _update_summary(path: Path, section: dict, timings: dict) -> None:
    """Replace the ``crossovers`` key of summary.json atomically, keeping every other key; the
    report's wall times go to the ``timing`` block (the only part that differs on a rerun)."""
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a JSON object at the top level")
    data["crossovers"] = finite_json(section)
    timing = data.get("timing") if isinstance(data.get("timing"), dict) else {}
    timing["report_seconds"] = finite_json(dict(timings))
    data["timing"] = timing
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        make_readable(tmp)


