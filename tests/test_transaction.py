"""The products folder as one transaction: SIGKILL at any moment leaves the complete old set or
the complete new set; a rerun keeps the user's files and is byte-identical; a full or read-only
file system gives one clear error and no partial file."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vgrav.pipeline.products.transaction import (
    ProductsWriteError,
    check_writable,
    products_transaction,
    recover,
)
from vgrav.surveys.errors import InputError

DRIVER = Path(__file__).parent / "helpers" / "transaction_driver.py"
pytestmark = pytest.mark.slow


def _driver(out: Path, variant: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(DRIVER), str(out), str(variant)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _tree(folder: Path) -> dict[str, bytes]:
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


def _comparable(tree: dict[str, bytes]) -> dict[str, bytes]:
    """A set without what may differ on a rerun: summary.json's timing block and the log."""
    out = dict(tree)
    out.pop("vgrav.log", None)
    if "summary.json" in out:
        summary = json.loads(out["summary.json"])
        summary.pop("timing", None)
        out["summary.json"] = json.dumps(summary, sort_keys=True).encode()
    return out


def _complete(folder: Path) -> bool:
    summary = json.loads((folder / "summary.json").read_text())
    return all((folder / name).exists() for name in summary["files"]) and \
        {"report.html", "map.tif", "map.nc", "survey.gpkg", "track.csv"} <= set(summary["files"])


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Two complete sets (variants 0 and 1) and a rerun of variant 0."""
    base = tmp_path_factory.mktemp("sets")
    for name, variant in (("a", 0), ("b", 1), ("a2", 0)):
        proc = _driver(base / name, variant)
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0 and "done" in out, err
    return base


def test_rerun_is_byte_identical_but_for_the_timing_block(sets):
    a, a2 = _tree(sets / "a"), _tree(sets / "a2")
    assert set(a) == set(a2)
    assert _comparable(a) == _comparable(a2)
    assert _complete(sets / "a")


@pytest.mark.parametrize("when", ["staging", "map.tif", "report", "gpkg", "late"])
def test_sigkill_leaves_the_old_or_the_new_set(sets, tmp_path, when):
    out = tmp_path / "products"
    shutil.copytree(sets / "a", out)
    (out / "notes.txt").write_text("a user's notes")
    old = _tree(out)
    new = _comparable(_tree(sets / "b"))
    proc = _driver(out, 1)
    deadline = time.monotonic() + 300
    killed = False
    while time.monotonic() < deadline and proc.poll() is None:
        staging = [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
        try:
            inside = {q.name for q in staging[0].iterdir()} if staging else set()
        except FileNotFoundError:  # swapped in (or cleaned up) between the two looks
            inside = set()
        if ((when == "staging" and staging) or (when == "map.tif" and "map.tif" in inside)
                or (when == "report" and "crossovers.csv" in inside)
                or (when == "gpkg" and "survey.gpkg" in inside)
                or (when == "late" and "vgrav.log" in inside)):
            proc.send_signal(signal.SIGKILL)
            killed = True
            break
        time.sleep(0.005)
    proc.wait(timeout=60)
    now = _tree(out)
    if now == old:
        pass  # the complete old set, untouched
    else:
        # the complete new set (the kill came after the swap), with the user's file kept
        assert now["notes.txt"] == b"a user's notes"
        now.pop("notes.txt")
        assert _comparable(now) == new
    assert _complete(out)
    assert killed or proc.returncode == 0
    # the next transaction cleans up what the killed one left
    recover(out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_rerun_keeps_files_vgrav_did_not_write(sets, tmp_path):
    out = tmp_path / "products"
    shutil.copytree(sets / "a", out)
    (out / "notes.txt").write_text("keep me")
    (out / "qgis").mkdir()
    (out / "qgis" / "project.qgz").write_bytes(b"\x00qgz")
    (out / "evaluation.json").write_text("{}")   # vgrav's (evaluate): it described the old set
    proc = _driver(out, 1)
    assert proc.wait(timeout=300) == 0
    assert (out / "notes.txt").read_text() == "keep me"
    assert (out / "qgis" / "project.qgz").read_bytes() == b"\x00qgz"
    assert not (out / "evaluation.json").exists()
    assert json.loads((out / "summary.json").read_text())["variant"] == 1


def _mount_tmpfs(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None or os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                          capture_output=True).returncode == 0


@pytest.fixture
def small_fs(tmp_path):
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "size=256k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_full_disk_is_one_clear_error_and_no_partial_file(small_fs):
    out = small_fs / "products"
    with pytest.raises(ProductsWriteError) as info, products_transaction(out) as tmp:
        (tmp / "big.bin").write_bytes(b"\x00" * 1_000_000)
    assert str(out) in str(info.value) and "No space left on device" in str(info.value)
    assert list(small_fs.iterdir()) == []
    proc = _driver(out, 0)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode != 0
    assert "No space left on device" in err
    assert list(small_fs.iterdir()) == []


def test_read_only_output_is_refused_before_any_work(tmp_path):
    mnt = tmp_path / "ro"
    if not _mount_tmpfs(mnt, "ro,size=64k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        with pytest.raises(InputError, match="cannot write the products there"):
            check_writable(mnt / "products")
        from vgrav.pipeline.cli import main as cli_main

        survey = Path(__file__).parent / "data" / "small_survey"
        code = cli_main(["run", str(survey), "--out", str(mnt / "products")])
        assert code == 2
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
