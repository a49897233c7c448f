"""`POST /api/reviews` (JSON {arrangement_id, reviewer, verdict, note}) and `GET /api/reviews`.

A body that is not a JSON object, misses a field, has an unknown one or a bad value, or names an
arrangement the dataset does not have gets 422 with `{"error": ..., "field": ...}`. A good one
is appended to the store (reviews/reviews.sqlite) with the arrangement's profile and the time,
and echoed back with 201; a store that cannot be written (a read-only dataset) gives 503 naming it.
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


def _refused(field: str, message: str) -> JSONResponse:
    return JSONResponse({"error": f"field '{field}': {message}", "field": field}, status_code=422)


async def post_review(request: Request) -> Response:
    try:
        body = json.loads(await request.body())
    except (ValueError, UnicodeDecodeError) as exc:
        return _refused("(body)", f"not JSON ({exc})")
    if not isinstance(body, dict):
        return _refused("(body)", "must be a JSON object {arrangement_id, reviewer, verdict, note}")
    try:
        asked = ReviewRequest.model_validate(body)
    except ValidationError as exc:
        return _refused(*format_validation_error(exc))
    arrangement = request.app.state.data.arrangement(RAW, asked.arrangement_id)
    if arrangement is None:
        return _refused("arrangement_id", f"unknown arrangement {asked.arrangement_id!r}")
    review = Review(
        **asked.model_dump(), profile_id=arrangement.profile_id, request_hash=arrangement.provenance.request_hash,
        created_at=datetime.now(timezone.utc),
    )
    store = request.app.state.reviews
    try:
        await run_in_threadpool(store.add, review)  # SQLite waits on a busy lock: off the event loop
    except (OSError, sqlite3.Error) as exc:
        return JSONResponse({"error": f"cannot store the review in {store.path}: {exc}"}, status_code=503)
    return JSONResponse(review.model_dump(mode="json"), status_code=201)


async def list_reviews(request: Request) -> Response:
    reviews = await run_in_threadpool(request.app.state.reviews.reviews)
    return JSONResponse([r.model_dump(mode="json") for r in reviews])
