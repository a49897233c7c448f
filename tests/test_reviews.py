"""The review store (append-only SQLite, WAL) and the per-profile summary."""

from __future__ import annotations

import sqlite3
from datetime import datetime, timedelta, timezone

import pytest

from apor.models import Review
from apor.reviews import ReviewStore, latest_verdicts, summarize_reviews

T0 = datetime(2026, 12, 15, 9, 0, tzinfo=timezone.utc)


def review(arrangement: str, reviewer: str, verdict: str, minutes: int = 0, profile: str | None = None) -> Review:
    return Review(arrangement_id=arrangement, profile_id=profile or arrangement.split("-")[0], reviewer=reviewer,
                  verdict=verdict, note="", created_at=T0 + timedelta(minutes=minutes))


def test_the_store_keeps_every_review_in_order_and_refuses_updates_and_deletes(tmp_path):
    store = ReviewStore(tmp_path / "reviews" / "reviews.sqlite")
    assert store.reviews() == [] and not store.path.exists()  # reading creates nothing
    rows = [review("room-1-kitchen-a0", "ann", "plausible", 0), review("room-1-kitchen-a0", "ann", "unsure", 1)]
    for r in rows:
        store.add(r)
    assert store.reviews() == rows
    assert store.reviewed_by("ann") == {"room-1-kitchen-a0"} and store.reviewed_by("bob") == set()
    with sqlite3.connect(store.path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        for statement in ("UPDATE reviews SET verdict = 'implausible'", "DELETE FROM reviews"):
            with pytest.raises(sqlite3.IntegrityError, match="append-only"):
                db.execute(statement)
    assert ReviewStore(store.path).reviews() == rows  # a second store (another process) reads the same


def test_a_review_needs_a_time_zone():
    with pytest.raises(ValueError, match="time zone"):
        Review(arrangement_id="a", profile_id="p", reviewer="r", verdict="plausible", note="", created_at=datetime(2026, 1, 1))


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
