"""Validate a survey folder and print its summary.

Reads survey.toml, every table and calibration.toml as ``vgrav run`` would, and prints the
survey's duration, sensors (rows, rate, gaps with their times), DVL bottom-lock fraction, GNSS
fixes and their spans, gravity ties, lines and calibration. Problems are printed one per line
(``error: FILE row N (line L): ...``) and the exit status is 2. The folder is not modified.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("survey", metavar="SURVEY", help="the survey folder (holds survey.toml)")
    parser.add_argument("--json", action="store_true",
                        help="print the summary (or the errors) as JSON on stdout")
    parser.add_argument("--lenient", action="store_true",
                        help="report plausibility (likely unit mistake) problems as warnings, "
                             "not errors")
    parser.add_argument("--max-gaps", type=int, default=10, metavar="N",
                        help="list at most N gaps per sensor (default 10; all in --json)")


def main(args: argparse.Namespace) -> int:
    from vgrav.surveys.errors import InputError
    from vgrav.surveys.reader import load_survey
    from vgrav.surveys.summary import summarize

    try:
        survey = load_survey(args.survey, strict=not args.lenient)
    except InputError as exc:
        if args.json:
            print(json.dumps({"ok": False, "errors": exc.messages}, indent=2))
        raise
    summary = summarize(survey)
    if args.json:
        print(json.dumps({"ok": True, **summary}, indent=2))
    else:
        sys.stdout.write(format_summary(summary, max_gaps=args.max_gaps))
    return 0


def _duration(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _sensor_line(name: str, s: dict[str, Any], extra: str, max_gaps: int) -> list[str]:
    rate = f"{s['rate_hz']:.4g} Hz" if s["rate_hz"] else "rate n/a"
    gaps = s["gaps"]
    head = (f"{name:<12}{s['file']}: {extra}{s['rows']} rows, {rate}, t {s['t_start']:.6g} .. "
            f"{s['t_end']:.6g} s, {len(gaps) or 'no'} gap{'' if len(gaps) == 1 else 's'}")
    out = [head]
    for g in gaps[:max_gaps]:
        out.append(f"{'':<14}gap {g['duration_s']:.4g} s: t {g['t_start']:.6f} .. "
                   f"{g['t_end']:.6f} s (from {g['utc']})")
    if len(gaps) > max_gaps:
        out.append(f"{'':<14}... and {len(gaps) - max_gaps} more gaps")
    return out


def format_summary(s: dict[str, Any], *, max_gaps: int = 10) -> str:
    """The human-readable summary of :func:`vgrav.surveys.summary.summarize`'s dict."""
    ssh = s["sea_surface_height"]
    ssh_text = (f"{ssh:g} m" if isinstance(ssh, float) else
                f"{ssh['file']} ({ssh['points']} points)")
    ref = s["reference_depth"]
    lines = [
        f"{'survey':<12}{s['name']}  ({s['path']})",
        f"{'time':<12}origin {s['time_origin']}; IMU span t {s['t_start']:.6g} .. "
        f"{s['t_end']:.6g} s, duration {s['duration_s']:.6g} s ({_duration(s['duration_s'])}),"
        f" {s['utc_start']} .. {s['utc_end']}",
        f"{'earth':<12}ellipsoid {s['ellipsoid']}, water density {s['water_density']:g} "
        f"kg/m^3, sea surface height {ssh_text}, reference depth "
        f"{ref if isinstance(ref, str) else f'{ref:g} m'}",
    ]
    lines += _sensor_line("imu", s["imu"], f"{s['imu']['kind']}, ", max_gaps)
    lines += _sensor_line("depth", s["depth"], f"{s['depth']['quantity']}, ", max_gaps)
    vf = s["dvl"]["valid_fraction"]
    lines += _sensor_line("dvl", s["dvl"], f"bottom lock {100 * vf:.1f}%, " if vf is not None
                          else "", max_gaps)
    g = s["gnss"]
    spans = "; ".join(f"t {sp['t_start']:.6g} .. {sp['t_end']:.6g} s ({sp['fixes']})"
                      for sp in g["spans"])
    lines.append(f"{'gnss':<12}{g['file']}: {g['fixes']} fixes"
                 + (f" in {len(g['spans'])} span{'s' * (len(g['spans']) != 1)}: {spans}"
                    if g["spans"] else "")
                 + (", with velocity" if g["velocity"] else ""))
    ties = s["gravity_ties"]
    if not ties:
        lines.append(f"{'ties':<12}none (the absolute gravity level is not fixed)")
    for i, tie in enumerate(ties, start=1):
        lines.append(f"{'ties' if i == 1 else '':<12}{i}: t {tie['t_start']:g} .. "
                     f"{tie['t_end']:g} s, {tie['gravity_mgal']:.3f} +- {tie['sigma_mgal']:g} "
                     f"mGal at lat {tie['lat']:g}, lon {tie['lon']:g}, h {tie['h']:g} m")
    ln = s["lines"]
    if ln is None:
        lines.append(f"{'lines':<12}none (detected automatically)")
    else:
        kinds = ", ".join(f"{k} {n}" for k, n in ln["by_kind"].items())
        lines.append(f"{'lines':<12}{ln['file']}: {ln['count']} lines"
                     + (f" ({kinds})" if kinds else ""))
    cal = s["calibration"]
    lines.append(f"{'calibration':<12}" + ("none" if cal is None else
                 f"calibration.toml: {cal['accel_sensors']} accelerometers, "
                 f"{cal['gyro_sensors']} gyros"))
    p = s["products"]
    lines.append(f"{'products':<12}grid {p['grid_spacing']:g} m, CRS {p['crs']}")
    for f in s["findings"]:
        lines.append(f"{f['level']}: {f['file']}: {f['message']}")
    return "\n".join(lines) + "\n"
