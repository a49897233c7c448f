"""`POST /api/reviews` (JSON {arrangement_id, reviewer, verdict, note}) and `GET /api/reviews`.

A write that may not come from the viewer's own page (guard.refuse_foreign_write: not JSON, a
foreign origin, no page token) gets 403 (415 for the content type) and is not read. A body past
guard.MAX_BODY_BYTES gets 413 as soon as it passes the limit, one that takes longer than
guard.BODY_TIMEOUT_S to arrive 408. A body that is not a JSON object (or nests deeper than the
parser goes, or repeats a key), misses a field, has an unknown one or a bad value, or names an
arrangement the dataset does not have gets 422 with `{"error": ..., "field": ...}`. A dataset
replaced since the viewer read it gets 409, a deleted one 410: a review is only ever written into
the dataset the page showed. A good one is appended to the store (reviews/reviews.sqlite) with
the arrangement's profile and the time, and echoed back with 201; a store that cannot be
written (a read-only dataset) gives 503 naming it.
"""

from __future__ import annotations

import json
import sqlite3
from datetime import datetime, timezone

from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from apor.dataset import RAW
from apor.errors import format_validation_error
from apor.models import Review, ReviewRequest
from apor.reviews import ReviewStore
from apor.view.data import DELETED, DatasetView
from apor.view.guard import MAX_BODY_BYTES, BodyTooLarge, BodyTooSlow, read_body, refuse_foreign_write


class _Refused(Exception):
    """A body refused with 422 naming `field`."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _refused(field: str, message: str) -> JSONResponse:
    return JSONResponse({"error": f"field '{field}': {message}", "field": field}, status_code=422)


def _unique_keys(pairs: list[tuple[str, object]]) -> dict[str, object]:
    """A JSON object's members, refusing a key given twice (json.loads would keep the last)."""
    members: dict[str, object] = {}
    for key, value in pairs:
        if key in members:
            raise _Refused(key, "given more than once")
        members[key] = value
    return members


def parse_review_body(body: bytes) -> dict:
    """The JSON object of a review body; _Refused for anything else."""
    try:
        parsed = json.loads(body, object_pairs_hook=_unique_keys)
    except RecursionError:
        raise _Refused("(body)", "not JSON this viewer reads: nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise _Refused("(body)", f"not JSON ({exc})") from None
    if not isinstance(parsed, dict):
        raise _Refused("(body)", "must be a JSON object {arrangement_id, reviewer, verdict, note}")
    return parsed


def _error(status: int, message: str, **headers: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=headers)


def dataset_changed(data: DatasetView) -> JSONResponse | None:
    """409 or 410 when the dataset folder is no longer the one the viewer read, else None."""
    change = data.change()
    if change is None:
        return None
    return _error(410 if change == DELETED else 409, data.change_message(change))


async def post_review(request: Request) -> Response:
    foreign = refuse_foreign_write(request, request.app.state.write_token)
    if foreign is not None:
        return _error(415 if foreign.startswith("Content-Type") else 403, foreign)
    try:
        body = await read_body(request)
    except BodyTooLarge:
        # Connection: close, so the rest of the body is never read.
        return _error(413, f"the body passes the limit of {MAX_BODY_BYTES} bytes (a review is under 3 kB)", connection="close")
    except BodyTooSlow as exc:
        return _error(408, str(exc), connection="close")
    data: DatasetView = request.app.state.data
    try:
        asked = ReviewRequest.model_validate(parse_review_body(body))
    except _Refused as exc:
        return _refused(exc.field, str(exc))
    except ValidationError as exc:
        return _refused(*format_validation_error(exc))
    arrangement = data.arrangement(RAW, asked.arrangement_id)
    if arrangement is None:
        return _refused("arrangement_id", f"unknown arrangement {asked.arrangement_id!r}")
    review = Review(
        **asked.model_dump(), profile_id=arrangement.profile_id, request_hash=arrangement.provenance.request_hash,
        created_at=datetime.now(timezone.utc),
    )
    store = request.app.state.reviews
    try:
        # SQLite waits on a busy lock: off the event loop
        refused = await run_in_threadpool(_add_if_unchanged, data, store, review)
    except (OSError, sqlite3.Error) as exc:
        return _error(503, f"cannot store the review in {store.path}: {exc}")
    return refused or JSONResponse(review.model_dump(mode="json"), status_code=201)


def _add_if_unchanged(data: DatasetView, store: ReviewStore, review: Review) -> JSONResponse | None:
    """Store `review` unless the dataset changed (checked last thing before the write: a review
    must never go into a replaced dataset, nor recreate a deleted one); the refusal if it did."""
    refused = dataset_changed(data)
    if refused is None:
        store.add(review)
    return refused


async def list_reviews(request: Request) -> Response:
    data: DatasetView = request.app.state.data
    if data.change() == DELETED:
        return _error(410, data.change_message(DELETED))
    reviews = await run_in_threadpool(request.app.state.reviews.reviews)
    return JSONResponse([r.model_dump(mode="json") for r in reviews])
