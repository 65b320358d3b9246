import logging
import subprocess
import sys

import pytest

from vgrav.pipeline import cli


@pytest.fixture(autouse=True)
def _own_logging():
    """cli.main installs log handlers on stderr (pytest's capture here): remove them after."""
    before = list(logging.getLogger().handlers)
    yield
    root = logging.getLogger()
    for handler in list(root.handlers):
        if handler not in before:
            root.removeHandler(handler)
            handler.close()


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


def test_common_options_anywhere_on_the_line(tmp_path, capsys):
    survey = tmp_path / "nothing"
    log_file = tmp_path / "check.log"
    # -q, -v and --log-file after the sub-command are accepted (they were an error before)
    for argv in (["check", str(survey), "-q"], ["-q", "check", str(survey)],
                 ["check", str(survey), "-v", "--log-file", str(log_file)]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "error:" in err and "Traceback" not in err
    assert log_file.is_file()
    args = cli._merge_common(cli.build_parser().parse_args(["-v", "check", "x", "-v", "-q"]))
    assert args.verbose == 2 and args.quiet and not args.debug


def test_help_text_has_no_markup(capsys):
    for name, _, _ in cli.COMMANDS:
        with pytest.raises(SystemExit):
            cli.main([name, "--help"])
        out = capsys.readouterr().out
        assert "``" not in out and ":func:" not in out and ":mod:" not in out, name
    assert cli.clean_doc("see :func:`~vgrav.a.b.run_survey` and ``x``") == "see run_survey and 'x'"


def test_config_template_round_trip(tmp_path, capsys):
    import json

    from vgrav.pipeline.config import RunConfig, load_run_config

    out = tmp_path / "run.toml"
    assert cli.main(["config", "--template", "--out", str(out)]) == 0
    text = out.read_text()
    assert "[preprocess.segmentation.ids]" in text and "# " in text
    assert load_run_config(out) == RunConfig()
    assert cli.main(["config", "--template", "--out", str(out)]) == 2   # never overwrites
    # the settings block of a summary.json loads back unchanged, as JSON and as TOML
    import dataclasses

    changed = dataclasses.replace(RunConfig(), map=dataclasses.replace(RunConfig().map,
                                                                       margin=333.0))
    from vgrav.pipeline.run import _jsonable

    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps({"survey": "x", "settings": _jsonable(changed)}))
    assert load_run_config(summary) == changed
    capsys.readouterr()
    assert cli.main(["config", "--from", str(summary)]) == 0
    toml = tmp_path / "from.toml"
    toml.write_text(capsys.readouterr().out)
    assert load_run_config(toml) == changed


def test_progress_line_only_for_stages_over_two_seconds(monkeypatch):
    import io
    import time

    from rich.console import Console

    from vgrav.pipeline import run

    buffer = io.StringIO()
    monkeypatch.setattr(cli, "_CONSOLE", Console(file=buffer, force_terminal=True, width=100))
    with run.StageClock(show=True) as clock:
        with clock.stage("quick-stage"):
            pass
        with clock.stage("slow-stage") as update:
            time.sleep(run.PROGRESS_AFTER_S + 0.6)
            update(2, 4, "half way")
            time.sleep(0.3)
    text = buffer.getvalue()
    assert "slow-stage" in text and "half way" in text
    assert "quick-stage" not in text
    assert set(clock.seconds) == {"quick-stage", "slow-stage"}
    assert clock.seconds["slow-stage"] > run.PROGRESS_AFTER_S
