"""Time plausibility across the tables of a survey: what the processing needs of ``t``.

Each table's own ``t`` is checked where it is read (finite, strictly increasing); here the
tables are checked against the IMU, whose span (first to last row) is the survey's:

- the IMU has at least ``min_imu_rows`` rows, no time-stamp outliers at either end (a few rows
  separated from the rest by more than the rest's span) and a span of at most
  ``max_survey_duration``;
- every non-empty depth, DVL and GNSS table and lines.csv has rows within the IMU span (a
  table wholly outside it is on another time base), and nothing lies further outside than
  ``max_time_outside_imu`` (nor do the gravity ties); a ``t, ssh`` sea-level series overlaps
  the span or brackets it;
- depth and bottom-locked DVL rows cover the IMU span: of the ``coverage_window`` windows that
  hold IMU rows, at least ``min_depth_coverage`` (``min_dvl_coverage``) hold a sample.

Every threshold is a field of :class:`~vgrav.surveys.check_options.CheckOptions`. The problems
are errors (the processing cannot use such a survey), one line each naming the file and the row
(or the line id, the tie).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from vgrav.surveys.check_options import CheckOptions

if TYPE_CHECKING:
    from vgrav.surveys.tables import DepthTable, DvlTable, GnssTable, ImuTable, LinesTable

__all__ = ["imu_time_problems", "table_time_problems", "series_time_problems",
           "lines_time_problems",
           "tie_time_problems", "coverage_problems", "imu_span"]


def _where(table: Any, i: int) -> str:
    locate = getattr(table, "locate", None)
    return locate(i) if locate is not None else f"row {i + 1}"


def _t(x: float) -> str:
    return f"{x:.10g}"


def _duration(seconds: float) -> str:
    """A span in the unit a person would use: s, h or days."""
    if seconds < 7200:
        return f"{seconds:.6g} s"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.4g} h"
    if seconds < 730 * 86400:
        return f"{seconds / 86400:.4g} days"
    return f"{seconds / (365.25 * 86400):.4g} years"


def imu_span(imu: ImuTable) -> tuple[float, float]:
    """First and last IMU time stamp (s)."""
    return float(imu.t[0]), float(imu.t[-1])


def _rows_text(table: Any, a: int, b: int) -> str:
    """'row 5 (line 6)' or 'rows 5 (line 6) .. 7 (line 8)' for the 0-based rows a..b."""
    if a == b:
        return _where(table, a)
    return f"rows {_where(table, a)[4:]} .. {_where(table, b)[4:]}"


def imu_time_problems(imu: ImuTable, opts: CheckOptions) -> list[str]:
    """Too few rows, time-stamp outliers at either end, a span longer than a survey can be.

    Returns
    -------
    list of str
        One message per problem; empty when the IMU time stamps are usable.
    """
    t = np.asarray(imu.t)
    n = len(t)
    if n < opts.min_imu_rows:
        return [f"{imu.file}: {n} row{'s' * (n != 1)}; the processing needs at least "
                f"{opts.min_imu_rows} (for the sample interval, the units checks and the "
                "alignment)"]
    out: list[str] = []
    dt = np.diff(t)
    first, last = 0, n - 1  # the main block, without the outliers found below
    k = min(opts.outlier_max_rows, (n - 2) // 2)
    if k >= 1:
        j = int(np.argmax(dt[-k:])) + (n - 1 - k)  # the step after row j
        if dt[j] > opts.outlier_gap_factor * (t[j] - t[first]):
            last = j
            out.append(f"{imu.file} {_rows_text(imu, j + 1, n - 1)}: t = {_t(t[j + 1])}"
                       f"{'' if j + 1 == n - 1 else f' .. {_t(t[-1])}'} is "
                       f"{_duration(dt[j])} after row {j + 1} (t = {_t(t[j])}), more than the "
                       f"rest of the table spans ({_t(t[0])} .. {_t(t[j])} s): a wrong time "
                       "stamp?")
        j = int(np.argmax(dt[:k]))  # the step after row j
        if dt[j] > opts.outlier_gap_factor * (t[last] - t[j + 1]):
            first = j + 1
            out.append(f"{imu.file} {_rows_text(imu, 0, j)}: t = {_t(t[0])}"
                       f"{'' if j == 0 else f' .. {_t(t[j])}'} is {_duration(dt[j])} "
                       f"before row {j + 2} (t = {_t(t[j + 1])}), more than the rest of the "
                       f"table spans ({_t(t[j + 1])} .. {_t(t[last])} s): a wrong time stamp?")
    span = float(t[last] - t[first])
    if not out and span > opts.max_survey_duration:
        g = int(np.argmax(dt))
        out.append(f"{imu.file}: t spans {_t(t[0])} .. {_t(t[-1])} s ({_duration(span)}), longer "
                   f"than a survey can be ({_duration(opts.max_survey_duration)}); the longest "
                   f"step is {_duration(dt[g])}, after {_where(imu, g)} (t = {_t(t[g])})")
    return out


def table_time_problems(table: DepthTable | DvlTable | GnssTable, t0: float, t1: float,
                        opts: CheckOptions) -> list[str]:
    """A non-empty table must have rows within the IMU span [t0, t1] (s) and none further
    outside than ``opts.max_time_outside_imu``."""
    t = np.asarray(table.t)
    if not len(t):
        return []
    if not np.any((t >= t0) & (t <= t1)):
        return [f"{table.file}: no row within the IMU time span ({_t(t0)} .. {_t(t1)} s): its t "
                f"runs {_t(t[0])} .. {_t(t[-1])} s; a different time base? (t is seconds since "
                "[survey].time_origin in every file)"]
    far = np.flatnonzero((t < t0 - opts.max_time_outside_imu)
                         | (t > t1 + opts.max_time_outside_imu))
    out = []
    for i in far[:opts.max_reported]:
        side, ref = ("before", t0) if t[i] < t0 else ("after", t1)
        out.append(f"{table.file} {_where(table, int(i))}: t = {_t(t[i])} lies "
                   f"{_duration(abs(t[i] - ref))} {side} the IMU time span ({_t(t0)} .. "
                   f"{_t(t1)} s), more than {_duration(opts.max_time_outside_imu)}: a wrong "
                   "time stamp?")
    if len(far) > opts.max_reported:
        out.append(f"{table.file}: ... and {len(far) - opts.max_reported} more rows far outside "
                   "the IMU time span")
    return out


def series_time_problems(series: Any, t0: float, t1: float) -> list[str]:
    """A ``t, ssh`` sea-level series must have a row within the IMU span [t0, t1] (s). It may
    reach far beyond it (a month of tide gauge data is fine); a series wholly outside is on
    another time base. Partial cover is a warning (``validate.sea_series_coverage``)."""
    t = np.asarray(series.t)
    if len(t) and np.searchsorted(t, t0, side="left") >= np.searchsorted(t, t1, side="right"):
        # no row inside; a series that brackets the span (a row before, one after) covers it
        if not (t[0] < t0 and t[-1] > t1):
            return [f"{series.file}: no row within the IMU time span ({_t(t0)} .. {_t(t1)} s):"
                    f" its t runs {_t(t[0])} .. {_t(t[-1])} s; a different time base? (t is "
                    "seconds since [survey].time_origin in every file)"]
    return []


def lines_time_problems(lines: LinesTable, t0: float, t1: float,
                        opts: CheckOptions) -> list[str]:
    """lines.csv (if it has lines) must overlap the IMU span; no line far outside it."""
    if not len(lines):
        return []
    a, b = np.asarray(lines.t_start), np.asarray(lines.t_end)
    if not np.any((b >= t0) & (a <= t1)):
        return [f"{lines.file}: no line overlaps the IMU time span ({_t(t0)} .. {_t(t1)} s): the "
                f"lines run {_t(a.min())} .. {_t(b.max())} s; a different time base?"]
    far = np.flatnonzero((b < t0 - opts.max_time_outside_imu)
                         | (a > t1 + opts.max_time_outside_imu))
    out = [f"{lines.file}: line {lines.line_id[i]!s} ({_t(a[i])} .. {_t(b[i])} s) lies more "
           f"than {_duration(opts.max_time_outside_imu)} outside the IMU time span "
           f"({_t(t0)} .. {_t(t1)} s): a wrong time?" for i in far[:opts.max_reported]]
    if len(far) > opts.max_reported:
        out.append(f"{lines.file}: ... and {len(far) - opts.max_reported} more lines far outside "
                   "the IMU time span")
    return out


def tie_time_problems(ties: Sequence[Mapping[str, Any]], t0: float, t1: float,
                      opts: CheckOptions, source: str = "survey.toml") -> list[str]:
    """A gravity tie further outside the IMU span than ``opts.max_time_outside_imu``."""
    out = []
    for i, tie in enumerate(ties, start=1):
        a, b = tie.get("t_start"), tie.get("t_end")
        if a is None or b is None:
            continue
        if b < t0 - opts.max_time_outside_imu or a > t1 + opts.max_time_outside_imu:
            key = "t_end" if b < t0 else "t_start"
            out.append(f"{source}: [[gravity_tie]][{i}].{key} = {tie[key]!r}: the tie "
                       f"({_t(a)} .. {_t(b)} s) lies more than "
                       f"{_duration(opts.max_time_outside_imu)} outside the IMU time span "
                       f"({_t(t0)} .. {_t(t1)} s): a wrong time?")
    return out


def _occupied(t: np.ndarray, t0: float, width: float, n: int) -> np.ndarray:
    """Which of the ``n`` windows of ``width`` s from ``t0`` hold one of the sorted times ``t``
    (all within the span; the last window ends at the span's end, however short). By
    searchsorted on the window edges: no pass over an 8-hour 200 Hz table."""
    edges = t0 + width * np.arange(n + 1, dtype=float)
    edges[-1] = np.inf
    idx = np.searchsorted(t, edges, side="left")
    return idx[1:] > idx[:-1]


def coverage_problems(imu: ImuTable, depth: DepthTable | None, dvl: DvlTable | None,
                      opts: CheckOptions) -> list[str]:
    """Depth samples and bottom-locked DVL rows must cover the windows that hold IMU rows."""
    t0, t1 = imu_span(imu)
    n = max(1, int(np.ceil((t1 - t0) / opts.coverage_window)))
    imu_w = _occupied(np.asarray(imu.t), t0, opts.coverage_window, n)
    out = []
    checks = []
    if depth is not None:
        checks.append((depth, np.asarray(depth.t), opts.min_depth_coverage,
                       f"{depth.quantity} samples"))
    if dvl is not None:
        checks.append((dvl, np.asarray(dvl.t)[np.asarray(dvl.valid)], opts.min_dvl_coverage,
                       "rows with bottom lock (valid = 1)"))
    for table, t, need, what in checks:
        if len(table.t) and not np.any((table.t >= t0) & (table.t <= t1)):
            continue  # wholly outside: reported by table_time_problems
        t = t[(t >= t0) & (t <= t1)]
        have = int(np.sum(_occupied(t, t0, opts.coverage_window, n) & imu_w))
        total = int(imu_w.sum())
        frac = have / total
        if frac < need:
            out.append(f"{table.file}: {what} in {have} of the {total} "
                       f"{opts.coverage_window:g}-s windows of the IMU time span "
                       f"({_t(t0)} .. {_t(t1)} s), {100 * frac:.0f} %; the processing needs "
                       f"them in at least {100 * need:.0f} %")
    return out
