"""Figures of the QA report (matplotlib, Agg backend; no pyplot state).

Every function returns a :class:`matplotlib.figure.Figure`; :func:`to_png` renders it. One style
throughout: the same colour map for the same quantity in every figure (:data:`QUANTITIES`), the
unit on every colour bar and axis, the same colour for a processing stage (:data:`STAGE_COLOURS`,
colour-blind safe), projected coordinates in km with the CRS named.

Figures are drawn on every core by :func:`render_figures`. The 3D view is
:mod:`vgrav.reports.view3d`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator, NullLocator, ScalarFormatter

__all__ = ["DPI", "FigurePool", "QUANTITIES", "SEQUENTIAL_CMAP", "STAGE_COLOURS", "STYLE",
           "colour_map", "render_figures", "to_png", "map_figure",
           "crossover_map_figure", "coe_histogram_figure", "profile_figure",
           "stacked_profiles_figure", "sensors_figure",
           "residuals_figure", "sensor_display",
           "SENSOR_DISPLAY"]

#: name -> (label, unit, colour map, signed)
QUANTITIES = {
    "dg": ("gravity disturbance δg", "mGal", "RdBu_r", True),
    "xi": ("deflection ξ (north-south)", "arcsec", "PuOr_r", True),
    "eta": ("deflection η (east-west)", "arcsec", "PuOr_r", True),
    "dg_sigma": ("σ of δg", "mGal", "viridis", False),
    "xi_sigma": ("σ of ξ", "arcsec", "viridis", False),
    "eta_sigma": ("σ of η", "arcsec", "viridis", False),
}
COE_CMAP = "coolwarm"
STAGE_COLOURS = {"raw": "#d95f02", "levelled": "#7570b3", "adjusted": "#1b9e77"}
STAGE_LABELS = {"raw": "raw (per line)", "levelled": "raw, levelled (x2sys-style)",
                "adjusted": "adjusted (joint solution)"}
COMPONENT_LABELS = {"dg": ("δg", "mGal"), "xi": ("ξ", "arcsec"), "eta": ("η", "arcsec")}
STYLE = {
    "font.family": "DejaVu Sans", "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9,
    "legend.fontsize": 8, "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.grid": True,
    "grid.alpha": 0.25, "grid.linewidth": 0.5, "axes.spines.top": False,
    "axes.spines.right": False, "axes.titleweight": "bold", "figure.dpi": 100,
    "image.interpolation": "nearest", "axes.axisbelow": True,
}
_NAN_COLOUR = "#eeeeee"


def _figure(width: float, height: float, *, left: float = 0.75, right: float = 0.3,
            bottom: float = 0.55, top: float = 0.4, wspace: float = 0.3,
            hspace: float = 0.45) -> Figure:
    """A figure with fixed margins in inches (matplotlib's constrained layout cost 40 % of the
    report's drawing time: it lays every tick label out twice)."""
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(width, height), layout=None)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, wspace=wspace, hspace=hspace)
    return fig


#: resolution of the report's figures (dots per inch)
DPI = 100
#: worker processes for the figures (the project machine has 2 cores)
PROCESSES = 2


def _render_job(job) -> bytes:
    name, args, kwargs, dpi = job
    return to_png(globals()[name](*args, **kwargs), dpi=dpi)


def _forked_pool(n: int):
    """A pool of ``n`` forked workers whose inherited objects the garbage collector never scans.

    A worker inherits the report's whole heap (pandas, scipy, pyproj: ~140 000 objects); every
    full collection in a worker, which matplotlib's many small artists trigger several times
    per figure, would walk all of it (20-30 % of the drawing time). ``gc.freeze`` before the
    fork moves those objects to the permanent generation, in the children (and keeps their
    memory pages shared); the parent unfreezes at once, so it collects as before.
    """
    import gc

    from vgrav.pipeline.forking import fork_context

    gc.freeze()
    try:
        return fork_context().Pool(n)
    finally:
        gc.unfreeze()


def render_figures(jobs: Sequence[tuple], *, processes: int | None = None) -> list[bytes]:
    """Draw figures on several cores: ``jobs`` are ``(function name, args, kwargs, dpi)`` of
    this module's figure functions; returns their PNGs in order.

    Worker processes are forked (the figures need no state but their arguments); with one
    core, one job, or where fork is unavailable, they are drawn in this process.
    """
    from vgrav.pipeline.forking import fork_context

    n = min(processes or PROCESSES, os.cpu_count() or 1, len(jobs))
    if n <= 1 or fork_context() is None:
        return [_render_job(j) for j in jobs]
    # the slowest (largest) figures first, so that the two workers finish together
    order = sorted(range(len(jobs)), key=lambda i: -_cost(jobs[i]))
    with _forked_pool(n) as pool:
        done = pool.map(_render_job, [jobs[i] for i in order], chunksize=1)
    out: list[bytes] = [b""] * len(jobs)
    for i, png in zip(order, done, strict=True):
        out[i] = png
    return out


class FigurePool:
    """Figures drawn in worker processes as soon as they are submitted (the report computes
    its statistics meanwhile): ``i = pool.submit(job)``, then ``pool.results()[i]``.

    ``job`` is ``(function name in this module, args, kwargs, dpi)``. Each worker holds one job
    at a time; the others wait here, in submission order, and the next goes out when a worker
    returns one. :meth:`results` draws the waiting ones in this process too, last first,
    instead of idling until the workers are done (on a loaded machine a waiting process gives
    its share of the cores away). With one core, where fork is unavailable, or inside a daemonic
    process, :meth:`submit` draws in this process.
    """

    def __init__(self, processes: int | None = None) -> None:
        import threading

        from vgrav.pipeline.forking import fork_context

        self._n = min(processes or PROCESSES, os.cpu_count() or 1)
        if fork_context() is None:  # no fork, or a daemonic process (a dask worker)
            self._n = 1
        self._pool = None
        self._jobs: list[tuple] = []
        self._pending: list = []          # per job: PNG bytes, an AsyncResult, or None (waiting)
        self._waiting: list[int] = []     # jobs not yet given to a worker, in submission order
        self._busy = 0                    # jobs the workers hold
        # the pool's result thread hands out the next job while this thread computes
        self._lock = threading.Lock()

    def submit(self, job: tuple) -> int:
        i = len(self._jobs)
        self._jobs.append(job)
        if self._n <= 1:
            self._pending.append(_render_job(job))
            return i
        if self._pool is None:
            self._pool = _forked_pool(self._n)
        self._pending.append(None)
        with self._lock:
            self._waiting.append(i)
            self._dispatch()
        return i

    def _dispatch(self) -> None:
        """Give waiting jobs to idle workers (with the lock held)."""
        while self._waiting and self._busy < self._n and self._pool is not None:
            i = self._waiting.pop(0)
            self._busy += 1
            self._pending[i] = self._pool.apply_async(_render_job, (self._jobs[i],),
                                                      callback=self._returned,
                                                      error_callback=self._returned)

    def _returned(self, _result) -> None:
        with self._lock:
            self._busy -= 1
            self._dispatch()

    def results(self) -> list[bytes]:
        """Every PNG in submission order (waits for the workers; re-raises their errors)."""
        import gc

        try:
            while True:
                with self._lock:
                    if not self._waiting:
                        break
                    i = self._waiting.pop()
                # this process's heap is the whole report: frozen, its collections skip it
                gc.freeze()
                try:
                    self._pending[i] = _render_job(self._jobs[i])
                finally:
                    gc.unfreeze()
            return [p if isinstance(p, bytes) else p.get() for p in self._pending]
        finally:
            self.close()

    def close(self) -> None:
        with self._lock:
            self._waiting.clear()
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.terminate()
            pool.join()

    def __del__(self) -> None:  # a report that fails before results() leaves no workers
        if hasattr(self, "_lock"):
            self.close()


def _cost(job) -> int:
    """Rough drawing cost of a job: panels times points (for the order only)."""
    name, args, _, _ = job
    weight = {"map_figure": 6, "sensors_figure": 9, "stacked_profiles_figure": 3,
              "crossover_map_figure": 6, "residuals_figure": 4}.get(name, 2)
    size = len(args[0]) if args and hasattr(args[0], "__len__") else 1
    return weight * max(size, 1)


#: zlib level of the PNGs: on the report's figures (flat colours, lines) level 3 encodes in two
#: thirds of the time of the default 6 (which is a tenth of a figure's drawing time), the files
#: 2-3 % larger; the pixels are the same
PNG_COMPRESS_LEVEL = 3


def to_png(fig: Figure, *, dpi: int = DPI) -> bytes:
    """Render a figure to PNG bytes."""
    buf = io.BytesIO()
    with mpl.rc_context(STYLE):
        fig.savefig(buf, format="png", dpi=dpi, facecolor="white",
                    pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return buf.getvalue()


#: sequential colour map for a quantity whose values on the map have one sign (a diverging map
#: centred on a value the data never reach would suggest a sign change that is not there)
SEQUENTIAL_CMAP = "cividis"


def _limits(values: np.ndarray, *, signed: bool, pct: float = 1.0) -> Normalize:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Normalize(0.0, 1.0)
    lo, hi = np.percentile(v, [pct, 100.0 - pct])
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    if signed and lo < 0.0 < hi:
        return TwoSlopeNorm(vcenter=0.0, vmin=lo, vmax=hi)
    return Normalize(lo, hi)


def colour_map(name: str, values: np.ndarray) -> str:
    """The colour map of a quantity on this data: its diverging map when the values take both
    signs, a sequential one when they have one sign (sigmas always sequential)."""
    _, _, cmap, signed = QUANTITIES.get(name, ("", "", SEQUENTIAL_CMAP, False))
    if not signed:
        return cmap
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return cmap
    lo, hi = np.percentile(v, [1.0, 99.0])
    return cmap if lo < 0.0 < hi else SEQUENTIAL_CMAP


def _km(ax, crs_name: str) -> None:
    ax.set_xlabel(f"easting (km){', ' + crs_name if crs_name else ''}")
    ax.set_ylabel("northing (km)")
    ax.set_aspect("equal")
    # few, round ticks: map panels are narrow and easting labels are long
    ax.xaxis.set_major_locator(MaxNLocator(4))
    ax.yaxis.set_major_locator(MaxNLocator(5))


def _style_axes(ax) -> None:
    ax.set_facecolor(_NAN_COLOUR)
    ax.grid(True, color="white", alpha=0.6)


def map_figure(grid, *, track_xy: Sequence[np.ndarray] | None = None,
               crs_name: str = "") -> Figure:
    """Maps of dg, xi, eta (top row) and their 1-sigma (bottom row), track overlaid.

    Parameters
    ----------
    grid : vgrav.reports.products.MapGrid
    track_xy : (x, y) arrays in the grid's CRS (m), optional; NaN breaks the line.
    """
    names = [n for n in QUANTITIES if n in grid.bands]
    ncols = 3
    nrows = int(np.ceil(len(names) / ncols)) or 1
    fig = _figure(11.0, 3.6 * nrows, left=0.95, right=0.45, wspace=0.6, hspace=0.3)
    x_km, y_km = grid.x / 1e3, grid.y / 1e3
    dx = (x_km[1] - x_km[0]) if x_km.size > 1 else 1.0
    dy = (y_km[1] - y_km[0]) if y_km.size > 1 else 1.0
    extent = (x_km[0] - dx / 2, x_km[-1] + dx / 2, y_km[0] - dy / 2, y_km[-1] + dy / 2)
    with mpl.rc_context(STYLE):
        axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        for ax, name in zip(axes.ravel(), names, strict=False):
            label, unit, _, signed = QUANTITIES[name]
            unit = grid.units.get(name, unit)
            band = grid.bands[name]
            cmap = colour_map(name, band)
            norm = _limits(band, signed=signed)
            _style_axes(ax)
            im = ax.imshow(band, origin="lower", extent=extent, cmap=cmap, norm=norm,
                           interpolation="nearest")
            if track_xy is not None:
                ax.plot(np.asarray(track_xy[0]) / 1e3, np.asarray(track_xy[1]) / 1e3,
                        color="black", lw=0.6, alpha=0.7)
            ax.set_title(label)
            cb = fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02)
            cb.set_label(unit)
            _km(ax, crs_name)
    return fig


def crossover_map_figure(table: pd.DataFrame, *, track_xy: Sequence[np.ndarray] | None = None,
                         stages: Sequence[str] = ("raw", "adjusted"),
                         components: Sequence[str] = ("dg", "xi", "eta"),
                         crs_name: str = "") -> Figure:
    """Crossover errors at the crossing points: one row per component, one column per stage.

    Both stages of a component share one symmetric colour scale, so that the improvement is
    visible as a loss of colour.
    """
    stages = [s for s in stages if (table["stage"] == s).any()] or list(stages[:1])
    fig = _figure(4.6 * len(stages) + 1.0, 3.6 * len(components), right=1.2, hspace=0.35,
                  wspace=0.15)
    with mpl.rc_context(STYLE):
        axes = fig.subplots(len(components), len(stages), squeeze=False, sharex=True,
                            sharey=True)
        for r, comp in enumerate(components):
            col = f"coe_{comp}"
            vals = table[col].to_numpy(float) if col in table.columns else np.zeros(0)
            finite = vals[np.isfinite(vals)]
            vmax = float(np.percentile(np.abs(finite), 98)) if finite.size else 1.0
            vmax = vmax if vmax > 0 else 1.0
            norm = Normalize(-vmax, vmax)
            sym, unit = COMPONENT_LABELS[comp]
            sc = None
            for c, stage in enumerate(stages):
                ax = axes[r, c]
                ax.set_facecolor("white")
                if track_xy is not None:
                    ax.plot(np.asarray(track_xy[0]) / 1e3, np.asarray(track_xy[1]) / 1e3,
                            color="0.6", lw=0.5)
                sub = table[table["stage"] == stage]
                if col in sub.columns:
                    order = np.argsort(np.abs(sub[col].to_numpy(float)))
                    sub = sub.iloc[order]
                    sc = ax.scatter(sub["x"] / 1e3, sub["y"] / 1e3, c=sub[col], cmap=COE_CMAP,
                                    norm=norm, s=28, edgecolors="black", linewidths=0.4,
                                    zorder=3)
                ax.set_title(f"COE {sym}: {STAGE_LABELS.get(stage, stage)}")
                _km(ax, crs_name if r == len(components) - 1 else "")
            if sc is not None:
                cb = fig.colorbar(sc, ax=list(axes[r]), shrink=0.9, pad=0.01)
                cb.set_label(f"{sym}_a − {sym}_b ({unit})")
    return fig


def coe_histogram_figure(table: pd.DataFrame, *,
                         stages: Sequence[str] = ("raw", "levelled", "adjusted"),
                         components: Sequence[str] = ("dg", "xi", "eta")) -> Figure:
    """Histograms of the crossover errors by stage, one panel per component."""
    stages = [s for s in stages if (table["stage"] == s).any()]
    fig = _figure(11.0, 3.3)
    with mpl.rc_context(STYLE):
        axes = fig.subplots(1, len(components), squeeze=False)[0]
        for ax, comp in zip(axes, components, strict=True):
            col = f"coe_{comp}"
            sym, unit = COMPONENT_LABELS[comp]
            data = {s: table.loc[table["stage"] == s, col].to_numpy(float) for s in stages
                    if col in table.columns}
            data = {s: v[np.isfinite(v)] for s, v in data.items()}
            allv = np.concatenate(list(data.values())) if data else np.zeros(0)
            if allv.size == 0:
                ax.text(0.5, 0.5, "no crossovers", ha="center", va="center",
                        transform=ax.transAxes)
                ax.set_title(f"COE {sym}")
                continue
            lim = float(np.percentile(np.abs(allv), 99.5)) or 1.0
            bins = np.linspace(-lim, lim, 31)
            for s, v in data.items():
                rms = float(np.sqrt(np.mean(v * v))) if v.size else np.nan
                ax.hist(np.clip(v, -lim, lim), bins=bins, histtype="stepfilled",
                        alpha=0.25, color=STAGE_COLOURS.get(s, "0.4"))
                ax.hist(np.clip(v, -lim, lim), bins=bins, histtype="step", lw=1.4,
                        color=STAGE_COLOURS.get(s, "0.4"),
                        label=f"{s}: rms {rms:.3g} {unit} (n={v.size})")
            ax.axvline(0.0, color="black", lw=0.6)
            ax.set_xlabel(f"{sym}_a − {sym}_b ({unit})")
            ax.set_ylabel("crossovers")
            ax.set_title(f"COE {sym}")
            ax.legend(loc="upper left", frameon=False)
    return fig


def stacked_profiles_figure(lines: Sequence[tuple[str, pd.DataFrame]], *,
                            raw: Mapping[str, pd.DataFrame] | None = None,
                            crossings: Mapping[str, np.ndarray] | None = None, title: str = "",
                            components: Sequence[str] = ("dg", "xi", "eta")) -> Figure:
    """Profiles of many lines in one figure: one panel per component, lines stacked.

    Each line is drawn relative to the median of its adjusted values and offset upwards in time
    order, against its position along the group's common direction (so that anomalies of
    parallel lines line up); the raw values (thin) use the same reference, so a raw line's offset
    and drift show as its separation from the adjusted one. A scale bar gives the unit.

    Parameters
    ----------
    lines : sequence of (line_id, DataFrame)
        States with ``x, y`` (m) and the components, in time order.
    raw : mapping of line_id to DataFrame, optional
        Raw values at the same states (same row order), with the components.
    crossings : mapping of line_id to ndarray, optional
        Row positions (fractional) of the crossovers on each line, marked with dots.
    """
    fig = _figure(11.0, 1.2 + 0.42 * max(len(lines), 3), right=0.7, top=0.5, wspace=0.35)
    if not lines:
        return fig
    # common direction: the longest line's end-to-end vector
    longest = max(lines, key=lambda kv: np.hypot(np.ptp(kv[1]["x"]), np.ptp(kv[1]["y"])))[1]
    u = np.array([longest["x"].iloc[-1] - longest["x"].iloc[0],
                  longest["y"].iloc[-1] - longest["y"].iloc[0]], dtype=float)
    u = u / (np.hypot(*u) or 1.0)
    if u[0] < -1e-9 or (abs(u[0]) <= 1e-9 and u[1] < 0):
        u = -u          # run west to east (or south to north)
    along = {name: (df["x"].to_numpy(float) * u[0] + df["y"].to_numpy(float) * u[1])
             for name, df in lines}
    a0 = min(float(np.nanmin(a)) for a in along.values())
    with mpl.rc_context(STYLE):
        axes = fig.subplots(1, len(components), squeeze=False, sharey=False)[0]
        for ax, comp in zip(axes, components, strict=True):
            sym, unit = COMPONENT_LABELS[comp]
            devs = []
            ref = {}
            for name, df in lines:
                v = df[comp].to_numpy(float) if comp in df.columns else np.full(len(df), np.nan)
                ref[name] = float(np.nanmedian(v)) if np.isfinite(v).any() else 0.0
                devs.append(v - ref[name])
                if raw is not None and name in raw and comp in raw[name].columns:
                    devs.append(raw[name][comp].to_numpy(float) - ref[name])
            allv = np.concatenate(devs)
            allv = allv[np.isfinite(allv)]
            step = float(np.percentile(allv, 99) - np.percentile(allv, 1)) if allv.size else 1.0
            step = step if step > 0 else 1.0
            for k, (name, df) in enumerate(lines):
                off = k * step
                xa = (along[name] - a0) / 1e3
                v = df[comp].to_numpy(float) - ref[name] + off if comp in df.columns else None
                if raw is not None and name in raw and comp in raw[name].columns:
                    ax.plot(xa, raw[name][comp].to_numpy(float) - ref[name] + off,
                            color=STAGE_COLOURS["raw"], lw=0.6, alpha=0.9)
                if v is not None:
                    ax.plot(xa, v, color=STAGE_COLOURS["adjusted"], lw=0.9)
                    if crossings is not None and name in crossings and len(crossings[name]):
                        pos = np.asarray(crossings[name], float)
                        ax.plot(np.interp(pos, np.arange(xa.size), xa),
                                np.interp(pos, np.arange(v.size), v), "o", ms=3,
                                color="black", zorder=4)
            ax.set_yticks([k * step for k in range(len(lines))])
            ax.set_yticklabels([name for name, _ in lines])
            ax.grid(True, axis="x")
            ax.grid(False, axis="y")
            # scale bar: a round number of units about half the step
            bar = float(10 ** np.floor(np.log10(step / 2)))
            bar = bar * 5 if bar * 5 <= step / 1.5 else (bar * 2 if bar * 2 <= step / 1.5 else bar)
            top = (len(lines) - 0.5) * step
            xs = float(np.nanmax([np.nanmax((along[n] - a0) / 1e3) for n, _ in lines]))
            x_bar = xs * 1.02
            ax.plot([x_bar, x_bar], [top - bar, top], color="black", lw=2, clip_on=False)
            ax.text(x_bar, top - bar / 2, f" {bar:g} {unit}", va="center", ha="left",
                    fontsize=7, clip_on=False)
            ax.set_xlabel("distance along the lines' direction (km)")
            ax.set_title(f"{sym} (each line relative to its median)", fontsize=9)
        if title:
            fig.suptitle(title, x=0.01, ha="left", fontsize=10, fontweight="bold")
    return fig


def profile_figure(line: pd.DataFrame, *, raw: pd.DataFrame | None = None,
                   crossings: pd.DataFrame | None = None, title: str = "",
                   components: Sequence[str] = ("dg", "xi", "eta")) -> Figure:
    """Along-track profiles of one line: adjusted with its 1-sigma band, raw for comparison.

    Parameters
    ----------
    line : DataFrame
        States of the line with ``dist`` (m along the line), the components and optionally
        ``<c>_sigma``.
    raw : DataFrame, optional
        Raw values of the same line with ``dist`` and the components.
    crossings : DataFrame, optional
        ``dist`` of the crossovers on this line (marked with ticks).
    """
    fig = _figure(11.0, 1.9 * len(components) + 0.5, hspace=0.15)
    d_km = line["dist"].to_numpy(float) / 1e3
    with mpl.rc_context(STYLE):
        axes = fig.subplots(len(components), 1, sharex=True, squeeze=False)[:, 0]
        for ax, comp in zip(axes, components, strict=True):
            sym, unit = COMPONENT_LABELS[comp]
            v = line[comp].to_numpy(float) if comp in line.columns else np.full(d_km.size, np.nan)
            sig_col = f"{comp}_sigma"
            if sig_col in line.columns and np.isfinite(line[sig_col]).any():
                s = line[sig_col].to_numpy(float)
                ax.fill_between(d_km, v - s, v + s, color=STAGE_COLOURS["adjusted"], alpha=0.2,
                                lw=0, label="±1σ")
            if raw is not None and comp in raw.columns:
                ax.plot(raw["dist"].to_numpy(float) / 1e3, raw[comp].to_numpy(float),
                        color=STAGE_COLOURS["raw"], lw=0.8, alpha=0.9, label="raw (per line)")
            ax.plot(d_km, v, color=STAGE_COLOURS["adjusted"], lw=1.0, label="adjusted")
            if crossings is not None and len(crossings):
                for dd in crossings["dist"].to_numpy(float) / 1e3:
                    ax.axvline(dd, color="0.3", lw=0.6, ls=":")
            ax.set_ylabel(f"{sym} ({unit})")
        axes[0].legend(loc="upper right", ncols=3, frameon=False)
        axes[-1].set_xlabel("distance along line (km)   (dotted: crossovers)")
        if title:
            axes[0].set_title(title, loc="left")
    return fig


def _sensor_names(sensors: pd.DataFrame) -> list[str]:
    return [c for c in sensors.columns if c != "t" and not c.endswith("_sigma")]


#: display units of sensors.csv columns (SI by the products contract): the registry's
#: :func:`vgrav.pipeline.products.units.display_unit` (mGal, deg/h, arcsec, ppm)
SENSOR_DISPLAY = ("accel_bias: mGal", "gyro_bias: deg/h", "misalignment: arcsec",
                  "scale: ppm of (K - 1)")


def sensor_display(name: str, units: Mapping[str, str] | None = None,
                   median: float | None = None) -> tuple[float, float, str]:
    """Offset, factor and unit to show a sensors.csv column in: ``(value - offset) * factor``.

    The column is in SI units (the products contract; summary.json ``units`` says which):
    accelerometer terms are shown in mGal, gyro terms in deg/h, misalignments in arcsec and
    scale factors in ppm of their error (a factor ``K`` near 1 as ``(K - 1) * 1e6``);
    :func:`vgrav.pipeline.products.units.display_unit`. A column the registry does not know is
    shown as it is, in the unit summary.json gives for it (``units[name]``), else "SI".
    """
    from vgrav.pipeline.products.units import column_unit, display_unit

    if column_unit(name.removesuffix("_sigma")) is None:
        return 0.0, 1.0, str((units or {}).get(name) or "SI")
    return display_unit(name, median)


class _MathOffsetFormatter(ScalarFormatter):
    """:class:`~matplotlib.ticker.ScalarFormatter` whose offset text keeps its mathtext
    ("×10⁻³", with ``useMathText``) but whose tick labels are plain text: with mathtext every
    tick label of every panel is parsed by pyparsing (a quarter of the sensors figure's
    drawing time), for digits that plain text draws the same."""

    _MATH = ("$\\mathdefault{", "}$")

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        head, tail = self._MATH
        if label.startswith(head) and label.endswith(tail):
            return label[len(head):-len(tail)]
        return label


def sensors_figure(sensors: pd.DataFrame, *, units: Mapping[str, str] | None = None,
                   ncols: int = 3) -> Figure:
    """Sensor error estimates over time with 1-sigma bands (``<name>_sigma`` columns).

    Values are shown in the units of :func:`sensor_display`.
    """
    names = _sensor_names(sensors)
    nrows = max(int(np.ceil(len(names) / ncols)), 1)
    fig = _figure(11.0, 2.1 * nrows + 0.4, left=0.8, wspace=0.4, hspace=0.5)
    t_h = (sensors["t"].to_numpy(float) - float(sensors["t"].iloc[0])) / 3600.0
    with mpl.rc_context(STYLE):
        axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        for ax, name in zip(axes.ravel(), names, strict=False):
            raw = sensors[name].to_numpy(float)
            median = float(np.nanmedian(raw)) if np.isfinite(raw).any() else None
            offset, factor, unit = sensor_display(name, units, median)
            v = (raw - offset) * factor
            sig = f"{name}_sigma"
            if sig in sensors.columns:
                s = sensors[sig].to_numpy(float) * factor
                ax.fill_between(t_h, v - s, v + s, color="#377eb8", alpha=0.2, lw=0)
            ax.plot(t_h, v, color="#377eb8", lw=1.0)
            ax.set_title(name if offset == 0.0 else f"{name} − 1", loc="left", fontsize=9)
            ax.set_ylabel(unit)
            ax.yaxis.set_major_formatter(_MathOffsetFormatter())
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useMathText=True)
        for ax in axes[-1]:
            ax.set_xlabel("time since first estimate (h)")
    return fig


def residuals_figure(residuals: pd.DataFrame, *, limit: float = 6.0) -> Figure:
    """Distributions of normalized residuals per sensor, accepted vs rejected, with N(0, 1)."""
    sensors = sorted(residuals["sensor"].dropna().unique().tolist())
    ncols = min(max(len(sensors), 1), 3)
    nrows = max(int(np.ceil(len(sensors) / ncols)), 1)
    fig = _figure(11.0, 2.8 * nrows, hspace=0.5)
    bins = np.linspace(-limit, limit, 49)
    grid = np.linspace(-limit, limit, 200)
    pdf = np.exp(-0.5 * grid ** 2) / np.sqrt(2 * np.pi)
    with mpl.rc_context(STYLE):
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax in axes.ravel()[len(sensors):]:
            ax.set_visible(False)
        for ax, name in zip(axes.ravel(), sensors, strict=False):
            sub = residuals[residuals["sensor"] == name]
            z = sub["normalized"].to_numpy(float)
            rej = sub["rejected"].to_numpy(bool)
            ok = np.isfinite(z)
            acc = z[ok & ~rej]
            bad = z[ok & rej]
            width = bins[1] - bins[0]
            # one filled outline per histogram, not one rectangle per bin (ax.hist's 48
            # patches per panel cost a third of this figure's drawing time)
            ax.stairs(np.histogram(np.clip(acc, -limit, limit), bins=bins)[0], bins,
                      fill=True, color="#377eb8", alpha=0.7, lw=0, label="accepted")
            if bad.size:
                ax.stairs(np.histogram(np.clip(bad, -limit, limit), bins=bins)[0], bins,
                          fill=True, color="#e41a1c", alpha=0.8, lw=0, label="rejected")
            ax.plot(grid, pdf * acc.size * width, color="black", lw=1.0, label="N(0, 1)")
            rms = float(np.sqrt(np.mean(acc ** 2))) if acc.size else np.nan
            n = int(ok.sum())
            ax.set_title(f"{name}: n={n}, rejected {bad.size} ({100 * bad.size / max(n, 1):.2g} %),"
                         f" rms {rms:.2f}", loc="left", fontsize=9)
            ax.set_xlabel(f"normalized residual (clipped at ±{limit:g})")
            ax.set_yscale("log")
            ax.yaxis.set_minor_locator(NullLocator())   # labelled decades suffice (and are fast)
            ax.set_ylim(0.5, None)
            ax.set_ylabel("count")
            ax.legend(frameon=False, loc="upper right")
    return fig
