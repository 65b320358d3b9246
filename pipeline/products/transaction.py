"""The products folder as one transaction: the new set beside the old, swapped in whole.

:func:`products_transaction` yields a hidden staging folder ``.<name>.XXXX.part`` beside the
products folder (same file system). Everything of the new set is written there: the products,
the report, the GeoPackage, the log. When the block ends without an error:

1. files in the old folder that vgrav did not write (a user's notes, a QGIS project) are
   hard-linked (copied where links are impossible) into the staging folder, so a rerun keeps
   them; "vgrav's files" are those the old ``summary.json`` lists under ``files`` plus the
   names any vgrav command writes (:data:`~vgrav.pipeline.products.files.VGRAV_FILES`);
2. the staging folder and the products folder are exchanged in one system call
   (``renameat2(RENAME_EXCHANGE)``, Linux 3.15+): at every instant the products folder is the
   complete old set or the complete new set;
3. the old set, now under the staging name, is deleted.

A process killed (even by SIGKILL) at any moment therefore leaves the complete old or the
complete new products folder and at most a hidden ``.<name>.*.part`` / ``.<name>.*.old``
folder, which the next transaction on that folder deletes. Where the exchange is not supported
(another OS or file system) two renames are used instead, old aside to ``.<name>.XXXX.old/<name>``
and new into place; a kill between them leaves no products folder, and the next transaction
moves the old set back first (:func:`recover`).

On an error inside the block (a full disk, a bug in a writer) the staging folder is removed and
the products folder is untouched. An :class:`OSError` of the file system (no space, read-only,
permission, quota) becomes :class:`ProductsWriteError`, one line naming the folder.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from vgrav.pipeline.products.files import SUMMARY_JSON, VGRAV_FILES
from vgrav.surveys.errors import InputError

__all__ = ["ProductsWriteError", "check_writable", "products_transaction", "recover",
           "user_files"]

log = logging.getLogger(__name__)

_FS_ERRORS = (errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EFBIG,
              errno.EIO, errno.ENAMETOOLONG)


class ProductsWriteError(RuntimeError):
    """The products could not be written (file system full, read-only, no permission)."""


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Exchange two paths atomically; False when the system cannot (not Linux, old kernel, FS)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _staging(parent: Path, name: str) -> list[Path]:
    return sorted(p for p in parent.glob(f".{name}.*") if p.is_dir()
                  and (p.name.endswith(".part") or p.name.endswith(".old")))


def recover(out_dir: str | os.PathLike) -> list[str]:
    """Clean up after a transaction that was killed; return what was done (one line each).

    A missing products folder with a complete old set in ``.<name>.*.old/<name>`` (the
    two-rename fallback killed between its renames) is moved back; every other staging folder
    of this products folder is deleted.
    """
    out_dir = Path(os.path.abspath(out_dir))
    done = []
    for path in _staging(out_dir.parent, out_dir.name):
        inner = path / out_dir.name
        if (path.name.endswith(".old") and not out_dir.exists() and inner.is_dir()
                and (inner / SUMMARY_JSON).is_file()):
            os.replace(inner, out_dir)
            done.append(f"restored the previous products from {path}")
        shutil.rmtree(path, ignore_errors=True)
        done.append(f"removed the unfinished {path.name}")
    for line in done:
        log.warning("%s: %s", out_dir, line)
    return done


def check_writable(out_dir: str | os.PathLike) -> None:
    """Fail early, before any processing, when the products folder cannot be written.

    Raises
    ------
    InputError
        ``out_dir`` is a file, a non-empty folder that is not a products folder (no
        summary.json), or its parent folder cannot be created or written.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder; the products need a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / SUMMARY_JSON).is_file():
        raise InputError(
            f"{out_dir}: folder is not empty and has no {SUMMARY_JSON}, so it is not a vgrav "
            "products folder; refusing to replace it (choose a new or empty output folder)")
    parent = Path(os.path.abspath(out_dir)).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".part", dir=parent)
        os.rmdir(probe)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot write the products there "
                         f"({exc.strerror or exc}): choose another --out") from None


def user_files(out_dir: Path, written: Iterable[str] = ()) -> list[str]:
    """Entries of an existing products folder that vgrav did not write (kept on a rerun)."""
    if not out_dir.is_dir():
        return []
    ours = set(VGRAV_FILES) | set(written)
    try:
        listed = json.loads((out_dir / SUMMARY_JSON).read_text(encoding="utf-8")).get("files")
        if isinstance(listed, list):
            ours |= {str(x) for x in listed}
    except (OSError, ValueError, AttributeError):
        pass
    return sorted(p.name for p in out_dir.iterdir() if p.name not in ours)


def _carry_over(old: Path, new: Path, names: list[str]) -> None:
    for name in names:
        src, dst = old / name, new / name
        if dst.exists():
            raise ProductsWriteError(f"{old}: {name} is not a vgrav file but the new products "
                                     "use that name; move it away and run again")
        if src.is_dir() and not src.is_symlink():
            shutil.copytree(src, dst, symlinks=True, copy_function=_link_or_copy)
        else:
            _link_or_copy(src, dst)


def _link_or_copy(src, dst) -> None:
    if os.path.islink(src):
        os.symlink(os.readlink(src), dst)
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _fs_error(exc: OSError, out_dir: Path) -> ProductsWriteError:
    what = exc.strerror or str(exc)
    return ProductsWriteError(f"cannot write the products to {out_dir}: {what}; nothing was "
                              "written there (the previous products, if any, are unchanged)")


@contextlib.contextmanager
def products_transaction(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Yield a staging folder; on success it becomes ``out_dir`` in one atomic exchange.

    Raises
    ------
    InputError
        As :func:`check_writable`.
    ProductsWriteError
        A file-system error while writing or swapping; nothing of the new set remains.
    """
    out_dir = Path(os.path.abspath(out_dir))
    check_writable(out_dir)
    recover(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".part", dir=out_dir.parent))
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, (out_dir.stat().st_mode & 0o7777) if out_dir.is_dir() else 0o777 & ~mask)
    try:
        yield tmp
        written = [p.name for p in tmp.iterdir()]
        _carry_over(out_dir, tmp, user_files(out_dir, written))
        if not out_dir.exists():
            os.rename(tmp, out_dir)
        elif _renameat2_exchange(tmp, out_dir):
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".old",
                                        dir=out_dir.parent))
            os.replace(out_dir, old / out_dir.name)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.errno in _FS_ERRORS:
            raise _fs_error(exc, out_dir) from None
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
