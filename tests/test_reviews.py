"""The review store (append-only SQLite, WAL) and the per-profile summary."""

from __future__ import annotations

import sqlite3
from datetime import datetime, timedelta, timezone

import pytest

from apor.errors import ReviewsUnreadable
from apor.models import Review
from apor.reviews import ReviewStore, current_reviews, latest_verdicts, summarize_reviews

T0 = datetime(2026, 12, 15, 9, 0, tzinfo=timezone.utc)


def review(
    arrangement: str, reviewer: str, verdict: str, minutes: int = 0, profile: str | None = None, request_hash: str = "h0"
) -> Review:
    return Review(arrangement_id=arrangement, profile_id=profile or arrangement.split("-")[0], request_hash=request_hash,
                  reviewer=reviewer, verdict=verdict, note="", created_at=T0 + timedelta(minutes=minutes))


def test_the_store_keeps_every_review_in_order_and_refuses_updates_and_deletes(tmp_path):
    store = ReviewStore(tmp_path / "reviews" / "reviews.sqlite")
    assert store.reviews() == [] and not store.path.exists()  # reading creates nothing
    rows = [review("room-1-kitchen-a0", "ann", "plausible", 0), review("room-1-kitchen-a0", "ann", "unsure", 1)]
    for r in rows:
        store.add(r)
    assert store.reviews() == rows
    with sqlite3.connect(store.path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        for statement in ("UPDATE reviews SET verdict = 'implausible'", "DELETE FROM reviews"):
            with pytest.raises(sqlite3.IntegrityError, match="append-only"):
                db.execute(statement)
    assert ReviewStore(store.path).reviews() == rows  # a second store (another process) reads the same


def test_a_review_needs_a_time_zone():
    with pytest.raises(ValueError, match="time zone"):
        Review(arrangement_id="a", profile_id="p", request_hash="h", reviewer="r", verdict="plausible", note="", created_at=datetime(2026, 1, 1))


def test_the_latest_verdict_of_each_reviewer_counts():
    rows = [review("room-1-kitchen-a0", "ann", "implausible", 0), review("room-1-kitchen-a0", "ann", "plausible", 5)]
    assert latest_verdicts(rows)[("room-1-kitchen-a0", "ann")].verdict == "plausible"
    assert summarize_reviews(rows)["room"].verdicts == 1


def test_summary_per_profile_share_reviewers_and_agreement():
    rows = [
        # room: a0 by three reviewers (pairs: ann-bob agree, ann-cy and bob-cy do not: 1/3), a1 by one
        review("room-1-kitchen-a0", "ann", "plausible"),
        review("room-1-kitchen-a0", "bob", "plausible"),
        review("room-1-kitchen-a0", "cy", "implausible"),
        review("room-1-kitchen-a1", "ann", "unsure"),
        # lowreach: a0 by two who agree, a1 by two who do not -> (1 + 0) / 2
        review("lowreach-1-kitchen-a0", "ann", "implausible"),
        review("lowreach-1-kitchen-a0", "bob", "implausible"),
        review("lowreach-1-kitchen-a1", "ann", "plausible"),
        review("lowreach-1-kitchen-a1", "bob", "unsure"),
        # exclusionist: one reviewer only, no agreement to measure
        review("exclusionist-1-kitchen-a0", "cy", "plausible"),
    ]
    summary = summarize_reviews(rows)
    assert list(summary) == ["exclusionist", "lowreach", "room"]
    room = summary["room"]
    assert (room.verdicts, room.arrangements, room.reviewers, room.plausible, room.implausible, room.unsure) == (4, 2, 3, 2, 1, 1)
    assert room.share_plausible == 0.5 and room.multi_reviewed == 1 and room.agreement == pytest.approx(1 / 3)
    low = summary["lowreach"]
    assert low.share_plausible == 0.25 and low.multi_reviewed == 2 and low.agreement == 0.5
    ex = summary["exclusionist"]
    assert ex.share_plausible == 1.0 and ex.reviewers == 1 and ex.agreement is None
    assert ex.to_dict()["share_plausible"] == 1.0


def test_a_review_of_content_regenerated_since_is_stale():
    rows = [review("room-1-kitchen-a0", "ann", "plausible", request_hash="h0"),
            review("room-1-kitchen-a1", "ann", "plausible", request_hash="h1"),
            review("room-1-kitchen-a2", "ann", "unsure", request_hash="h2")]
    # a1 was regenerated with another request, a2 is gone
    split = current_reviews(rows, {"room-1-kitchen-a0": "h0", "room-1-kitchen-a1": "h1-new"})
    assert split.reviews == rows[:1] and split.stale == 2


def test_a_store_made_before_reviews_kept_the_hash_gets_the_column_and_its_rows_are_stale(tmp_path):
    path = tmp_path / "reviews.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE reviews (id INTEGER PRIMARY KEY AUTOINCREMENT, arrangement_id TEXT NOT NULL, "
                   "profile_id TEXT NOT NULL, reviewer TEXT NOT NULL, verdict TEXT NOT NULL, note TEXT NOT NULL, "
                   "created_at TEXT NOT NULL)")
        db.execute("INSERT INTO reviews (arrangement_id, profile_id, reviewer, verdict, note, created_at) "
                   f"VALUES ('room-1-kitchen-a0', 'room', 'ann', 'plausible', '', '{T0.isoformat()}')")
    db.close()
    store = ReviewStore(path)
    new = review("room-1-kitchen-a0", "bob", "unsure", request_hash="h0")
    store.add(new)
    [old, stored] = store.reviews()
    assert old.request_hash == "" and stored == new
    assert current_reviews([old, stored], {"room-1-kitchen-a0": "h0"}).stale == 1


def test_a_damaged_store_is_one_error_naming_it_and_saying_to_move_it_away(tmp_path):
    path = tmp_path / "reviews.sqlite"
    path.write_text("garbage" * 100)
    for call in (ReviewStore(path).reviews, lambda: ReviewStore(path).add(review("room-1-kitchen-a0", "ann", "unsure"))):
        with pytest.raises(ReviewsUnreadable) as info:
            call()
        message = str(info.value)
        assert message.startswith(f"{path}: the review store is damaged (") and f"mv {path} {path}.damaged" in message
        assert "\n" not in message
