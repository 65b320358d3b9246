"""Benchmark of ``vgrav simulate``: generation time and peak memory of the bundled scenarios.

Each scenario runs in its own subprocess (so that peak RSS is the scenario's own), into a
temporary folder. Usage::

    .venv/bin/python benchmarks/bench_simulate.py [demo tsl-reference ...] [--keep DIR]

Prints one line per scenario: wall time, the simulator's stage timings, peak resident memory
and the folder size. Targets (issue 3): demo < 10 s; tsl-reference (8 h, 200 Hz) < 120 s and
< 4 GB.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from vgrav.surveys.simulate import simulate
res = simulate(sys.argv[1], sys.argv[2], overwrite=True)
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"wall": wall, "peak_mb": peak, "rows": res.imu_rows,
                  "hours": res.duration / 3600.0, "timings": res.timings}))
"""


def run(name: str, folder: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, name, str(folder)], check=True,
                         capture_output=True, text=True)
    info = json.loads(out.stdout.strip().splitlines()[-1])
    info["size_mb"] = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6
    return info


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=["demo", "tsl-reference"])
    parser.add_argument("--keep", type=Path, help="write the folders here instead of a temp dir")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        for name in args.scenarios:
            info = run(name, root / name)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in info["timings"].items())
            print(f"{name}: {info['hours']:.2f} h, {info['rows']} IMU rows, wall "
                  f"{info['wall']:.1f} s (import included; stages: {stages}), peak "
                  f"{info['peak_mb']:.0f} MB, folder {info['size_mb']:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
