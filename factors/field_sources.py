"""The disturbance field as a potential field: layers of equivalent point sources and a level.

The disturbance vector at a point p (mGal; east, north, up of the survey's tangent frame O)::

    delta_g(p) = sum_j s_j D_j^2 (q_j - p) / |q_j - p|^3  +  c  +  Gamma (p - o)

- ``s_j`` the strength of equivalent point source j at ``q_j``, on a regular grid of the
  product CRS at depth D_j below the deepest data; the scaling makes ``s_j`` the vertical field
  (mGal) the source gives at distance D_j straight above it (a point mass M has
  ``s = G M / D^2``). Several layers (a fine shallow one, a coarse deep one) give the field a
  broad spectrum: a source at depth D smooths out wavelengths shorter than about D;
- ``c`` the level of the field over the area (east, north, up): the part no finite set of
  local sources represents, and the part of the deflections the survey data cannot determine
  without deflection ties or a reference field;
- ``Gamma`` a symmetric trace-free gradient (mGal/km; a harmonic polynomial of degree one, 5
  parameters ``gxx, gxy, gxz, gyy, gyz``, ``gzz = -(gxx + gyy)``): the field of sources
  beyond the layers' reach. Its horizontal-horizontal part (gxx, gxy, gyy) is what a survey at
  one depth cannot see in dg: a trend of the deflections across the area.

Every such field is harmonic and curl-free above the sources, so its three components, and the
field at every depth, come from the same parameters: harmonic continuation between depths and
the coupling of the deflections to the vertical component are physics of the model, not priors.
(The water layer, which is not harmonic, is added separately; see
:mod:`vgrav.factors.knot_factor`.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.grid import MapGrid

__all__ = ["N_LEVEL", "SourceLayer", "level_basis", "source_kernel"]

#: parameters of the field's level and regional gradient: c (east, north, up; mGal) and
#: [gxx, gxy, gxz, gyy, gyz] (mGal/km)
N_LEVEL = 8


@dataclass(frozen=True)
class SourceLayer:
    """Equivalent sources (one or several layers) and the survey's tangent frame O.

    Attributes
    ----------
    pos_e : (n, 3)
        ECEF positions of the sources (m).
    depth : (n,)
        D of each source (m): its layer's depth below the deepest data, the distance at which a
        source of strength 1 gives 1 mGal.
    layer : (n,)
        Layer index of each source.
    xy : (n, 2)
        Source positions in the product CRS (m).
    origin_e : (3,)
        ECEF position of O (m).
    rot_eo : (3, 3)
        Columns: east, north, up of O in ECEF.
    """

    pos_e: np.ndarray
    depth: np.ndarray
    layer: np.ndarray
    xy: np.ndarray
    origin_e: np.ndarray
    rot_eo: np.ndarray

    @property
    def n(self) -> int:
        return int(self.pos_e.shape[0])

    @property
    def n_layers(self) -> int:
        return int(self.layer.max()) + 1 if self.n else 0

    @classmethod
    def build(cls, grid: MapGrid, x: np.ndarray, y: np.ndarray, h_deepest: float,
              layers: Sequence[tuple[float, float]], *, margin_factor: float,
              origin_lonlat: tuple[float, float], origin_h: float, ellipsoid) -> SourceLayer:
        """Source layers covering the points ``x, y`` (product CRS, m).

        Parameters
        ----------
        grid : MapGrid
            Its CRS (and origin, to align the layers' nodes with the product grid).
        h_deepest : float
            Ellipsoidal height of the deepest data (m); layer depths are below it.
        layers : sequence of (spacing, depth)
            Node spacing and depth of each layer (m).
        margin_factor : float
            Each layer extends ``margin_factor * depth`` beyond the points.
        origin_lonlat, origin_h : O (deg, m).
        """
        parts = []
        for spacing, depth in layers:
            margin = margin_factor * depth
            x0 = grid.x0 + np.floor((np.min(x) - margin - grid.x0) / spacing) * spacing
            y0 = grid.y0 + np.floor((np.min(y) - margin - grid.y0) / spacing) * spacing
            nx = int(np.ceil((np.max(x) + margin - x0) / spacing)) + 1
            ny = int(np.ceil((np.max(y) + margin - y0) / spacing)) + 1
            xs, ys = np.meshgrid(x0 + spacing * np.arange(nx), y0 + spacing * np.arange(ny))
            lon, lat = grid.to_lonlat(xs.ravel(), ys.ravel())
            pos = geodetic_to_ecef(lat, lon, np.full(lat.size, h_deepest - depth), ellipsoid)
            parts.append((pos, np.full(lat.size, float(depth)),
                          np.column_stack([xs.ravel(), ys.ravel()])))
        lon_o, lat_o = origin_lonlat
        origin = geodetic_to_ecef(np.array([lat_o]), np.array([lon_o]), np.array([origin_h]),
                                  ellipsoid)[0]
        rot = enu_to_ecef_matrix(np.array([lat_o]), np.array([lon_o]))[0]
        return cls(pos_e=np.concatenate([p[0] for p in parts]),
                   depth=np.concatenate([p[1] for p in parts]),
                   layer=np.concatenate([np.full(p[1].size, i) for i, p in enumerate(parts)]),
                   xy=np.concatenate([p[2] for p in parts]), origin_e=origin, rot_eo=rot)

    def local(self, points_e: np.ndarray) -> np.ndarray:
        """Coordinates of ECEF points in the O frame (east, north, up; m)."""
        return (np.asarray(points_e, float) - self.origin_e) @ self.rot_eo


def source_kernel(points_e: np.ndarray, layer: SourceLayer, *, chunk: int = 1024) -> np.ndarray:
    """Field of unit sources at ``points_e``: (n, 3, n_src), O frame, mGal per unit strength.

    ``K[i, :, j] = D_j^2 (q_j - p_i) / |q_j - p_i|^3`` in the O frame: a source attracts the
    point towards itself, so a positive source below a point makes delta_g up negative and dg
    positive (a mass excess).
    """
    points_e = np.atleast_2d(np.asarray(points_e, float))
    out = np.empty((points_e.shape[0], 3, layer.n))
    q_o = layer.local(layer.pos_e)
    p_o = layer.local(points_e)
    d2 = layer.depth**2
    for a in range(0, p_o.shape[0], chunk):
        v = q_o[None, :, :] - p_o[a:a + chunk, None, :]  # (c, m, 3)
        r2 = np.einsum("cmi,cmi->cm", v, v)
        out[a:a + chunk] = np.transpose(v * (d2[None, :] / (r2 * np.sqrt(r2)))[:, :, None],
                                        (0, 2, 1))
    return out


def level_basis(points_e: np.ndarray, layer: SourceLayer) -> np.ndarray:
    """(n, 3, 8): the O-frame field of the level and gradient parameters at ``points_e``."""
    x = layer.local(np.atleast_2d(points_e)) / 1000.0  # km from O
    n = x.shape[0]
    out = np.zeros((n, 3, N_LEVEL))
    out[:, 0, 0] = out[:, 1, 1] = out[:, 2, 2] = 1.0
    e, nn, u = x[:, 0], x[:, 1], x[:, 2]
    out[:, 0, 3], out[:, 2, 3] = e, -u  # gxx (and its share of gzz)
    out[:, 0, 4], out[:, 1, 4] = nn, e  # gxy
    out[:, 0, 5], out[:, 2, 5] = u, e  # gxz
    out[:, 1, 6], out[:, 2, 6] = nn, -u  # gyy (and its share of gzz)
    out[:, 1, 7], out[:, 2, 7] = u, nn  # gyz
    return out
