"""A stand-in for a checkout of PARSEC's code (kartikvrama/parsec), written for APOR's tests: the
files APOR reads, at PARSEC's paths, with PARSEC's constant and function names and its literals
at the positions APOR reads them (eval/codeform/texts.py TEXTS), but every text our own. Its
layouts have PARSEC's placeholders and line structure and other words, so a test of the
assembly shows which text came from where. Its labels/ folder (and users/, logs/) are
parsec_fixtures' synthetic PARSEC folder, so one checkout serves `apor eval` and
`apor import parsec` alike.

    checkout = write_checkout(tmp / "parsec")      # a git repository, one commit
    checkout.repo, checkout.commit, checkout.tree  # the repository; a copy without .git
    checkout.pins                                  # the sha256 of its files, as source.PINNED holds PARSEC's

The shared fixtures (tests/conftest.py): `parsec_checkout` (one per session), `parsec_texts`
(its texts, loaded through the real loader), and `fixture_parsec`, which points APOR_PARSEC_DIR
at the copy and pins its digests, so `run_eval` in the test process and `apor` run as
`checkout.apor_command()` (tests/support/parsec_apor.py, pinning the same digests) read it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from support.parsec_fixtures import write_parsec_folder

import apor.parsec.source as source
from apor.eval.codeform.texts import ParsecTexts, load_texts
from apor.parsec.source import Checkout

#: `python PARSEC_APOR FOLDER args...` is `apor args...` with the digests of FOLDER's files pinned.
PARSEC_APOR = str(Path(__file__).resolve().parent / "parsec_apor.py")

# Our texts, by the ParsecTexts field they stand in for (what the assembly tests compare against).
SUMMARY_EXAMPLES = """things = ["red cup", "blue plate"]
spots = ["upper rack", "lower rack"]
pick_and_place("red cup", "upper rack")
pick_and_place("blue plate", "lower rack")
Gist: Cups go up, plates go down."""
SUMMARY_LAYOUT = "{template}\n\nthings = {objects_str}\nspots = {receptacles_str}\n{placements_str}\nGist:"
TIDYBOT_EXAMPLE = """Gist: Books on the desk, pens in the cup.
things = ["atlas", "gel pen"]
spots = ["desk", "pen cup"]
pick_and_place("atlas", "desk")
pick_and_place("gel pen", "pen cup")"""
TIDYBOT_LAYOUT = '{template}\n\nGist: {summary}\nthings = {objects_str}\nspots = {receptacles_str}\npick_and_place("{first_object}",'
MERGE_INSTRUCTION = "Fold the rules into one short guide per kind of object, as JSON."
MERGE_EXAMPLE = '{"rules": ["Cups up.", "Plates down."], "receptacles": ["upper rack", "lower rack"]}'
MERGE_EXAMPLE_ANSWER = '{"summary": {"cups": ["upper rack"], "plates": ["lower rack"]}}'
REPAIR_INSTRUCTION = "Give that back as one JSON object."
PLACEMENT_EXAMPLE = 'Gist: {"books": ["desk"]}\nthings = ["atlas", "gel pen"]\nspots = ["desk", "pen cup"]\npick_and_place("atlas",'
PLACEMENT_EXAMPLE_ANSWER = '"desk")\npick_and_place("gel pen", "pen cup")\n'
PLACEMENT_LAYOUT = 'Gist: {summary}\nthings = {objects_str}\nspots = {receptacles_str}\n{placements_str}\npick_and_place("{first_object}",'
LOCATIONS_PLACEHOLDER = "@@SPOTS@@"
PREFERENCE_INSTRUCTION = """Read how someone tidied up and say what they like.
The spots are: @@SPOTS@@
Use only these spots: @@SPOTS@@
Answer as {"reasoning": "...", "preference": "..."}.
"""
STATE_LAYOUT = "After tidying: {state_prompt_str}\n"
PLANNING_INSTRUCTION = "Plan where each item goes, as the wish says.\nAnswer with one pick_and_place line per item.\n"
PLANNING_LAYOUT = 'Items: {objects_str}\nSpots: {locations_str}\nNow: {initial_state_str}\nWish: {preference_str}"'


def _files() -> dict[str, str]:
    """PARSEC's paths -> our Python source holding the texts where APOR looks for them."""
    return {
        "tidybot_core/prompt_template_tidybot.py": (
            '"""Stand-in texts for APOR\'s tests."""\n'
            f"TIDYBOT_SUMMARY_TEMPLATE = {SUMMARY_EXAMPLES!r}\n"
            f"TIDYBOT_PLACEMENT_TEMPLATE = {TIDYBOT_EXAMPLE!r}\n"
        ),
        "tidybot_core/utils_tidybot.py": (
            "def construct_summarization_prompt():\n"
            '    """A docstring is not a text."""\n'
            f"    return {SUMMARY_LAYOUT!r}\n\n\n"
            "def construct_placement_prompt():\n"
            '    refusal = "literal #0, not the layout"\n'
            f"    return {TIDYBOT_LAYOUT!r}\n"
        ),
        "contextsortlm_core/prompt_template_contextsortlm.py": (
            f"CONTEXTSORTLM_SUMMARY_PROMPT = [\n    {MERGE_INSTRUCTION!r},\n    {MERGE_EXAMPLE!r},\n    {MERGE_EXAMPLE_ANSWER!r},\n]\n"
            f"CONTEXTSORTLM_PLACEMENT_PROMPT = [\n    {PLACEMENT_EXAMPLE!r},\n    {PLACEMENT_EXAMPLE_ANSWER!r},\n]\n"
        ),
        "contextsortlm_core/utils_contextsortlm.py": (
            f"def construct_placement_prompt_partial():\n    return {PLACEMENT_LAYOUT!r}\n"
        ),
        "run_contextsortlm.py": (
            "def clean_dict_response():\n"
            '    seven_before = ["one", "two", "three", "four", "five", "six", "seven"]\n'
            '    not_counted = f"an f-string\'s pieces {seven_before} are assembly"\n'
            f"    return {REPAIR_INSTRUCTION!r}\n"
        ),
        "apricot_noquery_core/prompt_template_apricot_noquery.py": (
            f"LOCATIONS_PH = {LOCATIONS_PLACEHOLDER!r}\n"
            f"APRICOT_PREFERENCE_PROMPT = {PREFERENCE_INSTRUCTION!r}\n"
            f"APRICOT_PLANNING_PROMPT = {PLANNING_INSTRUCTION!r}\n"
        ),
        "apricot_noquery_core/utils_apricot_noquery.py": (
            "def _partial_scene_to_prompt():\n"
            f"    return {PLANNING_LAYOUT!r}\n\n\n"
            "def generate_prompts_apricot():\n"
            f'    return ["zero", "one", "two", {STATE_LAYOUT!r}]\n'
        ),
    }


#: What the fixture's texts are, by ParsecTexts field.
EXPECTED = ParsecTexts(
    summary_examples=SUMMARY_EXAMPLES, summary_layout=SUMMARY_LAYOUT, tidybot_example=TIDYBOT_EXAMPLE,
    tidybot_layout=TIDYBOT_LAYOUT, merge_instruction=MERGE_INSTRUCTION, merge_example=MERGE_EXAMPLE,
    merge_example_answer=MERGE_EXAMPLE_ANSWER, repair_instruction=REPAIR_INSTRUCTION,
    placement_example=PLACEMENT_EXAMPLE, placement_example_answer=PLACEMENT_EXAMPLE_ANSWER,
    placement_layout=PLACEMENT_LAYOUT, preference_instruction=PREFERENCE_INSTRUCTION,
    locations_placeholder=LOCATIONS_PLACEHOLDER, state_layout=STATE_LAYOUT,
    planning_instruction=PLANNING_INSTRUCTION, planning_layout=PLANNING_LAYOUT,
)

#: git's identity and clock for the fixture's commit (no global git config needed).
GIT_ENV = {"GIT_AUTHOR_NAME": "APOR tests", "GIT_AUTHOR_EMAIL": "tests@apor.invalid",
           "GIT_COMMITTER_NAME": "APOR tests", "GIT_COMMITTER_EMAIL": "tests@apor.invalid",
           "GIT_AUTHOR_DATE": "2024-01-01T00:00:00Z", "GIT_COMMITTER_DATE": "2024-01-01T00:00:00Z"}


def git(*args: str, cwd: Path) -> str:
    env = {**os.environ, **GIT_ENV, "GIT_CONFIG_GLOBAL": os.devnull, "GIT_CONFIG_NOSYSTEM": "1"}
    return subprocess.run(["git", *args], cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout.strip()


def pins_of(root: Path) -> dict[str, str]:
    """The sha256 of the files of `root` that source.PINNED names (those it has)."""
    return {rel: hashlib.sha256((root / rel).read_bytes()).hexdigest() for rel in source.PINNED if (root / rel).is_file()}


@dataclass(frozen=True)
class FixtureCheckout:
    repo: Path  # a git repository, its one commit checked out
    commit: str
    tree: Path  # the same files without .git

    @property
    def pins(self) -> dict[str, str]:
        return pins_of(self.tree)

    def checkout(self) -> Checkout:
        return Checkout(self.tree, self.commit, self.pins)

    def apor_command(self) -> list[str]:
        """The command line of `apor` trusting this checkout's digests (tests/support/parsec_apor.py)."""
        return [sys.executable, PARSEC_APOR, str(self.tree)]


def write_files(root: Path) -> None:
    """Our stand-in files and the synthetic PARSEC folder (labels/, users/, logs/) into `root`."""
    write_parsec_folder(root)
    for rel, text in _files().items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text, encoding="utf-8")


def write_checkout(root: Path) -> FixtureCheckout:
    """The fixture as a git repository `root/repo` (one commit) and a copy `root/tree` without .git."""
    repo = root / "repo"
    write_files(repo)
    git("init", "--quiet", cwd=repo)
    git("add", ".", cwd=repo)
    git("commit", "--quiet", "-m", "stand-in for PARSEC", cwd=repo)
    tree = root / "tree"
    shutil.copytree(repo, tree, ignore=shutil.ignore_patterns(".git"))
    return FixtureCheckout(repo, git("rev-parse", "HEAD", cwd=repo), tree)


@pytest.fixture(scope="session")
def parsec_checkout(tmp_path_factory: pytest.TempPathFactory) -> FixtureCheckout:
    """The fixture checkout, written once per session. Read-only: a test that changes a file copies it."""
    return write_checkout(tmp_path_factory.mktemp("parsec_checkout"))


@pytest.fixture(scope="session")
def parsec_texts(parsec_checkout: FixtureCheckout) -> ParsecTexts:
    """The fixture's texts, read by the real loader."""
    return load_texts(parsec_checkout.checkout())


@pytest.fixture
def fixture_parsec(parsec_checkout: FixtureCheckout, monkeypatch: pytest.MonkeyPatch) -> Iterator[FixtureCheckout]:
    """APOR_PARSEC_DIR is the fixture's copy and source.PINNED its digests, for this test: `run_eval`
    here and `apor` through PARSEC_APOR (which pins the same way) read the fixture's texts."""
    monkeypatch.setenv(source.ENV_VAR, str(parsec_checkout.tree))
    monkeypatch.setattr(source, "PINNED", parsec_checkout.pins)
    yield parsec_checkout
