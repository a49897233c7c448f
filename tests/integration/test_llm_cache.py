"""The SQLite response cache."""

from __future__ import annotations

import dataclasses
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import pytest
from support.project_copy import copy_project

from apor.llm.cache import ResponseCache, StoredAnswer
from apor.llm.errors import CacheUnreadable


def answer(content: str = '{"mug": "UNPLACED"}', finish_reason: str = "stop") -> StoredAnswer:
    return StoredAnswer(
        content=content,
        finish_reason=finish_reason,
        prompt_tokens=12,
        completion_tokens=7,
        model="m",
        dialect="json_object",
        latency_s=1.25,
        request='{"model":"m"}',
    )


def test_round_trip_and_reopen(tmp_path):
    path = tmp_path / "sub" / "responses.sqlite"
    with ResponseCache(path) as cache:
        assert cache.get("k1") is None
        cache.put("k1", answer())
        assert cache.get("k1") == answer()
    with ResponseCache(path) as reopened:
        assert reopened.get("k1") == answer()
        assert reopened.counts().answers == 1


def test_the_first_answer_under_a_key_wins(tmp_path):
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        cache.put("k", answer("first"))
        cache.put("k", answer("second"))
        assert cache.get("k").content == "first"


def test_failed_attempts_are_kept_apart_from_answers(tmp_path):
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        cache.record_failure("k", "attempt 1: HTTP 500")
        cache.record_failure("k", "attempt 2: timed out")
        cache.record_failure("other", "attempt 1: HTTP 429")
        assert cache.get("k") is None
        assert [f.error for f in cache.failures("k")] == ["attempt 1: HTTP 500", "attempt 2: timed out"]
        cache.put("k", answer(finish_reason="length"))
        counts = cache.counts()
        assert (counts.answers, counts.truncated_answers) == (1, 1)
        assert (counts.failed_attempts, counts.keys_with_failures, counts.keys_failed_unanswered) == (3, 2, 1)


def test_wal_mode_and_plain_sqlite_schema(tmp_path):
    path = tmp_path / "c.sqlite"
    ResponseCache(path).close()
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"answers", "failed_attempts", "meta"} <= tables


def test_committed_answers_survive_sigkill(tmp_path):
    """A process killed right after put() returns loses nothing it had stored."""
    path = tmp_path / "c.sqlite"
    script = textwrap.dedent(
        f"""
        import os, signal
        from apor.llm.cache import ResponseCache, StoredAnswer
        cache = ResponseCache({str(path)!r})
        for i in range(50):
            cache.put(f"k{{i}}", StoredAnswer(f"answer {{i}}", "stop", 1, 1, "m", "prompt", 0.1))
        cache.record_failure("k50", "attempt 1: HTTP 500")
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -signal.SIGKILL
    with ResponseCache(path) as cache:
        assert cache.counts().answers == 50
        assert cache.get("k49").content == "answer 49"
        assert len(cache.failures("k50")) == 1
    assert os.path.getsize(path) > 0


def damaged_cache(path, how: str) -> None:
    """A cache of 60 answers, then truncated to 40 % of its pages, or overwritten with text."""
    with ResponseCache(path) as cache:
        for i in range(60):
            cache.put(f"k{i}", answer(content="x" * 1000))
    if how == "truncated":
        os.truncate(path, os.path.getsize(path) * 2 // 5)
    else:
        path.write_bytes(b"these are not the pages you are looking for\n" * 100)


@pytest.mark.parametrize("how", ["truncated", "overwritten"])
def test_a_damaged_cache_is_one_error_naming_the_file_and_what_to_do(tmp_path, how):
    path = tmp_path / "responses.sqlite"
    damaged_cache(path, how)
    with pytest.raises(CacheUnreadable) as info:
        with ResponseCache(path) as cache:
            [cache.get(f"k{i}") for i in range(60)]
    message = str(info.value)
    assert str(path) in message and "move it away" in message and "\n" not in message


def test_a_damaged_cache_stops_the_cli_in_one_line_with_exit_2(tmp_path):
    project = copy_project(tmp_path / "project")
    cache = project / "datasets/.cache/responses.sqlite"
    cache.parent.mkdir(parents=True)
    damaged_cache(cache, "truncated")
    env = {k: v for k, v in os.environ.items() if not k.startswith("APOR_LLM_")} | {"APOR_LLM_URL": "http://127.0.0.1:9/v1", "APOR_LLM_MODEL": "m"}
    proc = subprocess.run(
        [sys.executable, "-m", "apor", "generate", "--no-progress", "--config", str(project / "configs/mini.yaml")],
        env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and str(cache) in proc.stderr and "move it away" in proc.stderr


def test_a_cache_written_before_served_model_existed_is_read_and_extended(tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as db:  # the version 1 layout without the served_model column
        db.executescript(
            "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
            "INSERT INTO meta VALUES ('schema_version', '1');"
            "CREATE TABLE answers (key TEXT PRIMARY KEY, model TEXT NOT NULL, dialect TEXT NOT NULL,"
            " content TEXT NOT NULL, finish_reason TEXT NOT NULL, prompt_tokens INTEGER NOT NULL,"
            " completion_tokens INTEGER NOT NULL, latency_s REAL NOT NULL, request TEXT NOT NULL, created_at TEXT NOT NULL);"
            "INSERT INTO answers VALUES ('old', 'm', 'json_object', '{}', 'stop', 1, 1, 0.5, '{}', '2026-01-01');"
        )
    db.close()
    with ResponseCache(path) as cache:
        assert cache.get("old") == StoredAnswer("{}", "stop", 1, 1, "m", "json_object", 0.5, "{}", None)
        cache.put("new", dataclasses.replace(answer(), served_model="m-2024"))
        assert cache.get("new").served_model == "m-2024"
