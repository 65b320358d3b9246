"""Survey-folder tables: the typed tables of SURVEY_FORMAT.md and their builders.

Each table loads into a frozen dataclass of read-only numpy arrays: ``t`` (float64 s since
``[survey].time_origin``) and named arrays with frame suffixes (``_b`` body FRD, ``_d`` DVL
frame). The reading itself (CSV/Parquet, column, dtype, NaN and time checks) is
:mod:`vgrav.surveys.table_reader`; problems are added to an
:class:`~vgrav.surveys.errors.ErrorCollector`, one line each, naming the file, the row and the
value.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from vgrav.surveys import columns as C
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.table_reader import (
    MAX_REPORTED,
    MAX_TABLE_BYTES,
    Column,
    check_positive,
    check_range,
    fmt_number,
    read_raw,
    report_rows,
)

#: ``locate(i)`` -> "row N (line L)" for the 0-based data row ``i`` of a table's file: how the
#: later checks name a row (None for a table built in code).
RowLocator = Callable[[int], str]

__all__ = [
    "RowLocator", "ImuIncrements", "ImuRates", "ImuRedundant", "ImuTable", "DepthTable",
    "DvlTable", "GnssTable", "LinesTable", "SeaSurfaceTable", "SeaSurfaceSeries",
    "ReferenceFieldTable", "REFERENCE_FIELD_COMPONENTS",
]

#: The field components of a reference field file, each with its ``<component>_sigma``.
REFERENCE_FIELD_COMPONENTS = ("dg", "xi", "eta")


def _frozen(a: np.ndarray, dtype=np.float64) -> np.ndarray:
    """``a`` as a read-only array (no copy when it already has the dtype)."""
    a = np.array(a, dtype=dtype, copy=None)
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------------------------
# the tables


@dataclass(frozen=True, eq=False)
class ImuIncrements:
    """``[imu].kind = "increments"``.

    Attributes
    ----------
    t : (N,) s
    dtheta_b : (N, 3) rad, angle increment over (t[i-1], t[i]], body frame FRD.
    dvel_b : (N, 3) m/s, velocity increment (integrated specific force) over (t[i-1], t[i]].
    Index 0 (data row 1) only marks the start time; its increments are set to 0 when the file
    leaves them empty.
    """

    t: np.ndarray
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    file: str = "imu.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)
    kind: ClassVar[str] = "increments"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuRates:
    """``[imu].kind = "rates"``: ``gyro_b`` (N, 3) rad/s and ``accel_b`` (N, 3) m/s^2 (specific
    force), averaged over (t[i-1], t[i]], body frame FRD. Row 0 as for increments."""

    t: np.ndarray
    gyro_b: np.ndarray
    accel_b: np.ndarray
    file: str = "imu.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)
    kind: ClassVar[str] = "rates"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuRedundant:
    """``[imu].kind = "redundant"``: ``gyro`` (N, M) rad and ``accel`` (N, K) m/s, each sensor's
    own increment over (t[i-1], t[i]] along its own axis (axes in calibration.toml)."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    file: str = "imu.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)
    kind: ClassVar[str] = "redundant"

    def __len__(self) -> int:
        return len(self.t)


ImuTable = ImuIncrements | ImuRates | ImuRedundant


@dataclass(frozen=True, eq=False)
class DepthTable:
    """depth.csv: ``depth`` (m, positive down) or ``pressure`` (dbar, sea pressure) per
    ``quantity``; the other one is None. ``sigma`` (m or dbar) or None; NaN rows mean "use
    ``[depth].sigma``"."""

    t: np.ndarray
    quantity: str
    depth: np.ndarray | None
    pressure: np.ndarray | None
    sigma: np.ndarray | None
    file: str = "depth.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    @property
    def values(self) -> np.ndarray:
        """The measured column, whichever quantity it is."""
        return self.depth if self.depth is not None else self.pressure

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class DvlTable:
    """dvl.csv: ``vel_d`` (N, 3) m/s in the DVL frame (NaN allowed where not ``valid``),
    ``valid`` bool (bottom lock), ``sigma`` m/s or None (NaN rows: use ``[dvl].sigma``)."""

    t: np.ndarray
    vel_d: np.ndarray
    valid: np.ndarray
    sigma: np.ndarray | None
    file: str = "dvl.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class GnssTable:
    """gnss.csv: antenna fixes ``lat``, ``lon`` (deg), ``h`` (m, ellipsoidal), ``sigma_enu``
    (N, 3) m; optional ``vel_en`` (N, 2) m/s [east, north] and ``sigma_v`` m/s (NaN: no
    velocity in that row). May have zero rows."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    sigma_enu: np.ndarray
    vel_en: np.ndarray | None = None
    sigma_v: np.ndarray | None = None
    file: str = "gnss.csv"
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class LinesTable:
    """lines.csv, sorted by ``t_start``: ``line_id`` and ``kind`` (str arrays), ``t_start`` and
    ``t_end`` (s). Ranges do not overlap."""

    line_id: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    kind: np.ndarray
    file: str = "lines.csv"

    def __len__(self) -> int:
        return len(self.line_id)


@dataclass(frozen=True, eq=False)
class SeaSurfaceTable:
    """The sea-surface-height file named by ``[survey].sea_surface_height``: points ``lon``,
    ``lat`` (deg) with ``ssh`` (m above the ellipsoid)."""

    lon: np.ndarray
    lat: np.ndarray
    ssh: np.ndarray
    file: str = ""
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.ssh)


@dataclass(frozen=True, eq=False)
class SeaSurfaceSeries:
    """The sea-surface-height file as a time series (SURVEY_FORMAT.md v1.1): ``t`` (s since
    ``time_origin``, strictly increasing, at least two rows) and ``ssh`` (m above the
    ellipsoid): the sea level of the survey area in time (tide and surge), interpolated
    linearly in ``t``."""

    t: np.ndarray
    ssh: np.ndarray
    file: str = ""
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ReferenceFieldTable:
    """The reference field file named by ``[survey].reference_field`` (SURVEY_FORMAT.md v1.1):
    points ``lon``, ``lat`` (deg) on the product map surface with ``dg`` (mGal), ``xi``,
    ``eta`` (arcsec) and their 1-sigma errors ``dg_sigma`` (mGal), ``xi_sigma``,
    ``eta_sigma`` (arcsec). A component may be NaN in a row (not given there), and then so is
    its sigma; given sigmas are positive. ``length`` (m) is ``[survey].reference_field_length``,
    the correlation length of the errors."""

    lon: np.ndarray
    lat: np.ndarray
    dg: np.ndarray
    xi: np.ndarray
    eta: np.ndarray
    dg_sigma: np.ndarray
    xi_sigma: np.ndarray
    eta_sigma: np.ndarray
    length: float | None = None
    file: str = ""
    locate: RowLocator | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.lon)


# --------------------------------------------------------------------------------------------
# the table builders


def _imu_columns(kind: str, names: Sequence[str], display: str,
                 errors: ErrorCollector) -> list[Column] | None:
    if kind == "increments":
        fixed = C.IMU_INCREMENTS
    elif kind == "rates":
        fixed = C.IMU_RATES
    else:
        ng = _numbered(names, "gyro", display, errors)
        na = _numbered(names, "accel", display, errors)
        if ng is None or na is None:
            return None
        fixed = C.imu_redundant(ng, na)
    return [Column(C.T)] + [Column(n, nan="first_row") for n in fixed[1:]]


def _numbered(names: Sequence[str], prefix: str, display: str,
              errors: ErrorCollector) -> int | None:
    pat = re.compile(rf"{prefix}_([0-9]+)")
    nums = sorted(int(m.group(1)) for n in names if (m := pat.fullmatch(n)))
    if not nums:
        errors.add(f"{display}: no {prefix}_1 .. {prefix}_N columns ([imu].kind = "
                   '"redundant")')
        return None
    if nums != list(range(1, len(nums) + 1)):
        missing = sorted(set(range(1, max(nums) + 1)) - set(nums))
        errors.add(f"{display}: {prefix} columns must be numbered 1 .. N without gaps "
                   f"(missing {', '.join(f'{prefix}_{k}' for k in missing) or 'none'})")
        return None
    return len(nums)


def load_imu(folder: Path, name: str, kind: str, errors: ErrorCollector, *,
             max_reported: int = MAX_REPORTED,
             max_bytes: int = MAX_TABLE_BYTES) -> ImuTable | None:
    """imu.csv / imu.parquet of the given ``[imu].kind``."""
    hints = {}
    if kind != "increments":
        hints.update(dict.fromkeys(C.IMU_INCREMENTS[1:], 'an increments column: [imu].kind = '
                                   '"increments"?'))
    if kind != "rates":
        hints.update(dict.fromkeys(C.IMU_RATES[1:], 'a rates column: [imu].kind = "rates"?'))
    raw = read_raw(folder, name, lambda n, d, e: _imu_columns(kind, n, d, e), errors,
                   hints=hints, max_reported=max_reported, max_bytes=max_bytes)
    if raw is None:
        return None
    cols = raw.columns
    names = [n for n in cols if n != C.T]
    t = _frozen(cols[C.T])

    def stack(keys: Sequence[str]) -> np.ndarray:
        out = np.column_stack([cols[k] for k in keys])
        out[0, np.isnan(out[0])] = 0.0  # row 1 only marks the start time
        return _frozen(out)

    if kind == "increments":
        return ImuIncrements(t, stack(C.IMU_INCREMENTS[1:4]), stack(C.IMU_INCREMENTS[4:7]),
                             file=raw.file, locate=raw.locator())
    if kind == "rates":
        return ImuRates(t, stack(C.IMU_RATES[1:4]), stack(C.IMU_RATES[4:7]), file=raw.file,
                        locate=raw.locator())
    gyro = sorted((n for n in names if n.startswith("gyro_")), key=lambda s: int(s[5:]))
    accel = sorted((n for n in names if n.startswith("accel_")), key=lambda s: int(s[6:]))
    return ImuRedundant(t, stack(gyro), stack(accel), file=raw.file, locate=raw.locator())


def load_depth(folder: Path, name: str, quantity: str, errors: ErrorCollector, *,
               max_reported: int = MAX_REPORTED,
               max_bytes: int = MAX_TABLE_BYTES) -> DepthTable | None:
    """depth.csv: ``t`` plus ``depth`` (m) or ``pressure`` (dbar) per ``[depth].quantity``."""
    fixed = C.DEPTH_DEPTH if quantity == "depth" else C.DEPTH_PRESSURE
    other = "pressure" if quantity == "depth" else "depth"
    spec = [Column(n) for n in fixed] + [Column(n, required=False, nan="always")
                                         for n in C.DEPTH_OPTIONAL]
    hint = (f'[depth].quantity is "{quantity}"; set quantity = "{other}" if the file holds '
            f"{'sea pressure in dbar' if other == 'pressure' else 'depth in m'}")
    raw = read_raw(folder, name, spec, errors, hints={other: hint}, max_reported=max_reported,
                   max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    check_positive(raw, "sigma", "m" if quantity == "depth" else "dbar", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    values = _frozen(raw.columns[quantity])
    sigma = raw.columns.get("sigma")
    return DepthTable(_frozen(raw.columns[C.T]), quantity,
                      values if quantity == "depth" else None,
                      values if quantity == "pressure" else None,
                      None if sigma is None else _frozen(sigma), file=raw.file,
                      locate=raw.locator())


def load_dvl(folder: Path, name: str, errors: ErrorCollector, *,
             max_reported: int = MAX_REPORTED,
             max_bytes: int = MAX_TABLE_BYTES) -> DvlTable | None:
    """dvl.csv: velocity fields may be empty where ``valid`` = 0, never where it is 1."""
    spec = [Column(C.T), *(Column(n, nan="always") for n in ("vx", "vy", "vz")),
            Column("valid"), Column("sigma", required=False, nan="always")]
    raw = read_raw(folder, name, spec, errors, max_reported=max_reported, max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    valid = raw.columns["valid"]
    bad = np.flatnonzero((valid != 0.0) & (valid != 1.0))
    report_rows(raw, bad, lambda i: f"valid = {fmt_number(valid[i])} must be 0 or 1", errors,
                max_reported=max_reported, what=" with valid not 0 or 1")
    ok = valid == 1.0
    for n in ("vx", "vy", "vz"):
        missing = np.flatnonzero(ok & np.isnan(raw.columns[n]))
        report_rows(raw, missing, lambda i, n=n: f"{n} is empty or NaN but valid = 1", errors,
                    max_reported=max_reported, what=f" with {n} missing where valid = 1")
    check_positive(raw, "sigma", "m/s", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    sigma = raw.columns.get("sigma")
    vel = np.column_stack([raw.columns[n] for n in ("vx", "vy", "vz")])
    return DvlTable(_frozen(raw.columns[C.T]), _frozen(vel), _frozen(ok, dtype=bool),
                    None if sigma is None else _frozen(sigma), file=raw.file, locate=raw.locator())


def load_gnss(folder: Path, name: str, errors: ErrorCollector, *,
              max_reported: int = MAX_REPORTED,
              max_bytes: int = MAX_TABLE_BYTES) -> GnssTable | None:
    """gnss.csv: fixes with sigmas (may be empty apart from its header)."""
    spec = [Column(n) for n in C.GNSS] + [Column(n, required=False, nan="always")
                                          for n in C.GNSS_OPTIONAL]
    raw = read_raw(folder, name, spec, errors, allow_empty=True, max_reported=max_reported,
                   max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    cols = raw.columns
    check_range(raw, "lat", -90.0, 90.0, "deg", errors, max_reported)
    check_range(raw, "lon", -180.0, 360.0, "deg", errors, max_reported)
    for n in ("sigma_east", "sigma_north", "sigma_up", "sigma_v"):
        check_positive(raw, n, "m/s" if n == "sigma_v" else "m", errors, max_reported)
    has_v = [n in cols for n in ("v_east", "v_north")]
    vel = sig_v = None
    if any(has_v):
        if not all(has_v):
            errors.add(f"{raw.file}: columns v_east and v_north come together (found only "
                       f"{'v_east' if has_v[0] else 'v_north'})")
        elif "sigma_v" not in cols:
            errors.add(f"{raw.file}: columns v_east, v_north need a sigma_v column (m/s)")
        else:
            ve, vn, sv = cols["v_east"], cols["v_north"], cols["sigma_v"]
            half = np.flatnonzero(np.isnan(ve) != np.isnan(vn))
            report_rows(raw, half, lambda i: "v_east and v_north must be both given or both "
                        "empty", errors, max_reported=max_reported)
            nosig = np.flatnonzero(~np.isnan(ve) & np.isnan(sv))
            report_rows(raw, nosig, lambda i: "velocity given with empty sigma_v", errors,
                        max_reported=max_reported)
            vel, sig_v = _frozen(np.column_stack([ve, vn])), _frozen(sv)
    elif "sigma_v" in cols:
        errors.add(f"{raw.file}: column sigma_v without v_east, v_north")
    if len(errors.messages) > n_before:
        return None
    sig = np.column_stack([cols[n] for n in ("sigma_east", "sigma_north", "sigma_up")])
    return GnssTable(_frozen(cols[C.T]), _frozen(cols["lat"]), _frozen(cols["lon"]),
                     _frozen(cols["h"]), _frozen(sig), vel, sig_v, file=raw.file,
                     locate=raw.locator())


def load_lines(folder: Path, name: str, errors: ErrorCollector, *,
               max_reported: int = MAX_REPORTED,
               max_bytes: int = MAX_TABLE_BYTES) -> LinesTable | None:
    """lines.csv (optional): returns None when absent or bad (see ``errors``)."""
    spec = [Column("line_id", text=True), Column("t_start"), Column("t_end"),
            Column("kind", text=True)]
    raw = read_raw(folder, name, spec, errors, required=False, allow_empty=True,
                   max_reported=max_reported, max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    cols = raw.columns
    ids = np.array([str(v).strip() for v in cols["line_id"]], dtype=object)
    kinds = np.array([str(v).strip() for v in cols["kind"]], dtype=object)
    t0, t1 = cols["t_start"], cols["t_end"]
    bad = np.flatnonzero([k not in C.LINE_KINDS for k in kinds])
    report_rows(raw, bad, lambda i: f"kind = {kinds[i]!r} is not one of "
                f"{', '.join(C.LINE_KINDS)}", errors, max_reported=max_reported)
    bad = np.flatnonzero(t1 <= t0)
    report_rows(raw, bad,
                lambda i: (f"t_end = {fmt_number(t1[i])} must be after t_start = "
                           f"{fmt_number(t0[i])}"),
                errors, max_reported=max_reported)
    first: dict[str, int] = {}
    for i, lid in enumerate(ids):
        if lid in first:
            errors.add(f"{raw.file} {raw.where(i)}: line_id = {lid!r} repeats row "
                       f"{first[lid] + 1}")
        first.setdefault(lid, i)
    order = np.argsort(t0, kind="stable")
    for a, b in itertools.pairwise(order):
        if t0[b] < t1[a]:
            errors.add(f"{raw.file} {raw.where(int(b))}: line {ids[b]!r} ({fmt_number(t0[b])} .. "
                       f"{fmt_number(t1[b])}) overlaps line {ids[a]!r} of {raw.where(int(a))} "
                       f"({fmt_number(t0[a])} .. {fmt_number(t1[a])})")
    if len(errors.messages) > n_before:
        return None
    return LinesTable(_frozen(ids[order], dtype=str), _frozen(t0[order]), _frozen(t1[order]),
                      _frozen(kinds[order], dtype=str), file=raw.file)


def _sea_surface_columns(names: Sequence[str], display: str,
                         errors: ErrorCollector) -> list[Column] | None:
    """The columns of a sea-surface file from its header: ``t, ssh`` or ``lon, lat, ssh``."""
    if C.T in names:
        return [Column(C.T), Column("ssh")]
    if "lon" in names or "lat" in names:
        return [Column("lon"), Column("lat"), Column("ssh")]
    errors.add(f"{display}: expected the columns lon, lat, ssh (a surface in space) or t, ssh "
               "(the sea level in time)")
    return None


def load_sea_surface(folder: Path, name: str, errors: ErrorCollector, *,
                     max_reported: int = MAX_REPORTED, max_bytes: int = MAX_TABLE_BYTES
                     ) -> SeaSurfaceTable | SeaSurfaceSeries | None:
    """The ``[survey].sea_surface_height`` file: ``lon, lat, ssh`` (deg, deg, m) as a
    :class:`SeaSurfaceTable`, or ``t, ssh`` (s, m) as a :class:`SeaSurfaceSeries` (which one
    the header says)."""
    raw = read_raw(folder, name, _sea_surface_columns, errors, max_reported=max_reported,
                   max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    if C.T in raw.columns:
        if raw.n_rows < 2:
            errors.add(f"{raw.file}: {raw.n_rows} row: a sea-level series needs at least two "
                       "(it is interpolated linearly in t)")
            return None
        return SeaSurfaceSeries(_frozen(raw.columns[C.T]), _frozen(raw.columns["ssh"]),
                                file=raw.file, locate=raw.locator())
    check_range(raw, "lat", -90.0, 90.0, "deg", errors, max_reported)
    check_range(raw, "lon", -180.0, 360.0, "deg", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    c = raw.columns
    return SeaSurfaceTable(_frozen(c["lon"]), _frozen(c["lat"]), _frozen(c["ssh"]),
                           file=raw.file, locate=raw.locator())


def load_reference_field(folder: Path, name: str, length: float | None, errors: ErrorCollector,
                         *, max_reported: int = MAX_REPORTED,
                         max_bytes: int = MAX_TABLE_BYTES) -> ReferenceFieldTable | None:
    """The ``[survey].reference_field`` file: ``lon, lat`` (deg) and per component (dg mGal,
    xi and eta arcsec) its value and ``<component>_sigma``: both given or both empty in a
    row, sigmas positive, at least one value in the file. An earlier survey's map.csv is read
    as it is (its ``x, y`` and relative-sigma columns are ignored)."""
    comps = REFERENCE_FIELD_COMPONENTS
    spec = [Column("lon"), Column("lat")] + [Column(c, nan="always") for c in comps] + \
        [Column(f"{c}_sigma", nan="always") for c in comps]
    # an earlier survey's map.csv as it is: its projected coordinates and relative sigmas are
    # read and ignored
    spec += [Column(c, required=False, nan="always") for c in ("x", "y", *C.MAP_RELATIVE)]
    raw = read_raw(folder, name, spec, errors, max_reported=max_reported, max_bytes=max_bytes)
    if raw is None:
        return None
    n_before = len(errors.messages)
    cols = raw.columns
    check_range(raw, "lat", -90.0, 90.0, "deg", errors, max_reported)
    check_range(raw, "lon", -180.0, 360.0, "deg", errors, max_reported)
    for c in comps:
        value, sigma = cols[c], cols[f"{c}_sigma"]
        unit = "mGal" if c == "dg" else "arcsec"
        alone = np.flatnonzero(np.isnan(value) != np.isnan(sigma))
        report_rows(raw, alone,
                    lambda i, c=c, v=value: (f"{c} = {fmt_number(v[i])} without {c}_sigma"
                                             if not np.isnan(v[i]) else
                                             f"{c}_sigma given without {c} (leave both empty "
                                             "where the component is not given)"),
                    errors, max_reported=max_reported, what=f" with only one of {c}, {c}_sigma")
        check_positive(raw, f"{c}_sigma", unit, errors, max_reported)
    if not any(np.any(~np.isnan(cols[c])) for c in comps):
        errors.add(f"{raw.file}: no values: every row leaves dg, xi and eta empty")
    if len(errors.messages) > n_before:
        return None
    return ReferenceFieldTable(*(_frozen(cols[n]) for n in
                                 ("lon", "lat", *comps, *(f"{c}_sigma" for c in comps))),
                               length=length, file=raw.file, locate=raw.locator())
