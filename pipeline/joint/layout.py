"""The field's layout: product grid, tangent frame, reference surface and source layers.

One survey places them over its own tack and tie lines (:func:`survey_extent` then
:func:`shared_layout` of that one extent: what ``vgrav run`` does). A campaign
(:mod:`vgrav.pipeline.campaign`) places them once over the union of its surveys' extents, or
takes them fixed from campaign.toml (:func:`fixed_layout`), and every survey's graph is built
on that one layout, so that the surveys' information on the sources ``q 0`` and the level
``l 0`` can be summed.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.geodesy import product_crs
from vgrav.factors.field_sources import SourceLayer
from vgrav.factors.grid import MapGrid

__all__ = ["FieldLayout", "SurveyExtent", "fixed_layout", "shared_layout"]


@dataclass(frozen=True)
class SurveyExtent:
    """What of one survey decides the layout.

    Attributes
    ----------
    lon, lat : (n,)
        Keyframes on tack and tie lines (deg).
    depth, ssh : (n,)
        IMU depth (m, positive down) and sea-surface height (m above the ellipsoid) there.
    h_deepest : float
        Ellipsoidal height of the deepest keyframe with IMU data (m).
    reference_depth : "mean" or float
        The survey's ``reference_depth`` setting.
    crs : str or int
        The survey's ``products.crs`` setting.
    spacing : float
        Its product grid spacing (m).
    ellipsoid : str
        Name of its ellipsoid.
    """

    lon: np.ndarray
    lat: np.ndarray
    depth: np.ndarray
    ssh: np.ndarray
    h_deepest: float
    reference_depth: object
    crs: object
    spacing: float
    ellipsoid: str


@dataclass(frozen=True)
class FieldLayout:
    """The product grid, the frame O, the reference surface and the source layers."""

    grid: MapGrid
    layer: SourceLayer
    origin_lonlat: tuple[float, float]
    h_ref: float
    reference_depth: float
    h_deep: float
    ellipsoid: str

    def fingerprint(self) -> str:
        """A hash of everything a survey's contribution depends on in the layout."""
        h = hashlib.sha256()
        g = self.grid
        h.update(repr((g.crs.to_wkt(), g.x0, g.y0, g.spacing, g.nx, g.ny, self.origin_lonlat,
                       self.h_ref, self.reference_depth, self.h_deep,
                       self.ellipsoid)).encode())
        for arr in (self.layer.pos_e, self.layer.depth, self.layer.layer):
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()[:16]


def shared_layout(extents: Sequence[SurveyExtent], field_config, *, margin: float, ellipsoid,
                  reference_depth: float | None = None, crs=None,
                  spacing: float | None = None) -> FieldLayout:
    """The layout over the union of the ``extents``.

    With one extent this is exactly the survey's own layout. The reference depth is
    ``reference_depth`` if given, else the first extent's setting (``"mean"``: the mean depth
    of all the tack and tie keyframes); CRS and spacing likewise. The frame O is at the mean
    position of those keyframes, the sources lie below the deepest data of any survey.

    Parameters
    ----------
    field_config : FieldConfig
        Layer spacings, depths and margin.
    margin : float
        Map margin beyond the lines (m; ``[map].margin``).
    ellipsoid : Ellipsoid
    """
    if not extents:
        raise ValueError("a layout needs at least one survey extent")
    first = extents[0]
    lon = np.concatenate([e.lon for e in extents])
    lat = np.concatenate([e.lat for e in extents])
    depth = np.concatenate([e.depth for e in extents])
    ssh = np.concatenate([e.ssh for e in extents])
    ref = reference_depth if reference_depth is not None else first.reference_depth
    ref_depth = float(np.mean(depth)) if ref == "mean" else float(ref)
    h_ref = float(np.mean(ssh)) - ref_depth
    lat_c, lon_c = float(np.mean(lat)), float(np.mean(lon))
    proj = product_crs(first.crs if crs is None else crs, lon_c, lat_c)
    x, y = MapGrid(proj, 0.0, 0.0, 1.0, 2, 2).to_xy(lon, lat)
    grid = MapGrid.covering(proj, x, y, spacing=float(spacing or first.spacing), margin=margin)
    h_deep = min(min(e.h_deepest for e in extents), h_ref)
    layer = SourceLayer.build(grid, x, y, h_deep, field_config.layer_specs(grid.spacing),
                              margin_factor=field_config.source_margin,
                              origin_lonlat=(lon_c, lat_c), origin_h=h_ref, ellipsoid=ellipsoid)
    return FieldLayout(grid=grid, layer=layer, origin_lonlat=(lon_c, lat_c), h_ref=h_ref,
                       reference_depth=ref_depth, h_deep=h_deep, ellipsoid=ellipsoid.name)


def fixed_layout(field_config, *, crs, bounds: Sequence[float], spacing: float,
                 reference_depth: float, max_depth: float, sea_surface_height: float,
                 ellipsoid) -> FieldLayout:
    """A layout given outright (campaign.toml ``[layout]``): it does not move when a survey
    is added, so the surveys already solved keep their contributions.

    Parameters
    ----------
    crs : str or int
        EPSG code of the product CRS (projected, metres).
    bounds : (x_min, y_min, x_max, y_max)
        Map extent in that CRS (m); the layers cover it plus their margins.
    reference_depth, max_depth : float
        Depth of the map surface and of the deepest data any survey will have (m, down).
    sea_surface_height : float
        Mean sea surface above the ellipsoid (m).
    """
    x_min, y_min, x_max, y_max = (float(v) for v in bounds)
    x_c, y_c = 0.5 * (x_min + x_max), 0.5 * (y_min + y_max)
    proj = product_crs(crs, 0.0, 0.0)
    probe = MapGrid(proj, 0.0, 0.0, 1.0, 2, 2)
    lon_c, lat_c = (float(v[0]) for v in probe.to_lonlat(np.array([x_c]), np.array([y_c])))
    x = np.array([x_min, x_max])
    y = np.array([y_min, y_max])
    grid = MapGrid.covering(proj, x, y, spacing=float(spacing))
    h_ref = float(sea_surface_height) - float(reference_depth)
    h_deep = min(float(sea_surface_height) - float(max_depth), h_ref)
    layer = SourceLayer.build(grid, x, y, h_deep, field_config.layer_specs(grid.spacing),
                              margin_factor=field_config.source_margin,
                              origin_lonlat=(lon_c, lat_c), origin_h=h_ref, ellipsoid=ellipsoid)
    return FieldLayout(grid=grid, layer=layer, origin_lonlat=(lon_c, lat_c), h_ref=h_ref,
                       reference_depth=float(reference_depth), h_deep=h_deep,
                       ellipsoid=ellipsoid.name)
