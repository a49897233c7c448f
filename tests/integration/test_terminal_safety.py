"""A string read from a file never drives the terminal (issue 17, item 8): a profile name holding a
clipboard write (OSC 52), a window title (OSC 0) and CSI colours reaches stdout and stderr of
`apor fidelity`, `apor validate` and `apor run` only as visible escapes. Real subprocesses on real
files; the output is a pipe, so click's own stripping of CSI colours on a pipe would not hide an
OSC sequence or a BEL."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support.dataset_fixtures import build_world, write_dataset
from support.project_copy import copy_project
from integration.test_pipeline import with_fast_retries

from apor.config import load_config

CLIPBOARD = "\x1b]52;c;ZWNobyBwd25lZA==\x07"
TITLE = "\x1b]0;owned\x07"
COLOURS = "\x1b[31mred\x1b[0m"
HOSTILE_NAME = f"Evil{CLIPBOARD}{TITLE}{COLOURS}"
RAW = ("\x1b", "\x07", "\x9b", "\x9d")  # ESC, BEL, and the one-byte C1 forms of CSI and OSC


def apor(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=600, env=env
    )


def assert_no_raw_controls(run: subprocess.CompletedProcess) -> None:
    for stream, text in (("stdout", run.stdout), ("stderr", run.stderr)):
        found = sorted({repr(c) for c in RAW if c in text})
        assert not found, f"{stream} holds raw {', '.join(found)}"
    assert "Traceback" not in run.stderr, run.stderr[-3000:]


@pytest.fixture(scope="module")
def hostile_dataset(tmp_path_factory) -> Path:
    """A dataset exported with a profile whose name holds the sequences (in profiles.parquet,
    stats.json and the card, as an export of such a profile writes them)."""
    world = build_world()
    world.profiles[0] = world.profiles[0].model_copy(update={"name": HOSTILE_NAME})
    return write_dataset(tmp_path_factory.mktemp("hostile"), world).path


def test_fidelity_escapes_a_profile_name(hostile_dataset):
    run = apor("fidelity", str(hostile_dataset))
    assert run.returncode == 0, run.stderr
    assert_no_raw_controls(run)
    assert "Evil\\x1b]52;c;ZWNobyBwd25lZA==\\x07\\x1b]0;owned\\x07" in run.stdout  # shown, not obeyed


def test_validate_escapes_a_profile_name_in_its_violations(hostile_dataset, tmp_path):
    """A card row edited by hand is reported with the row as the card has it: the name included."""
    dataset = Path(shutil.copytree(hostile_dataset, tmp_path / "dataset"))
    card = dataset / "README.md"
    rows = [line for line in card.read_text(encoding="utf-8").splitlines() if line.startswith(f"| {HOSTILE_NAME} |")]
    assert rows, "the card has no row of the hostile profile"
    text = card.read_text(encoding="utf-8")
    for row in rows:
        text = text.replace(row, row.rstrip(" |") + " edited |")
    card.write_text(text, encoding="utf-8")

    run = apor("validate", str(dataset))
    assert run.returncode == 1, run.stdout + run.stderr
    assert_no_raw_controls(run)
    assert "Evil\\x1b]52;c;" in run.stdout  # the violations name the row, escaped


def test_run_escapes_a_profile_name_from_the_inputs(tmp_path, fault_server):
    """Every stage of a real run (its log lines, the fidelity chart's warnings, the summary) on a
    profile YAML whose name holds the sequences."""
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")
    profile = project / "profiles/room.yaml"
    yaml_name = HOSTILE_NAME.replace("\x1b", "\\e").replace("\x07", "\\a")  # YAML's escapes in a quoted string
    profile.write_text(profile.read_text(encoding="utf-8").replace("name: Room\n", f'name: "{yaml_name}"\n'), encoding="utf-8")
    config = project / "configs/mini.yaml"
    server = fault_server()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("APOR_LLM_", "OPENAI_"))}
    run = apor("-v", "run", "--config", str(config), "--no-progress",
               env=env | {"APOR_LLM_URL": server.url, "APOR_LLM_MODEL": server.model})
    assert run.returncode == 0, run.stderr[-3000:]
    assert_no_raw_controls(run)
    dataset = load_config(config).dataset_dir
    assert HOSTILE_NAME in (dataset / "README.md").read_text(encoding="utf-8"), "the data itself keeps the name as given"


def test_score_escapes_a_profile_name_in_its_table(hostile_dataset, tmp_path):
    """`apor score` prints a table per profile from the dataset's files: escaped like every other command."""
    from support.dataset_fixtures import goal_predictions

    predictions = tmp_path / "perfect.parquet"
    goal_predictions(hostile_dataset).to_parquet(predictions)
    run = apor("score", str(predictions), "--dataset", str(hostile_dataset))
    assert run.returncode == 0, run.stdout + run.stderr
    assert_no_raw_controls(run)
    assert "Evil\\x1b]52;c;" in run.stdout


def test_the_terminal_formatter_leaves_the_record_to_other_handlers():
    """configure_logging escapes what its handler prints, never the record: another handler (a
    test's log capture, a file) still gets the message and its arguments as logged."""
    import logging

    from apor.cli import configure_logging

    seen: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record)

    configure_logging(verbose=1, quiet=False)
    terminal = logging.getLogger().handlers[0]
    keep = Keep()
    logging.getLogger().addHandler(keep)
    try:
        logging.getLogger("apor.test").warning("profile %s at %s", HOSTILE_NAME, "http://u:SeKrEt@h/v1")
    finally:
        logging.getLogger().removeHandler(keep)
        logging.basicConfig(force=True)
    assert seen[0].args == (HOSTILE_NAME, "http://u:SeKrEt@h/v1")  # as logged
    shown = terminal.format(seen[0])
    assert "\x1b" not in shown and "\\x1b]52;" in shown and "SeKrEt" not in shown
