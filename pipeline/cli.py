"""The ``vgrav`` command: a thin dispatcher over the stage modules.

Each sub-command lives in its own module that provides ``add_arguments(parser)`` and
``main(args) -> int``. Modules keep heavy imports inside ``main`` so that ``vgrav --help`` is fast.
Bad input (:class:`~vgrav.surveys.errors.InputError`) is printed one problem per line and ends
with exit status 2, never with a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from vgrav.pipeline import __version__
from vgrav.surveys.errors import InputError

#: (name, module, one-line help), in the order shown by ``vgrav --help``.
COMMANDS: list[tuple[str, str, str]] = [
    ("check", "vgrav.pipeline.check", "validate a survey folder and print its summary"),
    ("simulate", "vgrav.pipeline.simulate", "simulate a survey folder with exact truth"),
    ("run", "vgrav.pipeline.run", "process a survey with the joint factor graph"),
    ("demo", "vgrav.pipeline.demo", "simulate, process, evaluate and report the demo survey"),
    ("evaluate", "vgrav.pipeline.evaluate", "compare products with a simulated survey's truth"),
    ("calibrate", "vgrav.pipeline.calibrate", "calibrate a sensor block from fixture data"),
    ("report", "vgrav.pipeline.report", "re-render the QA report (crossovers, report.html)"),
]

EXIT_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vgrav",
        description="Post-mission processor for AUV vector gravity surveys.",
    )
    parser.add_argument("--version", action="version", version=f"vgrav {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
                        datefmt="%H:%M:%S", stream=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    _setup_logging(args.verbose, args.quiet)
    try:
        return int(args._module.main(args) or 0)
    except InputError as exc:
        for line in exc.messages:
            print(f"error: {line}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
