"""What a processing method returns, whichever method made it: the map (:class:`MapProduct`),
the :class:`Solution` that ``vgrav run`` writes as products, and :class:`SolveFailed`.

Both the joint graph (:func:`vgrav.pipeline.joint.method.run_joint`) and the staged chain
(:func:`vgrav.pipeline.staged.method.run_staged`) return a :class:`Solution`; the products
writer (:mod:`vgrav.pipeline.products.writer`) writes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from vgrav.factors.grid import MapGrid
from vgrav.surveys.columns import MAP, MAP_BANDS

__all__ = ["MapProduct", "Solution", "SolveFailed"]


class SolveFailed(RuntimeError):
    """The solve did not converge: no products are written."""


@dataclass(frozen=True, eq=False)
class MapProduct:
    """The gridded disturbance map with its 1-sigma uncertainty.

    All arrays have shape ``(grid.ny, grid.nx)`` and are indexed ``[iy, ix]`` like
    :class:`~vgrav.factors.grid.MapGrid`: row ``iy = 0`` is the *southernmost* row of nodes
    (the GeoTIFF writer flips it to north-up).

    Parameters
    ----------
    grid : MapGrid
        Node layout and CRS.
    dg : ndarray
        Gravity disturbance |g| - |gamma| at the reference depth, mGal.
    xi, eta : ndarray
        North-south and east-west deflection of the vertical, arcsec (positive when the zenith
        lies north / east of the ellipsoid normal).
    dg_sigma, xi_sigma, eta_sigma : ndarray
        1-sigma uncertainties, mGal / arcsec; NaN where not computed, never negative.
    constrained : ndarray of bool
        True where the data constrain the node. Values there must be finite; values elsewhere
        are ignored (written as NaN).
    reference_depth_m : float
        Depth of the map surface, m below the sea surface (positive down).
    extra_bands : dict, optional
        Bands beyond the six, name -> (ny, nx) array, written after them to map.tif, map.nc and
        map.csv: the joint method's ``<component>_rel_sigma``, each node's sigma relative to the
        survey's level (the mean over the covered nodes; level removed), units of the component.
    scalars : dict, optional
        Map attributes, name -> number (map.tif dataset tags, map.nc global attributes): the
        joint method's ``<component>_level_sigma``, the 1-sigma of that level.
    """

    grid: MapGrid
    dg: np.ndarray
    xi: np.ndarray
    eta: np.ndarray
    dg_sigma: np.ndarray
    xi_sigma: np.ndarray
    eta_sigma: np.ndarray
    constrained: np.ndarray
    reference_depth_m: float
    extra_bands: dict = field(default_factory=dict)
    scalars: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = (self.grid.ny, self.grid.nx)
        problems = []
        for name in (*MAP_BANDS, "constrained"):
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                problems.append(f"{name} has shape {arr.shape}, the grid needs {shape}")
                continue
            object.__setattr__(self, name, arr.astype(bool if name == "constrained" else float))
        if problems:
            raise ValueError("MapProduct: " + "; ".join(problems))
        mask = self.constrained
        for name in MAP_BANDS:
            arr = getattr(self, name)
            if name.endswith("_sigma"):
                bad = mask & (arr < 0)
                what = "negative"
            else:
                bad = mask & ~np.isfinite(arr)
                what = "not finite"
            if bad.any():
                iy, ix = np.argwhere(bad)[0]
                problems.append(f"{name} is {what} at {int(bad.sum())} constrained node(s), "
                                f"first (iy={iy}, ix={ix}): {arr[iy, ix]!r}")
        if not math.isfinite(float(self.reference_depth_m)):
            problems.append(f"reference_depth_m must be finite, got {self.reference_depth_m!r}")
        if problems:
            raise ValueError("MapProduct: " + "; ".join(problems))
        object.__setattr__(self, "reference_depth_m", float(self.reference_depth_m))

    def band(self, name: str) -> np.ndarray:
        """One band (a name from ``MAP_BANDS``) with NaN at unconstrained nodes, shape (ny, nx)."""
        if name not in MAP_BANDS:
            raise KeyError(f"unknown map band {name!r}; bands: {', '.join(MAP_BANDS)}")
        return np.where(self.constrained, getattr(self, name), np.nan)

    def to_frame(self) -> pd.DataFrame:
        """The map.csv table: one row per constrained node in flat node order, ``MAP`` columns
        and then the ``extra_bands``.

        ``lon, lat`` are on the geodetic CRS of the grid's projection (degrees).
        """
        flat = np.flatnonzero(self.constrained.ravel())
        x_all, y_all = self.grid.node_xy()
        x, y = x_all[flat], y_all[flat]
        lon, lat = self.grid.to_lonlat(x, y)
        data = {"x": x, "y": y, "lon": np.asarray(lon), "lat": np.asarray(lat)}
        for name in MAP_BANDS:
            data[name] = getattr(self, name).ravel()[flat]
        for name, values in self.extra_bands.items():
            data[name] = np.asarray(values, float).ravel()[flat]
        return pd.DataFrame(data, columns=[*MAP, *self.extra_bands])


@dataclass
class Solution:
    """A processed survey, as the products writer takes it.

    Attributes
    ----------
    map_product : MapProduct
    track : DataFrame
        One row per keyframe (track.csv columns).
    sensors : DataFrame
        The estimated sensor errors over time (sensors.csv).
    residuals : DataFrame
        Per-measurement residuals (residuals.csv).
    solver : dict
        Solver statistics (summary.json ``solver``).
    rejected : dict
        Rejected measurements per sensor (summary.json ``rejected``).
    stage_seconds : dict
        Wall time per stage, s.
    field_model : dict
        The field model's layout, fitted statistics and the survey-wide level with its sigma
        (summary.json ``field_model``).
    """

    map_product: MapProduct
    track: pd.DataFrame
    sensors: pd.DataFrame
    residuals: pd.DataFrame
    solver: dict
    rejected: dict
    stage_seconds: dict = field(default_factory=dict)
    field_model: dict = field(default_factory=dict)
