import subprocess
import sys

from vgrav.pipeline import cli


def test_help_lists_commands(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    for name, _, _ in cli.COMMANDS:
        assert name in out


def test_console_script_version():
    res = subprocess.run([sys.executable, "-m", "vgrav.pipeline.cli", "--version"],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0
    assert res.stdout.startswith("vgrav ")


def test_atomic_path_gives_ordinary_permissions(tmp_path):
    import os

    from vgrav.surveys.atomic import atomic_path

    target = tmp_path / "x.txt"
    with atomic_path(target) as tmp:
        tmp.write_text("ok")
    umask = os.umask(0)
    os.umask(umask)
    assert target.read_text() == "ok"
    assert (target.stat().st_mode & 0o777) == (0o666 & ~umask)
