"""No git-tracked file of APOR holds a sentence of PARSEC's prompts: tests/data/
parsec_prompt_digests.txt holds the sha256 of every run of 8 words of every string literal of
PARSEC's prompt-building files (written by tools/parsec_digests.py from a PARSEC checkout, none of
the text), and no run of 8 words of any tracked file may have one of them."""

from __future__ import annotations

import importlib.util
import re
import subprocess
from pathlib import Path

import pytest

from apor.parsec.literals import RUN_WORDS, run_digests

ROOT = Path(__file__).resolve().parents[2]
DIGESTS = ROOT / "tests" / "data" / "parsec_prompt_digests.txt"
TOOL = ROOT / "tools" / "parsec_digests.py"


def _tool():
    spec = importlib.util.spec_from_file_location("parsec_digests", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def copied_runs(paths: list[Path], digests: set[str]) -> dict[str, int]:
    """path -> how many of its runs of RUN_WORDS words have one of `digests` (text files only)."""
    found = {}
    for path in paths:
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):  # binary data, a link to a folder
            continue
        hits = sum(1 for d in run_digests(text) if d in digests)
        if hits:
            found[str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)] = hits
    return found


def test_no_tracked_file_holds_a_run_of_parsecs_prompt_text():
    digests = set(DIGESTS.read_text(encoding="ascii").split())
    assert len(digests) > 1_000 and all(re.fullmatch(r"[0-9a-f]{64}", d) for d in digests)
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    tracked = [ROOT / rel for rel in listed.split("\0") if rel]
    assert len(tracked) > 100 and DIGESTS in tracked
    assert copied_runs(tracked, digests) == {}


def test_the_check_finds_a_copied_run_and_the_tool_reads_every_literal(parsec_checkout, tmp_path):
    digests = _tool().prompt_digests(parsec_checkout.tree)  # the fixture's own texts, as the tool reads PARSEC's
    copied = tmp_path / "copied.md"
    copied.write_text("A quote:\n\n    Read how someone tidied up and say what they like.\n")  # 10 words of a literal
    escaped = tmp_path / "escaped.py"
    escaped.write_text('TEXT = "Plan where each item goes, as the wish says.\\nAnswer with one"\n')  # across a \n escape
    short = tmp_path / "short.md"
    short.write_text("They ask: read how someone tidied up and say it.\n")  # 7 words of it only
    assert copied_runs([copied, escaped, short], digests) == {str(copied): 3, str(escaped): 3}
    assert RUN_WORDS == 8


def test_the_tool_writes_sorted_hex_digests_and_refuses_a_folder_that_is_not_parsec(parsec_checkout, tmp_path, capsys):
    out = tmp_path / "digests.txt"
    _tool().main([str(parsec_checkout.tree), "--out", str(out)])
    lines = out.read_text().splitlines()
    assert lines == sorted(set(lines)) and set(lines) == _tool().prompt_digests(parsec_checkout.tree)
    assert not any(word in out.read_text() for word in ("tidied", "Gist"))
    with pytest.raises(SystemExit, match="not a PARSEC checkout"):
        _tool().main([str(tmp_path / "elsewhere"), "--out", str(tmp_path / "none.txt")])
    assert not (tmp_path / "none.txt").exists()
