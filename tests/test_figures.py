"""Figures of the QA report: they render, carry units, and survive gaps in the data."""

from __future__ import annotations

import io
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from vgrav.reports import figures as F
from vgrav.reports import view3d as V
from vgrav.reports.products import MapGrid

sys.path.insert(0, str(Path(__file__).parent))


def _png_ok(png: bytes) -> np.ndarray:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(io.BytesIO(png))
    assert img.shape[0] > 100 and img.shape[1] > 100
    # not a blank canvas
    assert img[..., :3].std() > 0.02
    return img


def _grid(rng):
    x = 500_000.0 + 100.0 * np.arange(40)
    y = 4_800_000.0 + 100.0 * np.arange(30)
    X, Y = np.meshgrid(x, y)
    dg = 3.0 * np.exp(-((X - 502_000) ** 2 + (Y - 4_801_500) ** 2) / 8e5) - 1.0
    bands = {"dg": dg, "xi": 0.01 * (Y - Y.mean()) / 100, "eta": 0.01 * (X - X.mean()) / 100,
             "dg_sigma": 0.1 + rng.uniform(0, 0.1, X.shape), "xi_sigma": np.full(X.shape, 0.4),
             "eta_sigma": np.full(X.shape, 0.4)}
    for b in bands.values():
        b[:5, :5] = np.nan
    return MapGrid(x=x, y=y, bands=bands, crs=None,
                   units={"dg": "mGal", "xi": "arcsec", "eta": "arcsec"})


def _texts(fig) -> str:
    out = []
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_title(loc="left"), ax.get_xlabel(), ax.get_ylabel()]
    return " | ".join(out)


def test_map_figure_panels_units_and_colour_scales(rng):
    grid = _grid(rng)
    fig = F.map_figure(grid, track_xy=(grid.x[5:30], np.full(25, grid.y[15])), crs_name="EPSG:1")
    text = _texts(fig)
    for unit in ("mGal", "arcsec"):
        assert unit in text        # colour bar labels are axes labels of the colour bar axes
    assert "EPSG:1" in text
    images = [im for ax in fig.axes for im in ax.get_images()]
    assert len(images) == 6
    cmaps = [im.get_cmap().name for im in images]
    assert cmaps == ["RdBu_r", "PuOr_r", "PuOr_r", "viridis", "viridis", "viridis"]
    # signed quantities straddling zero are centred on zero
    assert images[0].norm.vcenter == 0.0
    _png_ok(F.to_png(fig))


def test_map_figure_with_missing_bands(rng):
    grid = _grid(rng)
    grid.bands = {"dg": grid.bands["dg"]}
    fig = F.map_figure(grid)
    assert len([im for ax in fig.axes for im in ax.get_images()]) == 1
    _png_ok(F.to_png(fig))


def _coe_table(rng, n=40):
    rows = []
    for stage, scale in (("raw", 2.0), ("levelled", 0.5), ("adjusted", 0.1)):
        for k in range(n):
            rows.append({"stage": stage, "crossing_id": k, "x": 500_000 + 100 * k,
                         "y": 4_800_000 + 50 * (k % 7), "coe_dg": rng.normal(0, scale),
                         "coe_xi": rng.normal(0, scale), "coe_eta": rng.normal(0, scale)})
    return pd.DataFrame(rows)


def test_crossover_map_shares_one_scale_per_component(rng):
    tab = _coe_table(rng)
    fig = F.crossover_map_figure(tab)
    from matplotlib.collections import PathCollection

    scatters = [c for ax in fig.axes for c in ax.collections if isinstance(c, PathCollection)]
    assert len(scatters) == 6
    lims = {(round(s.norm.vmin, 9), round(s.norm.vmax, 9)) for s in scatters[:2]}
    assert len(lims) == 1                                       # raw and adjusted dg alike
    vmin, vmax = next(iter(lims))
    assert vmin == -vmax > 0 or vmin == -vmax
    _png_ok(F.to_png(fig))


def test_histogram_stages_and_empty_component(rng):
    tab = _coe_table(rng)
    tab["coe_eta"] = np.nan
    fig = F.coe_histogram_figure(tab)
    legends = [t.get_text() for ax in fig.axes if ax.get_legend()
               for t in ax.get_legend().get_texts()]
    assert any(t.startswith("raw: rms") for t in legends)
    assert any(t.startswith("adjusted: rms") for t in legends)
    assert "no crossovers" in " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    _png_ok(F.to_png(fig))


def test_profile_sensors_residuals(rng):
    n = 500
    line = pd.DataFrame({"dist": np.linspace(0, 3000, n), "dg": rng.normal(0, 1, n),
                         "xi": rng.normal(0, 1, n), "eta": rng.normal(0, 1, n),
                         "dg_sigma": np.full(n, 0.2)})
    raw = line.assign(dg=line.dg + 1.0)
    fig = F.profile_figure(line, raw=raw, crossings=pd.DataFrame({"dist": [500.0, 2200.0]}),
                           title="line T01 (tack)")
    assert "mGal" in _texts(fig) and "arcsec" in _texts(fig)
    _png_ok(F.to_png(fig, dpi=80))

    t = np.arange(0, 7200, 10.0)
    sensors = pd.DataFrame({"t": t, "accel_bias_x": 5e-5 + t / 3.6e8,
                            "accel_bias_x_sigma": 1e-5, "dvl_scale": 1e-3 + 0 * t,
                            "gyro_bias_z": np.full(t.size, 4.8e-8), "depth_offset": 0.01,
                            "tilt": 0.1})
    fig = F.sensors_figure(sensors, units={"tilt": "deg"})
    text = _texts(fig)
    for unit in ("mGal", "ppm", "deg/h", "SI", "deg"):
        assert f"| {unit} |" in text
    assert "dvl_scale" in text
    assert len([a for a in fig.axes if a.get_visible()]) == 5
    # SI accelerometer bias shown in mGal: 5e-5 m/s^2 is 5 mGal at t = 0
    ax = next(a for a in fig.axes if a.get_title(loc="left") == "accel_bias_x")
    assert ax.lines[0].get_ydata()[0] == pytest.approx(5.0)
    assert F.sensor_display("gyro_bias_x") == (0.0, pytest.approx(206264.80624709636), "deg/h")
    # a scale factor K = 1 + 100 ppm is shown as its error, 100 ppm (not 1000100 ppm); a
    # misalignment in rad in arcsec; its sigma without the offset
    offset, factor, unit = F.sensor_display("dvl_scale", median=1.0001)
    assert (1.0001 - offset) * factor == pytest.approx(100.0) and unit == "ppm"
    assert F.sensor_display("dvl_scale_sigma", median=1e-5)[:2] == (0.0, 1e6)
    assert F.sensor_display("accel_scale_x", median=2e-5) == (0.0, 1e6, "ppm")
    assert F.sensor_display("dvl_misalignment_z")[2] == "arcsec"
    assert F.colour_map("dg", np.array([5.0, 12.0, 20.0])) == F.SEQUENTIAL_CMAP
    assert F.colour_map("dg", np.array([-5.0, 12.0, 20.0])) == "RdBu_r"
    assert F.colour_map("dg_sigma", np.array([0.1, 0.2])) == "viridis"
    _png_ok(F.to_png(fig))

    z = rng.normal(0, 1, 2000)
    rej = np.zeros(2000, bool)
    rej[0:20:2] = True          # even rows are depth
    z[0:20:2] = 9.0
    res = pd.DataFrame({"sensor": np.where(np.arange(2000) % 2, "dvl", "depth"),
                        "normalized": z, "rejected": rej})
    fig = F.residuals_figure(res)
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert any(t.startswith("depth: n=1000, rejected 10") for t in titles)
    _png_ok(F.to_png(fig))


def test_sensor_ticks_plain_offset_mathtext():
    # tick labels are plain text (no mathtext parse per label); the offset keeps "×10⁻⁷"
    t = np.arange(200.0)
    fig = F.sensors_figure(pd.DataFrame({"t": t, "tiny": 1e-7 * np.sin(t / 20)}))
    _png_ok(F.to_png(fig))
    ax = fig.axes[0]
    labels = [lab.get_text() for lab in ax.get_yticklabels() if lab.get_text()]
    assert labels and not any("$" in lab for lab in labels)
    assert ax.yaxis.get_offset_text().get_text().startswith("$\\times")


@pytest.mark.skipif(not V.pyvista_available(), reason="pyvista not installed (optional extra)")
@pytest.mark.parametrize("how", ["raise", "signal", "hang"])
def test_3d_child_failure_costs_only_the_figure(monkeypatch, rng, how):
    import os
    import signal
    import time

    def broken(npz, png):
        if how == "raise":
            print("vtk says no", file=sys.stderr)
            return V.EXIT_RENDER
        if how == "signal":
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(30)

    # the child is forked: it runs the patched function (without fork: the real rendering)
    monkeypatch.setattr(V, "_render_3d_main", broken)
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("the 3D child is forked only where the platform can fork")
    job = V.Render3D(_grid(rng), (np.zeros(3), np.zeros(3), np.zeros(3)), timeout=2.0)
    png, note = job.result()
    assert png is None
    if how == "raise":
        assert job.returncode == V.EXIT_RENDER
        assert note == f"the 3D rendering failed (exit {V.EXIT_RENDER}): vtk says no"
    elif how == "signal":
        assert job.returncode == -signal.SIGKILL and "failed" in note
    else:
        assert note == "the 3D rendering did not finish in 2 s"


def _pool_in_daemon(queue) -> None:
    pool = F.FigurePool()
    res = pd.DataFrame({"sensor": ["a"] * 50, "normalized": np.linspace(-2, 2, 50),
                        "rejected": np.zeros(50, bool)})
    ids = [pool.submit(("residuals_figure", (res,), {}, 40)) for _ in range(3)]
    pngs = pool.results()
    queue.put([pngs[i][:8] for i in ids])


def test_figure_pool_inside_a_daemonic_process():
    # a daemonic process (a dask worker) may not fork multiprocessing children: the figures
    # are drawn in the process itself
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("needs fork")
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_pool_in_daemon, args=(queue,), daemon=True)
    proc.start()
    try:
        assert queue.get(timeout=30) == [b"\x89PNG\r\n\x1a\n"] * 3
    finally:
        proc.join(10)
    assert proc.exitcode == 0


def test_3d_view_without_pyvista_is_a_note(monkeypatch, rng):
    monkeypatch.setattr(V, "pyvista_available", lambda: False)
    png, note = V.render_3d(_grid(rng), (np.zeros(3), np.zeros(3), np.zeros(3)))
    assert png is None and "pyvista is not installed" in note


@pytest.mark.skipif(not V.pyvista_available(), reason="pyvista not installed (optional extra)")
def test_3d_view_renders_off_screen(rng):
    grid = _grid(rng)
    n = 300
    track = (np.linspace(grid.x[2], grid.x[-3], n), np.full(n, grid.y[12]), np.full(n, 300.0))
    job = V.Render3D(grid, track, window=(600, 400))
    png, note = job.result()
    # a scene that cannot be built is our bug; a graphics stack that cannot render (no
    # off-screen OpenGL: an error, a crash by signal or a hang) is the machine's
    assert job.returncode != V.EXIT_SCENE, note
    if png is None:
        pytest.skip(f"pyvista installed but no working off-screen OpenGL here: {note}")
    img = _png_ok(png)
    assert img.shape[:2] == (400, 600)


@pytest.mark.skipif(not V.pyvista_available(), reason="pyvista is not installed")
def test_scene_vtk_for_paraview(tmp_path):
    import pyvista as pv

    x = 500_000.0 + 100.0 * np.arange(6)
    y = 4_800_000.0 + 100.0 * np.arange(4)
    xx, _yy = np.meshgrid(x, y)
    dg = 0.01 * (xx - x[0]) - 3.0
    dg[0, 0] = np.nan
    npz = tmp_path / "scene.npz"
    np.savez(npz, x=x, y=y, v=dg, xi=np.full_like(dg, 2.0), eta=np.full_like(dg, -1.0),
             tx=np.linspace(x[0], x[-1], 50), ty=np.full(50, y[1]), tz=np.full(50, 120.0),
             window=np.array([400, 300]), vex=5.0, ref_depth=120.0, vtk="")
    path = V.write_scene_vtk(npz, tmp_path / "view3d.vtm")
    scene = pv.read(path)
    assert list(scene.keys()) == ["map", "track", "deflection"]
    surface = scene["map"]
    assert surface.n_points == dg.size and surface.bounds[4] == pytest.approx(-120.0)
    np.testing.assert_allclose(surface["dg (mGal)"], dg.ravel(order="F"))
    assert scene["track"].n_points == 50
    # arrows along (eta east, xi north) = (-1, 2): towards the north-west of the nodes
    arrows = scene["deflection"]
    assert arrows.n_points > 0
    direction = arrows.points.mean(axis=0) - np.array([x.mean(), y.mean(), -120.0])
    assert direction[0] < 0 < direction[1]
