"""The survey folder as a boundary: what a name in it refers to, and reading with a limit.

SURVEY_FORMAT.md (v1.1): every file named in survey.toml is a plain file inside the survey
folder; a name that leads outside it (``..``, an absolute path, a link pointing out) is an error.
The rules here, in the order they are applied:

1. a name is relative and has no ``..`` component (:func:`name_problem`, also used by the
   survey.toml schema so that the key is named);
2. the name is resolved (every symbolic link followed) and must lie inside the resolved survey
   folder: links between files of the folder are fine, links out are not; a link loop or a
   broken link is said to be one (:func:`inspect`);
3. only regular files are opened: a directory, a named pipe (which would block the reader), a
   device (``/dev/zero`` never ends) or a socket is named as what it is and never opened;
4. reads are bounded: a TOML file is read to at most a size limit and refused above it
   (:func:`read_bounded`), a table above its limit is refused before it is read.

Problems are returned as text (what follows ``"FILE: "`` in the message), never raised, so that
the readers can collect every problem of a folder in one pass.
"""

from __future__ import annotations

import errno
import os
import stat
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Literal

__all__ = ["Entry", "describe_mode", "folder_problem", "inspect", "name_problem",
           "read_bounded", "read_bounded_text"]

#: The text every containment problem ends with.
INSIDE_RULE = "files named in survey.toml must be inside the survey folder"


def describe_mode(mode: int) -> str:
    """What a file of ``st_mode`` is, as a noun phrase ("a directory", "a named pipe (FIFO)")."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISREG(mode):
        return "a regular file"
    return "not a regular file"


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a file inside the survey folder (None when it can).

    Only the text is looked at (no file system access): an absolute path or a ``..``
    component leads outside the folder whatever the folder holds.
    """
    if not name or "\x00" in name:
        return "not a file name"
    path = PurePath(name)
    if path.is_absolute() or name.startswith(("/", "\\")):
        return f"an absolute path: {INSIDE_RULE}"
    if ".." in path.parts or ".." in name.replace("\\", "/").split("/"):
        return f'leads outside the survey folder (".."): {INSIDE_RULE}'
    return None


@dataclass(frozen=True)
class Entry:
    """What a name in the survey folder refers to.

    Attributes
    ----------
    state : "absent", "file" or "problem"
        "file": a regular file inside the folder, ``path`` its resolved location and ``size``
        its length in bytes; "problem": something is there but cannot be read as a survey file
        (``problem`` says what).
    """

    state: Literal["absent", "file", "problem"]
    path: Path | None = None
    size: int = 0
    #: where a link leading out of the folder points (the problem is then containment)
    outside: Path | None = None
    problem: str | None = None


def _real(path: Path) -> tuple[Path | None, str | None]:
    """The path with every link resolved, or (None, why) for a loop or a broken link."""
    try:
        return Path(os.path.realpath(path, strict=True)), None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return None, "a symbolic link loop"
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            return None, None  # absent (or a broken link: the caller tells them apart)
        return None, f"cannot be resolved ({exc.strerror or exc})"


def inspect(folder: Path, name: str) -> Entry:
    """Classify ``folder / name`` without opening it.

    Parameters
    ----------
    folder : Path
        The survey folder (resolved here; it may itself be reached through a link).
    name : str
        The file name as given in survey.toml (or a default such as ``"lines.csv"``).
    """
    why = name_problem(name)
    if why is not None:
        return Entry("problem", problem=why)
    given = Path(folder) / name
    try:
        os.lstat(given)
    except FileNotFoundError:
        return Entry("absent")
    except NotADirectoryError:
        return Entry("absent")
    except OSError as exc:
        return Entry("problem", problem=f"cannot be read ({exc.strerror or exc})")
    real, why = _real(given)
    if real is None:
        if why is None:  # lstat saw something, realpath did not: a link to nothing
            return Entry("problem", problem=f"a broken symbolic link (to {_target(given)})")
        return Entry("problem", problem=why)
    root, why = _real(Path(folder))
    if root is None:
        return Entry("problem", problem=why or "the survey folder cannot be resolved")
    if not real.is_relative_to(root):
        return Entry("problem", problem=f"a link that leads outside the survey folder (to "
                                        f"{real}): {INSIDE_RULE}", outside=real)
    try:
        st = os.stat(real)
    except OSError as exc:
        return Entry("problem", problem=f"cannot be read ({exc.strerror or exc})")
    if not stat.S_ISREG(st.st_mode):
        return Entry("problem", problem=f"{describe_mode(st.st_mode)}, not a regular file")
    return Entry("file", path=real, size=st.st_size)


def _target(link: Path) -> str:
    try:
        return os.readlink(link)
    except OSError:
        return "?"


def folder_problem(path: Path) -> str | None:
    """Why ``path`` is not a usable survey folder (None when it is a directory)."""
    try:
        os.lstat(path)
    except FileNotFoundError:
        return "no such survey folder"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    real, why = _real(path)
    if real is None:
        if why is None:
            return f"a broken symbolic link (to {_target(path)}), not a survey folder"
        return f"{why}, not a survey folder"
    st = os.stat(real)
    if not stat.S_ISDIR(st.st_mode):
        return f"{describe_mode(st.st_mode)}, not a folder (give the survey folder that holds " \
               "survey.toml)"
    return None


def read_bounded(path: Path, max_bytes: int) -> tuple[bytes | None, str | None]:
    """Read a whole regular file of at most ``max_bytes`` bytes.

    The file is opened without blocking (a named pipe would otherwise wait for a writer) and
    checked on the open descriptor, so a special file is never read from; at most
    ``max_bytes + 1`` bytes are read.

    Returns
    -------
    (data, None) or (None, problem)

    Raises
    ------
    OSError
        When the file cannot be opened (missing, no permission), as :func:`open` would.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return None, "a symbolic link loop"
        raise  # missing, no permission: the caller's message for an unreadable file
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return None, f"{describe_mode(st.st_mode)}, not a regular file"
        if st.st_size > max_bytes:
            return None, _too_large(st.st_size, max_bytes)
        chunks, total = [], 0
        while total <= max_bytes:
            block = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not block:
                break
            chunks.append(block)
            total += len(block)
        if total > max_bytes:  # grew while being read
            return None, _too_large(total, max_bytes)
        return b"".join(chunks), None
    finally:
        os.close(fd)


def _too_large(size: int, limit: int) -> str:
    return f"{size} bytes is larger than the limit of {limit} bytes for this file: refused"


def read_bounded_text(path: Path, max_bytes: int, display: str, errors) -> str | None:
    """A whole regular UTF-8 text file of at most ``max_bytes`` (:func:`read_bounded`; a
    leading BOM, as some Windows editors write, dropped), or None with the problem added to
    ``errors`` (an :class:`~vgrav.surveys.errors.ErrorCollector`) as one line starting with
    ``display``: not a regular file, too large, not UTF-8 (line and byte). A file that
    cannot be opened raises :class:`OSError`, as :func:`read_bounded`: its caller names it."""
    data, why = read_bounded(Path(path), max_bytes)
    if data is None:
        errors.add(f"{display}: {why}")
        return None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        errors.add(f"{display} line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x})")
        return None
