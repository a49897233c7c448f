"""The review store (append-only SQLite, WAL) and the per-profile summary: rows that are not valid
reviews skipped and reported, reviewer names normalised, control characters refused."""

from __future__ import annotations

import sqlite3
from contextlib import closing
from datetime import datetime, timedelta, timezone

import pytest
from pydantic import ValidationError

from apor.errors import ReviewsUnreadable, format_validation_error
from apor.models import Review
from apor.reviews import (
    ReviewStore,
    SkippedRow,
    current_reviews,
    latest_verdicts,
    render_reviews_markdown,
    skipped_note,
    summarize_reviews,
)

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


def insert_raw(path, **fields: object) -> None:
    """Append a row as another program could (not through ReviewStore): the verdict CHECK ignored,
    as in a store made without it. The triggers forbid UPDATE and DELETE, not this."""
    row = {"arrangement_id": "room-1-kitchen-a0", "profile_id": "room", "request_hash": "h0", "reviewer": "ann",
           "verdict": "plausible", "note": "", "created_at": T0.isoformat(), **fields}
    with closing(sqlite3.connect(path)) as db, db:
        db.execute("PRAGMA ignore_check_constraints = ON")
        db.execute(f"INSERT INTO reviews ({', '.join(row)}) VALUES ({', '.join('?' * len(row))})", list(row.values()))


def test_a_stored_row_that_is_not_a_review_is_skipped_and_described(tmp_path, caplog):
    store = ReviewStore(tmp_path / "reviews.sqlite")
    good = [review("room-1-kitchen-a0", "ann", "plausible"), review("room-1-kitchen-a1", "bob", "unsure")]
    store.add(good[0])
    insert_raw(store.path, verdict="maybe", created_at="yesterday")  # row 2
    insert_raw(store.path, created_at="yesterday")  # row 3
    insert_raw(store.path, created_at="2026-12-15T09:00:00")  # row 4: no time zone
    insert_raw(store.path, reviewer=b"\xffann")  # row 5: not UTF-8
    insert_raw(store.path, reviewer="ann\x1b]52;c;aGk=\x07")  # row 6: a terminal escape
    store.add(good[1])
    with caplog.at_level("WARNING", logger="apor.reviews"):
        stored = store.read()
        assert store.reviews() == good  # what the viewer calls: never raises for such rows
    assert stored.reviews == good
    assert [s.row_id for s in stored.skipped] == [2, 3, 4, 5, 6]
    reasons = [s.reason for s in stored.skipped]
    assert reasons[0].startswith("field 'verdict': Input should be 'plausible'")
    assert reasons[1] == "field 'created_at': Value error, not an ISO 8601 time"
    assert reasons[2].endswith("needs a time zone") and reasons[3].startswith("field 'reviewer': ")
    assert reasons[4] == "field 'reviewer': Value error, holds the control character U+001B, which is not allowed"
    [warning] = caplog.messages  # once per store, not once per read (the viewer reads on every page)
    assert warning.startswith(f"{store.path}: left out 5 stored row(s) that are not valid reviews (row 2: ")
    assert "\x1b" not in warning and "\x07" not in warning
    split = current_reviews(stored.reviews, {"room-1-kitchen-a0": "h0", "room-1-kitchen-a1": "h0"}, stored.skipped)
    assert split.reviews == good and split.skipped == stored.skipped


def test_the_reviews_section_says_how_many_rows_were_skipped_and_why():
    skipped = [SkippedRow(7, "field 'verdict': Input should be 'plausible', 'implausible' or 'unsure'")]
    section = render_reviews_markdown(summarize_reviews([review("room-1-kitchen-a0", "ann", "plausible")]), skipped=skipped)
    assert ("Not counted: 1 stored row(s) that are not valid reviews (row 7: field 'verdict': Input should be "
            "'plausible', 'implausible' or 'unsure'); the store is append-only, so they stay in it.") in section
    many = [SkippedRow(i, "field 'created_at': Value error, not an ISO 8601 time") for i in range(1, 1001)]
    assert len(skipped_note(many)) < 500 and "and 995 more" in skipped_note(many)  # a damaged store may hold thousands


@pytest.mark.parametrize(
    ("reviewer", "kind"),
    [("alice\u200b", "format character U+200B"), ("al\x00ice", "control character U+0000"),
     ("\x1b[31malice", "control character U+001B"), ("\u202eecila", "format character U+202E"),
     ("\ud800", "unable to parse raw data as a unicode string"), (" \u3000 ", "is empty")],
)
def test_a_reviewer_name_with_invisible_or_control_characters_is_refused(tmp_path, reviewer, kind):
    store = ReviewStore(tmp_path / "reviews.sqlite")
    with pytest.raises(ValidationError) as info:
        store.add(review("room-1-kitchen-a0", reviewer, "plausible"))
    assert format_validation_error(info.value)[0] == "reviewer" and kind in str(info.value)
    assert store.reviews() == []


def test_reviewer_names_are_normalised_so_one_person_is_one_reviewer(tmp_path):
    store = ReviewStore(tmp_path / "reviews.sqlite")
    stored = store.add(review("room-1-kitchen-a0", "\uff41lice ", "plausible"))  # fullwidth a, a trailing space
    assert stored.reviewer == "alice"
    store.add(review("room-1-kitchen-a0", "alice", "implausible", minutes=1))
    insert_raw(store.path, arrangement_id="room-1-kitchen-a1", reviewer="a\u0301lice")  # decomposed á: NFKC composes it
    insert_raw(store.path, arrangement_id="room-1-kitchen-a1", reviewer="alice\u200b")  # stored before names were checked
    stored = store.read()
    assert [r.reviewer for r in stored.reviews] == ["alice", "alice", "\u00e1lice"] and len(stored.skipped) == 1
    room = summarize_reviews(stored.reviews)["room"]
    assert (room.reviewers, room.verdicts, room.implausible) == (2, 2, 1)  # alice's latest verdict on a0 counts once


def test_a_note_keeps_its_lines_and_refuses_other_control_characters(tmp_path):
    store = ReviewStore(tmp_path / "reviews.sqlite")
    kept = review("room-1-kitchen-a0", "ann", "plausible").model_copy(update={"note": "mug on the shelf\n\tnot the sink"})
    assert store.add(kept) == kept
    for note in ("beep\x07", "\x1b]0;title\x07", "nul\x00"):
        with pytest.raises(ValidationError) as info:
            store.add(kept.model_copy(update={"note": note}))
        assert format_validation_error(info.value)[0] == "note"
    assert store.reviews() == [kept]


def test_a_store_never_recreates_a_deleted_dataset_folder(tmp_path):
    """The viewer checks the dataset before each write; the store is the last line: it makes
    reviews/ inside an existing folder, never the folder itself."""
    store = ReviewStore(tmp_path / "gone" / "reviews" / "reviews.sqlite")
    with pytest.raises(OSError):
        store.add(review("room-1-kitchen-a0", "ann", "plausible"))
    assert not (tmp_path / "gone").exists()
