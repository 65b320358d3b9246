"""The field products of the joint solution: the map, its level and relative sigmas, the track.

The map at the reference surface is the field of the sources and the level there plus the
water layer at the reference depth; its covariance is ``A C A^T`` with C the joint posterior
covariance of (sources, level) and A the map's linear map from them, plus the variance of the
field the sources do not represent (it is in the truth of every node, not in the map).

*Level and relative sigmas.* Deflections (and, without gravity ties, dg) have a level the
survey data barely determine: a constant tilt of the vehicle and a constant deflection give
the same specific force. A user who needs only the pattern (a geoid's shape, a navigation
map's gradients) should see how good the pattern is. Over the covered nodes (those near the
tack and tie lines) the *level* is their mean; its sigma is ``sqrt(a C a^T)`` with ``a`` the
mean of A's rows, and each node's *relative* sigma is the sigma of (node - level).

Along the track, the field at each keyframe is the knots' (which also hold the field the
sources do not represent) interpolated in path length, plus the water layer at the vehicle's
own depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.disturbance import disturbance_to_components
from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_enu
from vgrav.factors.field_sources import level_basis, source_kernel
from vgrav.pipeline.joint.field_setup import FieldSetup
from vgrav.pipeline.solution import MapProduct

__all__ = ["FieldLevel", "covered_nodes", "line_keyframes_xy", "map_product",
           "nodes_near_lines", "reference_departure",
           "track_field"]

COMPONENTS = ("dg", "xi", "eta")


@dataclass(frozen=True)
class FieldLevel:
    """The survey-wide level of each component over the covered nodes and its sigma."""

    mean: dict[str, float]
    sigma: dict[str, float]
    n_nodes: int

    def as_dict(self) -> dict:
        return {"n_nodes": self.n_nodes,
                **{c: {"mean": self.mean[c], "sigma": self.sigma[c]} for c in COMPONENTS}}


def _local_from_o(lat, lon, rot_eo) -> np.ndarray:
    """(n, 3, 3) rotations from the O frame to each point's own east, north, up."""
    return np.einsum("nji,jk->nik", enu_to_ecef_matrix(lat, lon), rot_eo)


def _components(dist_enu_mgal, lat, lon, h, ell):
    gamma = normal_gravity_enu(lat, lon, h, ell)
    return disturbance_to_components(dist_enu_mgal * MGAL, gamma), np.linalg.norm(gamma, axis=-1)


def line_keyframes_xy(prep, info: dict) -> np.ndarray:
    """(m, 2) product-CRS positions of the keyframes on tack and tie lines (``info``: the
    graph inputs' ``x_k, y_k``)."""
    on = np.isin(prep.key_line, prep.lines.line_id[prep.lines.kind.isin(("tack", "tie"))])
    return np.column_stack([info["x_k"][on], info["y_k"][on]])


def covered_nodes(grid, line_xy) -> np.ndarray:
    """Nodes of ``grid`` (flat) within 0.75 grid spacing of the tack and tie keyframes of one
    or more surveys (``line_xy``: a sequence of (m, 2) product-CRS positions)."""
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in line_xy])
    if not pts.size:
        return np.zeros(grid.n_nodes, bool)
    return nodes_near_lines(grid, pts[:, 0], pts[:, 1], 0.75 * grid.spacing)


def nodes_near_lines(grid, x_line: np.ndarray, y_line: np.ndarray, distance: float) -> np.ndarray:
    """Mask of grid nodes within ``distance`` (m) of any of the points ``x_line, y_line``."""
    from scipy.spatial import cKDTree

    xn, yn = grid.node_xy()
    d, _ = cKDTree(np.column_stack([x_line, y_line])).query(np.column_stack([xn, yn]))
    return d <= distance


def _rows_var(amat: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """diag(A C A^T) for A (n, m): row-wise quadratic forms by one matrix product."""
    return np.einsum("nm,nm->n", amat @ cov, amat)


def map_product(fs: FieldSetup, ellipsoid, grid, sources: np.ndarray, level: np.ndarray,
                cov: np.ndarray, covered: np.ndarray, *, constrained_fraction: float
                ) -> tuple[MapProduct, FieldLevel]:
    """The map product and the level of the field over the ``covered`` nodes.

    Parameters
    ----------
    sources, level : (n_src,), (8,)
        The solution's source strengths (mGal) and level (mGal) and gradient (mGal/km).
    cov : (n_src + 8, n_src + 8)
        Their joint posterior covariance.
    covered : (n_nodes,) bool
        Nodes near the tack and tie lines (the level and relative sigmas refer to them).
    constrained_fraction : float
        A node is *constrained* (in map.csv, not NaN in map.tif) when the data reduce its dg
        variance to below this fraction of its prior variance.
    """
    ell = ellipsoid
    n_nodes = grid.n_nodes
    xn, yn = grid.node_xy()
    lon_n, lat_n = grid.to_lonlat(xn, yn)
    h_n = np.full(n_nodes, fs.h_ref)
    pos_n = geodetic_to_ecef(lat_n, lon_n, h_n, ell)
    amat = np.concatenate([source_kernel(pos_n, fs.layer), level_basis(pos_n, fs.layer)],
                          axis=2)
    amat = np.einsum("nij,njk->nik", _local_from_o(lat_n, lon_n, fs.layer.rot_eo), amat)
    x_hat = np.r_[sources, level]
    dist = amat @ x_hat
    dist[:, 2] += fs.water * fs.reference_depth / MGAL
    (dg, xi, eta), gmag = _components(dist, lat_n, lon_n, h_n, ell)
    to_arcsec = MGAL / gmag / ARCSEC
    unrepresented = fs.config.residual_sigmas() ** 2
    prior = np.r_[fs.source_sigma**2, fs.config.level_prior_sigma() ** 2]
    # component order of the products: dg (up), xi (north), eta (east)
    comp_axis = {"dg": 2, "xi": 1, "eta": 0}
    scale = {"dg": np.ones(n_nodes), "xi": to_arcsec, "eta": to_arcsec}
    sigma, rel_sigma, lvl_mean, lvl_sigma = {}, {}, {}, {}
    values = {"dg": dg, "xi": xi, "eta": eta}
    var_prior_up = None
    for name, ax in comp_axis.items():
        a = amat[:, ax, :]
        var = _rows_var(a, cov) + unrepresented[ax]
        sigma[name] = np.sqrt(var) * scale[name]
        if name == "dg":
            var_prior_up = np.einsum("nm,m,nm->n", a, prior, a) + unrepresented[ax]
            constrained = var < constrained_fraction * var_prior_up
        if covered.any():
            a_mean = a[covered].mean(axis=0)
            lvl_var = float(a_mean @ cov @ a_mean)
            rel = _rows_var(a - a_mean, cov) + unrepresented[ax]
            lvl_sigma[name] = float(np.sqrt(lvl_var) * np.mean(scale[name][covered]))
            lvl_mean[name] = float(np.mean(values[name][covered]))
            rel_sigma[name] = np.sqrt(rel) * scale[name]
        else:
            lvl_sigma[name], lvl_mean[name] = float("nan"), float("nan")
            rel_sigma[name] = np.full(n_nodes, np.nan)
    shape = (grid.ny, grid.nx)
    product = MapProduct(
        grid=grid, dg=dg.reshape(shape), xi=xi.reshape(shape), eta=eta.reshape(shape),
        dg_sigma=sigma["dg"].reshape(shape), xi_sigma=sigma["xi"].reshape(shape),
        eta_sigma=sigma["eta"].reshape(shape), constrained=constrained.reshape(shape),
        reference_depth_m=fs.reference_depth,
        extra_bands={f"{k}_rel_sigma": v.reshape(shape) for k, v in rel_sigma.items()},
        scalars={f"{k}_level_sigma": v for k, v in lvl_sigma.items()})
    return product, FieldLevel(mean=lvl_mean, sigma=lvl_sigma, n_nodes=int(covered.sum()))


def track_field(fs: FieldSetup, ellipsoid, pos_e: np.ndarray, knots: np.ndarray,
                knot_cov: np.ndarray, ssh: np.ndarray, moving: np.ndarray
                ) -> dict[str, np.ndarray]:
    """dg, xi, eta and their sigmas at every keyframe (vehicle depth).

    Parameters
    ----------
    pos_e : (K, 3)
        The solution's keyframe positions.
    knots, knot_cov : (n_knot, 3), (n_knot, 3, 3)
        The solution's knots (O frame, mGal) and their marginal covariances.
    ssh, moving : (K,)
        The static sea surface (m above the ellipsoid) and its moving part (known tide and the
        estimated sea-level offset, m) at each keyframe.
    """
    # each keyframe's place between the knots, on the path the knots were placed on
    i, u = fs.knots.at_path(fs.knots.key_s)
    u = u[:, None]
    f = (1.0 - u) * knots[i] + u * knots[i + 1]
    kvar = np.diagonal(knot_cov, axis1=1, axis2=2)
    fvar = (1.0 - u) * kvar[i] + u * kvar[i + 1]
    lat, lon, h = ecef_to_geodetic(pos_e, ellipsoid)
    rot = _local_from_o(lat, lon, fs.layer.rot_eo)
    f = np.einsum("nij,nj->ni", rot, f)
    fvar = np.einsum("nij,nj->ni", rot**2, fvar)
    wet = ssh - h > 0.0
    f[:, 2] += fs.water * (np.where(wet, ssh - h, 0.0) + 0.5 * wet * moving) / MGAL
    (dg, xi, eta), gmag = _components(f, lat, lon, h, ellipsoid)
    fsig = np.sqrt(fvar)
    to_arcsec = MGAL / gmag / ARCSEC
    return {"dg": dg, "xi": xi, "eta": eta, "dg_sigma": fsig[:, 2],
            "xi_sigma": fsig[:, 1] * to_arcsec, "eta_sigma": fsig[:, 0] * to_arcsec}


def reference_departure(ref, sources: np.ndarray, level: np.ndarray) -> dict:
    """How far the solution moved from the reference field, per component: the rms of
    (solution - reference) at its points and that rms in the reference's own sigmas."""
    x = np.r_[sources, level]
    pred = np.concatenate([ref.a_src, ref.a_level], axis=2) @ x + ref.offset
    out = {"n_points": int(ref.observed.shape[0])}
    for name, ax in (("dg", 2), ("xi", 1), ("eta", 0)):
        use = np.isfinite(ref.observed[:, ax])
        if not use.any():
            continue
        diff = pred[use, ax] - ref.observed[use, ax]
        out[name] = {"n": int(use.sum()),
                     "rms_mgal": float(np.sqrt(np.mean(diff**2))),
                     "rms_normalized": float(np.sqrt(np.mean((diff / ref.sigma[use, ax]) ** 2)))}
    return out
