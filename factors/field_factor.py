"""The vector gravity field factor.

For every IMU interval k (keyframe k -> k+1) the graph has a gravitation variable ``g k``
(ECEF, m/s^2) used by the preintegrated IMU factor. The field factor ties it to the earth model
and the map::

    g_k = gamma_grav(p) + R_en(p) * MGAL * [ sum_j w_j(p) m_j + (0, 0, water (h - h_ref)) ]
          + u_up(p) * tide_k + w_k,         p = (p_k + p_{k+1}) / 2

``gamma_grav`` is the exact normal *gravitation* (no centrifugal term: GTSAM's rotating-frame
preintegration adds it from the position), ``m_j`` the disturbance (east, north, up; mGal) at the
map nodes of the cell around p at the reference surface ``h_ref``, ``w_j`` bilinear weights,
``water`` the water-layer gradient of the up component relative to free air (so that dg falls by
4 pi G rho_w per metre of extra depth), ``tide_k`` the solid-Earth tide (positive up) and ``w_k``
white noise with ENU sigmas: the field's variability inside a grid cell that bilinear
interpolation does not represent. The midpoint position makes the constant-gravity assumption of
the preintegration exact for a gravity that varies linearly along the interval.

Without map nodes (intervals off the grid or far from the reference depth: surface periods,
gravity ties in harbour) the same factor is a loose prior of g_k around normal gravitation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, stack_keys
from vgrav.factors.earth.ellipsoids import MGAL, Ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef, normal_gravity_gradient_ecef
from vgrav.factors.grid import MapGrid
from vgrav.factors.state import G, M, X

__all__ = ["FieldModel", "field_family"]


@dataclass(frozen=True)
class FieldModel:
    """Fixed inputs of the field factor.

    Parameters
    ----------
    ellipsoid : Ellipsoid
    grid : MapGrid or None
        None for the loose, map-free variant.
    h_ref : float
        Ellipsoidal height of the map's reference surface (m).
    water_gradient : float
        d(delta_g_up)/dh inside the water relative to free air (s^-2): the value of
        ``vgrav.factors.earth.water.water_layer_gradient(rho_w)`` = -4 pi G rho_w. With h below
        ``h_ref`` the up component grows, so dg (about -delta_g_up) falls with extra depth.
    sigma_enu : array (3,)
        White-noise sigma of east, north, up (m/s^2).
    """

    ellipsoid: Ellipsoid
    grid: MapGrid | None
    h_ref: float
    water_gradient: float
    sigma_enu: np.ndarray


def _cell_of(grid: MapGrid, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ix = np.clip(np.floor((x - grid.x0) / grid.spacing).astype(int), 0, grid.nx - 2)
    iy = np.clip(np.floor((y - grid.y0) / grid.spacing).astype(int), 0, grid.ny - 2)
    return ix, iy


def _cell_weights(grid: MapGrid, x, y, ix, iy):
    """Bilinear weights in a *fixed* cell (linear extrapolation if the point left it)."""
    u = (x - (grid.x0 + ix * grid.spacing)) / grid.spacing
    v = (y - (grid.y0 + iy * grid.spacing)) / grid.spacing
    w = np.stack([(1 - u) * (1 - v), u * (1 - v), (1 - u) * v, u * v], axis=1)
    inv = 1.0 / grid.spacing
    dwx = np.stack([-(1 - v), (1 - v), -v, v], axis=1) * inv
    dwy = np.stack([-(1 - u), -u, (1 - u), u], axis=1) * inv
    return w, dwx, dwy


def cell_nodes(grid: MapGrid, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Flat node indices (n, 4) of cells ``(ix, iy)``: SW, SE, NW, NE."""
    n00 = iy * grid.nx + ix
    return np.stack([n00, n00 + 1, n00 + grid.nx, n00 + grid.nx + 1], axis=1)


def field_family(model: FieldModel, intervals: np.ndarray, tide_up: np.ndarray,
                 pos_e_initial: np.ndarray, *, name: str = "field",
                 loss: RobustLoss | None = None) -> FactorFamily:
    """Build the field factor family for the given intervals.

    Parameters
    ----------
    model : FieldModel
    intervals : int array (n,)
        Interval indices k (factor on ``g k``, ``x k``, ``x k+1`` and, with a grid, four map nodes).
    tide_up : array (n,)
        Solid-Earth tide at each interval's mid time, m/s^2, positive up.
    pos_e_initial : array (K, 3)
        Initial keyframe positions: they fix each row's grid cell (the node keys of a factor
        cannot change between iterations; a point that drifts out of its cell is extrapolated
        linearly, which is exact for the bilinear model on that cell).
    """
    ell = model.ellipsoid
    intervals = np.asarray(intervals, int)
    n = intervals.size
    tide_up = np.asarray(tide_up, float)
    grid = model.grid
    if grid is not None:
        p0 = 0.5 * (pos_e_initial[intervals] + pos_e_initial[intervals + 1])
        lat0, lon0, _ = ecef_to_geodetic(p0, ell)
        x0, y0 = grid.to_xy(lon0, lat0)
        ix, iy = _cell_of(grid, x0, y0)
        nodes = cell_nodes(grid, ix, iy)
        keys = stack_keys(G(intervals), X(intervals), X(intervals + 1),
                          *(M(nodes[:, c]) for c in range(4)))
    else:
        ix = iy = nodes = None
        keys = stack_keys(G(intervals), X(intervals), X(intervals + 1))
    inv_sigma = 1.0 / np.asarray(model.sigma_enu, float)

    def evaluate(est) -> Linearization:
        pk, pk1 = est.pos_e[intervals], est.pos_e[intervals + 1]
        p = 0.5 * (pk + pk1)
        lat, lon, h = ecef_to_geodetic(p, ell)
        rot_en = enu_to_ecef_matrix(lat, lon)  # columns east, north, up
        up = rot_en[:, :, 2]
        gamma = normal_gravity_ecef(p, ell, centrifugal=False)
        d_gamma = normal_gravity_gradient_ecef(p, ell, centrifugal=False)
        dh = h - model.h_ref
        dist_enu = np.zeros((n, 3))  # m/s^2
        dist_enu[:, 2] = model.water_gradient * dh
        d_pred_d_p = d_gamma.copy()
        # water layer: d/dp of R_en (0,0,water*dh) = up (water * up^T)
        d_pred_d_p += model.water_gradient * up[:, :, None] * up[:, None, :]
        jac_nodes = []
        if grid is not None:
            x, y = grid.to_xy(lon, lat)
            w, dwx, dwy = _cell_weights(grid, x, y, ix, iy)
            m = est.map_enu[nodes]  # (n, 4, 3) mGal
            dist_enu += MGAL * np.einsum("nc,nci->ni", w, m)
            a = MGAL * np.einsum("nc,nci->ni", dwx, m)  # d dist / d x (per m)
            b = MGAL * np.einsum("nc,nci->ni", dwy, m)
            jxy = grid.xy_jacobian_en(lon, lat)  # (n, 2, 2): d(x,y)/d(e,n)
            en_rows = np.transpose(rot_en[:, :, :2], (0, 2, 1))  # d(e,n)/dp, (n, 2, 3)
            dxy_dp = jxy @ en_rows  # (n, 2, 3)
            d_dist_d_p = (a[:, :, None] * dxy_dp[:, None, 0, :]
                          + b[:, :, None] * dxy_dp[:, None, 1, :])
            d_pred_d_p += rot_en @ d_dist_d_p
            for c in range(4):
                jac_nodes.append(-(MGAL * w[:, c])[:, None, None] * rot_en)
        pred = gamma + np.einsum("nij,nj->ni", rot_en, dist_enu) + up * tide_up[:, None]
        resid = est.grav_e[intervals] - pred
        whiten = inv_sigma[None, :, None] * np.transpose(rot_en, (0, 2, 1))  # (n,3,3)
        r_w = np.einsum("nij,nj->ni", whiten, resid)
        half = -0.5 * d_pred_d_p
        j_pose_k = np.zeros((n, 3, 6))
        j_pose_k1 = np.zeros((n, 3, 6))
        j_pose_k[:, :, 3:] = half @ est.rot_eb[intervals]
        j_pose_k1[:, :, 3:] = half @ est.rot_eb[intervals + 1]
        jacs = [np.broadcast_to(np.eye(3), (n, 3, 3)), j_pose_k, j_pose_k1, *jac_nodes]
        return Linearization(residual=r_w, jacobians=[whiten @ j for j in jacs])

    return FactorFamily(name=name, keys=keys, evaluate=evaluate,
                        loss=loss or RobustLoss(), times=None)
