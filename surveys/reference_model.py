"""A simulated reference field (reference.csv): the truth plus a spatially correlated error.

``[reference_field] kind = "truth-plus-error"`` gives the processor prior knowledge of the
field as a user would take it from a global model or an earlier survey
(SURVEY_FORMAT.md "Reference field"): on a grid of the product CRS covering the lines plus
``margin``, every component of ``components`` is the true value at the reference depth plus an
error drawn from a stationary Gaussian random field of rms ``sigma_dg`` (dg) or ``sigma_defl``
(xi, eta), correlated over ``length`` (:func:`correlated_field`); the components' errors are
independent of each other. The sigmas written are the drawn errors' sigmas, so the file is
honest about itself.
"""

from __future__ import annotations

import math

import numpy as np

from vgrav.surveys.scenario_sections import REFERENCE_COMPONENTS

__all__ = ["REFERENCE_COLUMNS", "RANDOM_MODES", "correlated_field", "reference_table"]

#: Columns of reference.csv (SURVEY_FORMAT.md v1.1).
REFERENCE_COLUMNS = ("lon", "lat", "dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma")
#: Plane waves per random field.
RANDOM_MODES = 256


def correlated_field(x, y, *, sigma: float, length: float, covariance: str,
                     rng: np.random.Generator, modes: int = RANDOM_MODES) -> np.ndarray:
    """A stationary, isotropic, zero-mean random field at points (x, y) (m).

    Random-phase spectral method: ``f(p) = sigma sqrt(2/M) sum_m cos(k_m . p + phi_m)`` with
    the wave vectors k_m drawn from the covariance's spectral density and uniform phases, so
    that ``E[f(p) f(p + d)] = sigma^2 E[cos(k . d)]`` is the covariance exactly:

    - "gaussian": ``sigma^2 exp(-|d|^2 / (2 length^2))``, k ~ N(0, I / length^2);
    - "exponential": ``sigma^2 exp(-|d| / length)``, |k| with the density
      ``length^2 k (1 + length^2 k^2)^(-3/2)`` (the 2-D Hankel pair of the exponential), drawn
      by inverting its distribution ``1 - (1 + length^2 k^2)^(-1/2)``, direction uniform.

    Parameters
    ----------
    x, y : array_like
        Point coordinates, m (a projected CRS).
    sigma : float
        rms of the field.
    length : float
        Correlation length, m.
    covariance : {"gaussian", "exponential"}
    rng : Generator
        Draws ``3 * modes`` numbers (wave vectors, phases).
    modes : int
        M.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if covariance == "gaussian":
        k = rng.normal(0.0, 1.0 / length, (modes, 2))
    elif covariance == "exponential":
        u = rng.random(modes)
        radius = np.sqrt((1.0 - u) ** -2 - 1.0) / length
        angle = rng.uniform(0.0, 2.0 * math.pi, modes)
        k = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    else:
        raise ValueError(f"covariance {covariance!r}: expected 'gaussian' or 'exponential'")
    phase = rng.uniform(0.0, 2.0 * math.pi, modes)
    # coordinates relative to the points' centre: the same phases mean the same field
    # wherever the grid lies, and the cosines' arguments stay small
    x0, y0 = (float(np.mean(x)), float(np.mean(y))) if x.size else (0.0, 0.0)
    arg = np.multiply.outer(x - x0, k[:, 0]) + np.multiply.outer(y - y0, k[:, 1]) + phase
    return sigma * math.sqrt(2.0 / modes) * np.cos(arg).sum(axis=-1)


def reference_table(spec, truth: dict, rng: np.random.Generator) -> tuple[dict, dict]:
    """reference.csv's columns from the truth on its grid.

    Parameters
    ----------
    spec : ReferenceFieldSpec
        The scenario's ``[reference_field]``.
    truth : dict
        ``x, y`` (m, product CRS), ``lon, lat`` (deg), ``dg`` (mGal), ``xi, eta`` (arcsec) at
        the grid nodes, at the reference depth.
    rng : Generator
        The "reference" stream: one field per component, in the order dg, xi, eta (a component
        not given still draws its field, so that the others do not depend on ``components``).

    Returns
    -------
    table : dict
        The :data:`REFERENCE_COLUMNS`; components not given are NaN (empty cells), with NaN
        sigmas.
    errors : dict
        The drawn error of each component at the nodes (for the truth folder's record).
    """
    n = len(truth["x"])
    table = {"lon": np.asarray(truth["lon"], float), "lat": np.asarray(truth["lat"], float)}
    errors = {}
    for comp in REFERENCE_COMPONENTS:
        sigma = spec.sigma_dg if comp == "dg" else spec.sigma_defl
        err = correlated_field(truth["x"], truth["y"], sigma=sigma, length=spec.length,
                               covariance=spec.covariance, rng=rng)
        errors[comp] = err
        given = comp in spec.components
        table[comp] = np.asarray(truth[comp], float) + err if given else np.full(n, np.nan)
        table[f"{comp}_sigma"] = np.full(n, sigma if given else np.nan)
    return {c: table[c] for c in REFERENCE_COLUMNS}, errors
