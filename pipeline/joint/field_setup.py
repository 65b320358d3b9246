"""The field model's fixed inputs: source layers, knots, kernels and the sea-level process.

:class:`FieldConfig` (configuration ``[field]``) sets the geometry of the equivalent-source
model of :mod:`vgrav.factors.field_sources` and the starting values of its statistics (which
:mod:`vgrav.pipeline.joint.field_prior` then estimates from the survey). Lengths are in grid
spacings so that one setting serves a 100 m and a 250 m product grid.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from vgrav.factors.earth.geodesy import ecef_to_geodetic
from vgrav.factors.field_sources import SourceLayer, level_basis, source_kernel
from vgrav.factors.grid import MapGrid
from vgrav.factors.knot_factor import Knots, place_knots
from vgrav.factors.sea_level import SeaLevelModel

__all__ = ["FieldConfig", "FieldSetup", "ReferenceSetup", "field_setup", "reference_setup",
           "sea_level_model"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FieldConfig:
    """Settings of the equivalent-source field model (configuration ``[field]``).

    Parameters
    ----------
    source_layers : tuple of float
        ``(spacing, depth)`` of each source layer, flattened, in product-grid spacings; the
        depth is below the deepest data (and below the reference surface). Default: a layer at
        the grid spacing one spacing deep, and one four times coarser and deeper.
    source_sigma : tuple of float
        Prior sigma of a source strength per layer (mGal); the starting value when
        ``fit_statistics`` estimates it.
    source_margin : float
        Each layer extends this many of its depths beyond the tack and tie lines.
    knot_spacing : float
        Knot spacing along the 3-D path, in grid spacings.
    white_density : float
        Density of the white slack of every gravitation row, mGal sqrt(s) (the linear
        interpolation between knots; per second, not per keyframe interval).
    residual_sigma : float
        Sigma of the field the sources do not represent (vertical; each horizontal component
        has 1/sqrt(2) of it, as for an isotropic potential field), mGal; starting value of the
        fit.
    residual_length : float
        Correlation length of that field along the path, in depths of the shallowest layer.
    outside_sigma : float
        Sigma of the unrepresented field at knots beyond the shallowest layer (a harbour tie
        kilometres away): the sources say nothing of the field there (mGal).
    level_sigma : tuple of 3 float
        Prior sigma of the field's level over the area, east, north, up (mGal); 50 mGal is
        about 10 arcsec of deflection.
    gradient_sigma : float
        Prior sigma of each regional gradient parameter (mGal/km): the field of sources beyond
        the layers; the starting value when ``fit_statistics`` estimates it.
    fit_statistics : bool
        Estimate the source sigmas and the residual sigma by maximum likelihood from the first
        solve's knots, then solve again with them.
    first_solve_iterations : int
        Gauss-Newton iterations of that first solve at most. The fit needs the knots to a
        fraction of their sigma, not the converged solution: on tsl-reference the fourth and
        fifth iterations from dead reckoning lowered the cost by 2e-4 and 7e-6 of it.
    statistics_from : {"evidence", "knots"}
        What ``fit_statistics`` maximises for the source sigmas: the marginal likelihood of
        all the data (the first solve's graph with every other variable eliminated onto the
        field, :mod:`marginal_likelihood`), or that of the first solve's vertical knot values
        alone (:mod:`field_prior`; the unrepresented field's and the regional gradient's
        sigmas come from the knots either way).
    evidence_max_cost_change : float
        The evidence rests on the first solve's linearisation: used only when that solve's
        last iteration lowered the cost by at most this fraction of it (else the knot fit's
        statistics; on the demo and the benchmark scenarios 1e-4, on tsl-reference 0.01).
    statistics_uncertainty : bool
        Add the fitted statistics' own uncertainty to the map's and the track's field
        covariance (the Kackar-Harville correction, :mod:`statistics_uncertainty`): a small
        survey determines the split between field and bias loosely, and its map moves with
        the fitted sigmas.
    knot_noise_sigma : float
        The first solve's estimation noise of the vertical knot values in that fit (mGal).
    hyper_log_sigma : float
        Width (natural log) of the weak prior around the starting values in that fit.
    evidence_prior_centre : {"configuration", "knots"}
        Centre of the evidence's weak prior on the source sigmas: ``source_sigma`` above, or
        the knot fit's sigmas (the survey's own along-track field; on the benchmark scenarios
        better on tide-given, over-confident across two depths: docs/benchmarks.md).
    max_fit_knots : int
        Knots used by the fit at most (evenly thinned; its cost grows with their cube).
    reference_max_points : int
        Reference-field points used at most (SURVEY_FORMAT v1.1 ``reference_field``; evenly
        thinned: their errors are correlated, and the rows are dense).
    """

    source_layers: tuple[float, ...] = (1.0, 1.0, 4.0, 4.0)
    source_sigma: tuple[float, ...] = (10.0, 10.0)
    source_margin: float = 2.0
    knot_spacing: float = 0.25
    white_density: float = 0.1
    residual_sigma: float = 1.0
    residual_length: float = 0.5
    outside_sigma: float = 50.0
    level_sigma: tuple[float, float, float] = (50.0, 50.0, 50.0)
    gradient_sigma: float = 1.0
    fit_statistics: bool = True
    first_solve_iterations: int = 3
    statistics_from: str = "evidence"
    evidence_max_cost_change: float = 0.05
    statistics_uncertainty: bool = True
    knot_noise_sigma: float = 0.3
    hyper_log_sigma: float = 1.5
    evidence_prior_centre: str = "configuration"
    max_fit_knots: int = 800
    reference_max_points: int = 600

    def layer_specs(self, spacing: float) -> list[tuple[float, float]]:
        pairs = np.asarray(self.source_layers, float).reshape(-1, 2) * spacing
        return [(float(a), float(b)) for a, b in pairs]

    def level_prior_sigma(self) -> np.ndarray:
        """(8,) prior sigmas of the level (mGal) and the regional gradient (mGal/km)."""
        return np.r_[np.asarray(self.level_sigma, float), np.full(5, float(self.gradient_sigma))]

    def residual_sigmas(self) -> np.ndarray:
        """(3,) east, north, up sigma of the unrepresented field (mGal)."""
        s = float(self.residual_sigma)
        return np.array([s / np.sqrt(2.0), s / np.sqrt(2.0), s])


@dataclass
class FieldSetup:
    """Inputs of the field factors (fixed during a solve).

    Attributes
    ----------
    layer : SourceLayer
    knots : Knots
    kernel : (n_knot, 3, n_src)
        Source kernel at the knots.
    basis : (n_knot, 3, 8)
        Level and gradient basis at the knots.
    inside : (n_knot,)
        Knots over the shallowest source layer.
    residual_length : float
        Correlation length of the unrepresented field (m).
    ssh_interval : (K-1,)
        The survey's static sea-surface height at each interval midpoint (m).
    tide_interval : (K-1,)
        The survey's known tide at each interval's mid time (m; a ``t, ssh`` series minus its
        mean, else zero).
    water : float
        4 pi G rho_w (s^-2).
    h_ref : float
        Ellipsoidal height of the product surface (m).
    reference_depth : float
        Its depth (m).
    sea_level : SeaLevelModel or None
    config : FieldConfig
    source_sigma : (n_src,)
        Prior sigma of each source (mGal), by layer.
    """

    layer: SourceLayer
    knots: Knots
    kernel: np.ndarray
    basis: np.ndarray
    inside: np.ndarray
    residual_length: float
    ssh_interval: np.ndarray
    tide_interval: np.ndarray
    water: float
    h_ref: float
    reference_depth: float
    sea_level: SeaLevelModel | None
    config: FieldConfig
    source_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference: object | None = None  # ReferenceSetup

    def residual_sigma(self) -> np.ndarray:
        """(n_knot, 3) sigma of the unrepresented field at each knot (mGal)."""
        inner = self.config.residual_sigmas()[None, :]
        return np.where(self.inside[:, None], inner, self.config.outside_sigma)

    def with_statistics(self, source_sigma: tuple, residual_sigma: float,
                        gradient_sigma: float) -> FieldSetup:
        """The same setup with new field statistics (a new config)."""
        import dataclasses

        cfg = dataclasses.replace(self.config, source_sigma=tuple(float(v) for v in source_sigma),
                                  residual_sigma=float(residual_sigma),
                                  gradient_sigma=float(gradient_sigma))
        return dataclasses.replace(self, config=cfg,
                                   source_sigma=np.asarray(cfg.source_sigma, float)[
                                       self.layer.layer])

    def moved(self, knot_pos_e: np.ndarray) -> FieldSetup:
        """The setup with the knots at new positions (the kernel recomputed)."""
        import dataclasses

        knots = self.knots.moved(knot_pos_e)
        return dataclasses.replace(self, knots=knots,
                                   kernel=source_kernel(knots.pos_e, self.layer),
                                   basis=level_basis(knots.pos_e, self.layer))


def sea_level_model(t0: float, t1: float, *, series: bool, sigma: float, series_sigma: float,
                    period: float, quality: float, step: float) -> SeaLevelModel | None:
    """The sea-level offset process for a survey (None when its sigma is zero).

    ``series``: the survey gives ``ssh`` as a time series, so only its error is unknown.
    """
    s = series_sigma if series else sigma
    if s <= 0:
        return None
    return SeaLevelModel.covering(t0, t1, step=step, sigma=s, period=period, quality=quality)


def field_setup(config: FieldConfig, *, ellipsoid, t_key: np.ndarray, pos_e: np.ndarray,
                used_key: np.ndarray, line_mask: np.ndarray, grid: MapGrid,
                origin_lonlat: tuple[float, float], h_ref: float, reference_depth: float,
                ssh_interval: np.ndarray, water: float,
                sea_level: SeaLevelModel | None,
                tide_interval: np.ndarray | None = None,
                layer: SourceLayer | None = None) -> FieldSetup:
    """Place the source layers and the knots.

    Parameters
    ----------
    t_key, pos_e : (K,), (K, 3)
        Keyframe times and (initial) ECEF positions.
    used_key : (K,) bool
        Keyframes with IMU data: the deepest of them sets the sources' depth.
    line_mask : (K,) bool
        Keyframes on tack and tie lines: the layers cover them.
    grid : MapGrid
        The product grid (CRS, spacing, node alignment).
    layer : SourceLayer, optional
        Given source layers (a campaign's, shared by its surveys:
        :func:`vgrav.pipeline.joint.layout.shared_layout`); by default they are placed over
        this survey's lines, below its deepest data.
    """
    specs = config.layer_specs(grid.spacing)
    if layer is None:
        lat, lon, h = ecef_to_geodetic(pos_e, ellipsoid)
        x, y = grid.to_xy(lon, lat)
        h_deep = min(float(np.min(h[used_key])), h_ref)
        layer = SourceLayer.build(grid, x[line_mask], y[line_mask], h_deep, specs,
                                  margin_factor=config.source_margin,
                                  origin_lonlat=origin_lonlat, origin_h=h_ref,
                                  ellipsoid=ellipsoid)
    else:
        # the height the layers hang from (for the log line)
        h_deep = float(ecef_to_geodetic(layer.pos_e[:1], ellipsoid)[2][0] + layer.depth[0])
    knots = place_knots(t_key, pos_e, config.knot_spacing * grid.spacing)
    kernel = source_kernel(knots.pos_e, layer)
    lat_n, lon_n, _ = ecef_to_geodetic(knots.pos_e, ellipsoid)
    xn, yn = grid.to_xy(lon_n, lat_n)
    first = layer.layer == 0
    lo, hi = layer.xy[first].min(axis=0), layer.xy[first].max(axis=0)
    inside = (xn >= lo[0]) & (xn <= hi[0]) & (yn >= lo[1]) & (yn <= hi[1])
    shallow = specs[0][1]
    log.info("field: %d equivalent sources in %d layers (%s), %d knots every %.0f m along the "
             "path, %d of them beyond the sources", layer.n, len(specs),
             ", ".join(f"{s:.0f} m apart, {d:.0f} m below h = {h_deep:.0f} m"
                       for s, d in specs), knots.n, knots.spacing, int((~inside).sum()))
    return FieldSetup(layer=layer, knots=knots, kernel=kernel,
                      basis=level_basis(knots.pos_e, layer), inside=inside,
                      residual_length=config.residual_length * shallow,
                      ssh_interval=np.asarray(ssh_interval, float),
                      tide_interval=(np.zeros(len(ssh_interval)) if tide_interval is None
                                     else np.asarray(tide_interval, float)),
                      water=float(water),
                      h_ref=float(h_ref), reference_depth=float(reference_depth),
                      sea_level=sea_level, config=config,
                      source_sigma=np.asarray(config.source_sigma, float)[layer.layer])


@dataclass(frozen=True)
class ReferenceSetup:
    """The reference field's points inside the sources' reach, as the factor needs them.

    Attributes
    ----------
    a_src, a_level : (n, 3, n_src), (n, 3, 8)
        Disturbance at the points (their own east, north, up; mGal) per parameter.
    offset : (n, 3)
        The water layer at the reference depth (mGal, up).
    observed, sigma : (n, 3)
        Reference values and sigmas as east, north, up disturbance (mGal), NaN where missing.
    xy : (n, 2)
        Product-CRS positions (m).
    length : float
        Correlation length of the errors (m).
    lonlat : (n, 2)
        The points (deg), for the summary.
    """

    a_src: np.ndarray
    a_level: np.ndarray
    offset: np.ndarray
    observed: np.ndarray
    sigma: np.ndarray
    xy: np.ndarray
    length: float
    lonlat: np.ndarray


def reference_setup(table, fs: FieldSetup, grid: MapGrid, ellipsoid, *,
                    max_points: int) -> ReferenceSetup | None:
    """Reference-field rows for the points over the sources (None when none are).

    Points beyond the outermost source layer are left out: the model cannot represent the
    field there, so they would inform it wrongly. More than ``max_points`` are thinned evenly
    (the errors are correlated: neighbouring points add little).
    """
    from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
    from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
    from vgrav.factors.earth.normal_gravity import normal_gravity_magnitude

    if table is None or len(table) == 0:
        return None
    lon = np.asarray(table.lon, float)
    lat = np.asarray(table.lat, float)
    x, y = grid.to_xy(lon, lat)
    lo, hi = fs.layer.xy.min(axis=0), fs.layer.xy.max(axis=0)
    keep = np.flatnonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))
    if keep.size == 0:
        log.warning("reference field: none of its %d points lies over the sources; not used",
                    len(table))
        return None
    if keep.size > max_points:
        keep = keep[np.unique(np.linspace(0, keep.size - 1, max_points).round().astype(int))]
    lon, lat, x, y = lon[keep], lat[keep], x[keep], y[keep]
    h = np.full(lon.size, fs.h_ref)
    pos = geodetic_to_ecef(lat, lon, h, ellipsoid)
    rot = np.einsum("nji,jk->nik", enu_to_ecef_matrix(lat, lon), fs.layer.rot_eo)
    a_src = np.einsum("nij,njk->nik", rot, source_kernel(pos, fs.layer))
    a_level = np.einsum("nij,njk->nik", rot, level_basis(pos, fs.layer))
    gmag = normal_gravity_magnitude(lat, h, ellipsoid) / MGAL  # mGal
    to_mgal = gmag * ARCSEC  # mGal per arcsec
    col = {c: np.asarray(getattr(table, c), float)[keep] for c in
           ("dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma")}
    observed = np.column_stack([-to_mgal * col["eta"], -to_mgal * col["xi"], -col["dg"]])
    sigma = np.column_stack([to_mgal * col["eta_sigma"], to_mgal * col["xi_sigma"],
                             col["dg_sigma"]])
    offset = np.zeros((lon.size, 3))
    offset[:, 2] = fs.water * fs.reference_depth / MGAL
    log.info("reference field: %d of its %d points over the sources (dg %d, xi %d, eta %d), "
             "errors correlated over %.0f m", lon.size, len(table),
             int(np.isfinite(col["dg"]).sum()), int(np.isfinite(col["xi"]).sum()),
             int(np.isfinite(col["eta"]).sum()), table.length)
    return ReferenceSetup(a_src=a_src, a_level=a_level, offset=offset, observed=observed,
                          sigma=sigma, xy=np.column_stack([x, y]), length=float(table.length),
                          lonlat=np.column_stack([lon, lat]))
