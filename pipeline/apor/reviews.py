"""Human reviews of the arrangements: the append-only store, its Parquet export and the per-profile summary.

A reviewer marks an arrangement plausible / implausible / unsure for its profile (`apor view`,
review mode). Reviews live in `DATASET/reviews/reviews.sqlite`, beside the data and never in it:
reviews/ is one of the layout's non-data folders, so the manifest, the checksums and
`apor validate` ignore it and a re-export carries it over.

The store is append-only (no UPDATE or DELETE: triggers refuse them), in WAL mode, one
connection per call with a 30 s busy timeout and one committed INSERT per review, so several
reviewers (threads of one server or several processes) write at once and lose nothing. A
reviewer who changes their mind adds a row; the summary counts the latest row of each
(arrangement, reviewer).

Each review keeps the arrangement's provenance.request_hash. A rerun of the dataset name with
other settings regenerates arrangements under the same ids; the reviews carried over then judge
content that is gone, so the summary, the export and review mode skip them and count them as
stale. A store that is not SQLite (damaged) is a ReviewsUnreadable naming it.

A row that is not a valid review (written by hand or by another program: a verdict 'maybe', a
created_at 'yesterday', a reviewer name with control characters) cannot be deleted (the store is
append-only), so reading skips it: it is counted and described (`StoredReviews.skipped`, row id
and reason), kept out of every summary and the export, and logged once as a warning naming the
store. Reviewer names are NFKC-normalised and stripped, and may not hold control, format
(zero-width, bidi) or surrogate characters, so `alice` is one reviewer however it was typed; notes
may not hold control characters other than newline and tab. `add` refuses what reading would skip.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
from collections import Counter, defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import closing, contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime
from itertools import combinations
from pathlib import Path

from pydantic import ValidationError, field_validator

from apor.dataset import RAW, DatasetLayout, read_table
from apor.errors import InputError, ReviewsUnreadable, format_validation_error
from apor.io import records_table, write_parquet
from apor.models import VERDICTS, Review
from apor.outputs import refuse_unsafe_output

log = logging.getLogger(__name__)

_VERDICT_LIST = ", ".join(f"'{v}'" for v in VERDICTS)
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS reviews (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    arrangement_id TEXT NOT NULL,
    profile_id     TEXT NOT NULL,
    request_hash   TEXT NOT NULL DEFAULT '',
    reviewer       TEXT NOT NULL,
    verdict        TEXT NOT NULL CHECK (verdict IN ({_VERDICT_LIST})),
    note           TEXT NOT NULL,
    created_at     TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS reviews_reviewer ON reviews (reviewer);
CREATE TRIGGER IF NOT EXISTS reviews_no_update BEFORE UPDATE ON reviews
    BEGIN SELECT RAISE(ABORT, 'reviews are append-only'); END;
CREATE TRIGGER IF NOT EXISTS reviews_no_delete BEFORE DELETE ON reviews
    BEGIN SELECT RAISE(ABORT, 'reviews are append-only'); END;
"""
_COLUMNS = ("arrangement_id", "profile_id", "request_hash", "reviewer", "verdict", "note", "created_at")
_DAMAGED = (sqlite3.SQLITE_CORRUPT, sqlite3.SQLITE_NOTADB)


# ------------------------------------------------------------------ what a stored review may hold


class _StoredReview(Review):
    """A Review as the store gives it back: created_at an ISO 8601 text (what `add` writes); the
    reviewer name and note are checked by the record itself (models.ReviewerName, ReviewNote).
    Its ValidationError is the record's own."""

    @field_validator("created_at", mode="before")
    @classmethod
    def _iso_8601(cls, value: object) -> object:
        if not isinstance(value, str):
            return value
        try:
            return datetime.fromisoformat(value)
        except ValueError:
            raise ValueError("not an ISO 8601 time") from None  # the stored text is not echoed: it may hold anything


def _checked(review: Mapping[str, object]) -> Review:
    """`review` (field -> value) as a Review the store accepts; pydantic ValidationError otherwise."""
    return Review(**dict(_StoredReview.model_validate(review)))


def _text_or_bytes(raw: bytes) -> str | bytes:
    """SQLite TEXT as str; bytes that are not UTF-8 stay bytes, so that row fails validation
    (and is skipped) instead of the whole read."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw


@dataclass(frozen=True)
class SkippedRow:
    """A stored row that is not a valid review: its id in the table and why."""

    row_id: int
    reason: str


#: How many skipped rows a message describes one by one (a damaged store may hold thousands).
_DESCRIBED_ROWS = 5


def describe_skipped(skipped: Sequence[SkippedRow]) -> str:
    """One line: how many stored rows are not valid reviews, and why (the first few)."""
    shown = "; ".join(f"row {s.row_id}: {s.reason}" for s in skipped[:_DESCRIBED_ROWS])
    more = f"; and {len(skipped) - _DESCRIBED_ROWS} more" if len(skipped) > _DESCRIBED_ROWS else ""
    return f"{len(skipped)} stored row(s) that are not valid reviews ({shown}{more})"


@dataclass(frozen=True)
class StoredReviews:
    """What the store holds: the valid reviews in stored order, and the rows skipped as not valid."""

    reviews: list[Review]
    skipped: tuple[SkippedRow, ...] = ()


class ReviewStore:
    """The reviews of one dataset folder. Reading never creates anything (a dataset that nobody
    reviewed stays as exported, and a read-only one can still be browsed); the first `add`
    creates reviews/reviews.sqlite."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._ready = False
        self._reported: set[int] = set()  # skipped rows already logged (the viewer reads on every page)

    @classmethod
    def of(cls, layout: DatasetLayout) -> ReviewStore:
        return cls(layout.reviews_db)

    @contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        try:
            with closing(sqlite3.connect(self.path, timeout=30, isolation_level=None)) as db:
                db.text_factory = _text_or_bytes
                db.execute("PRAGMA synchronous=NORMAL")
                yield db
        except sqlite3.DatabaseError as exc:
            if exc.sqlite_errorcode not in _DAMAGED:
                raise  # locked, read-only: the caller's to report
            raise ReviewsUnreadable(
                self.path, None, f"the review store is damaged ({exc}); move it away (mv {self.path} "
                f"{self.path}.damaged): the next review starts a new one"
            ) from None

    def _ensure_schema(self) -> None:
        """Create the file and table once per store; idempotent, so processes may race to it."""
        if self._ready:
            return
        with self._lock:
            if not self._ready:
                # reviews/ only, never its parents: a store must not recreate a deleted dataset folder
                self.path.parent.mkdir(exist_ok=True)
                with self._connection() as db:
                    db.execute("PRAGMA journal_mode=WAL")
                    db.executescript(_SCHEMA)
                    _add_request_hash(db)
                self._ready = True

    def add(self, review: Review) -> Review:
        """Append one review (committed when this returns) and return it as stored (reviewer name
        normalised). A reviewer name or note that reading would skip raises pydantic's
        ValidationError naming the field (`reviewer`, `note`), and nothing is written."""
        review = _checked(review.model_dump())
        self._ensure_schema()
        row = review.model_dump()
        row["created_at"] = review.created_at.isoformat()
        with self._connection() as db:
            db.execute(
                f"INSERT INTO reviews ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})",
                [row[c] for c in _COLUMNS],
            )
        return review

    def read(self) -> StoredReviews:
        """Every valid review in stored order, and the rows skipped as not valid (each logged as a
        warning once per store object). Nothing before the first review."""
        if not self.path.is_file():
            return StoredReviews([])
        self._ensure_schema()  # the file may be another process's, created a moment ago
        with self._connection() as db:
            rows = db.execute(f"SELECT id, {', '.join(_COLUMNS)} FROM reviews ORDER BY id").fetchall()
        reviews, skipped = [], []
        for row_id, *values in rows:
            try:
                reviews.append(_checked(dict(zip(_COLUMNS, values))))
            except ValidationError as exc:
                skipped.append(SkippedRow(row_id, "field '{}': {}".format(*format_validation_error(exc))))
        self._report(skipped)
        return StoredReviews(reviews, tuple(skipped))

    def reviews(self) -> list[Review]:
        """Every valid review, in the order stored ([] before the first); see `read` for the rest."""
        return self.read().reviews

    def _report(self, skipped: list[SkippedRow]) -> None:
        with self._lock:
            new = [s for s in skipped if s.row_id not in self._reported]
            self._reported.update(s.row_id for s in new)
        if new:
            log.warning("%s: left out %s; the store is append-only, so they stay in it", self.path, describe_skipped(new))


def _add_request_hash(db: sqlite3.Connection) -> None:
    """A store made before reviews kept the arrangement's hash gets the column; its rows hold ''
    (no arrangement's hash), so they count as stale: nobody can tell what they judged."""
    if "request_hash" in {row[1] for row in db.execute("PRAGMA table_info(reviews)")}:
        return
    try:
        db.execute("ALTER TABLE reviews ADD COLUMN request_hash TEXT NOT NULL DEFAULT ''")
    except sqlite3.OperationalError as exc:
        if "duplicate column" not in str(exc):  # another process added it a moment ago
            raise


def arrangement_hashes(layout: DatasetLayout) -> dict[str, str]:
    """{arrangement_id: provenance.request_hash} of the raw arrangements (the ones reviewed)."""
    table = read_table(layout.arrangements(RAW), ["arrangement_id", "provenance"])
    ids = table.column("arrangement_id").to_pylist()
    return dict(zip(ids, (p["request_hash"] for p in table.column("provenance").to_pylist())))


@dataclass(frozen=True)
class CurrentReviews:
    """The reviews of arrangements that still hold what was reviewed, how many are stale (their
    arrangement was regenerated with another request, or is gone), and the stored rows skipped as
    not valid reviews."""

    reviews: list[Review]
    stale: int
    skipped: tuple[SkippedRow, ...] = ()


def current_reviews(
    reviews: Iterable[Review], hashes: Mapping[str, str], skipped: Sequence[SkippedRow] = ()
) -> CurrentReviews:
    """`reviews` (stored order kept) split by whether `hashes` still gives their arrangement the
    request hash they were made on; `skipped` (StoredReviews.skipped) is carried along."""
    rows = list(reviews)
    current = [r for r in rows if hashes.get(r.arrangement_id) == r.request_hash]
    return CurrentReviews(current, len(rows) - len(current), tuple(skipped))


def dataset_reviews(layout: DatasetLayout) -> CurrentReviews:
    """The current and stale reviews of a dataset folder, and the rows skipped as not valid."""
    stored = ReviewStore.of(layout).read()
    return current_reviews(stored.reviews, arrangement_hashes(layout), stored.skipped)


def export_reviews(dataset: Path | str, out: Path | str) -> CurrentReviews:
    """`apor reviews export`: the current reviews as Parquet (columns arrangement_id, profile_id,
    request_hash, reviewer, verdict, note, created_at), stale ones and rows that are not valid
    reviews left out; returns all three. Raises OutputError, before anything is read or written,
    when `out` may not be written (`refuse_unsafe_output`: in a dataset folder, the store itself,
    the response cache), and InputError when the dataset has no reviews yet."""
    refuse_unsafe_output(out, "--out")
    if not Path(dataset).is_dir():
        raise InputError(dataset, None, "dataset folder not found")
    layout = DatasetLayout.discover(dataset)
    if not layout.reviews_db.is_file():
        raise InputError(layout.reviews_db, None, "no reviews yet (review arrangements with `apor view` first)")
    reviews = dataset_reviews(layout)
    write_parquet(records_table(reviews.reviews, Review), Path(out))
    return reviews


# ------------------------------------------------------------------ summary per profile


@dataclass(frozen=True)
class ProfileReviews:
    """The reviews of one profile's arrangements, counting the latest verdict of each reviewer on
    each arrangement. `agreement` is the mean, over arrangements with at least two reviewers, of
    the share of reviewer pairs that gave the same verdict (None when no arrangement has two)."""

    profile_id: str
    verdicts: int
    arrangements: int
    reviewers: int
    plausible: int
    implausible: int
    unsure: int
    multi_reviewed: int
    agreement: float | None

    @property
    def share_plausible(self) -> float:
        return self.plausible / self.verdicts

    def to_dict(self) -> dict[str, object]:
        return {**asdict(self), "share_plausible": self.share_plausible}


def latest_verdicts(reviews: Iterable[Review]) -> dict[tuple[str, str], Review]:
    """{(arrangement_id, reviewer): that reviewer's latest review of it}; `reviews` in stored order."""
    latest: dict[tuple[str, str], Review] = {}
    for review in reviews:
        latest[(review.arrangement_id, review.reviewer)] = review
    return latest


def _pair_agreement(verdicts: list[str]) -> float:
    pairs = list(combinations(verdicts, 2))
    return sum(a == b for a, b in pairs) / len(pairs)


def summarize_reviews(reviews: Iterable[Review]) -> dict[str, ProfileReviews]:
    """Per profile (sorted by id): share plausible, reviewers, agreement between reviewers."""
    by_profile: dict[str, list[Review]] = defaultdict(list)
    for review in latest_verdicts(reviews).values():
        by_profile[review.profile_id].append(review)
    out = {}
    for profile_id, rows in sorted(by_profile.items()):
        per_arrangement: dict[str, list[str]] = defaultdict(list)
        for r in rows:
            per_arrangement[r.arrangement_id].append(r.verdict)
        several = [v for v in per_arrangement.values() if len(v) >= 2]
        counts = Counter(r.verdict for r in rows)
        out[profile_id] = ProfileReviews(
            profile_id=profile_id,
            verdicts=len(rows),
            arrangements=len(per_arrangement),
            reviewers=len({r.reviewer for r in rows}),
            plausible=counts["plausible"],
            implausible=counts["implausible"],
            unsure=counts["unsure"],
            multi_reviewed=len(several),
            agreement=sum(map(_pair_agreement, several)) / len(several) if several else None,
        )
    return out


STALE_NOTE = "Not counted: {stale} stale review(s), of arrangements a rerun has regenerated since (or removed)."


def skipped_note(skipped: Sequence[SkippedRow]) -> str:
    """The line the reports show when the store holds rows that are not valid reviews."""
    return f"Not counted: {describe_skipped(skipped)}; the store is append-only, so they stay in it."


def _share(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def render_reviews_markdown(
    summary: Mapping[str, ProfileReviews],
    names: Mapping[str, str] | None = None,
    stale: int = 0,
    skipped: Sequence[SkippedRow] = (),
) -> str:
    """The "Human reviews" section `apor fidelity` prints when the dataset has reviews (never part
    of the card or stats.json: reviews are not data and change without a re-export), saying how
    many were not counted: stale, and stored rows that are not valid reviews (`skipped`)."""
    names = names or {}
    lines = [
        "",
        "## Human reviews",
        "",
        "Reviewers' verdicts on the raw arrangements (`apor view`, review mode; latest verdict of each reviewer",
        "on each arrangement). Agreement: mean share of reviewer pairs giving the same verdict, over the",
        "arrangements with at least two reviewers.",
        *([STALE_NOTE.format(stale=stale)] if stale else []),
        *([skipped_note(skipped)] if skipped else []),
        "",
        "| Profile | Verdicts | Arrangements | Reviewers | Plausible | Implausible | Unsure | Share plausible | Agreement (arrangements) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for pid, r in summary.items():
        lines.append(
            f"| {names.get(pid, pid)} | {r.verdicts} | {r.arrangements} | {r.reviewers} | {r.plausible} | {r.implausible} "
            f"| {r.unsure} | {_share(r.share_plausible)} | {_share(r.agreement)} ({r.multi_reviewed}) |"
        )
    return "\n".join(lines) + "\n"
