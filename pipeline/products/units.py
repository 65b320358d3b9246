"""Units of every product column and map band, from one registry (summary.json ``units``).

The products contract (SURVEY_FORMAT.md v1.1) writes no unit into a cell; summary.json says, for
every CSV product, the unit of each of its columns. The names follow a few rules, so that a
column added later (a map band ``dg_rel_sigma``, a sensor column ``accel_scale_x``) gets its
unit without a new entry:

- ``<name>_sigma`` has the unit of ``<name>``;
- a name that is, or starts with, ``dg`` / ``coe_dg`` is mGal; ``xi`` / ``eta`` (and their
  ``coe_``) arcsec;
- sensors.csv: ``accel_bias_*`` m/s^2, ``gyro_bias_*`` rad/s, ``*scale*`` dimensionless
  (``"1"``, the CF spelling), ``*misalignment*`` rad;
- text columns (``line_id``, ``kind``, ``stage``, ``sensor``) have the unit ``""``.

:func:`display_unit` gives the unit a person reads a sensors.csv column in (mGal, deg/h, ppm,
arcsec) with the conversion from SI, for the report and the CLI.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

__all__ = ["DIMENSIONLESS", "EXACT", "RESIDUAL_UNITS", "TEXT_COLUMNS", "column_unit",
           "display_unit", "table_units"]

DIMENSIONLESS = "1"

#: text columns: no unit
TEXT_COLUMNS = frozenset({"line_id", "line_a", "line_b", "kind", "stage", "sensor"})

#: columns whose unit is fixed by the contract (after the ``_sigma`` rule)
EXACT: dict[str, str] = {
    "t": "s", "t_a": "s", "t_b": "s", "t_start": "s", "t_end": "s",
    "lat": "degree", "lon": "degree", "x": "m", "y": "m", "h": "m", "depth": "m",
    "v_east": "m/s", "v_north": "m/s", "v_up": "m/s",
    "roll": "degree", "pitch": "degree", "heading": "degree", "heading_a": "degree",
    "heading_b": "degree", "angle": "degree",
    "sigma_east": "m", "sigma_north": "m", "sigma_up": "m",
    "dist_a": "m", "dist_b": "m", "touch": DIMENSIONLESS, "crossing_id": DIMENSIONLESS,
    "normalized": DIMENSIONLESS, "rejected": DIMENSIONLESS,
    # residuals.csv: in the unit of the row's sensor (RESIDUAL_UNITS)
    "residual": "unit of the row's sensor (see residual_units)",
}

#: unit of residuals.csv ``residual`` by the row's ``sensor``
RESIDUAL_UNITS = {"depth": "m", "dvl_x": "m/s", "dvl_y": "m/s", "dvl_z": "m/s",
                  "gnss_east": "m", "gnss_north": "m", "gnss_up": "m"}

_FIELD_PREFIX = (("coe_dg", "mGal"), ("coe_xi", "arcsec"), ("coe_eta", "arcsec"),
                 ("dg", "mGal"), ("xi", "arcsec"), ("eta", "arcsec"))
_SENSOR_RULES = (("accel_bias", "m/s^2"), ("gyro_bias", "rad/s"), ("misalignment", "rad"),
                 ("scale", DIMENSIONLESS))


def column_unit(name: str) -> str | None:
    """Unit of a product column or map band by its name; None when no rule knows it.

    Examples: ``dg_sigma`` -> ``mGal``, ``xi_raw`` -> ``arcsec``, ``accel_bias_z_sigma`` ->
    ``m/s^2``, ``dvl_scale`` -> ``1``, ``line_id`` -> ``""``.
    """
    name = str(name)
    if name in TEXT_COLUMNS:
        return ""
    base = name.removesuffix("_sigma") if name.endswith("_sigma") else name
    if base in EXACT:
        return EXACT[base]
    for prefix, unit in _FIELD_PREFIX:
        if base == prefix or base.startswith(prefix + "_"):
            return unit
    for pattern, unit in _SENSOR_RULES:
        if pattern in base:
            return unit
    return None


def table_units(columns: Iterable[str]) -> dict[str, str | None]:
    """``{column: unit}`` for the columns of one table, in their order."""
    return {str(c): column_unit(c) for c in columns}


#: SI unit -> (factor, unit shown): what a person reads a sensor term in
_DISPLAY = {"m/s^2": (1e5, "mGal"), "rad/s": (180.0 / math.pi * 3600.0, "deg/h"),
            "rad": (180.0 / math.pi * 3600.0, "arcsec")}


def display_unit(name: str, values_median: float | None = None) -> tuple[float, float, str]:
    """How to show a sensors.csv column: ``shown = (value - offset) * factor`` in ``unit``.

    Accelerometer terms in mGal, gyro terms in deg/h, misalignments in arcsec, scale factors
    in ppm. A scale factor written as the factor itself (``K = 1 + error``, as ``dvl_scale``:
    its median is near 1) is shown as its error ``(K - 1)`` in ppm; one written as the error
    (median near 0) as ``error * 1e6``. Sigmas take the same factor and no offset. Unknown
    names are shown as they are, with the unit the registry gives (or ``"?"``).

    Returns
    -------
    offset, factor : float
    unit : str
    """
    base = name.removesuffix("_sigma")
    is_sigma = name.endswith("_sigma")
    unit = column_unit(base)
    if unit == DIMENSIONLESS and "scale" in base:
        near_one = (values_median is not None and math.isfinite(values_median)
                    and abs(values_median - 1.0) < 0.5)
        return (0.0 if is_sigma or not near_one else 1.0), 1e6, "ppm"
    if unit in _DISPLAY:
        factor, shown = _DISPLAY[unit]
        return 0.0, factor, shown
    return 0.0, 1.0, unit if unit else "?"
