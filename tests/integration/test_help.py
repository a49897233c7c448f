"""What a newcomer meets first (issue 29 item 6): `-h` works like `--help`, every command's help
is readable at 80 columns (no option name cut short, nothing wider than the terminal) and true
(no `<bool>` beside a switch, no `<int>` beside the counted -v), and a missing dataset folder is a
usage error (exit 2) for `apor validate` too, as for every other command."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from apor.cli import app


def apor(*args: str) -> subprocess.CompletedProcess:
    """The installed `apor` script, as a user types it, in an 80-column terminal."""
    script = Path(sys.executable).with_name("apor")
    return subprocess.run([str(script), *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "COLUMNS": "80"})


def every_command(command=None, names=()):
    """(names, click command) of `apor` and every command and subcommand under it."""
    command = command or typer.main.get_command(app)
    yield names, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from every_command(sub, (*names, name))


COMMANDS = list(every_command())


def test_dash_h_is_help():
    short, long = apor("-h"), apor("--help")
    assert short.returncode == long.returncode == 0, short.stderr
    assert short.stdout == long.stdout and "Usage: apor [OPTIONS] COMMAND" in short.stdout
    sub = apor("eval", "-h")
    assert sub.returncode == 0 and "--generation-config" in sub.stdout, sub.stderr


@pytest.mark.parametrize(("names", "command"), COMMANDS, ids=[" ".join(n) or "apor" for n, _ in COMMANDS])
def test_every_help_is_whole_and_true_at_80_columns(names, command):
    shown = CliRunner().invoke(app, [*names, "-h"], env={"COLUMNS": "80"})
    assert shown.exit_code == 0, shown.output
    text = shown.output
    for param in command.params:
        for option in (*param.opts, *param.secondary_opts):
            if option.startswith("--"):
                assert option in text, f"{option} is not shown whole"
    assert max(map(len, text.splitlines())) <= 80
    assert "…" not in text and "<bool>" not in text and "..." not in text.split("Commands:")[-1]


def test_the_counted_verbose_flag_shows_no_value():
    line = next(line for line in apor("-h").stdout.splitlines() if "--verbose" in line)
    assert line.split()[:2] == ["-v,", "--verbose"] and "<int>" not in line and "[default" not in line


def test_validate_of_a_missing_folder_is_a_usage_error(tmp_path):
    missing = tmp_path / "nope"
    run = apor("validate", str(missing))
    assert run.returncode == 2, run
    assert run.stderr.strip() == f"error: {missing}: dataset folder not found" and run.stdout == ""
