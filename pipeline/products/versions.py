"""Versions of vgrav, its dependencies and the native libraries, for summary.json.

A product is only reproducible with the software that made it: the numbers depend on GTSAM's
solver, PROJ's transformations and GDAL's GeoTIFF writer as much as on vgrav itself.
"""

from __future__ import annotations

import platform
from importlib.metadata import PackageNotFoundError, version

__all__ = ["PACKAGES", "software_versions"]

#: Python distributions whose versions are recorded, in the order written.
PACKAGES: tuple[str, ...] = (
    "vgrav", "gtsam", "numpy", "scipy", "pandas", "pyproj", "rasterio", "pygeodesy", "gsw",
)

NOT_INSTALLED = "not installed"


def _distribution_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return NOT_INSTALLED


def software_versions() -> dict[str, str]:
    """Versions of the software that produced a set of products.

    Returns
    -------
    dict of str to str
        One entry per distribution in :data:`PACKAGES` (``"not installed"`` when absent), plus
        ``python`` (interpreter version), ``proj`` (the PROJ library pyproj runs on), ``gdal``
        (the GDAL library rasterio runs on) and ``platform`` (operating system and machine).
    """
    out = {name: _distribution_version(name) for name in PACKAGES}
    out["python"] = platform.python_version()
    try:
        import pyproj

        out["proj"] = pyproj.proj_version_str
    except ImportError:
        out["proj"] = NOT_INSTALLED
    try:
        import rasterio

        out["gdal"] = rasterio.__gdal_version__
    except ImportError:
        out["gdal"] = NOT_INSTALLED
    out["platform"] = platform.platform()
    return out
