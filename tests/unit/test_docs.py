"""The README and docs/ stay true to the code: every `apor` command line they show names a
subcommand and options the CLI has, every docs page is linked from the README, and every
relative link points at a file that exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from apor.cli import app

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
GLOBAL_OPTIONS = {"-v", "-vv", "-q", "--verbose", "--quiet", "--version"}
#: Where a shown command line ends: a pipe, a chain, a comment, a placeholder for more.
STOPS = {"|", "&&", ";", "#", "...", "\\"}

_BLOCK = re.compile(r"```(?:bash|sh|console)?\n(.*?)```", re.S)
_SPAN = re.compile(r"`((?:\.venv/bin/)?apor [^`]+)`")
_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def command_lines(text: str) -> list[str]:
    """The `apor ...` command lines of a page: in shell blocks and in inline code spans."""
    lines = [line for block in _BLOCK.findall(text) for line in block.splitlines()]
    lines += _SPAN.findall(text)
    return [line for line in lines if re.search(r"(^|\s|/)apor\s", line)]


def words_after_apor(line: str) -> list[str]:
    try:
        words = shlex.split(line, comments=True)
    except ValueError:  # an unbalanced quote in prose: split plainly
        words = line.split()
    starts = [i for i, w in enumerate(words) if w == "apor" or w.endswith("/bin/apor")]
    if not starts:
        return []
    rest = []
    for word in words[starts[0] + 1 :]:
        if word in STOPS or word.startswith("#"):
            break
        rest.append(word.strip("[]"))
    return rest


def check(words: list[str]) -> list[str]:
    """What of `apor WORDS` the CLI does not have: unknown subcommands and options."""
    command = typer.main.get_command(app)  # typer's own click: a group is what has subcommands
    problems, names = [], []
    for word in words:
        if word in GLOBAL_OPTIONS and not names:
            continue
        if hasattr(command, "commands") and not word.startswith("-"):
            sub = command.commands.get(word)
            if sub is None:
                return [f"no subcommand {' '.join([*names, word])!r}"]
            command, names = sub, [*names, word]
            continue
        if word.startswith("--") or re.fullmatch(r"-[a-z]", word):
            option = word.split("=", 1)[0]
            known = {o for p in command.params for o in (*p.opts, *p.secondary_opts)} | {"--help"}
            if option not in known:
                problems.append(f"`apor {' '.join(names)}` has no option {option}")
    return problems


def shown_commands() -> list[tuple[str, str]]:
    return [(page.relative_to(ROOT).as_posix(), line) for page in PAGES
            for line in command_lines(page.read_text(encoding="utf-8"))]


def test_the_pages_show_commands_at_all():
    assert len(shown_commands()) > 30


@pytest.mark.parametrize(("page", "line"), shown_commands())
def test_every_shown_command_exists(page, line):
    assert check(words_after_apor(line)) == [], f"{page}: {line}"


def test_the_checker_notices_a_wrong_command():
    assert check(["evaluate"]) == ["no subcommand 'evaluate'"]
    assert check(["score", "x.parquet", "--datasett", "d"]) == ["`apor score` has no option --datasett"]
    assert check(["-v", "reviews", "export", "d", "--out", "o"]) == []


def test_every_docs_page_is_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for page in PAGES[1:]:
        target = page.relative_to(ROOT).as_posix()
        assert f"]({target})" in readme, f"{target} is not linked from the README"


def test_every_relative_link_points_at_a_file():
    for page in PAGES:
        for target in _LINK.findall(page.read_text(encoding="utf-8")):
            if "://" in target or target.startswith("mailto:"):
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: link to {target} is dead"


def test_the_readme_is_a_landing_page():
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 250
