"""The survey's sea surface (survey.toml ``[survey].sea_surface_height``): a number, a static
surface of points (``lon, lat, ssh``) or a time series (``t, ssh``, SURVEY_FORMAT.md v1.1).

:class:`SeaSurface` splits it into a static part, ``static(lat, lon)`` (the number, the
interpolated surface, or a series' mean), and a known time-varying part, ``tide(t)`` (a
series minus its mean, interpolated linearly in t; zero otherwise). The vehicle's ellipsoidal
height is ``static + tide - depth``.

The two parts act differently on gravity (the processor's water layer,
:mod:`vgrav.factors.knot_factor`): the water column above a point at a fixed height is a
Bouguer slab, so 1 m more depth below a *static* surface makes the disturbance's up component
grow by 4 pi G rho_w (the slab above pulls up, the one now below no longer pulls down:
-0.086 mGal/m of dg), whereas a tide that raises the surface by 1 m over a point at a fixed
height adds only the slab above it, 2 pi G rho_w (-0.043 mGal/m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SeaSurface", "sea_surface", "sea_surface_function"]


@dataclass(frozen=True)
class SeaSurface:
    """Static and tidal parts of the survey's sea surface.

    Attributes
    ----------
    is_series : bool
        The survey gave ``ssh`` as a time series.
    """

    _static: object
    _t: np.ndarray | None = None
    _tide: np.ndarray | None = None

    @property
    def is_series(self) -> bool:
        return self._t is not None

    def static(self, lat, lon) -> np.ndarray:
        """The static surface (m above the ellipsoid) at lat, lon (degrees)."""
        return self._static(lat, lon)

    def tide(self, t) -> np.ndarray:
        """The known time-varying part (m) at times t (s): zero without a series."""
        t = np.asarray(t, float)
        if self._t is None:
            return np.zeros(t.shape)
        return np.interp(t, self._t, self._tide)

    def at(self, lat, lon, t) -> np.ndarray:
        """The instantaneous surface (m above the ellipsoid)."""
        return self.static(lat, lon) + self.tide(t)


def sea_surface(ssh) -> SeaSurface:
    """The :class:`SeaSurface` of survey.toml's ``sea_surface_height`` value."""
    if not isinstance(ssh, int | float) and hasattr(ssh, "t") and not hasattr(ssh, "lon"):
        t = np.asarray(ssh.t, float)
        values = np.asarray(ssh.ssh, float)
        mean = float(np.mean(values))
        return SeaSurface(_static_function(mean), t, values - mean)
    return SeaSurface(_static_function(ssh))


def sea_surface_function(ssh):
    """The static part as a function of (lat, lon) degrees (see :class:`SeaSurface`)."""
    return sea_surface(ssh).static


def _static_function(ssh):
    if isinstance(ssh, int | float):
        value = float(ssh)
        return lambda lat, lon: np.full(np.shape(lat), value)
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    pts = np.column_stack([np.asarray(ssh.lon, float), np.asarray(ssh.lat, float)])
    vals = np.asarray(ssh.ssh, float)
    near = NearestNDInterpolator(pts, vals)
    try:
        lin = LinearNDInterpolator(pts, vals)
    except Exception:  # fewer than 3 points or collinear: nearest only
        lin = None

    def f(lat, lon):
        q = np.column_stack([np.ravel(lon), np.ravel(lat)])
        out = lin(q) if lin is not None else np.full(len(q), np.nan)
        out = np.where(np.isfinite(out), out, near(q))
        return out.reshape(np.shape(lat))

    return f
