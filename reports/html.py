"""HTML building blocks of report.html: one self-contained file, no scripts, no external assets.

Figures are embedded as base64 PNG ``data:`` URIs, the style sheet is inline and responsive
(readable from a 360 px phone to a desktop; wide tables scroll sideways on their own), and the
document prints cleanly. Every text that comes from data is escaped.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.reports.products import make_readable
from vgrav.surveys.atomic import atomic_path

__all__ = ["Section", "esc", "fmt", "table", "kv_table", "figure", "note", "not_available",
           "render_document", "write_html", "flatten"]

NOT_AVAILABLE = "not available"

CSS = """
:root{--fg:#1b1f23;--muted:#57606a;--accent:#1f5f7a;--line:#d0d7de;--head:#eef2f5;
--good:#1b7d5a;--goodbg:#ecf6f1;--warn:#9a4a00;--warnbg:#fff4e5}
*{box-sizing:border-box}
html{-webkit-text-size-adjust:100%;text-size-adjust:100%}
body{margin:0;background:#e9ecef;color:var(--fg);
font:15px/1.5 system-ui,-apple-system,"Segoe UI",Roboto,"Noto Sans","DejaVu Sans",sans-serif}
main{max-width:1180px;margin:0 auto;background:#fff;padding:20px 28px 40px;min-height:100vh}
header{border-bottom:3px solid var(--accent);padding-bottom:10px;margin-bottom:14px}
header .kicker{color:var(--accent);font-weight:700;letter-spacing:.06em;text-transform:uppercase;
font-size:.8rem}
h1{font-size:1.7rem;margin:.1em 0 .2em;line-height:1.2}
h2{font-size:1.25rem;margin:2em 0 .6em;padding-bottom:.2em;border-bottom:1px solid var(--line);
color:var(--accent)}
h3{font-size:1.05rem;margin:1.4em 0 .4em}
p{margin:.4em 0 .8em}
.meta{color:var(--muted);font-size:.9rem;margin:0}
.quality{border-left:6px solid var(--good);background:var(--goodbg);padding:12px 16px;
margin:14px 0;border-radius:0 6px 6px 0}
.quality .statement{font-size:1.2rem;font-weight:700;margin:0 0 .3em}
.quality.warn{border-left-color:var(--warn);background:var(--warnbg)}
.note{color:var(--muted);font-size:.9rem;border-left:3px solid var(--line);padding-left:10px}
.na{color:var(--muted);font-style:italic}
.table-wrap{overflow-x:auto;-webkit-overflow-scrolling:touch;margin:.4em 0 1.2em;max-width:100%}
table{border-collapse:collapse;font-size:.86rem}
.tcap{font-weight:600;margin:1.1em 0 .3em;font-size:.92rem}
table.kv th{font-weight:600;background:none;white-space:nowrap}
th,td{padding:4px 9px;border-bottom:1px solid var(--line);text-align:left;vertical-align:top}
thead th{background:var(--head);border-bottom:2px solid var(--line);white-space:nowrap}
td.num,th.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tbody tr:nth-child(even){background:#fafbfc}
tr.flag td{background:var(--warnbg)}
figure{margin:1.2em 0 1.6em}
figure img{display:block;width:100%;height:auto;border:1px solid var(--line);background:#fff}
figcaption{font-size:.88rem;color:var(--muted);margin-top:.4em}
figcaption b{color:var(--fg)}
nav.toc{background:#f6f8fa;border:1px solid var(--line);border-radius:6px;padding:8px 14px;
margin:12px 0;font-size:.9rem}
nav.toc ol{margin:.2em 0;padding-left:1.4em;columns:2;column-gap:2em}
nav.toc a{color:var(--accent);text-decoration:none}
details{margin:.6em 0}
details>summary{cursor:pointer;font-weight:600;color:var(--accent)}
footer{margin-top:3em;border-top:1px solid var(--line);padding-top:8px;color:var(--muted);
font-size:.82rem}
code{font-family:ui-monospace,"DejaVu Sans Mono",monospace;font-size:.88em;background:#f3f4f6;
padding:0 3px;border-radius:3px}
@media (max-width:640px){
body{font-size:14px}
main{padding:12px 12px 30px}
h1{font-size:1.35rem}
nav.toc ol{columns:1}
th,td{padding:3px 6px}
.quality .statement{font-size:1.05rem}
}
@media print{body{background:#fff}main{padding:0}nav.toc{display:none}
figure,table{break-inside:avoid}h2{break-after:avoid}}
"""


@dataclass
class Section:
    """One numbered section of the report."""

    id: str
    title: str
    body: str


def esc(text) -> str:
    """Escape any value for HTML text or attributes."""
    return html.escape("" if text is None else str(text), quote=True)


def fmt(value, digits: int = 3) -> str:
    """A number for a table cell: NaN/None as an en dash, integers plain, floats to ``digits``
    significant decimals (fixed for moderate magnitudes, scientific otherwise)."""
    if value is None or value is pd.NA:
        return "–"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return f"{int(value):d}"
    if isinstance(value, float | np.floating):
        v = float(value)
        if not math.isfinite(v):
            return "–"
        if v == 0.0:
            return "0"
        if v.is_integer() and abs(v) < 1e9:
            return f"{v:.0f}"
        a = abs(v)
        if 1e-3 <= a < 1e6:
            decimals = max(digits - 1 - math.floor(math.log10(a)), 0)
            decimals = min(decimals, 6)
            return f"{v:.{decimals}f}"
        return f"{v:.{digits - 1}e}"
    return str(value)


def _is_num(value) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_)


def table(df: pd.DataFrame, *, caption: str | None = None, index: bool = True,
          formats: Mapping[str, str] | None = None, digits: int = 3,
          headers: Mapping[str, str] | None = None, max_rows: int | None = None,
          row_class: Sequence[str] | None = None) -> str:
    """A DataFrame as an HTML table (numbers right-aligned, NaN as en dash).

    ``formats`` maps a column to a format spec (``".2f"``); ``headers`` renames columns.
    """
    formats = dict(formats or {})
    headers = dict(headers or {})
    shown = df if max_rows is None else df.head(max_rows)
    idx_names = [n for n in (shown.index.names or []) if n is not None] if index else []
    cols = list(shown.columns)
    parts = [_caption(caption), "<div class=\"table-wrap\"><table>", "<thead><tr>"]
    if index:
        names = idx_names or [""] * (shown.index.nlevels)
        for n in names:
            parts.append(f"<th>{esc(headers.get(n, n))}</th>")
    for c in cols:
        numeric = pd.api.types.is_numeric_dtype(shown[c]) and not pd.api.types.is_bool_dtype(
            shown[c])
        parts.append(f"<th class=\"{'num' if numeric else ''}\">{esc(headers.get(c, c))}</th>")
    parts.append("</tr></thead><tbody>")
    for k, (key, row) in enumerate(shown.iterrows()):
        cls = f" class=\"{esc(row_class[k])}\"" if row_class is not None and row_class[k] else ""
        parts.append(f"<tr{cls}>")
        if index:
            keys = key if isinstance(key, tuple) else (key,)
            for kv in keys:
                parts.append(f"<th>{esc(kv)}</th>")
        for c in cols:
            v = row[c]
            if c in formats and _is_num(v) and math.isfinite(float(v)):
                text = format(v, formats[c])
            else:
                text = fmt(v, digits)
            klass = " class=\"num\"" if _is_num(v) else ""
            parts.append(f"<td{klass}>{esc(text)}</td>")
        parts.append("</tr>")
    parts.append("</tbody></table></div>")
    if max_rows is not None and len(df) > max_rows:
        parts.append(note(f"{len(df) - max_rows} more rows not shown "
                          f"({len(df)} in total)."))
    return "".join(parts)


def _caption(caption: str | None) -> str:
    return f"<p class=\"tcap\">{esc(caption)}</p>" if caption else ""


def flatten(mapping: Mapping, prefix: str = "") -> list[tuple[str, object]]:
    """Nested mappings as (dotted key, value) pairs; lists of scalars joined by commas."""
    out: list[tuple[str, object]] = []
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            if v:
                out.extend(flatten(v, key + "."))
            else:
                out.append((key, "{}"))
        elif isinstance(v, list | tuple) and all(not isinstance(x, Mapping | list) for x in v):
            out.append((key, ", ".join(fmt(x) if _is_num(x) else str(x) for x in v)))
        elif isinstance(v, list | tuple):
            for i, x in enumerate(v):
                if isinstance(x, Mapping):
                    out.extend(flatten(x, f"{key}[{i}]."))
                else:
                    out.append((f"{key}[{i}]", x))
        else:
            out.append((key, v))
    return out


def kv_table(mapping: Mapping | Iterable[tuple[str, object]], *, caption: str | None = None,
             key_header: str = "item", value_header: str = "value") -> str:
    """A two-column table of (key, value) pairs; nested mappings are flattened."""
    pairs = flatten(mapping) if isinstance(mapping, Mapping) else list(mapping)
    parts = [_caption(caption), "<div class=\"table-wrap\"><table class=\"kv\">",
             f"<thead><tr><th>{esc(key_header)}</th><th>{esc(value_header)}</th></tr>"
             "</thead><tbody>"]
    for k, v in pairs:
        parts.append(f"<tr><th>{esc(k)}</th><td>{esc(fmt(v))}</td></tr>")
    parts.append("</tbody></table></div>")
    return "".join(parts)


def figure(png: bytes, *, caption: str, alt: str, number: int | None = None) -> str:
    """An embedded PNG figure with a numbered caption."""
    data = base64.b64encode(png).decode("ascii")
    label = f"<b>Figure {number}.</b> " if number is not None else ""
    return (f"<figure><img src=\"data:image/png;base64,{data}\" alt=\"{esc(alt)}\" "
            f"loading=\"eager\"><figcaption>{label}{esc(caption)}</figcaption></figure>")


def note(text: str) -> str:
    return f"<p class=\"note\">{esc(text)}</p>"


def not_available(what: str, why: str = "") -> str:
    extra = f" ({esc(why)})" if why else ""
    return f"<p class=\"na\">{esc(what)}: {NOT_AVAILABLE}{extra}.</p>"


def render_document(*, title: str, kicker: str, meta: Sequence[str], quality_html: str,
                    sections: Sequence[Section], footer: str) -> str:
    """The whole report as one HTML string."""
    toc = "".join(f"<li><a href=\"#{esc(s.id)}\">{esc(s.title)}</a></li>" for s in sections)
    body = "".join(f"<section id=\"{esc(s.id)}\"><h2>{k}. {esc(s.title)}</h2>{s.body}</section>"
                   for k, s in enumerate(sections, start=1))
    meta_html = "".join(f"<p class=\"meta\">{esc(m)}</p>" for m in meta)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            "<meta name=\"color-scheme\" content=\"light\">"
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body><main>"
            f"<header><div class=\"kicker\">{esc(kicker)}</div><h1>{esc(title)}</h1>"
            f"{meta_html}</header>{quality_html}"
            f"<nav class=\"toc\" aria-label=\"contents\"><b>Contents</b><ol>{toc}</ol></nav>"
            f"{body}<footer>{footer}</footer></main></body></html>\n")


def write_html(path: str | os.PathLike, text: str) -> Path:
    """Write the report atomically (UTF-8)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
        make_readable(tmp)
    return path
