"""The ``vgrav`` command: a thin dispatcher over the stage modules.

Each sub-command lives in its own module that provides ``add_arguments(parser)`` and
``main(args) -> int``. Modules keep heavy imports inside ``main`` so that ``vgrav --help`` is fast.
Bad input (:class:`~vgrav.surveys.errors.InputError`) is printed one problem per line and ends
with exit status 2, never with a traceback; any other failure is one line with exit status 1
(the traceback with ``--debug``).

The common options ``-v`` / ``--verbose``, ``-q`` / ``--quiet``, ``--log-file PATH`` and
``--debug`` are accepted anywhere on the line, before or after the sub-command.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from vgrav.pipeline import __version__
from vgrav.surveys.errors import InputError

__all__ = ["COMMANDS", "build_parser", "clean_doc", "common_options", "console", "main",
           "progress_wanted"]

#: (name, module, one-line help), in the order shown by ``vgrav --help``.
COMMANDS: list[tuple[str, str, str]] = [
    ("check", "vgrav.pipeline.check", "validate a survey folder and print its summary"),
    ("simulate", "vgrav.pipeline.simulate", "simulate a survey folder with exact truth"),
    ("run", "vgrav.pipeline.run", "process a survey with the joint factor graph"),
    ("campaign", "vgrav.pipeline.campaign_command",
     "merge several surveys of one region into one map (dask)"),
    ("demo", "vgrav.pipeline.demo", "simulate, process, evaluate and report the demo survey"),
    ("evaluate", "vgrav.pipeline.evaluate", "compare products with a simulated survey's truth"),
    ("calibrate", "vgrav.pipeline.calibrate", "calibrate a sensor block from fixture data"),
    ("report", "vgrav.pipeline.report", "re-render the QA report (crossovers, report.html)"),
    ("export", "vgrav.pipeline.export", "export the track for other software (GMT x2sys)"),
    ("config", "vgrav.pipeline.config", "write a commented processing configuration template"),
]

EXIT_INPUT = 2
EXIT_FAILED = 1

_CONSOLE = None


def console():
    """The rich console on stderr that log lines and progress bars share."""
    global _CONSOLE
    if _CONSOLE is None:
        from rich.console import Console

        _CONSOLE = Console(stderr=True)
    return _CONSOLE


_ROLE = re.compile(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`")


def clean_doc(text: str | None) -> str:
    """A module docstring as plain help text: no reST markup (``literal``, :func:`~a.b`)."""
    if not text:
        return ""

    def role(m: re.Match) -> str:
        name = m.group(1).strip()
        return name.rsplit(".", 1)[-1] if "." in name and " " not in name else name

    text = _ROLE.sub(role, text)
    text = re.sub(r"``([^`]+)``", r"'\1'", text)
    return re.sub(r"`([^`]+)`", r"\1", text)


def _common(parent: bool) -> argparse.ArgumentParser:
    """The options accepted anywhere: on the main parser (``parent``) and on every command
    (with other destinations, merged by :func:`main`, so ``vgrav -v run ... -v`` counts 2)."""
    p = argparse.ArgumentParser(add_help=False)
    suffix = "" if parent else "_sub"
    default = argparse.SUPPRESS if not parent else None
    p.add_argument("-v", "--verbose", action="count", dest=f"verbose{suffix}",
                   default=0 if parent else argparse.SUPPRESS, help="debug log output")
    p.add_argument("-q", "--quiet", action="store_true", dest=f"quiet{suffix}",
                   default=False if parent else argparse.SUPPRESS,
                   help="warnings and errors only, no progress bars")
    p.add_argument("--log-file", dest=f"log_file{suffix}", metavar="PATH", default=default,
                   help="also write the log to PATH (a run always writes vgrav.log into its "
                        "products folder)")
    p.add_argument("--debug", action="store_true", dest=f"debug{suffix}",
                   default=False if parent else argparse.SUPPRESS,
                   help="show the Python traceback of a failure")
    return p


def common_options() -> argparse.ArgumentParser:
    """The common options as a parent parser, for a command's own sub-commands."""
    return _common(False)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vgrav", parents=[_common(True)],
        description="Post-mission processor for AUV vector gravity surveys.",
    )
    parser.add_argument("--version", action="version", version=f"vgrav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    common = _common(False)
    for name, module_name, help_text in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=clean_doc(module.__doc__),
                           parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def _merge_common(args: argparse.Namespace) -> argparse.Namespace:
    args.verbose = int(args.verbose or 0) + int(getattr(args, "verbose_sub", 0) or 0)
    args.quiet = bool(args.quiet or getattr(args, "quiet_sub", False))
    args.debug = bool(args.debug or getattr(args, "debug_sub", False))
    args.log_file = getattr(args, "log_file_sub", None) or args.log_file
    for name in ("verbose_sub", "quiet_sub", "debug_sub", "log_file_sub"):
        if hasattr(args, name):
            delattr(args, name)
    return args


def progress_wanted(args: argparse.Namespace) -> bool:
    """Live progress lines: not with ``-q``, and only on a terminal."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def _setup_logging(verbose: int, quiet: bool, log_file: str | None) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    root = logging.getLogger()
    for handler in list(root.handlers):   # those of an earlier main() in this process only
        if getattr(handler, "_vgrav", False):
            root.removeHandler(handler)
            handler.close()
    fmt = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"
    if sys.stderr.isatty():
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(console=console(), show_path=False,
                                               log_time_format="%H:%M:%S")
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    else:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(fmt, datefmt="%H:%M:%S"))
    handler.setLevel(level)
    handler._vgrav = True
    root.addHandler(handler)
    root.setLevel(level)
    if log_file:
        file_handler = logging.FileHandler(log_file, encoding="utf-8")
        file_handler.setFormatter(logging.Formatter(fmt))
        file_handler.setLevel(logging.DEBUG if verbose else logging.INFO)
        file_handler._vgrav = True
        root.setLevel(min(level, logging.INFO))
        root.addHandler(file_handler)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = _merge_common(parser.parse_args(argv))
    if args.command is None:
        parser.print_help()
        return 0
    try:
        _setup_logging(args.verbose, args.quiet, args.log_file)
    except OSError as exc:
        print(f"error: --log-file {args.log_file}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    try:
        return int(args._module.main(args) or 0)
    except InputError as exc:
        for line in exc.messages:
            print(f"error: {line}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.debug:
            raise
        print(f"error: {args.command} failed: {type(exc).__name__}: {exc} (--debug shows the "
              "traceback)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
