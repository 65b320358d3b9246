"""The campaign's QA report: crossovers within and between surveys, each survey's level.

A campaign (``vgrav campaign``) writes its merged map to ``OUT/products`` and, with the
back-substitution, each survey's products to ``OUT/surveys/NAME/products``. This report reads
both and writes, into the campaign's products folder:

- ``crossovers.csv``: every crossover of the members' tack and tie lines (lines named
  ``NAME/LINE``), within one survey and between two, at two stages: ``raw`` (each line's own
  EKF values, no survey or campaign coupling) and ``adjusted`` (each line's values with its
  survey's back-substituted biases and attitude: what the campaign makes of it), with
  ``survey_a, survey_b``;
- ``report.html``: the merged map with every survey's tracks, the crossover statistics per
  stage within each survey and for each pair of surveys, each survey's mean crossover error
  against the others (its level relative to the rest of the campaign, raw and adjusted), each
  survey's map level against the merged map, and the merge's own figures (iterations, times).

Like a single survey's adjusted COEs, the adjusted ones measure internal consistency; the
between-survey raw means show how far the surveys' own levels disagree before the merge.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import COMPONENTS, crossover_errors
from vgrav.pipeline.crossovers.crossings import find_crossings
from vgrav.reports import html as H
from vgrav.reports.products import (
    _stage_track,
    project_track,
    read_lines,
    read_map,
    read_summary,
    read_track,
)
from vgrav.reports.report import _update_summary
from vgrav.reports.statistics import summarize

__all__ = ["CampaignReport", "build_campaign_report", "campaign_tracks", "pair_statistics"]

log = logging.getLogger(__name__)

#: the line kinds whose crossings are crossovers
LINE_KINDS = ("tack", "tie")
#: separator of survey and line in a campaign line id
SEP = "/"
#: track rows drawn per survey on the map figure (decimated)
MAP_TRACK_POINTS = 4000
UNITS = {"dg": "mGal", "xi": "arcsec", "eta": "arcsec"}


class CampaignReport:
    """What :func:`build_campaign_report` wrote and found."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def campaign_tracks(surveys_dir: Path, members: list[str], crs) -> dict[str, pd.DataFrame]:
    """Each member's back-substituted track (tack and tie rows), projected to ``crs``, with
    campaign line ids ``NAME/LINE``; members without products are left out."""
    tracks = {}
    for name in members:
        prod = Path(surveys_dir) / name / "products"
        if not (prod / "track.csv").is_file():
            continue
        track = read_track(prod / "track.csv")
        kinds = None
        if (prod / "lines.csv").is_file():
            lines = read_lines(prod / "lines.csv")
            kinds = dict(zip(lines["line_id"].astype(str), lines["kind"], strict=True))
        if kinds is not None:
            keep = track["line_id"].astype(str).map(kinds).isin(LINE_KINDS).to_numpy()
            track = track.loc[keep].reset_index(drop=True)
        track = project_track(track, crs)
        track["survey"] = name
        track["line_id"] = (name + SEP + track["line_id"].astype(str)).astype("string")
        tracks[name] = track
    return tracks


def _survey_of(line_ids: pd.Series) -> np.ndarray:
    return line_ids.astype(str).str.split(SEP, n=1).str[0].to_numpy()


def pair_statistics(table: pd.DataFrame) -> pd.DataFrame:
    """Crossover statistics per stage and survey pair (``A`` with itself: within A).

    Columns ``stage, survey_a, survey_b, n`` and per component ``<c>_mean, <c>_rms``; the
    pair is sorted so that ``survey_a <= survey_b`` and the mean's sign follows (a - b).
    """
    rows = []
    if not len(table):
        return pd.DataFrame(rows)
    a, b = table["survey_a"].to_numpy(str), table["survey_b"].to_numpy(str)
    flip = a > b
    lo, hi = np.where(flip, b, a), np.where(flip, a, b)
    sign = np.where(flip, -1.0, 1.0)
    for stage in pd.unique(table["stage"]):
        in_stage = (table["stage"] == stage).to_numpy()
        for pa, pb in sorted(set(zip(lo[in_stage], hi[in_stage], strict=True))):
            m = in_stage & (lo == pa) & (hi == pb)
            row = {"stage": stage, "survey_a": pa, "survey_b": pb,
                   "kind": "within" if pa == pb else "between", "n": int(m.sum())}
            for c in COMPONENTS:
                s = summarize(sign[m] * table[f"coe_{c}"].to_numpy(float)[m])
                row[f"{c}_mean"], row[f"{c}_rms"] = s["mean"], s["rms"]
            rows.append(row)
    return pd.DataFrame(rows)


def survey_offsets(table: pd.DataFrame, members: list[str]) -> pd.DataFrame:
    """Each survey's mean crossover error against the other surveys (its value minus
    theirs) per stage: the survey's level relative to the rest of the campaign."""
    rows = []
    between = table[table["survey_a"] != table["survey_b"]]
    for stage in pd.unique(table["stage"]) if len(table) else []:
        sub = between[between["stage"] == stage]
        for name in members:
            as_a = (sub["survey_a"] == name).to_numpy()
            as_b = (sub["survey_b"] == name).to_numpy()
            row = {"survey": name, "stage": stage, "n": int(as_a.sum() + as_b.sum())}
            for c in COMPONENTS:
                v = sub[f"coe_{c}"].to_numpy(float)
                vals = np.r_[v[as_a], -v[as_b]]
                s = summarize(vals)
                row[f"{c}_mean"] = s["mean"]
                row[f"{c}_sem"] = (s["std"] / np.sqrt(s["n"])) if s["n"] > 1 else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def find_campaign_crossovers(tracks: Mapping[str, pd.DataFrame], options: Mapping
                             ) -> pd.DataFrame:
    """Crossovers of every pair of lines of the members' tracks at the raw and adjusted
    stages, with ``survey_a, survey_b``. The time axis of each survey is its own: the
    crossing search runs on ``t`` offset per survey so that lines of different surveys never
    share an instant (``min_dt`` applies within a survey only)."""
    if not tracks:
        return pd.DataFrame()
    parts, stages_raw, stages_adj = [], [], []
    starts, offset = {}, 0.0
    for name, track in tracks.items():
        starts[name] = offset
        t = track.copy()
        t["t"] = t["t"].to_numpy(float) + offset
        offset = float(t["t"].max()) + 1e6
        parts.append(t)
        for suffix, acc in (("raw", stages_raw), ("line", stages_adj)):
            st, _ = _stage_track(t, suffix, "track.csv")
            if st is not None:
                acc.append(st)
    all_rows = pd.concat(parts, ignore_index=True)
    cross = find_crossings(all_rows["t"], all_rows["x"], all_rows["y"], all_rows["line_id"],
                           lat=all_rows["lat"], lon=all_rows["lon"], **options)
    stages = {}
    if len(stages_raw) == len(parts):
        stages["raw"] = pd.concat(stages_raw, ignore_index=True)
    if len(stages_adj) == len(parts):
        stages["adjusted"] = pd.concat(stages_adj, ignore_index=True)
    else:
        stages["adjusted"] = all_rows[["t", "line_id", *COMPONENTS]]
    table = crossover_errors(cross, stages)
    table["survey_a"] = _survey_of(table["line_a"])
    table["survey_b"] = _survey_of(table["line_b"])
    # back to each survey's own times
    table["t_a"] = table["t_a"] - table["survey_a"].map(starts).to_numpy(float)
    table["t_b"] = table["t_b"] - table["survey_b"].map(starts).to_numpy(float)
    return table


def _track_xy(tracks: Mapping[str, pd.DataFrame]) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for track in tracks.values():
        step = max(1, len(track) // MAP_TRACK_POINTS)
        for _, rows in track.groupby("line_id", sort=False).indices.items():
            sel = rows[::step]
            xs.append(np.r_[track["x"].to_numpy(float)[sel], np.nan])
            ys.append(np.r_[track["y"].to_numpy(float)[sel], np.nan])
    if not xs:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(xs), np.concatenate(ys)


def _survey_table(summary: dict) -> pd.DataFrame:
    rows = []
    for name, s in summary.get("surveys", {}).items():
        rel = s.get("relative_to_campaign", {})
        row = {"survey": name, "solved": name in summary.get("solved", []),
               "iterations": s.get("iterations"), "keyframes": s.get("n_keyframes"),
               "covered nodes": s.get("covered_nodes"),
               "solve (s)": s.get("solve_s")}
        for c in COMPONENTS:
            r = rel.get(c, {})
            row[f"{c} alone - merged"] = r.get("mean_minus_campaign")
            row[f"{c} sigma merged/alone"] = r.get("sigma_ratio_median")
        rows.append(row)
    return pd.DataFrame(rows)


def _figures(grid, tracks, table, crs_name: str) -> list[str]:
    from vgrav.reports.figures import crossover_map_figure, map_figure, to_png

    xy = _track_xy(tracks)
    out = []
    if grid is not None:
        out.append(H.figure(to_png(map_figure(grid, track_xy=xy, crs_name=crs_name)),
                            caption="The merged map (top) and its 1-sigma (bottom), with every "
                                    "survey's tack and tie lines.", alt="merged map",
                            number=1))
    between = table[table["survey_a"] != table["survey_b"]] if len(table) else table
    if len(between):
        fig = crossover_map_figure(between, track_xy=xy, crs_name=crs_name)
        out.append(H.figure(to_png(fig), caption="Crossover errors between surveys (survey "
                                                 "a minus survey b), raw and adjusted.",
                            alt="crossover errors between surveys", number=len(out) + 1))
    return out


def build_campaign_report(products_dir: str | Path, surveys_dir: str | Path, *,
                          options: Mapping | None = None, write_summary: bool = True
                          ) -> CampaignReport:
    """Write crossovers.csv and report.html of a campaign into ``products_dir`` (which holds
    its summary.json and map); the members' products are read from ``surveys_dir``.

    ``options`` are :func:`~vgrav.pipeline.crossovers.crossings.find_crossings` options
    (default: its own). With ``write_summary`` the statistics are added to summary.json as
    ``crossovers`` and the report's time as ``timing.report_seconds``, as
    :func:`vgrav.reports.report.build_report` does for one survey.
    """
    from vgrav.pipeline.products.files import CROSSOVERS_CSV

    t0 = time.perf_counter()
    products_dir = Path(products_dir)
    summary = read_summary(products_dir / "summary.json")
    grid = read_map(products_dir)
    crs = grid.crs if grid is not None else summary["layout"]["crs"]
    members = list(summary.get("members", []))
    tracks = campaign_tracks(Path(surveys_dir), members, crs)
    table = find_campaign_crossovers(tracks, dict(options or {}))
    pairs = pair_statistics(table)
    offsets = survey_offsets(table, members) if len(table) else pd.DataFrame()
    table.to_csv(products_dir / CROSSOVERS_CSV, index=False, float_format="%.6g")
    sections = [
        H.Section("surveys", "Surveys and their level against the merged map",
                  H.table(_survey_table(summary), index=False, digits=3)
                  + H.note("'alone - merged': the mean over the survey's covered nodes of "
                           "its own map (its data with the campaign prior) minus the merged "
                           "map; 'sigma merged/alone': the median ratio of the sigmas there.")),
        H.Section("crossovers", "Crossovers within and between surveys",
                  (H.table(pairs, index=False, digits=3) if len(pairs)
                   else H.not_available("crossovers", "no two tack or tie lines cross"))
                  + H.note("raw: each line's own values; adjusted: with its survey's "
                           "back-substituted biases and attitude. Means are survey_a minus "
                           "survey_b (mGal, arcsec).")),
        H.Section("levels", "Each survey against the others at their crossovers",
                  (H.table(offsets, index=False, digits=3) if len(offsets)
                   else H.not_available("between-survey crossovers"))
                  + H.note("Mean crossover error of the survey minus the other surveys and "
                           "its standard error: the survey's level relative to the rest of "
                           "the campaign, before (raw) and after (adjusted) the merge.")),
        H.Section("figures", "Maps", "".join(_figures(grid, tracks, table,
                                                       str(getattr(crs, "name", crs))))),
        H.Section("merge", "The merge",
                  H.kv_table({"back-substitution": summary.get("back_substitution", {}),
                              "level": summary.get("field_model", {}).get("level", {}),
                              "stage seconds": summary.get("timing", {}).get(
                                  "stage_seconds", {})})),
    ]
    n_between = int((table["survey_a"] != table["survey_b"]).sum() / max(
        1, table["stage"].nunique())) if len(table) else 0
    n_all = int(len(table) / max(1, table["stage"].nunique())) if len(table) else 0
    quality = (f"<div class=\"quality\"><p class=\"statement\">{n_all} crossovers, "
               f"{n_between} of them between surveys</p></div>")
    text = H.render_document(title=f"Campaign {summary.get('campaign', '')}",
                             kicker="vgrav campaign report",
                             meta=[f"members: {', '.join(members)}"], quality_html=quality,
                             sections=sections, footer="vgrav")
    H.write_html(products_dir / "report.html", text)
    seconds = time.perf_counter() - t0
    block = {"n": n_all, "n_between": n_between,
             "pairs": pairs.to_dict(orient="records"),
             "survey_offsets": offsets.to_dict(orient="records")}
    if write_summary:  # as the single survey's report: crossovers and timing.report_seconds
        _update_summary(products_dir / "summary.json", block, {"total": seconds})
    log.info("campaign report: %d crossovers (%d between surveys) in %.1f s", n_all,
             n_between, seconds)
    return CampaignReport(table=table, pairs=pairs, offsets=offsets, block=block,
                          seconds=seconds)
