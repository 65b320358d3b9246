"""The simulator's true sea surface in time: tides and surge about the mean sea surface.

    ssh(t) = ssh_0 + sum_i A_i cos(2 pi t / P_i + phi_i) + surge(t)

``ssh_0`` is ``[scenario] sea_surface_height`` (m above the ellipsoid), the tidal constituents
are ``[sea] tides`` (amplitude m, period h, phase deg at t = 0), and the surge is a smooth,
stationary, zero-mean random process of rms ``[sea] surge_sigma`` and autocorrelation
``sigma^2 exp(-s^2 / (2 T^2))``, ``T = [sea] surge_time``. It is drawn by the random-phase
spectral method (:func:`smooth_process`): K cosines with frequencies drawn from the process's
spectral density (a Gaussian of standard deviation 1/T in angular frequency) and uniform
phases, each of amplitude ``sigma sqrt(2 / K)``, so that the autocorrelation over the draws is
exactly the one above and every realisation is analytic: the trajectory needs ssh and its
first two time derivatives (:meth:`SeaLevel.jet`), as the vehicle keeps its depth below the
instantaneous surface. The same process (other parameters, another random stream) is the
error of the tide series the simulator writes to ssh.csv.
"""

from __future__ import annotations

import math

import numpy as np

from vgrav.surveys.jets import Jet

__all__ = ["SURGE_COMPONENTS", "SeaLevel", "smooth_process", "evaluate_cosines"]

#: Cosines per smooth random process (surge, ssh.csv error).
SURGE_COMPONENTS = 32


def smooth_process(sigma: float, time: float, rng: np.random.Generator,
                   components: int = SURGE_COMPONENTS) -> np.ndarray:
    """A smooth zero-mean random process as cosines: rows (amplitude, omega, phase).

    Parameters
    ----------
    sigma : float
        rms of the process (any unit; the amplitudes carry it).
    time : float
        Correlation time T, s: autocorrelation ``sigma^2 exp(-s^2 / (2 T^2))``.
    rng : Generator
        Draws the frequencies and the phases (always ``2 * components`` numbers).
    components : int
        Number of cosines K.

    Returns
    -------
    ndarray, shape (K, 3)
        ``amplitude`` (sigma sqrt(2/K)), ``omega`` (rad/s, |N(0, 1/T^2)|) and ``phase`` (rad).
    """
    omega = np.abs(rng.normal(0.0, 1.0 / time, components))
    phase = rng.uniform(0.0, 2.0 * math.pi, components)
    amp = np.full(components, sigma * math.sqrt(2.0 / components))
    return np.column_stack([amp, omega, phase])


def evaluate_cosines(rows: np.ndarray, t, derivatives: int = 0):
    """sum_k a_k cos(w_k t + p_k) and its first ``derivatives`` (0..2) time derivatives."""
    t = np.asarray(t, float)
    v = np.zeros(t.shape)
    d1 = np.zeros(t.shape)
    d2 = np.zeros(t.shape)
    for a, w, p in rows:
        if a == 0.0:
            continue
        arg = w * t + p
        c = np.cos(arg)
        v += a * c
        if derivatives >= 1:
            d1 -= a * w * np.sin(arg)
        if derivatives >= 2:
            d2 -= a * w * w * c
    return (v, d1, d2)[:derivatives + 1] if derivatives else v


class SeaLevel:
    """The true sea surface height ssh(t), m above the ellipsoid (see the module docstring).

    Parameters
    ----------
    ssh0 : float
        Mean sea surface height, m.
    cosines : ndarray, shape (K, 3)
        Every periodic part (tides and surge) as rows (amplitude m, omega rad/s, phase rad).
    """

    def __init__(self, ssh0: float, cosines: np.ndarray):
        self.ssh0 = float(ssh0)
        self.cosines = np.asarray(cosines, float).reshape(-1, 3)

    @classmethod
    def from_scenario(cls, sc, rng: np.random.Generator) -> SeaLevel:
        """The sea surface of scenario ``sc``; ``rng`` (the "sea" stream) draws the surge."""
        rows = [(a, 2.0 * math.pi / (p * 3600.0), math.radians(ph)) for a, p, ph in sc.sea.tides]
        cos = np.array(rows, float).reshape(-1, 3)
        if sc.sea.surge_sigma > 0.0:
            cos = np.vstack([cos, smooth_process(sc.sea.surge_sigma, sc.sea.surge_time, rng)])
        return cls(sc.scenario.sea_surface_height, cos)

    @property
    def varies(self) -> bool:
        """True when the surface moves (any tide or surge of non-zero amplitude)."""
        return bool(np.any(self.cosines[:, 0] != 0.0))

    def __call__(self, t) -> np.ndarray:
        """ssh at times ``t`` (s), m."""
        return self.ssh0 + evaluate_cosines(self.cosines, t)

    def jet(self, t) -> Jet:
        """ssh with its first and second time derivatives (m, m/s, m/s^2)."""
        v, d1, d2 = evaluate_cosines(self.cosines, t, 2)
        return Jet(self.ssh0 + v, d1, d2)
