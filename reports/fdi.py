"""The report's section on the redundant IMU's fault detection (summary.json ``fdi``, parity.csv).

:func:`fdi_sections` gives nothing for a survey without a redundant IMU (no ``fdi`` block), and
otherwise one section: what was tested and against which threshold, the events (sensor, step or
ramp, size, onset, from when the sensor was left out, detection), and a figure of the test
statistic over the survey with its threshold.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.products.files import PARITY_CSV
from vgrav.reports import html as H

__all__ = ["fdi_sections"]

log = logging.getLogger(__name__)

_COLOURS = {"gyro": "#1b9e77", "accel": "#7570b3"}


def _read_parity(directory: Path) -> pd.DataFrame | None:
    path = directory / PARITY_CSV
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path, usecols=["t", "block", "statistic", "threshold"])
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        log.warning("report: %s unreadable (%s): FDI figure left out", path, exc)
        return None


def _figure(parity: pd.DataFrame, events: list[Mapping]):
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from vgrav.reports.figures import STYLE

    blocks = [b for b in ("gyro", "accel") if (parity["block"] == b).any()]
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(11.0, 2.4 * max(len(blocks), 1)), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(max(len(blocks), 1), 1, squeeze=False, sharex=True)[:, 0]
        for ax, block in zip(axes, blocks, strict=False):
            sub = parity[parity["block"] == block]
            t = sub["t"].to_numpy(float)
            stat = sub["statistic"].to_numpy(float)
            step = max(len(t) // 20000, 1)               # a few thousand points draw the same
            ax.semilogy(t[::step], np.maximum(stat[::step], 1e-2), lw=0.6,
                        color=_COLOURS[block], label="GLR statistic")
            ax.plot(t, sub["threshold"].to_numpy(float), color="#e41a1c", lw=1.0,
                    label="threshold")
            for e in events:
                if e.get("block") != block:
                    continue
                ax.axvspan(e["t_exclude"], t[-1] if t.size else e["t_detect"],
                           color="#bbbbbb", alpha=0.25, lw=0)
                ax.axvline(e["t_onset"], color="black", lw=0.8, ls="--")
                ax.axvline(e["t_detect"], color="#e41a1c", lw=0.8, ls=":")
                ax.annotate(str(e.get("sensor") or "?"), (e["t_detect"], ax.get_ylim()[1]),
                            fontsize=8, va="top")
            ax.set_ylabel(f"{block} statistic")
            ax.legend(loc="upper left")
        axes[-1].set_xlabel("t (s)")
    return fig


def fdi_sections(directory: Path, summary: Mapping, *, figures: bool = True) -> list:
    """The FDI section (a one-element list of :class:`vgrav.reports.html.Section`), or []."""
    fdi = summary.get("fdi") if isinstance(summary, Mapping) else None
    if not isinstance(fdi, Mapping):
        return []
    body = [H.note(
        "Each sensor block is tested for a step or a ramp of one sensor's output, along that "
        "sensor's direction in the parity space, over growing windows after every candidate "
        "onset, against a Kalman-filtered model of the healthy parity (the survey's noise, "
        "bias random walk and drift figures, calibration errors that follow the motion). The "
        "threshold is set for the design false-alarm rate below; an isolated sensor is left out "
        "of the combination from before its estimated onset (docs/calibration.md, sections 8 "
        "and 9).")]
    blocks = fdi.get("blocks") if isinstance(fdi.get("blocks"), Mapping) else {}
    rows, events = [], []
    for name, b in blocks.items():
        if not isinstance(b, Mapping):
            continue
        scale = b.get("noise_scale") or []
        rows.append({"block": name, "sensors": b.get("sensors"),
                     "noise": "declared" if b.get("noise_declared") else "estimated",
                     "measured / declared noise": scale[0] if scale else None,
                     "windows tested": b.get("windows_tested"),
                     "threshold": b.get("threshold"),
                     "largest statistic (healthy)": b.get("max_statistic_healthy"),
                     "events": len(b.get("events") or [])})
        events += [e for e in (b.get("events") or []) if isinstance(e, Mapping)]
    if rows:
        body.append(H.table(pd.DataFrame(rows).set_index("block"),
                            caption=f"Tests: {fdi.get('window_s')} s windows, design false-alarm "
                                    f"rate {fdi.get('false_alarm_rate_per_h')} per hour and "
                                    f"block, {fdi.get('confirm')} windows to confirm, onsets "
                                    f"up to {fdi.get('max_lag_s')} s back"))
    if events:
        ev = pd.DataFrame([{
            "block": e.get("block"), "sensor": e.get("sensor") or "not isolated",
            "fault": e.get("hypothesis"), "size": f"{e.get('magnitude', float('nan')):+.3g} "
                                                  f"{e.get('magnitude_unit', '')}",
            "onset (s)": e.get("t_onset"), "left out from (s)": e.get("t_exclude"),
            "detected (s)": e.get("t_detect"), "statistic": e.get("statistic")}
            for e in events])
        body.append(H.table(ev, index=False, caption="Faults detected",
                            formats={"onset (s)": ".1f", "left out from (s)": ".1f",
                                     "detected (s)": ".1f", "statistic": ".1f"}))
    else:
        body.append(H.note("No fault detected in either block."))
    if figures:
        parity = _read_parity(Path(directory))
        if parity is not None and len(parity):
            from vgrav.reports.figures import to_png

            png = to_png(_figure(parity, events), dpi=90)
            body.append(H.figure(png, caption="GLR statistic of the fault test per window "
                                 "(largest over sensors, step and ramp, onset lags) against "
                                 "its threshold (red); dashed: estimated onset, dotted: "
                                 "detection, grey: the sensor left out.",
                                 alt="fault detection statistic over time"))
        else:
            body.append(H.not_available("FDI figure (parity.csv)"))
    return [H.Section("fdi", "Redundant IMU: fault detection", "".join(body))]
