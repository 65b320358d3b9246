"""The time-shift rule (SURVEY_FORMAT.md): adding a constant to every ``t`` and subtracting it
from ``time_origin`` describes the same survey and gives the same products (apart from the
``t`` columns) to 1e-6 relative (or 1e-4 of their sigma, where the solver's stopping point
sets the difference). Nothing may depend on where t = 0 falls: a bias drift is
referenced to the first IMU sample, the sea-level process to the first keyframe, tides to the
absolute instant."""

from __future__ import annotations

import datetime as dt
import shutil
import tomllib

import numpy as np
import pandas as pd
import pytest
import tomli_w

from vgrav.pipeline.run import run_survey

pytestmark = pytest.mark.slow

SHIFT = 6 * 3600.0 + 0.25  # s


def _shifted_copy(src, dst, shift: float) -> None:
    shutil.copytree(src, dst)
    for name, cols in (("imu.csv", ["t"]), ("depth.csv", ["t"]), ("dvl.csv", ["t"]),
                       ("gnss.csv", ["t"]), ("lines.csv", ["t_start", "t_end"])):
        path = dst / name
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
        for c in cols:
            frame[c] = [repr(float(v) + shift) for v in frame[c]]
        frame.to_csv(path, index=False)
    doc = tomllib.loads((dst / "survey.toml").read_text())
    origin = dt.datetime.fromisoformat(doc["survey"]["time_origin"].replace("Z", "+00:00"))
    doc["survey"]["time_origin"] = (origin - dt.timedelta(seconds=shift)).isoformat().replace(
        "+00:00", "Z")
    for tie in doc.get("gravity_tie", []):
        tie["t_start"] += shift
        tie["t_end"] += shift
    (dst / "survey.toml").write_text(tomli_w.dumps(doc))


def test_products_do_not_depend_on_where_t_zero_falls(data_dir, tmp_path):
    base = tmp_path / "base"
    shutil.copytree(data_dir / "small_survey", base)
    shifted = tmp_path / "shifted"
    _shifted_copy(data_dir / "small_survey", shifted, SHIFT)
    out_a = run_survey(base, report=False)
    out_b = run_survey(shifted, report=False)
    for name, time_cols in (("map.csv", []), ("track.csv", ["t"]), ("sensors.csv", ["t"])):
        a = pd.read_csv(out_a / name)
        b = pd.read_csv(out_b / name)
        text = pd.read_csv(out_a / name, dtype=str, keep_default_na=False)
        assert list(a.columns) == list(b.columns), name
        assert len(a) == len(b), name
        for c in a.columns:
            if not pd.api.types.is_numeric_dtype(a[c]):
                assert (a[c].astype(str) == b[c].astype(str)).all(), (name, c)
                continue
            va, vb = a[c].to_numpy(float), b[c].to_numpy(float)
            if c in time_cols:
                vb = vb - SHIFT
            scale = max(np.nanmax(np.abs(va)), 1e-30)
            # one unit of the written precision: a value on a rounding boundary may flip
            decimals = max((len(v.split(".")[1]) for v in text[c] if "." in v and "e" not in v),
                           default=0)
            unit = 10.0 ** -decimals if decimals else 0.0
            atol = np.full(va.shape, 1e-6 * scale + 1.01 * unit)
            if f"{c}_sigma" in a.columns:
                # the robust solve of this small survey converges linearly (IRLS, a factor
                # of about 0.98 per iteration) and stops on its tolerance: the rounding of
                # the shifted times (1e-12 s) follows two paths that end up to 1.2e-5 sigma
                # apart in weakly determined terms (the vertical bias against the scale and
                # misalignment terms: 3.5e-6 of its value). A dependence on the time origin
                # (a drift referenced to t = 0) moves them by far more than 1e-4 sigma.
                atol = np.maximum(atol, 1e-4 * a[f"{c}_sigma"].to_numpy(float))
            excess = np.abs(vb - va) - (atol + 1e-6 * np.abs(va))
            worst = int(np.nanargmax(excess)) if np.isfinite(excess).any() else 0
            assert np.array_equal(np.isnan(va), np.isnan(vb)), f"{name} column {c}: NaN"
            assert not (excess > 0).any(), (f"{name} column {c} row {worst}: {va[worst]!r} "
                                            f"against {vb[worst]!r}")
