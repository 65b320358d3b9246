"""The survey's sea-surface height as a function of position (survey.toml
``[survey].sea_surface_height``: a number or a table of points)."""

from __future__ import annotations

import numpy as np

__all__ = ["sea_surface_function"]


def sea_surface_function(ssh):
    """Sea-surface height as a function of (lat, lon) degrees (number or SeaSurfaceTable).

    A ``t, ssh`` series (SeaSurfaceSeries, SURVEY_FORMAT.md v1.1) is read and validated by the
    survey reader, but the processing does not model the sea level in time yet: it takes the
    series' mean as a constant surface (a stopgap until the processor uses ssh(t)).
    """
    if not isinstance(ssh, int | float) and hasattr(ssh, "t") and not hasattr(ssh, "lon"):
        ssh = float(np.mean(np.asarray(ssh.ssh, float)))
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
