"""Planning a fixture calibration: the optimal spindle tilt.

(7) is read as ``tan^4 alpha_opt = (D_thx + D_da + D_db / N) / (2 D_thx + 2 D_da + D_thy)``
(:func:`optimal_alpha`, with (29) for gyros); :func:`optimal_alpha_numeric` cross-checks it on
the full predicted covariance.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from vgrav.pipeline.calibration.accuracy import perp_eigen
from vgrav.pipeline.calibration.covariance import predicted_covariance
from vgrav.surveys.fixture_model import BlockParameters, FixtureDesign, FixtureErrors

__all__ = ["optimal_alpha", "optimal_alpha_numeric"]

def optimal_alpha(errors: FixtureErrors, n_turns: int, *, kind: str = "accel",
                  latitude: float = 0.0) -> float:
    """Optimal spindle tilt (7), rad, with (29) for gyros.

    ``tan^4 alpha = (D_thx + D_da + D_db / N) / (2 D_thx + 2 D_da + D_thy)``.
    """
    d_thx, d_da, d_thy = errors.equivalent(kind, latitude)
    num = d_thx + d_da + errors.delta_beta**2 / n_turns
    den = 2 * d_thx + 2 * d_da + d_thy
    if den <= 0 or num <= 0:
        raise ValueError("optimal_alpha (7) needs non-zero fixture angle errors")
    return math.atan((num / den) ** 0.25)


def optimal_alpha_numeric(design: FixtureDesign, errors: FixtureErrors, params: BlockParameters,
                          *, quantity: str = "align", nonlinearity: bool = True,
                          bounds_deg: tuple[float, float] = (5.0, 85.0)) -> float:
    """Tilt (rad) that minimises the mean predicted variance of ``quantity`` over the sensors.

    ``quantity`` is "align", "scale" or "bias"; uses :func:`predicted_covariance`, so it
    includes every error source and the a3 estimation. A cross-check of (7).
    """
    from scipy.optimize import minimize_scalar

    def cost(a_deg):
        d = replace(design, alpha=math.radians(a_deg))
        cov = predicted_covariance(d, params, errors, nonlinearity=nonlinearity)
        axis_p = params.axes @ d.block_to_fixture.T
        if quantity == "bias":
            return float(np.mean(cov[:, 4, 4]))
        if quantity == "scale":
            return float(np.mean(cov[:, 0, 0] / params.scale**2))
        return float(np.mean([np.sum(perp_eigen(c[1:4, 1:4], e))
                              for c, e in zip(cov, axis_p, strict=True)]))

    res = minimize_scalar(cost, bounds=bounds_deg, method="bounded", options={"xatol": 1e-3})
    return math.radians(float(res.x))
