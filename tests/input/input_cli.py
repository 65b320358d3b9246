"""Helpers of the input-hardening tests: run the ``vgrav`` command in this process, check the
shape of its error output, and make corruption cases of the small survey."""

from __future__ import annotations

import contextlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

from survey_edits import folder_hash

from vgrav.pipeline import cli

#: An error line: "error: FILE: ..." or "error: FILE row N (line L): ..." / "FILE line L: ...".
ERROR_LINE = re.compile(r"error: (?P<file>[^\s:]+?)(?::| row \d+| rows \d+| line \d+)")


@dataclass
class Result:
    code: int
    out: str
    err: str

    @property
    def errors(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.startswith("error: ")]


def vgrav(*args: str | Path) -> Result:
    """``vgrav ARGS`` in-process (quiet logging): exit status, stdout, stderr. An exception that
    escapes the command (a traceback for the user) fails the calling test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["-q", *map(str, args)])
    return Result(code, out.getvalue(), err.getvalue())


def assert_input_error(result: Result, *fragments: str, files: tuple[str, ...] = ()) -> None:
    """Exit status 2, nothing on stderr but one-line errors each naming a file, no traceback,
    and every fragment in some error line; ``files``, when given, are the only files named."""
    assert result.code == 2, (result.code, result.err)
    assert "Traceback" not in result.err
    lines = [ln for ln in result.err.splitlines() if ln.strip()]
    assert lines, "no error message"
    for line in lines:
        m = ERROR_LINE.match(line)
        assert m, f"not an 'error: FILE ...' line: {line!r}"
        if files:
            assert m.group("file") in files, (m.group("file"), line)
    for f in fragments:
        assert any(f in line for line in lines), (f, lines)


def check_and_run(folder: Path, out: Path) -> tuple[Result, Result | None]:
    """``vgrav check`` then, whatever it says, ``vgrav run`` (products to ``out``); the folder
    must be byte-identical afterwards. Returns both results."""
    before = folder_hash(folder)
    check = vgrav("check", folder)
    run = vgrav("run", folder, "--out", out, "--no-report")
    assert folder_hash(folder) == before
    return check, run
