"""The project's own geodesy against pygeodesy (docs/dependencies.md): the ellipsoid
definitions and the UTM zone rule, which the product grid and the report both use."""

from __future__ import annotations

import numpy as np
import pytest
from pygeodesy import Ellipsoids
from pygeodesy.utm import utmZoneBand5

from vgrav.factors.earth.ellipsoids import ELLIPSOIDS
from vgrav.factors.earth.geodesy import utm_epsg


@pytest.mark.parametrize(("ours", "theirs", "tol_b"), [
    ("WGS84", "WGS84", 1e-9), ("GRS80", "GRS80", 1e-9),
    # pygeodesy's PZ90 rounds 1/f to 298.2578393; ours derives f from PZ-90.11's J2
    # (298.2578396): b differs by 20 micrometres
    ("PZ-90.11", "PZ90", 1e-4)])
def test_ellipsoids_agree_with_pygeodesy(ours, theirs, tol_b):
    e, g = ELLIPSOIDS[ours], getattr(Ellipsoids, theirs)
    assert e.a == g.a
    assert abs(e.a * (1.0 - e.f) - g.b) < tol_b
    assert abs(e.f - g.f) < 1e-11


def test_utm_zone_rule_agrees_with_pygeodesy(rng):
    lat = np.concatenate([rng.uniform(-79.9, 83.9, 3000), rng.uniform(56, 64, 300),
                          rng.uniform(72, 83.9, 300)])
    lon = np.concatenate([rng.uniform(-180, 180, 3000), rng.uniform(0, 15, 300),
                          rng.uniform(0, 42, 300)])
    for la, lo in zip(lat, lon, strict=True):
        zone, _, hemi, _, _ = utmZoneBand5(la, lo)
        assert utm_epsg(lo, la) == (32600 if hemi == "N" else 32700) + zone, (la, lo)
