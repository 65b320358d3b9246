"""vgrav export x2sys: the files GMT's x2sys needs, and (with GMT installed) its crossovers
agree with crossovers.csv."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest
from helpers.synthetic_products import make_products

from vgrav.pipeline.cli import main as cli_main
from vgrav.pipeline.export import export_x2sys
from vgrav.reports.report import build_report
from vgrav.surveys.errors import InputError


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    base = tmp_path_factory.mktemp("x2sys")
    make_products(base / "products", n_tacks=3, n_ties=2, repeat_first=False)
    build_report(base / "products", figures=False)
    files = export_x2sys(base / "products", base / "x2sys")
    return base, files


def test_definition_and_track_files(exported):
    base, files = exported
    # tacks and ties only (the synthetic survey's ties are L01, L02; X01, X02 are transits)
    assert sorted(f.name for f in files) == ["L01.vgx", "L02.vgx", "T01.vgx", "T02.vgx",
                                             "T03.vgx"]
    definition = (base / "x2sys" / "VGRAV.def").read_text().splitlines()
    names = [line.split("\t")[0] for line in definition if not line.startswith("#")]
    assert names[:3] == ["time", "lon", "lat"] and "dg_raw" in names
    table = np.loadtxt(files[0], skiprows=1)
    track = pd.read_csv(base / "products" / "track.csv", dtype={"line_id": str})
    t01 = track[track["line_id"] == "L01"]
    # absolute time: 2026-06-01T00:00:00Z is 1780272000 s after 1970-01-01T00:00:00Z
    np.testing.assert_allclose(table[:, 0], t01["t"].to_numpy() + 1780272000.0, atol=1e-6)
    np.testing.assert_allclose(table[:, 1], t01["lon"].to_numpy(), atol=1e-10)
    assert "x2sys_cross" in (base / "x2sys" / "x2sys.sh").read_text()


def test_bad_input_is_one_line(tmp_path, exported, capsys):
    base, _ = exported
    with pytest.raises(InputError, match="not an empty folder"):
        export_x2sys(base / "products", base / "x2sys")
    assert cli_main(["export", "x2sys", str(tmp_path / "nothing"), str(tmp_path / "o")]) == 2
    assert "neither a products folder" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("gmt") is None, reason="GMT is not installed")
def test_gmt_x2sys_cross_reproduces_crossovers_csv(exported, tmp_path):
    base, _ = exported
    env = {"X2SYS_HOME": str(tmp_path / "home"), "PATH": shutil.os.environ["PATH"],
           "HOME": str(tmp_path)}
    run = subprocess.run(["sh", str(base / "x2sys" / "x2sys.sh")], capture_output=True,
                         text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    lines = [line for line in run.stdout.splitlines() if line and line[0] not in "#>"]
    header = next(line for line in run.stdout.splitlines() if line.startswith("# lon"))
    cols = header[2:].split("\t")
    rows = [dict(zip(cols, line.split("\t"), strict=True)) for line in lines]
    ours = pd.read_csv(base / "products" / "crossovers.csv", dtype={"line_a": str, "line_b": str})
    raw = ours[(ours["stage"] == "raw") & (ours["line_a"] != ours["line_b"])]
    # every x2sys crossover is one of vgrav's, with the same error to 1e-5 mGal; x2sys may miss
    # a crossing exactly through a vertex of the synthetic survey's regular track (vgrav counts
    # it once: docs/reports.md), never more
    assert len(raw) - 1 <= len(rows) <= len(raw)
    lon, lat = raw["lon"].to_numpy(), raw["lat"].to_numpy()
    for r in rows:
        k = int(np.argmin(np.hypot(lon - float(r["lon"]), lat - float(r["lat"]))))
        assert abs(lon[k] - float(r["lon"])) < 1e-7 and abs(lat[k] - float(r["lat"])) < 1e-7
        for comp in ("dg", "xi", "eta"):
            assert abs(abs(float(r[f"{comp}_raw_X"])) - abs(raw[f"coe_{comp}"].iloc[k])) < 1e-5
