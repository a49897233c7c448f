"""Where PARSEC's texts come from (apor/parsec/source.py, eval/codeform/texts.py), offline: the
fixture checkout (tests/support/parsec_checkout.py, a real git repository of our own texts)
cloned into the user's cache from a local source and reused from there, and every refusal: a
wrong commit, a wrong digest, a missing text, no git, no network, a cache that cannot be
written. Each is one line saying what to do, exit 2, nothing written; the models that need no
PARSEC text run without one."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from support import parsec_checkout as fixture
from support.codeform_users import codeform_server
from support.eval_fixtures import fixture_dataset
from support.parsec_checkout import git, pins_of
from integration.test_eval_report import run_preset

from apor.eval.codeform.texts import load_texts
from apor.eval.models import REGISTRY
from apor.parsec import source
from apor.parsec.source import PARSEC_COMMIT, ParsecSettings, ParsecSourceError, cache_folder, locate

WHAT_TO_DO = f"clone kartikvrama/parsec at {PARSEC_COMMIT} and pass --parsec PATH"


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty user cache (XDG_CACHE_HOME) of this test's own."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg"


def _settings(checkout: fixture.FixtureCheckout, source_url: str) -> ParsecSettings:
    return ParsecSettings(source=source_url, commit=checkout.commit)


@pytest.mark.parametrize("as_url", [False, True], ids=["folder", "file-url"])
def test_a_clone_from_the_source_is_made_once_in_the_cache_and_reused(parsec_checkout, cache, tmp_path, as_url):
    origin = tmp_path / "origin"
    shutil.copytree(parsec_checkout.repo, origin)
    settings = _settings(parsec_checkout, origin.as_uri() if as_url else str(origin))
    checkout = locate(settings, pins=parsec_checkout.pins)

    assert checkout.root == cache / "apor" / "parsec" / parsec_checkout.commit == cache_folder(parsec_checkout.commit)
    assert git("rev-parse", "HEAD", cwd=checkout.root) == parsec_checkout.commit
    assert load_texts(checkout) == fixture.EXPECTED
    assert [p.name for p in checkout.root.parent.iterdir()] == [parsec_checkout.commit]  # no partial clone left
    shutil.rmtree(origin)  # the source gone: the cached clone serves
    assert load_texts(locate(settings, pins=parsec_checkout.pins)) == fixture.EXPECTED


def test_something_else_in_the_cache_folder_is_refused_not_used(parsec_checkout, cache):
    in_the_way = cache_folder(parsec_checkout.commit)
    shutil.copytree(parsec_checkout.tree, in_the_way)  # the right files, but not a clone
    assert _refusal(_settings(parsec_checkout, str(parsec_checkout.repo)), pins=parsec_checkout.pins) == (
        f"{in_the_way}: not a clone of PARSEC (delete it to clone again); "
        f"clone kartikvrama/parsec at {parsec_checkout.commit} and pass --parsec PATH")


def test_without_xdg_cache_home_the_cache_is_under_home(monkeypatch, tmp_path):
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_folder("ab" * 20) == tmp_path / ".cache" / "apor" / "parsec" / ("ab" * 20)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # not absolute: ignored, as XDG says
    assert cache_folder("ab" * 20) == tmp_path / ".cache" / "apor" / "parsec" / ("ab" * 20)


def _refusal(settings: ParsecSettings, explicit: Path | None = None, pins: dict | None = None) -> str:
    with pytest.raises(ParsecSourceError) as caught:
        load_texts(locate(settings, explicit, pins=pins))
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_a_checkout_at_another_commit_is_refused(parsec_checkout, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(parsec_checkout.repo, moved)
    git("commit", "--quiet", "--allow-empty", "-m", "one more", cwd=moved)
    message = _refusal(ParsecSettings(commit=parsec_checkout.commit), moved, parsec_checkout.pins)
    assert message.startswith(f"{moved}: at commit {git('rev-parse', 'HEAD', cwd=moved)[:12]}, not {parsec_checkout.commit[:12]}")
    assert message.endswith(f"clone kartikvrama/parsec at {parsec_checkout.commit} and pass --parsec PATH")


def test_a_file_whose_digest_differs_is_refused_with_or_without_git(parsec_checkout, tmp_path):
    changed = tmp_path / "changed"
    shutil.copytree(parsec_checkout.tree, changed)
    target = changed / "run_contextsortlm.py"
    target.write_text(target.read_text().replace("one JSON object", "a JSON object"))
    message = _refusal(ParsecSettings(), changed, parsec_checkout.pins)
    assert message == f"{target}: not the file of PARSEC at {PARSEC_COMMIT[:12]} (its sha256 differs); {WHAT_TO_DO}"
    # PARSEC's own digests: the fixture's every file differs.
    assert "its sha256 differs" in _refusal(ParsecSettings(), parsec_checkout.tree)


@pytest.mark.parametrize(("rel", "old", "new", "why"), [
    ("apricot_noquery_core/prompt_template_apricot_noquery.py", "APRICOT_PLANNING_PROMPT =", "PLANNING =",
     "no module-level constant APRICOT_PLANNING_PROMPT"),
    ("run_contextsortlm.py", '"six", "seven"', '"six"', "clean_dict_response() has 7 string literals, not #7"),
    ("contextsortlm_core/utils_contextsortlm.py", "{first_object}", "{object}",
     "string literal #0 of construct_placement_prompt_partial() is not the layout APOR fills (its placeholders differ)"),
    ("tidybot_core/utils_tidybot.py", "def construct_summarization_prompt():", "def construct_summarization_prompt(:",
     "not Python source"),
])
def test_a_missing_text_is_refused_naming_the_file(parsec_checkout, tmp_path, rel, old, new, why):
    """Digests that match (as if PARSEC's file were so) and a text APOR cannot find in it."""
    broken = tmp_path / "broken"
    shutil.copytree(parsec_checkout.tree, broken)
    (broken / rel).write_text((broken / rel).read_text().replace(old, new))
    message = _refusal(ParsecSettings(), broken, pins_of(broken))
    assert message.startswith(f"{broken / rel}: {why}") and message.endswith(WHAT_TO_DO)


def test_a_missing_file_is_refused(parsec_checkout, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(parsec_checkout.tree, partial)
    (partial / "run_contextsortlm.py").unlink()
    assert _refusal(ParsecSettings(), partial, parsec_checkout.pins) == (
        f"{partial / 'run_contextsortlm.py'}: missing from the PARSEC checkout; {WHAT_TO_DO}")
    assert _refusal(ParsecSettings(), tmp_path / "nowhere") == f"{tmp_path / 'nowhere'}: no such folder; {WHAT_TO_DO}"


def test_without_git_a_clone_or_a_git_checkout_is_refused(parsec_checkout, cache, monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    expected = f"git is not installed (it fetches and checks PARSEC's code); clone kartikvrama/parsec at {parsec_checkout.commit} and pass --parsec PATH"
    settings = _settings(parsec_checkout, str(parsec_checkout.repo))
    assert _refusal(settings, pins=parsec_checkout.pins) == expected
    assert _refusal(settings, parsec_checkout.repo, parsec_checkout.pins) == expected
    assert load_texts(locate(settings, parsec_checkout.tree, pins=parsec_checkout.pins)) == fixture.EXPECTED  # no .git: digests only
    assert not cache.exists() or not any((cache / "apor" / "parsec").iterdir())


def test_no_network_a_missing_source_or_commit_is_refused_and_leaves_no_clone(parsec_checkout, cache, tmp_path):
    # The session allows git local folders only (GIT_ALLOW_PROTOCOL=file), as without a network.
    message = _refusal(ParsecSettings())
    assert message.startswith(f"git clone {source.PARSEC_SOURCE} failed (") and message.endswith(WHAT_TO_DO)
    message = _refusal(_settings(parsec_checkout, str(tmp_path / "no-such-repo")), pins=parsec_checkout.pins)
    assert message.startswith(f"git clone {tmp_path / 'no-such-repo'} failed (")
    message = _refusal(ParsecSettings(source=str(parsec_checkout.repo), commit="0" * 40), pins=parsec_checkout.pins)
    assert message.startswith(f"{parsec_checkout.repo} has no commit 000000000000 (")
    assert not any((cache / "apor" / "parsec").iterdir())  # every partial clone removed


def test_a_home_that_is_a_file_or_a_cache_that_cannot_be_written_is_one_line(monkeypatch, tmp_path):
    home = tmp_path / "home-file"
    home.write_text("not a folder")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(home))
    message = _refusal(ParsecSettings())
    assert message == (f"cannot write the cache folder {home / '.cache' / 'apor' / 'parsec'} (Not a directory); "
                       f"set XDG_CACHE_HOME to a writable folder; {WHAT_TO_DO}")
    monkeypatch.setenv("XDG_CACHE_HOME", str(home / "cache"))
    assert "cannot write the cache folder" in _refusal(ParsecSettings())


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_cache_is_one_line(monkeypatch, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    monkeypatch.setenv("XDG_CACHE_HOME", str(locked))
    assert "(Permission denied); set XDG_CACHE_HOME to a writable folder" in _refusal(ParsecSettings())


def test_the_models_that_send_parsecs_texts_are_the_code_form_ones_and_apollo():
    assert {name for name, model in REGISTRY.items() if model.needs_parsec} == {"tidybot-random", "apricot-ni", "cslm", "apollo"}


def apor(*args: str, cwd: Path | None = None, checkout: fixture.FixtureCheckout | None = None) -> subprocess.CompletedProcess:
    """`apor args`; with `checkout`, trusting that fixture checkout's digests (tests/support/parsec_apor.py)."""
    command = checkout.apor_command() if checkout else [sys.executable, "-m", "apor"]
    env = {k: v for k, v in os.environ.items() if k not in ("APOR_EVAL_LLM_URL", "APOR_EVAL_LLM_MODEL")}
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=env)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("parsec_source"))


def test_apor_eval_without_a_checkout_says_what_to_do_and_pem_runs(dataset, cache, tmp_path, no_llm_env):
    with codeform_server() as server:
        config = tmp_path / "eval.yaml"
        config.write_text(f"seeds: [42]\nlimit: 1\ngeneration_config: {run_preset(tmp_path, server)}\n")
        refused = apor("eval", "--dataset", str(dataset), "--config", str(config), "--models", "cslm", "--out",
                       str(tmp_path / "out"), "--no-progress")
        assert refused.returncode == 2
        (line,) = refused.stderr.strip().splitlines()
        assert line.startswith(f"error: git clone {source.PARSEC_SOURCE} failed (") and line.endswith(WHAT_TO_DO)
        assert not (tmp_path / "out").exists() and not (tmp_path / "cache.sqlite").exists()  # nothing written
        assert server.stats.completions == 0

        floors = apor("eval", "--dataset", str(dataset), "--config", str(config), "--models",
                      "random,majority,pem,cslm-json,apollo-live", "--out", str(tmp_path / "floors"), "--no-progress")
        assert floors.returncode == 0, floors.stderr
        report = (tmp_path / "floors" / "report.md").read_text()
        assert "| PEM |" in report and "| CSLM-JSON |" in report and "| APOLLO-live |" in report


def test_the_flag_beats_the_variable_which_beats_the_config(parsec_checkout, tmp_path, monkeypatch):
    flag, variable, configured = (tmp_path / name for name in ("flag", "variable", "configured"))
    for folder in (flag, variable, configured):
        folder.mkdir()
    settings = ParsecSettings(path=Path("configured"))  # relative: to the config file's folder
    monkeypatch.setenv(source.ENV_VAR, str(variable))
    assert locate(settings, flag, root=tmp_path).root == flag
    assert locate(settings, root=tmp_path).root == variable
    monkeypatch.delenv(source.ENV_VAR)
    assert locate(settings, root=tmp_path).root == configured


def test_apor_eval_parsec_sends_the_checkouts_texts(dataset, parsec_checkout, cache, tmp_path, no_llm_env):
    with codeform_server() as server:
        config = tmp_path / "eval.yaml"
        config.write_text(f"seeds: [42]\nlimit: 1\ngeneration_config: {run_preset(tmp_path, server)}\n")
        run = apor("eval", "--dataset", str(dataset), "--config", str(config), "--models", "tidybot-random,apricot-ni,cslm",
                   "--parsec", str(parsec_checkout.tree), "--out", str(tmp_path / "out"), "--no-progress",
                   checkout=parsec_checkout)
        assert run.returncode == 0, run.stderr
    sent = [json.loads(request)["messages"] for (request,) in sqlite3.connect(tmp_path / "cache.sqlite").execute(
        "SELECT request FROM answers")]
    turns = "\n".join(m["content"] for messages in sent for m in messages)
    for text in (fixture.SUMMARY_EXAMPLES, fixture.TIDYBOT_EXAMPLE, fixture.MERGE_INSTRUCTION,
                 fixture.PLACEMENT_EXAMPLE, fixture.PLANNING_INSTRUCTION.strip(), "After tidying: {"):
        assert text in turns
    assert "| TidyBot-Random |" in (tmp_path / "out" / "report.md").read_text()


def test_apor_import_parsec_reads_the_checkouts_labels_by_default(parsec_checkout, tmp_path, fixture_parsec):
    users = parsec_checkout.tree / "users"
    by_default = apor("import", "parsec", str(users), "--name", "default", cwd=tmp_path, checkout=parsec_checkout)
    assert by_default.returncode == 0, by_default.stderr
    given = apor("import", "parsec", str(users), "--labels", str(parsec_checkout.tree / "labels"), "--name", "given",
                 cwd=tmp_path, checkout=parsec_checkout)
    assert given.returncode == 0, given.stderr
    assert by_default.stdout.split("->")[0] == given.stdout.split("->")[0]  # the same counts
    default_files = sorted(p.relative_to(tmp_path / "datasets" / "default") for p in (tmp_path / "datasets" / "default").rglob("*.parquet"))
    assert default_files == sorted(p.relative_to(tmp_path / "datasets" / "given") for p in (tmp_path / "datasets" / "given").rglob("*.parquet"))


def test_apor_import_parsec_without_labels_or_checkout_is_one_line(parsec_checkout, cache, tmp_path):
    run = apor("import", "parsec", str(parsec_checkout.tree / "users"), cwd=tmp_path)
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert line.startswith(f"error: git clone {source.PARSEC_SOURCE} failed (") and line.endswith(WHAT_TO_DO)
    assert not (tmp_path / "datasets").exists()
    # A checkout whose labels are not PARSEC's: refused by digest, nothing imported.
    run = apor("import", "parsec", str(parsec_checkout.tree / "users"), "--parsec", str(parsec_checkout.tree), cwd=tmp_path)
    assert run.returncode == 2 and "labels/object_labels_2024_06_26.csv: not the file of PARSEC" in run.stderr
    assert not (tmp_path / "datasets").exists()
