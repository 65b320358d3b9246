"""Write tests/data/demo_fingerprint.json: the numeric fingerprint of the bundled demo
(seed 1, duration scale 0.25) as the simulator writes it.

The fingerprint pins the simulator's output: options added to the simulator must leave the
demo (which uses none of them) unchanged, and tests/test_simulate_sea.py checks that it does.
Regenerate only for a deliberate change of the demo's data, and say so in the commit:

    .venv/bin/python tests/data/make_demo_fingerprint.py
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from helpers.folder_fingerprint import fingerprint  # noqa: E402

from vgrav.surveys.simulate import simulate  # noqa: E402

SCALE = 0.25


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        simulate("demo", out, duration_scale=SCALE)
        fp = fingerprint(out)
    (HERE / "demo_fingerprint.json").write_text(json.dumps(fp, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
