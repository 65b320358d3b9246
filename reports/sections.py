"""The sections of report.html: the header, the quality box's table and the numbered sections
(survey, settings, solver, rejected measurements, crossovers, figures, notes), each from the
products and the crossover analysis that :func:`vgrav.reports.report.build_report` computed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import COMPONENTS, UNITS
from vgrav.pipeline.crossovers.levelling import LevellingResult
from vgrav.reports import html as H
from vgrav.reports.products import Products

__all__ = ["STAGE_DESCRIPTIONS", "SUMMARY_KEYS", "build_sections", "files_table", "header",
           "pick", "quality_table"]

#: what each stage of ``vgrav run`` does (the stage table of the report)
STAGE_DESCRIPTIONS = {
    "load": "read and validate the survey folder",
    "preprocess": "IMU resampling, alignment, aiding rows, dead reckoning, line segmentation",
    "build_graph": "the factor graph of every tack",
    "solve": "Gauss-Newton with step control",
    "covariance": "selected marginal covariances: map and track sigmas",
    "line_values": "each line's own along-track values (raw, and with the joint calibration)",
    "staged": "EKF + RTS, along-track gravity, levelling, gridding",
    "products": "map.tif, map.nc, map.csv, track.csv, sensors.csv, summary.json",
    "report": "crossovers, statistics, hold-out, figures, report.html",
    "survey.gpkg": "track lines, crossovers and ties as GeoPackage vectors",
}

SUMMARY_KEYS = {
    "survey": ("survey",),
    "software": ("software", "versions", "dependencies", "version"),
    "settings": ("settings", "processing", "config", "configuration", "options"),
    "solver": ("solver", "solve", "optimizer", "solution"),
    "timing": ("stage_seconds", "wall_time", "wall_times", "timing", "timings", "stage_times",
               "stages"),
    "rejected": ("rejected", "rejections", "outliers"),
}


def pick(summary: Mapping, group: str):
    for key in SUMMARY_KEYS[group]:
        if key in summary and summary[key] not in (None, {}, []):
            return key, summary[key]
    return None, None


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


def quality_table(stats: pd.DataFrame, stage_order: Sequence[str],
                  levelling: Mapping[str, LevellingResult], *, holdout=None, qa=None) -> str:
    """Every stage at a glance (inside the quality box): the hold-out accuracy first, then the
    crossover statistics of each stage, with what each can and cannot say."""
    if not len(stats):
        return ""
    min_dof = getattr(qa, "min_dof", 5)
    labels = {"raw": "raw, each line on its own (rms/√2)",
              "levelled": "raw + least-squares levelling (fit residuals, rms/√2)",
              "adjusted": "adjusted, joint solution (small by construction: no accuracy)"}
    rows = []
    if holdout:
        row = {"stage": "hold-out: each line predicted from the others",
               "crossovers": int(holdout["dg"].d["crossing_id"].nunique())
               if "dg" in holdout and len(holdout["dg"].d) else 0}
        for comp in COMPONENTS:
            h = holdout.get(comp)
            row[f"{comp} ({UNITS[comp]})"] = h.accuracy if h is not None else np.nan
        rows.append(row)
    for stage in stage_order:
        row = {"stage": labels.get(stage, stage), "crossovers": int(stats.loc[(stage, "dg"), "n"])}
        for comp in COMPONENTS:
            v = stats.loc[(stage, comp), "internal_accuracy"]
            if stage == "levelled" and comp in levelling and levelling[comp].dof < min_dof:
                v = np.nan   # (nearly) an exact fit says nothing about accuracy
            row[f"{comp} ({UNITS[comp]})"] = v
        rows.append(row)
    out = H.table(pd.DataFrame(rows).set_index("stage"),
                  formats={f"{c} ({UNITS[c]})": ".3f" for c in COMPONENTS})
    if "levelled" in stage_order and levelling:
        dof = min(r.dof for r in levelling.values())
        out += H.note(f"Levelling: {dof} degree(s) of freedom"
                      + (f" — below {min_dof}: the levelled errors are fit residuals near zero "
                         "by construction, not shown." if dof < min_dof else
                         "; levelled errors are fit residuals and look better the smaller this "
                         "is."))
    return out


def files_table(directory: Path) -> pd.DataFrame:
    """The product files at report time and their sizes (no times: a rerun gives the same
    report; the wall times are in summary.json's ``timing`` block)."""
    rows = []
    for p in sorted(directory.iterdir()):
        if p.is_file() and not p.name.startswith("."):
            rows.append({"file": p.name, "size_kB": p.stat().st_size / 1024.0})
    return pd.DataFrame(rows).set_index("file") if rows else pd.DataFrame()


def header(prod: Products, n_crossings: int) -> tuple[str, str, list[str]]:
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


def build_sections(prod, table, all_stages, stats, stage_order, statement, levelling, per_line,
                   flagged, used_thr, repeats, repeat_stats, rejected, options, kinds, sel_info,
                   figure_html, view3d_note, notes, n_sigma, thresholds, crs_name, computed, *,
                   holdout=None, qa=None):
    """The report's sections in order (a list of :class:`vgrav.reports.html.Section`)."""
    S = []
    summary = prod.summary
    # 1 survey
    body = []
    _, survey = pick(summary, "survey")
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
    ft = files_table(prod.directory)
    if len(ft):
        body.append("<details><summary>Product files</summary>"
                    + H.table(ft, formats={"size_kB": ".1f"}) + "</details>")
    S.append(H.Section("survey", "Survey summary", "".join(body)))

    # 2 settings
    body = []
    key, settings = pick(summary, "settings")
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
    _, software = pick(summary, "software")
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
    known = ({k for g in SUMMARY_KEYS.values() for k in g}
             | {"crossovers", "name", "sensors", "preprocess_log", "time_origin", "ellipsoid",
                "method", "lines_source", "format_version", "contract", "units", "files",
                "stage_order", "timing"})
    other = {k: v for k, v in summary.items() if k not in known}
    if other:
        body.append("<details><summary>Other summary.json entries</summary>"
                    + H.kv_table(other) + "</details>")
    S.append(H.Section("settings", "Processing settings", "".join(body)))

    # 3 solver
    body = []
    key, solver = pick(summary, "solver")
    if isinstance(solver, Mapping):
        flat = {k: v for k, v in solver.items() if k not in ("rejected", "history")}
        body.append(H.kv_table(flat, caption=f"Solver statistics (summary.json '{key}')"))
        history = solver.get("history")
        if isinstance(history, list) and history and all(isinstance(h, Mapping)
                                                         for h in history):
            hist = pd.DataFrame(history)
            cols = [c for c in hist.columns if not str(c).endswith("_s")]
            if "iteration" in cols:
                hist = hist[cols].set_index("iteration")
            else:
                hist = hist[cols]
            body.append(H.table(hist, caption="Solver history, per iteration (cost: half the "
                                              "sum of squared whitened residuals; step: the "
                                              "step length taken; delta_norm: size of the "
                                              "update)", formats={"cost": ".6g", "step": ".3g",
                                                                  "delta_norm": ".3g"}))
    else:
        body.append(H.not_available("Solver statistics (summary.json)"))
    order = summary.get("stage_order")
    if isinstance(order, list) and order:
        tt = pd.DataFrame({"stage": [str(x) for x in order],
                           "what it does": [STAGE_DESCRIPTIONS.get(str(x), "") for x in order]})
        body.append(H.table(tt.set_index("stage"), caption="Processing stages, in order"))
        body.append(H.note("Wall times of every stage are in summary.json's 'timing' block: they "
                           "differ from run to run, so this report does not show them (a rerun "
                           "gives a byte-identical report)."))
    else:
        body.append(H.not_available("Processing stages (summary.json 'stage_order')"))
    S.append(H.Section("solver", "Solver and stages", "".join(body)))

    # 4 rejected
    body = []
    rej = None
    if isinstance(solver, Mapping) and solver.get("rejected") not in (None, {}):
        rej = solver["rejected"]
    if rej is None:
        _, rej = pick(summary, "rejected")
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
    if holdout:
        rows = []
        for comp, h in holdout.items():
            rows.append({"component": comp, "unit": UNITS[comp],
                         "crossings held out": int(h.d["crossing_id"].nunique()) if len(h.d)
                         else 0, "predictions": h.n, "lines": h.n_lines,
                         "lines not testable": h.n_lines_skipped, "rms of misclosures": h.rms,
                         "hold-out accuracy (rms/√2)": h.accuracy})
        body.append(H.table(pd.DataFrame(rows).set_index("component"),
                            caption="Hold-out: each line predicted from the others (docs/"
                                    "reports.md, hold-out)", formats={
                                        "rms of misclosures": ".3f",
                                        "hold-out accuracy (rms/√2)": ".3f"}))
        body.append(H.note(
            "For every line: the other lines are levelled without it (offset per line), the "
            "line's own offset comes from its other crossings, and each of its crossings is "
            "predicted from the other line's levelled value. No number here was fitted to the "
            "crossing it is compared at. A line with one crossing cannot be held out. "
            "Errors common to every line (the absolute level) are invisible to crossovers."))
    body.append(H.note(
        "The adjusted crossover errors of the joint solution are not an accuracy: both passes of "
        "a crossing read the same map nodes and every line's calibration is fitted to that map, "
        "so they are small by construction."))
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
