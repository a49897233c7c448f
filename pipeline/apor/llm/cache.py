"""The response cache: one SQLite file, shared by every LLM task of every run.

Tables (schema version 1):

    answers          key TEXT PRIMARY KEY   sha256 of the canonical request (see messages.py)
                     model, dialect         who answered, in which structured-output dialect
                     content, finish_reason the answer as received ("length" = truncated)
                     served_model           the model the answer says answered (NULL: it did not
                                            say; added to older files on open)
                     prompt_tokens, completion_tokens, latency_s
                     request                the canonical request JSON (audit; no URL, no key)
                     created_at             UTC ISO timestamp
    failed_attempts  id INTEGER PRIMARY KEY, key, error, created_at
                     one row per failed transport attempt (timeouts, 5xx, dropped connections)
    meta             key TEXT PRIMARY KEY, value   (schema_version)

Every HTTP 200 answer is stored, even a truncated or unreadable one, so a rerun replays exactly
the sequence of answers the first run saw; validation happens after the cache, so changing it
never forces regeneration (and a stored answer no reader takes is a bad answer, never a crash).
The first answer stored under a key wins. Text SQLite cannot hold as UTF-8 (a lone surrogate,
which a server may send JSON-escaped as `\\ud800`) is refused with UnstorableAnswer, nothing
written.

WAL mode, one commit per write: a process killed at any moment (SIGKILL included) leaves every
committed answer readable. `synchronous=NORMAL` means a power cut may lose the last few writes,
never corrupt the file. Calls are synchronous and short; one connection is shared by the
asyncio tasks of a process (guarded by a lock, so worker threads may use it too). Several
processes may share a file (busy timeout 30 s).
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from apor.llm.errors import CacheUnreadable, UnstorableAnswer

SCHEMA_VERSION = "1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS answers (
    key               TEXT PRIMARY KEY,
    model             TEXT NOT NULL,
    dialect           TEXT NOT NULL,
    content           TEXT NOT NULL,
    finish_reason     TEXT NOT NULL,
    prompt_tokens     INTEGER NOT NULL,
    completion_tokens INTEGER NOT NULL,
    latency_s         REAL NOT NULL,
    request           TEXT NOT NULL,
    created_at        TEXT NOT NULL,
    served_model      TEXT
);
CREATE TABLE IF NOT EXISTS failed_attempts (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    key        TEXT NOT NULL,
    error      TEXT NOT NULL,
    created_at TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS failed_attempts_key ON failed_attempts (key);
"""


@dataclass(frozen=True)
class StoredAnswer:
    content: str
    finish_reason: str
    prompt_tokens: int
    completion_tokens: int
    model: str
    dialect: str
    latency_s: float
    request: str = ""  # canonical request JSON, for audits; never holds a URL or a key
    served_model: str | None = None  # the model the server says answered (None: it did not say)


@dataclass(frozen=True)
class FailedAttempt:
    error: str
    created_at: str


@dataclass(frozen=True)
class CacheCounts:
    answers: int
    truncated_answers: int
    failed_attempts: int
    keys_with_failures: int
    keys_failed_unanswered: int  # keys with failed attempts and no answer (yet)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


@contextlib.contextmanager
def _encodable() -> Iterator[None]:
    try:
        yield
    except UnicodeEncodeError as exc:
        surrogate = exc.object[exc.start]
        raise UnstorableAnswer(f"it holds a lone surrogate ({surrogate!r}), which UTF-8 cannot encode") from None


class ResponseCache:
    """Every method raises CacheUnreadable (one line: the file, what to do) when the file is damaged."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None, check_same_thread=False)
        with self._lock, self._readable():
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA busy_timeout=30000")
            self._db.executescript(_SCHEMA)
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(answers)")}
            if "served_model" not in columns:  # a file written before the column existed
                self._db.execute("ALTER TABLE answers ADD COLUMN served_model TEXT")
            row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                self._db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            elif row[0] != SCHEMA_VERSION:
                raise CacheUnreadable(
                    f"{self.path}: cache schema version {row[0]}, this code reads {SCHEMA_VERSION}; move it away and rerun"
                )

    def __repr__(self) -> str:
        return f"ResponseCache({str(self.path)!r})"

    @contextlib.contextmanager
    def _readable(self) -> Iterator[None]:
        try:
            yield
        except (sqlite3.ProgrammingError, sqlite3.InterfaceError):
            raise  # misuse (a closed cache), not damage
        except sqlite3.DatabaseError as exc:
            if isinstance(exc, sqlite3.OperationalError) and "locked" in str(exc):
                raise CacheUnreadable(f"{self.path}: another process kept the response cache locked for 30 s") from None
            raise CacheUnreadable(
                f"{self.path}: the response cache is damaged ({exc}); move it away "
                f"(mv {self.path} {self.path}.damaged) and rerun: its answers will be asked for again"
            ) from None

    def __enter__(self) -> ResponseCache:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def get(self, key: str) -> StoredAnswer | None:
        with self._lock, self._readable():
            row = self._db.execute(
                "SELECT content, finish_reason, prompt_tokens, completion_tokens, model, dialect, latency_s, request,"
                " served_model FROM answers WHERE key = ?",
                (key,),
            ).fetchone()
        return None if row is None else StoredAnswer(*row)

    def put(self, key: str, answer: StoredAnswer) -> None:
        """Store an answer (committed on return). An existing answer under `key` is kept.
        UnstorableAnswer (nothing stored) when a text of it has no UTF-8 form."""
        with self._lock, self._readable(), _encodable():
            self._db.execute(
                "INSERT OR IGNORE INTO answers (key, model, dialect, content, finish_reason, prompt_tokens,"
                " completion_tokens, latency_s, request, created_at, served_model) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    key,
                    answer.model,
                    answer.dialect,
                    answer.content,
                    answer.finish_reason,
                    int(answer.prompt_tokens),
                    int(answer.completion_tokens),
                    float(answer.latency_s),
                    answer.request,
                    _now(),
                    answer.served_model,
                ),
            )

    def record_failure(self, key: str, error: str) -> None:
        """Record one failed transport attempt of the request `key` (kept apart from answers)."""
        with self._lock, self._readable():
            self._db.execute(
                "INSERT INTO failed_attempts (key, error, created_at) VALUES (?, ?, ?)", (key, error, _now())
            )

    def failures(self, key: str) -> list[FailedAttempt]:
        with self._lock, self._readable():
            rows = self._db.execute(
                "SELECT error, created_at FROM failed_attempts WHERE key = ? ORDER BY id", (key,)
            ).fetchall()
        return [FailedAttempt(*r) for r in rows]

    def counts(self) -> CacheCounts:
        with self._lock, self._readable():
            answers, truncated = self._db.execute(
                "SELECT count(*), coalesce(sum(finish_reason = 'length'), 0) FROM answers"
            ).fetchone()
            failed, failed_keys = self._db.execute(
                "SELECT count(*), count(DISTINCT key) FROM failed_attempts"
            ).fetchone()
            unanswered = self._db.execute(
                "SELECT count(DISTINCT f.key) FROM failed_attempts f LEFT JOIN answers a ON a.key = f.key"
                " WHERE a.key IS NULL"
            ).fetchone()[0]
        return CacheCounts(answers, truncated, failed, failed_keys, unanswered)
