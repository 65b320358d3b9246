"""Write a benchmark's results into its own section of docs/benchmarks.md.

Each benchmark owns one ``## `` section; re-running it replaces that section only (or appends it
when the document has none yet) and leaves the others as they are.
"""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def replace_section(block: str, heading: str, path: Path = DOC) -> None:
    """Replace the section whose heading line starts with ``heading`` by ``block``.

    ``block`` is the whole new section, its own heading line included; the section ends at the
    next ``## `` heading or at the end of the document.
    """
    doc = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    pattern = re.compile(rf"^{re.escape(heading)}[^\n]*\n.*?(?=^## |\Z)", re.S | re.M)
    block = block.strip() + "\n\n"
    # a function replacement: the block is literal text (no backslash escapes)
    doc = (pattern.sub(lambda _: block, doc, count=1) if pattern.search(doc)
           else doc.rstrip("\n") + "\n\n" + block)
    path.write_text(doc.rstrip("\n") + "\n", encoding="utf-8")
