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
