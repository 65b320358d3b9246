"""Export a run's track for other software.

vgrav export x2sys SURVEY_OR_PRODUCTS DIR [--tag TAG] [--all-lines]

'x2sys' writes what GMT's x2sys needs to compute the crossovers itself: a definition file
(TAG.def), one track file per line (LINE.vgx: absolute time, lon, lat and the along-track
values of every stage: dg, xi, eta (the joint map at the vehicle), dg_raw, xi_raw, eta_raw (each
line on its own) and dg_line, xi_line, eta_line (each line with the joint calibration)) and
x2sys.sh, the x2sys_init and x2sys_cross commands that compute the crossovers of every column.
Time is in seconds since 1970-01-01T00:00:00Z (GMT's default TIME_EPOCH and TIME_UNIT), so
x2sys reports absolute crossing times. Only tack and tie lines are written unless --all-lines
(the lines the QA report uses). See docs/products.md, "Export to GMT x2sys".
"""

from __future__ import annotations

import argparse
import datetime as _dt
import re
import shlex
from pathlib import Path

__all__ = ["X2SYS_COLUMNS", "add_arguments", "export_x2sys", "main"]

#: track.csv columns written to the track files when present, after time, lon, lat
X2SYS_COLUMNS = ("dg", "xi", "eta", "dg_raw", "xi_raw", "eta_raw", "dg_line", "xi_line",
                 "eta_line")
_NAN = -99999.0  # x2sys's NaN proxy for the field columns (no real dg or deflection is this)
_EPOCH = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vgrav.pipeline.cli import common_options

    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    p = sub.add_parser("x2sys", help="GMT x2sys: a .def file and one track file per line",
                       description="Write TAG.def, one LINE.vgx per line and x2sys.sh.",
                       parents=[common_options()])
    p.add_argument("source", type=Path, metavar="SURVEY_OR_PRODUCTS",
                   help="a products folder, or a survey folder (its products/ is used)")
    p.add_argument("out", type=Path, metavar="DIR", help="output folder (created; must be "
                   "new or empty)")
    p.add_argument("--tag", default="VGRAV", help="x2sys TAG (default VGRAV)")
    p.add_argument("--all-lines", action="store_true",
                   help="every labelled line, not only tacks and ties")


def _products_dir(source: Path) -> Path:
    from vgrav.surveys.errors import InputError

    if (source / "track.csv").is_file():
        return source
    if (source / "survey.toml").is_file() and (source / "products" / "track.csv").is_file():
        return source / "products"
    raise InputError(f"{source}: neither a products folder (no track.csv) nor a survey folder "
                     "with products/track.csv")


def _safe_name(line_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", line_id) or "_"


def export_x2sys(products: str | Path, out: str | Path, *, tag: str = "VGRAV",
                 kinds: tuple[str, ...] | None = ("tack", "tie")) -> list[Path]:
    """Write the x2sys definition, the track files and the script; return the track files.

    Parameters
    ----------
    products : path
        A products folder (track.csv, summary.json's time_origin, lines.csv).
    out : path
        Output folder, new or empty.
    tag : str
        The x2sys TAG (letters, digits, underscore).
    kinds : tuple of str or None
        Line kinds to export (None: every labelled line).

    Raises
    ------
    InputError
        A missing or malformed products file, a non-empty output folder, a bad tag.
    """
    import numpy as np

    from vgrav.reports.products import read_lines, read_summary, read_track
    from vgrav.surveys.atomic import atomic_dir
    from vgrav.surveys.errors import InputError

    products, out = Path(products), Path(out)
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", tag):
        raise InputError(f"--tag {tag!r}: letters, digits and underscores, starting with a "
                         "letter")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: exists and is not an empty folder (nothing overwritten)")
    track = read_track(products / "track.csv")
    summary = read_summary(products / "summary.json")
    origin_text = summary.get("time_origin")
    if not isinstance(origin_text, str) and isinstance(summary.get("survey"), dict):
        origin_text = summary["survey"].get("time_origin")
    if not isinstance(origin_text, str):
        raise InputError(f"{products / 'summary.json'}: key time_origin missing (an ISO 8601 "
                         "UTC instant is needed for absolute time)")
    try:
        origin = _dt.datetime.fromisoformat(origin_text.replace("Z", "+00:00"))
    except ValueError:
        raise InputError(f"{products / 'summary.json'}: time_origin {origin_text!r} is not "
                         "ISO 8601") from None
    offset = (origin - _EPOCH).total_seconds()
    ids = track["line_id"].astype("string")
    if kinds is not None and (products / "lines.csv").is_file():
        lines = read_lines(products / "lines.csv")
        wanted = set(lines.loc[lines["kind"].isin(list(kinds)), "line_id"].astype(str))
    else:
        wanted = set(ids.dropna().astype(str))
    columns = [c for c in X2SYS_COLUMNS if c in track.columns and track[c].notna().any()]
    written = []
    with atomic_dir(Path(out).resolve()) as tmp:
        (tmp / f"{tag}.def").write_text(_definition(columns), encoding="utf-8")
        for line in sorted(wanted):
            sel = track[(ids == line).fillna(False).to_numpy()]
            if len(sel) < 2:
                continue
            table = np.column_stack([sel["t"].to_numpy(float) + offset,
                                     sel["lon"].to_numpy(float), sel["lat"].to_numpy(float),
                                     *(sel[c].to_numpy(float) for c in columns)])
            table[:, 3:] = np.where(np.isfinite(table[:, 3:]), table[:, 3:], _NAN)
            name = f"{_safe_name(line)}.vgx"
            header = "# time(s since 1970-01-01T00:00:00Z) lon lat " + " ".join(columns)
            fmt = ["%.6f", "%.10f", "%.10f", *(["%.6f"] * len(columns))]
            np.savetxt(tmp / name, table, fmt=fmt, delimiter="\t", header=header[2:],
                       comments="# ")
            written.append(name)
        (tmp / "x2sys.sh").write_text(_script(tag, written, columns), encoding="utf-8")
    return [out / name for name in written]


def _definition(columns: list[str]) -> str:
    rows = ["# x2sys definition of vgrav track files (vgrav export x2sys)",
            "#ASCII\t\t# the files are ASCII",
            "#SKIP 1\t\t# one header line",
            "#GEO\t\t# geographic coordinates",
            "#name\tintype\tNaN-proxy?\tNaN-proxy\tscale\toffset\toformat",
            "time\ta\tN\t0\t1\t0\t%.6f",
            "lon\ta\tN\t0\t1\t0\t%.10f",
            "lat\ta\tN\t0\t1\t0\t%.10f"]
    rows += [f"{c}\ta\tY\t{_NAN:g}\t1\t0\t%.6f" for c in columns]
    return "\n".join(rows) + "\n"


def _script(tag: str, files: list[str], columns: list[str]) -> str:
    tracks = " ".join(shlex.quote(f) for f in files)
    return f"""#!/bin/sh
# Crossovers of the vgrav track files with GMT x2sys (GMT 6). Run in this folder:
#   sh x2sys.sh > crossovers_x2sys.txt
# x2sys keeps its TAG database under $X2SYS_HOME (default: a folder x2sys_home here).
set -e
cd "$(dirname "$0")"
export X2SYS_HOME="${{X2SYS_HOME:-$PWD/x2sys_home}}"
mkdir -p "$X2SYS_HOME"
gmt x2sys_init {tag} -D{tag}.def -Evgx -Gd -F -Ndk -Nse
# -Qe: crossings between different lines; -Il: linear interpolation along each track;
# columns: lon lat t_1 t_2 dist_1 dist_2 head_1 head_2 vel_1 vel_2 then, per field of
# {", ".join(columns)}: z_1 - z_2 and the mean of z_1 and z_2
gmt x2sys_cross {tracks} -T{tag} -Qe -Il
"""


def main(args: argparse.Namespace) -> int:
    kinds = None if args.all_lines else ("tack", "tie")
    files = export_x2sys(_products_dir(args.source), args.out, tag=args.tag, kinds=kinds)
    print(f"x2sys: {len(files)} track file(s), {args.tag}.def and x2sys.sh in {args.out}")
    print(f"run: sh {args.out / 'x2sys.sh'}")
    return 0
