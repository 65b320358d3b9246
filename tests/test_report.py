"""build_report and `vgrav report` on synthetic products folders."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline.cli import main as cli_main
from vgrav.reports.crossovers_csv import read_crossovers
from vgrav.reports.report import build_report
from vgrav.surveys.columns import CROSSOVERS
from vgrav.surveys.errors import InputError

sys.path.insert(0, str(Path(__file__).parent))
from helpers.synthetic_products import SMALL, make_products, shared_full_report

from vgrav.reports.view3d import pyvista_available


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    """The session's full report (figures, 3D when available)."""
    return shared_full_report(tmp_path_factory)


def test_products_written_and_summary_updated(full_report):
    survey, result = full_report
    d = survey.directory
    assert result.html_path == d / "report.html" and result.html_path.stat().st_size > 10_000
    table = read_crossovers(d / "crossovers.csv")
    header = (d / "crossovers.csv").read_text().splitlines()[0].split(",")
    assert header[:len(CROSSOVERS)] == list(CROSSOVERS)
    # 2 ties across 4 tacks and the repeat tack; the turns, transits and surfacing take no part
    assert table["crossing_id"].nunique() == 10
    assert set(table["stage"]) == {"raw", "adjusted"}
    summary = json.loads((d / "summary.json").read_text())
    # the run's keys are kept, the crossovers key is added
    assert summary["solver"]["iterations"] == 7
    xo = summary["crossovers"]
    assert xo["n_crossings"] == 10
    assert xo["statistics"]["adjusted"]["dg"]["n"] == 10
    assert xo["quality_statement"] == result.quality_statement
    assert xo["internal_accuracy"]["dg"] == pytest.approx(
        result.statistics.loc[("adjusted", "dg"), "rms"] / np.sqrt(2))
    # wall times only in the timing block (the rest is byte-identical on a rerun)
    assert summary["timing"]["report_seconds"]["total"] > 0
    assert "wall_time_s" not in xo and "generated" not in xo
    # written products are readable by others, no temporary files left
    assert (d / "report.html").stat().st_mode & 0o044 == 0o044
    assert not [p for p in d.iterdir() if p.name.startswith(".")]


def test_statistics_reflect_the_synthetic_errors(full_report):
    _, result = full_report
    st = result.statistics
    # adjusted: truth + 0.05 white noise on both passes: COE rms ~ 0.05 * sqrt(2)
    assert 0.02 < st.loc[("adjusted", "dg"), "rms"] < 0.15
    # raw lines carry offsets of ~1.5 mGal and drifts: much worse; levelling removes them
    assert st.loc[("raw", "dg"), "rms"] > 5 * st.loc[("adjusted", "dg"), "rms"]
    lev = result.table[result.table.stage == "levelled"]
    assert np.sqrt(np.mean(lev.coe_dg ** 2)) < 0.3 * st.loc[("raw", "dg"), "rms"]
    # ... but with 10 crossovers and a drift per line its degrees of freedom are too few for
    # levelled statistics: not shown (they are fit residuals near zero)
    assert np.isnan(st.loc[("levelled", "dg"), "rms"])
    # the headline is the hold-out, never the adjusted stage's internal accuracy
    text = result.quality_statement
    assert text.startswith("Hold-out accuracy ") and "at 10 crossings" in text
    assert f"{st.loc[('adjusted', 'dg'), 'internal_accuracy']:.2f}" not in text
    # the COE values equal the difference of the along-track values at the crossing
    adj = result.table[result.table.stage == "adjusted"]
    np.testing.assert_allclose(adj.coe_dg, adj.dg_a - adj.dg_b)


def test_report_html_sections_and_self_contained(full_report):
    _, result = full_report
    html = result.html_path.read_text()
    for title in ("Survey summary", "Processing settings", "Solver and stages",
                  "Rejected measurements", "Crossover statistics", "Figures",
                  "Notes and definitions"):
        assert f". {title}</h2>" in html
    assert "Hold-out accuracy" in html and "at 10 crossings" in html
    assert "not an accuracy" in html
    n_3d = 1 if "3D view: the solved trajectory" in html else 0
    # maps, crossover map, histograms, sensors, residuals; 3D; stacked tacks and ties; 2 details
    assert html.count("data:image/png;base64,") == 5 + n_3d + 2 + 2
    assert "detailed profiles for 2 of 7 lines" in html
    assert "Profiles of all 5 tack line(s)" in html and "Profiles of all 2 tie line(s)" in html
    assert "<script" not in html
    assert "http://" not in html and "https://" not in html
    assert "Repeated lines" in html and "T01R" in html
    assert "viewport" in html
    if not pyvista_available():
        assert "3D view: not available (pyvista is not installed" in html
    elif "3D view: the solved trajectory" not in html:
        assert "3D view: not available (the 3D rendering failed" in html


def test_missing_products_say_not_available(tmp_path):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False,
                  write_residuals=False, write_summary=False)
    result = build_report(tmp_path, figures=False)
    html = result.html_path.read_text()
    for what in ("Survey description (summary.json &#x27;survey&#x27;): not available",
                 "Processing settings (summary.json): not available",
                 "Solver statistics (summary.json): not available",
                 "Processing stages (summary.json &#x27;stage_order&#x27;): not available",
                 "Rejected measurements (summary.json or residuals.csv): not available"):
        assert what in html
    # summary.json is created with the crossovers key only
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert list(summary) == ["crossovers", "timing"]


def test_no_raw_stage_and_no_lines_csv(tmp_path):
    make_products(tmp_path, **SMALL, write_lines=False, write_map=False, write_sensors=False,
                  write_residuals=False)
    track = pd.read_csv(tmp_path / "track.csv").drop(columns=["dg_raw", "xi_raw", "eta_raw"])
    track.to_csv(tmp_path / "track.csv", index=False)
    result = build_report(tmp_path, figures=False)
    assert set(result.table["stage"]) == {"adjusted"}
    assert any("no lines.csv" in n for n in result.notes)
    html = result.html_path.read_text()
    assert "raw (per-line) values" in html and "not available" in html
    # without kinds every labelled line takes part: the turns now cross the ties too
    assert result.crossovers_section["n_crossings"] > 10


def test_separate_raw_track_file(tmp_path):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    track = pd.read_csv(tmp_path / "track.csv")
    raw = track[["t", "line_id", "dg_raw", "xi_raw", "eta_raw"]].rename(
        columns=lambda c: c.removesuffix("_raw"))
    raw.to_csv(tmp_path / "track_raw.csv", index=False)
    track.drop(columns=["dg_raw", "xi_raw", "eta_raw"]).to_csv(tmp_path / "track.csv",
                                                               index=False)
    result = build_report(tmp_path, figures=False)
    assert set(result.table["stage"]) == {"raw", "levelled", "adjusted"}
    assert result.crossovers_section["settings"]["raw_source"] == "track_raw.csv"


def test_existing_crossovers_csv_is_used_unless_recomputed(tmp_path):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    build_report(tmp_path, figures=False)
    path = tmp_path / "crossovers.csv"
    table = pd.read_csv(path)
    table.loc[table.stage == "adjusted", "coe_dg"] = 7.0
    table.to_csv(path, index=False)
    result = build_report(tmp_path, figures=False)
    assert result.statistics.loc[("adjusted", "dg"), "mean"] == pytest.approx(7.0)
    result = build_report(tmp_path, figures=False, recompute=True)
    assert abs(result.statistics.loc[("adjusted", "dg"), "mean"]) < 0.5
    # only crossovers.csv, no track: the statistics still come out
    (tmp_path / "track.csv").unlink()
    result = build_report(tmp_path, figures=False)
    assert result.crossovers_section["n_crossings"] == 10


def test_threshold_and_options(tmp_path):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    result = build_report(tmp_path, figures=False, threshold={"dg": 1e-6, "xi": 100, "eta": 100})
    flagged = result.crossovers_section["flagged"]
    assert flagged["n"] == 10 and flagged["thresholds"]["dg"] == 1e-6
    result = build_report(tmp_path, figures=False, recompute=True, kinds=("tie",))
    assert result.crossovers_section["n_crossings"] == 0
    assert result.quality_statement.startswith("No crossovers")
    html = result.html_path.read_text()
    assert "Crossover statistics: not available (no crossovers)" in html


def test_bad_input_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not a directory"):
        build_report(tmp_path / "missing")
    with pytest.raises(InputError, match=r"neither track\.csv nor crossovers\.csv"):
        build_report(tmp_path)
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(InputError, match=r"summary\.json: not valid JSON"):
        build_report(tmp_path, figures=False)
    (tmp_path / "summary.json").unlink()
    track = pd.read_csv(tmp_path / "track.csv").astype({"lat": object})
    track.loc[5, "lat"] = "north"
    track.to_csv(tmp_path / "track.csv", index=False)
    with pytest.raises(InputError, match=r"track.csv: row 6, column lat: 'north' is not a number"):
        build_report(tmp_path, figures=False)


def test_failed_report_leaves_previous_files(tmp_path, monkeypatch):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    build_report(tmp_path, figures=False)
    before = (tmp_path / "report.html").read_bytes()
    from vgrav.reports import html as H

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(H, "render_document", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        build_report(tmp_path, figures=False)
    assert (tmp_path / "report.html").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_cli_report(tmp_path, capsys):
    make_products(tmp_path, **SMALL, write_map=False, write_sensors=False, write_residuals=False)
    rc = cli_main(["report", str(tmp_path), "--no-figures", "--threshold-dg", "0.5"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "Hold-out accuracy" in out and "report.html" in out
    assert (tmp_path / "report.html").exists()
    shutil.rmtree(tmp_path / "x", ignore_errors=True)
    rc = cli_main(["report", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "not a directory" in err


def test_reads_what_the_pipeline_products_writer_writes(tmp_path):
    """The report on a folder written by vgrav.pipeline.products.writer.write_products (the run's
    own writer), with the run's summary keys: raw columns as a track extension, lines.csv extra."""
    import pyproj

    from vgrav.factors.grid import MapGrid as PipelineGrid
    from vgrav.pipeline.products.writer import write_products
    from vgrav.pipeline.solution import MapProduct

    src = tmp_path / "src"
    survey = make_products(src, **SMALL)
    grid_tab = pd.read_csv(src / "map.csv")
    xs, ys = np.unique(grid_tab.x), np.unique(grid_tab.y)
    spacing = float(xs[1] - xs[0])
    grid = PipelineGrid(crs=pyproj.CRS.from_epsg(32636), x0=float(xs[0]), y0=float(ys[0]),
                        spacing=spacing, nx=xs.size, ny=ys.size)
    ix = np.rint((grid_tab.x - xs[0]) / spacing).astype(int)
    iy = np.rint((grid_tab.y - ys[0]) / spacing).astype(int)
    bands = {}
    for name in ("dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma"):
        b = np.zeros((ys.size, xs.size))
        b[iy, ix] = grid_tab[name]
        bands[name] = b
    constrained = np.zeros((ys.size, xs.size), bool)
    constrained[iy, ix] = True
    mp = MapProduct(grid=grid, constrained=constrained, reference_depth_m=300.0, **bands)
    out = tmp_path / "products"
    summary = {"survey": "pipeline-writer", "method": "joint",
               "time_origin": "2026-06-01T00:00:00Z",
               "solver": {"iterations": 5, "converged": True}, "rejected": {"dvl": 3},
               "preprocess_log": ["lines from lines.csv"], "lines_source": "lines.csv",
               "settings": {"keyframe_interval": 2.0}, "stage_seconds": {"solve": 12.5},
               "stage_order": ["load", "solve"]}
    write_products(out, map_product=mp, track=survey.track,
                   sensors=pd.read_csv(src / "sensors.csv"), summary=summary,
                   ellipsoid="PZ-90.11", time_origin="2026-06-01T00:00:00Z",
                   residuals=pd.read_csv(src / "residuals.csv"),
                   extra_files={"lines.csv": survey.lines})
    result = build_report(out, figures=False)
    assert result.crossovers_section["n_crossings"] == 10
    assert set(result.table.stage) == {"raw", "levelled", "adjusted"}
    html = result.html_path.read_text()
    assert "Survey pipeline-writer: quality report" in html
    # wall times are not in the report (byte-identical reruns), the stages are
    assert "12.5" not in html and "Processing stages" in html
    assert "lines from lines.csv" in html
    # every section before the figures has its data
    assert "not available" not in html.split("Figures</h2>")[0]
    summary_back = json.loads((out / "summary.json").read_text())
    assert summary_back["format_version"] == 1 and "crossovers" in summary_back
