"""Products writer and reader: GeoTIFF layout, CSV tables, summary, atomic replacement."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pyproj
import pytest
import rasterio
from rasterio.transform import rowcol, xy

from vgrav.factors.grid import MapGrid
from vgrav.pipeline.products import writer as writer_mod
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.products.writer import write_products
from vgrav.pipeline.solution import MapProduct
from vgrav.surveys.columns import MAP, MAP_BAND_UNITS, MAP_BANDS, TRACK
from vgrav.surveys.errors import InputError

CRS = pyproj.CRS.from_epsg(32636)
NX, NY = 7, 5


def make_map(rng, *, offset: float = 0.0) -> MapProduct:
    grid = MapGrid(CRS, x0=300000.0, y0=6650000.0, spacing=250.0, nx=NX, ny=NY)
    iy, ix = np.mgrid[0:NY, 0:NX]
    # Values exactly representable in float32 that encode the node: a transposed or flipped
    # raster cannot reproduce them.
    bands = {"dg": 100.0 * iy + ix + 0.25 + offset, "xi": -(10.0 * iy + ix) - 0.5,
             "eta": 0.125 * (ix - iy)}
    for name in ("dg", "xi", "eta"):
        bands[f"{name}_sigma"] = rng.uniform(0.1, 2.0, (NY, NX))
    constrained = np.ones((NY, NX), bool)
    constrained[0, 0] = constrained[4, 6] = constrained[2, 3] = False
    return MapProduct(grid=grid, constrained=constrained, reference_depth_m=812.5, **bands)


def make_track(rng, n: int = 40) -> pd.DataFrame:
    frame = pd.DataFrame({name: rng.normal(size=n) for name in TRACK if name != "line_id"})
    frame["t"] = 1000.0 + 0.5 * np.arange(n) + 1e-7  # sub-microsecond part must survive
    frame["lat"] = 60.0 + rng.uniform(-0.01, 0.01, n)
    frame["lon"] = 33.0 + rng.uniform(-0.01, 0.01, n)
    frame["heading"] = rng.uniform(0.0, 360.0, n)
    for name in ("sigma_east", "sigma_north", "sigma_up", "dg_sigma", "xi_sigma", "eta_sigma"):
        frame[name] = rng.uniform(0.1, 3.0, n)
    frame["line_id"] = ["007"] * (n // 2) + ["T2"] * (n - n // 2)
    frame.loc[3, "dg"] = np.nan  # a missing value: written as an empty field
    return frame[list(TRACK)]


def make_sensors() -> pd.DataFrame:
    t = np.array([0.0, 600.0, 1200.0])
    return pd.DataFrame({"t": t, "accel_bias_z": [1.25e-4, 1.5e-4, 1.75e-4],
                         "accel_bias_z_sigma": [1e-6, 2e-6, 3e-6],
                         "dvl_scale": [1.000123456789, 1.000123456789, 1.0001],
                         "dvl_scale_sigma": [1e-5, 1e-5, 1e-5]})


def write(out, rng, **kwargs):
    args = {"map_product": make_map(rng), "track": make_track(rng), "sensors": make_sensors(),
            "summary": {"survey": {"name": "unit"}, "rms": np.float64(0.5), "bad": math.nan,
                        "iterations": np.int64(7), "stages": {"solve": 1.5}},
            "ellipsoid": "PZ-90.11", "time_origin": "2026-06-01T00:00:00Z"}
    args.update(kwargs)
    return write_products(out, **args), args


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_map_tif_layout(tmp_path, rng):
    paths, args = write(tmp_path / "products", rng)
    mp = args["map_product"]
    with rasterio.open(paths["map.tif"]) as ds:
        assert ds.crs.to_epsg() == 32636
        assert (ds.width, ds.height, ds.count) == (NX, NY, 6)
        assert ds.dtypes == ("float32",) * 6
        assert math.isnan(ds.nodata)
        assert ds.descriptions == MAP_BANDS
        for i, name in enumerate(MAP_BANDS, start=1):
            assert ds.tags(i)["units"] == MAP_BAND_UNITS[name]
        assert ds.units == tuple(MAP_BAND_UNITS[n] for n in MAP_BANDS)
        tags = ds.tags()
        assert float(tags["reference_depth_m"]) == 812.5
        assert tags["ellipsoid"] == "PZ-90.11"
        assert tags["time_origin"] == "2026-06-01T00:00:00Z"
        assert tags["AREA_OR_POINT"] == "Area"
        data = ds.read()
        xn, yn = mp.grid.node_xy()
        iy, ix = np.divmod(np.arange(mp.grid.n_nodes), NX)
        # Each node lands in the pixel whose centre is the node: row 0 is the north row.
        rows, cols = rowcol(ds.transform, xn, yn)
        np.testing.assert_array_equal(rows, NY - 1 - iy)
        np.testing.assert_array_equal(cols, ix)
        cx, cy = xy(ds.transform, rows, cols)
        np.testing.assert_allclose(cx, xn, atol=1e-6)
        np.testing.assert_allclose(cy, yn, atol=1e-6)
        # GDAL's own point sampling at the node coordinates returns the node's values.
        sampled = np.array(list(ds.sample(zip(xn, yn, strict=True))))
    for b, name in enumerate(MAP_BANDS):
        expected = mp.band(name).ravel().astype(np.float32)
        np.testing.assert_array_equal(sampled[:, b], expected)
        np.testing.assert_array_equal(data[b][::-1].ravel(), expected)
    assert np.isnan(sampled[0, 0])  # node (0, 0) is not constrained


def test_map_csv(tmp_path, rng):
    paths, args = write(tmp_path / "products", rng)
    mp = args["map_product"]
    text = paths["map.csv"].read_text()
    frame = pd.read_csv(paths["map.csv"])
    assert tuple(frame.columns) == MAP
    assert len(frame) == int(mp.constrained.sum()) == NX * NY - 3
    assert all(pd.api.types.is_float_dtype(frame[c]) for c in MAP)  # no units in the cells
    assert "mGal" not in text and "arcsec" not in text
    flat = np.flatnonzero(mp.constrained.ravel())
    xn, yn = mp.grid.node_xy()
    np.testing.assert_array_equal(frame["x"], xn[flat])
    np.testing.assert_array_equal(frame["y"], yn[flat])
    lon, lat = pyproj.Transformer.from_crs(32636, 4326, always_xy=True).transform(xn[flat],
                                                                                   yn[flat])
    np.testing.assert_allclose(frame["lon"], lon, atol=1e-9, rtol=0)
    np.testing.assert_allclose(frame["lat"], lat, atol=1e-9, rtol=0)
    for name in MAP_BANDS:
        np.testing.assert_allclose(frame[name], getattr(mp, name).ravel()[flat], atol=6e-6,
                                   rtol=0)


def test_round_trip_through_reader(tmp_path, rng):
    paths, args = write(tmp_path / "products", rng)
    got = read_products(tmp_path / "products")
    mp = args["map_product"]
    g, h = got.map.grid, mp.grid
    assert (g.x0, g.y0, g.spacing, g.nx, g.ny) == (h.x0, h.y0, h.spacing, h.nx, h.ny)
    assert g.crs == h.crs
    np.testing.assert_array_equal(got.map.constrained, mp.constrained)
    for name in MAP_BANDS:
        np.testing.assert_array_equal(got.map.band(name),
                                      mp.band(name).astype(np.float32).astype(float))
    assert got.map.reference_depth_m == 812.5
    assert (got.ellipsoid, got.time_origin) == ("PZ-90.11", "2026-06-01T00:00:00Z")

    track = args["track"]
    assert tuple(got.track.columns) == TRACK
    assert list(got.track["line_id"]) == list(track["line_id"])  # "007" stays text
    for name, tol in (("t", 1e-9), ("lat", 1e-10), ("lon", 1e-10), ("h", 1e-4),
                      ("roll", 1e-8), ("heading", 1e-8), ("dg", 1e-5), ("sigma_east", 1e-4)):
        np.testing.assert_allclose(got.track[name], track[name], atol=tol / 2 * 1.0001, rtol=0)
    assert np.isnan(got.track.loc[3, "dg"])
    assert "1000.000000100" in paths["track.csv"].read_text()

    pd.testing.assert_frame_equal(got.sensors, make_sensors(), rtol=1e-12)
    summary = got.summary
    assert summary["survey"] == {"name": "unit"}
    assert summary["rms"] == 0.5 and summary["bad"] is None and summary["iterations"] == 7
    assert summary["format_version"] == 1
    for key in ("vgrav", "gtsam", "numpy", "pandas", "pyproj", "rasterio", "pygeodesy", "gsw",
                "python", "proj", "gdal"):
        assert summary["software"][key]
    assert summary["software"]["numpy"] == np.__version__
    assert got.residuals is None


def test_residuals_and_extra_files(tmp_path, rng):
    residuals = pd.DataFrame({"t": [5.0, 1.0, 5.0], "sensor": ["dvl", "gnss", "depth"],
                              "line_id": ["L1", None, "L1"], "residual": [0.01, -2.5, 1e-3],
                              "normalized": [3.3, -0.5, 0.1], "rejected": [True, False, False]})
    paths, _ = write(tmp_path / "p", rng, residuals=residuals,
                     extra_files={"notes.txt": "hello\n", "blob.bin": b"\x00\x01",
                                  "table.csv": pd.DataFrame({"a": [0.1]}),
                                  "made.txt": lambda p: p.write_text("by callable")})
    text = paths["residuals.csv"].read_text().splitlines()
    assert text[0] == "t,sensor,line_id,residual,normalized,rejected"
    assert text[1].startswith("1.000000000,gnss,,-2.5,-0.5,0")  # sorted by t (stable)
    assert text[2].startswith("5.000000000,dvl,L1,0.01,3.3,1")
    assert (tmp_path / "p" / "notes.txt").read_text() == "hello\n"
    assert (tmp_path / "p" / "blob.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "p" / "made.txt").read_text() == "by callable"
    got = read_products(tmp_path / "p")
    assert list(got.residuals["sensor"]) == ["gnss", "dvl", "depth"]
    with pytest.raises(ValueError, match="standard product"):
        write(tmp_path / "q", rng, extra_files={"map.csv": "x"})
    assert not (tmp_path / "q").exists()


def _hidden(parent):
    return [p.name for p in parent.iterdir() if p.name.startswith(".")]


def test_failure_mid_write_keeps_previous_products(tmp_path, rng, monkeypatch):
    out = tmp_path / "products"
    write(out, rng)
    (out / "report.html").write_text("old report")
    before = snapshot(out)

    real = writer_mod._write_csv

    def failing(path, frame, formats):
        if path.name == "track.csv":  # map.tif and map.csv of the new set already exist
            raise OSError("disk full (simulated)")
        real(path, frame, formats)

    monkeypatch.setattr(writer_mod, "_write_csv", failing)
    new_map = make_map(rng, offset=5.0)
    with pytest.raises(OSError, match="simulated"):
        write(out, rng, map_product=new_map)
    assert snapshot(out) == before
    assert _hidden(tmp_path) == []

    # A first run that fails leaves nothing at all.
    with pytest.raises(OSError, match="simulated"):
        write(tmp_path / "fresh", rng)
    assert not (tmp_path / "fresh").exists()
    assert _hidden(tmp_path) == []

    # A complete run replaces the whole set: the old report goes with the old products.
    monkeypatch.setattr(writer_mod, "_write_csv", real)
    write(out, rng, map_product=new_map)
    assert not (out / "report.html").exists()
    assert read_products(out).map.dg[1, 1] == new_map.dg[1, 1]
    assert _hidden(tmp_path) == []


def test_refuses_to_replace_a_foreign_folder(tmp_path, rng):
    foreign = tmp_path / "home"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="not a vgrav products folder"):
        write(foreign, rng)
    assert snapshot(foreign) == {"thesis.tex": b"precious"}
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        write(a_file, rng)
    empty = tmp_path / "empty"
    empty.mkdir()
    write(empty, rng)
    assert (empty / "summary.json").is_file()


def test_contract_violations_write_nothing(tmp_path, rng):
    out = tmp_path / "p"
    with pytest.raises(ValueError, match="missing column"):
        write(out, rng, track=make_track(rng).drop(columns=["sigma_up"]))
    bad_t = make_track(rng)
    bad_t.loc[5, "t"] = bad_t.loc[4, "t"]
    with pytest.raises(ValueError, match="strictly increasing"):
        write(out, rng, track=bad_t)
    with pytest.raises(ValueError, match="no 'gyro_sigma'"):
        write(out, rng, sensors=make_sensors().assign(gyro=1.0))
    with pytest.raises(ValueError, match="ellipsoid"):
        write(out, rng, ellipsoid="Krassowsky")
    with pytest.raises(ValueError, match="time_origin"):
        write(out, rng, time_origin="yesterday")
    with pytest.raises(ValueError, match="not JSON serialisable"):
        write(out, rng, summary={"x": object()})
    assert not out.exists()
    grid = make_map(rng).grid
    with pytest.raises(ValueError, match="not finite at 1 constrained"):
        dg = np.zeros((NY, NX))
        dg[1, 2] = np.nan
        MapProduct(grid=grid, dg=dg, xi=dg * 0, eta=dg * 0, dg_sigma=dg * 0 + 1,
                   xi_sigma=np.ones((NY, NX)), eta_sigma=np.ones((NY, NX)),
                   constrained=np.ones((NY, NX), bool), reference_depth_m=0.0)
    with pytest.raises(ValueError, match="shape"):
        MapProduct(grid=grid, dg=np.zeros((NX, NY)), xi=np.zeros((NY, NX)),
                   eta=np.zeros((NY, NX)), dg_sigma=np.zeros((NY, NX)),
                   xi_sigma=np.zeros((NY, NX)), eta_sigma=np.zeros((NY, NX)),
                   constrained=np.ones((NY, NX), bool), reference_depth_m=0.0)


def test_heading_written_in_range(tmp_path, rng):
    track = make_track(rng)
    track.loc[0, "heading"] = 360.0 - 1e-10
    track.loc[1, "heading"] = -90.0
    write(tmp_path / "p", rng, track=track)
    got = read_products(tmp_path / "p").track["heading"]
    assert got[0] == 0.0 and got[1] == 270.0
    assert ((got >= 0) & (got < 360)).all()


def test_reader_reports_bad_folders(tmp_path, rng):
    with pytest.raises(InputError, match="products folder not found"):
        read_products(tmp_path / "nothing")
    out = tmp_path / "p"
    write(out, rng)
    (out / "map.tif").unlink()
    (out / "sensors.csv").unlink()
    with pytest.raises(InputError) as info:
        read_products(out)
    assert len(info.value.messages) == 2
    assert "map.tif: missing" in info.value.messages[0]
    assert "sensors.csv: missing" in info.value.messages[1]

    out2 = tmp_path / "p2"
    write(out2, rng)
    lines = (out2 / "track.csv").read_text().splitlines()
    cells = lines[4].split(",")
    cells[TRACK.index("depth")] = "12 m"
    lines[4] = ",".join(cells)
    (out2 / "track.csv").write_text("\n".join(lines) + "\n")
    (out2 / "summary.json").write_text("{bad json")
    with pytest.raises(InputError) as info:
        read_products(out2)
    text = "\n".join(info.value.messages)
    assert "track.csv line 5, column depth: '12 m' is not a number" in text
    assert "summary.json line 1" in text

    out3 = tmp_path / "p3"
    write(out3, rng)
    with rasterio.open(out3 / "map.tif", "r+", IGNORE_COG_LAYOUT_BREAK="YES") as ds:
        ds.set_band_description(2, "north")
        ds.update_tags(3, units="mGal")
    with pytest.raises(InputError) as info:
        read_products(out3)
    text = "\n".join(info.value.messages)
    assert "band 2 description is 'north'" in text and "band 3 (eta) units tag" in text


def test_summary_json_is_strict_json(tmp_path, rng):
    paths, _ = write(tmp_path / "p", rng, summary={"values": np.array([1.0, np.inf])})
    data = json.loads(paths["summary.json"].read_text(),
                      parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert data["values"] == [1.0, None]


def test_extension_columns_and_nan_text(tmp_path, rng):
    track = make_track(rng)
    track["kind"] = "tack"  # text beyond the contract stays text
    track["speed"] = 1.5
    write(tmp_path / "p", rng, track=track)
    path = tmp_path / "p" / "track.csv"
    lines = path.read_text().splitlines()
    assert lines[0].endswith(",kind,speed")
    cells = lines[2].split(",")
    cells[TRACK.index("xi")] = "NaN"  # NaN is a missing value too (SURVEY_FORMAT.md)
    lines[2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    got = read_products(tmp_path / "p").track
    assert list(got.columns) == [*TRACK, "kind", "speed"]
    assert (got["kind"] == "tack").all() and (got["speed"] == 1.5).all()
    assert np.isnan(got.loc[1, "xi"]) and pd.api.types.is_float_dtype(got["xi"])


def test_map_tif_is_a_cloud_optimized_geotiff(tmp_path, rng):
    paths, _ = write(tmp_path / "p", rng)
    with rasterio.open(paths["map.tif"]) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert ds.profile["tiled"]
        assert ds.overviews(1), "a COG has overviews"


def test_map_nc_is_cf_and_opens_in_xarray(tmp_path, rng):
    import xarray as xr

    paths, args = write(tmp_path / "p", rng)
    mp = args["map_product"]
    with xr.open_dataset(paths["map.nc"]) as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert ds.attrs["ellipsoid"] == "PZ-90.11" and ds.attrs["reference_depth_m"] == 812.5
        assert ds.attrs["time_origin"] == "2026-06-01T00:00:00Z"
        for name in MAP_BANDS:
            var = ds[name]
            assert var.dims == ("y", "x")
            assert var.attrs["units"] == MAP_BAND_UNITS[name] and var.attrs["long_name"]
            assert var.attrs["grid_mapping"] == "crs"
            np.testing.assert_allclose(var.values, mp.band(name).astype(np.float32))
        assert ds["x"].attrs["units"] == "m" and ds["lat"].attrs["units"] == "degrees_north"
        assert ds["lat"].dims == ("y", "x")
        assert pyproj.CRS.from_wkt(ds["crs"].attrs["crs_wkt"]).to_epsg() == 32636
        x, y = mp.grid.node_xy()
        np.testing.assert_allclose(ds["x"].values, x[:NX])
        np.testing.assert_allclose(ds["y"].values, y[::NX])
        lon, _lat = mp.grid.to_lonlat(x[:NX], np.full(NX, y[0]))
        np.testing.assert_allclose(ds["lon"].values[0], lon, atol=1e-12)
    # GDAL (the reader of QGIS) finds the same grid and CRS
    with rasterio.open(f"netcdf:{paths['map.nc']}:xi") as ds:
        assert ds.crs.to_epsg() == 32636
        assert ds.transform.a == 250.0
        np.testing.assert_allclose(ds.read(1)[::-1] if ds.transform.e < 0 else ds.read(1),
                                   mp.band("xi").astype(np.float32))


def test_summary_units_cover_every_column(tmp_path, rng):
    paths, _ = write(tmp_path / "p", rng)
    units = json.loads(paths["summary.json"].read_text())["units"]
    for table in ("map.csv", "track.csv", "sensors.csv"):
        header = paths[table].read_text().splitlines()[0].split(",")
        assert list(units[table]) == header
        assert all(u is not None for u in units[table].values()), units[table]
    assert units["track.csv"]["dg_sigma"] == "mGal" and units["track.csv"]["t"] == "s"
    assert units["sensors.csv"]["accel_bias_z"] == "m/s^2"
    assert units["sensors.csv"]["dvl_scale_sigma"] == "1"
    assert units["map.tif"]["xi_sigma"] == "arcsec"


def test_extra_map_bands_and_scalars_are_written_everywhere(tmp_path, rng):
    import dataclasses

    import xarray as xr

    mp = make_map(rng)
    rel = 0.5 * mp.dg_sigma
    ext = dataclasses.replace(mp, extra_bands={"dg_rel_sigma": rel},
                              scalars={"dg_level_sigma": 0.3})
    paths, _ = write(tmp_path / "p", rng, map_product=ext)
    with rasterio.open(paths["map.tif"]) as ds:
        assert ds.count == 7 and ds.descriptions[6] == "dg_rel_sigma"
        assert ds.tags(7)["units"] == "mGal" and float(ds.tags()["dg_level_sigma"]) == 0.3
    with xr.open_dataset(paths["map.nc"]) as ds:
        assert ds["dg_rel_sigma"].attrs["units"] == "mGal"
        assert ds.attrs["dg_level_sigma"] == 0.3
    header = paths["map.csv"].read_text().splitlines()[0].split(",")
    assert header == [*MAP, "dg_rel_sigma"]
    back = read_products(tmp_path / "p").map
    assert back.dg.shape == (NY, NX) and back.scalars == {"dg_level_sigma": 0.3}
    np.testing.assert_allclose(back.extra_bands["dg_rel_sigma"],
                               np.where(mp.constrained, rel, np.nan), rtol=1e-6)


def test_products_are_byte_identical_on_a_rewrite(tmp_path, rng):
    import copy

    _, args = write(tmp_path / "a", rng)
    write_products(tmp_path / "b", **copy.deepcopy(args))
    a, b = snapshot(tmp_path / "a"), snapshot(tmp_path / "b")
    assert a == b


def test_python_api_open_map_and_open_track(tmp_path, rng):
    from vgrav.pipeline.products import open_map, open_track

    paths, args = write(tmp_path / "p", rng)
    ds = open_map(tmp_path / "p")
    assert ds["dg"].attrs["units"] == "mGal" and ds.attrs["ellipsoid"] == "PZ-90.11"
    np.testing.assert_allclose(ds["eta"].values, args["map_product"].band("eta"), atol=1e-6)
    track = open_track(paths["track.csv"])
    assert track.attrs["units"]["xi_sigma"] == "arcsec" and track.attrs["units"]["t"] == "s"
    assert track["line_id"].iloc[0] == "007"
    with pytest.raises(InputError, match="not found"):
        open_map(tmp_path)


@pytest.mark.skipif(__import__("shutil").which("gmt") is None, reason="GMT is not installed")
def test_gmt_reads_map_nc(tmp_path, rng):
    import subprocess

    paths, args = write(tmp_path / "p", rng)
    mp = args["map_product"]
    for band in ("dg", "xi", "eta_sigma"):
        # -C: one line, x_min x_max y_min y_max v_min v_max dx dy n_columns n_rows ...
        out = subprocess.run(["gmt", "grdinfo", "-C", f"{paths['map.nc']}?{band}"],
                             capture_output=True, text=True, check=True).stdout.split()
        x, y = mp.grid.node_xy()
        assert float(out[1]) == pytest.approx(x.min()) and float(out[4]) == pytest.approx(y.max())
        values = mp.band(band)
        assert float(out[5]) == pytest.approx(np.nanmin(values), abs=1e-5)
        assert float(out[6]) == pytest.approx(np.nanmax(values), abs=1e-5)
        assert (int(out[9]), int(out[10])) == (NX, NY)
