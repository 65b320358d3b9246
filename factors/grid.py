"""The product map grid: a regular grid of nodes in a projected CRS.

Map variables live on the nodes. Components of the disturbance are always geodetic east, north
and up (SURVEY_FORMAT.md), never grid north: the projection is used only to place the nodes and to
interpolate between them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyproj

__all__ = ["MapGrid", "BilinearWeights"]


@dataclass(frozen=True)
class BilinearWeights:
    """Bilinear interpolation of node values at scattered points.

    Attributes
    ----------
    nodes : ndarray of int, shape (n, 4)
        Flat node indices (``iy * nx + ix``) of the four corners of each point's cell.
    weights : ndarray, shape (n, 4)
        Interpolation weights (sum to one).
    dweights_dx, dweights_dy : ndarray, shape (n, 4)
        Derivatives of the weights with respect to the point's grid x and y (1/m).
    inside : ndarray of bool, shape (n,)
        True where the point lies inside the grid (weights of points outside are those of the
        nearest cell, clamped, and should not be trusted).
    """

    nodes: np.ndarray
    weights: np.ndarray
    dweights_dx: np.ndarray
    dweights_dy: np.ndarray
    inside: np.ndarray

    def interpolate(self, node_values: np.ndarray) -> np.ndarray:
        """Interpolate ``node_values`` (shape (n_nodes, ...)) at the points."""
        vals = node_values[self.nodes]  # (n, 4, ...)
        w = self.weights.reshape(self.weights.shape + (1,) * (vals.ndim - 2))
        return np.sum(w * vals, axis=1)


@dataclass(frozen=True)
class MapGrid:
    """A regular grid in a projected CRS.

    Node ``(iy, ix)`` is at ``x = x0 + ix * spacing``, ``y = y0 + iy * spacing``; its flat index is
    ``iy * nx + ix``.

    Parameters
    ----------
    crs : pyproj.CRS
        The product CRS (projected, metres).
    x0, y0 : float
        Coordinates of node (0, 0), the south-west node (m).
    spacing : float
        Node spacing (m).
    nx, ny : int
        Number of nodes along x (east) and y (north).
    """

    crs: pyproj.CRS
    x0: float
    y0: float
    spacing: float
    nx: int
    ny: int

    @classmethod
    def covering(cls, crs: pyproj.CRS, x: np.ndarray, y: np.ndarray, *, spacing: float,
                 margin: float = 0.0) -> MapGrid:
        """The smallest grid aligned to ``spacing`` covering the points plus a margin."""
        xmin = np.floor((np.min(x) - margin) / spacing) * spacing
        ymin = np.floor((np.min(y) - margin) / spacing) * spacing
        xmax = np.ceil((np.max(x) + margin) / spacing) * spacing
        ymax = np.ceil((np.max(y) + margin) / spacing) * spacing
        nx = round((xmax - xmin) / spacing) + 1
        ny = round((ymax - ymin) / spacing) + 1
        return cls(crs=crs, x0=float(xmin), y0=float(ymin), spacing=float(spacing), nx=nx, ny=ny)

    @property
    def n_nodes(self) -> int:
        return self.nx * self.ny

    @property
    def x(self) -> np.ndarray:
        """Node x coordinates along the grid's x axis (m), shape (nx,)."""
        return self.x0 + self.spacing * np.arange(self.nx)

    @property
    def y(self) -> np.ndarray:
        """Node y coordinates along the grid's y axis (m), shape (ny,)."""
        return self.y0 + self.spacing * np.arange(self.ny)

    def node_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Flat arrays (x, y) of all nodes in flat-index order."""
        xx, yy = np.meshgrid(self.x, self.y)
        return xx.ravel(), yy.ravel()

    def _to_proj(self) -> pyproj.Transformer:
        return pyproj.Transformer.from_crs(self.crs.geodetic_crs, self.crs, always_xy=True)

    def to_xy(self, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project geodetic lon/lat (deg, on the CRS's datum) to grid x, y (m)."""
        return self._to_proj().transform(np.asarray(lon, float), np.asarray(lat, float))

    def to_lonlat(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`to_xy`."""
        return self._to_proj().transform(np.asarray(x, float), np.asarray(y, float),
                                          direction="INVERSE")

    def xy_jacobian_en(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """d(x, y)/d(east, north) in m/m at each point, shape (n, 2, 2).

        Computed from the projection's meridian convergence and point scale, so that a local
        displacement in geodetic east/north can be mapped to grid coordinates.
        """
        factors = pyproj.Proj(self.crs).get_factors(np.asarray(lon, float), np.asarray(lat, float))
        k = np.asarray(factors.meridional_scale)
        h = np.asarray(factors.parallel_scale)
        # Grid north is rotated clockwise from true north by the convergence angle gamma.
        gamma = np.radians(np.asarray(factors.meridian_convergence))
        c, s = np.cos(gamma), np.sin(gamma)
        jac = np.empty((*np.shape(k), 2, 2))
        jac[..., 0, 0] = h * c
        jac[..., 0, 1] = -k * s
        jac[..., 1, 0] = h * s
        jac[..., 1, 1] = k * c
        return jac

    def bilinear(self, x: np.ndarray, y: np.ndarray) -> BilinearWeights:
        """Bilinear weights of points (x, y) in grid coordinates (m)."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        fx = (x - self.x0) / self.spacing
        fy = (y - self.y0) / self.spacing
        inside = (fx >= 0) & (fx <= self.nx - 1) & (fy >= 0) & (fy <= self.ny - 1)
        ix = np.clip(np.floor(fx).astype(int), 0, self.nx - 2)
        iy = np.clip(np.floor(fy).astype(int), 0, self.ny - 2)
        u = np.clip(fx - ix, 0.0, 1.0)
        v = np.clip(fy - iy, 0.0, 1.0)
        n00 = iy * self.nx + ix
        nodes = np.stack([n00, n00 + 1, n00 + self.nx, n00 + self.nx + 1], axis=1)
        weights = np.stack([(1 - u) * (1 - v), u * (1 - v), (1 - u) * v, u * v], axis=1)
        inv = 1.0 / self.spacing
        dwx = np.stack([-(1 - v), (1 - v), -v, v], axis=1) * inv
        dwy = np.stack([-(1 - u), -u, (1 - u), u], axis=1) * inv
        return BilinearWeights(nodes=nodes, weights=weights, dweights_dx=dwx, dweights_dy=dwy,
                               inside=inside)
