"""The viewer's frame refusal over a real Starlette app, driven through ASGI directly: a policy a
response already carries keeps its directives, and Starlette's own 500 refuses framing too."""

from __future__ import annotations

import asyncio

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route

from apor.view.guard import FrameRefusal


async def _own_policy(request: Request) -> Response:
    return Response("x", headers={"content-security-policy": "default-src 'self'; frame-ancestors *",
                                  "x-frame-options": "SAMEORIGIN"})


async def _failing(request: Request) -> Response:
    raise RuntimeError("a handler bug")


APP = FrameRefusal(Starlette(routes=[Route("/own-policy", _own_policy), Route("/failing", _failing)]))


def response_start(path: str) -> dict:
    """The `http.response.start` message the app sends for GET `path`."""
    sent: list[dict] = []

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET", "scheme": "http",
             "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "", "headers": [],
             "client": ("127.0.0.1", 50000), "server": ("127.0.0.1", 8765)}
    try:
        asyncio.run(APP(scope, receive, send))
    except RuntimeError:
        pass  # Starlette answers 500, then raises the handler's error again for the server to log
    return next(m for m in sent if m["type"] == "http.response.start")


def framing_headers(start: dict) -> list[tuple[bytes, bytes]]:
    return [(k, v) for k, v in start["headers"] if k in (b"content-security-policy", b"x-frame-options")]


def test_a_policy_of_the_response_keeps_its_directives_and_allows_no_frame():
    assert framing_headers(response_start("/own-policy")) == [
        (b"content-security-policy", b"default-src 'self'; frame-ancestors 'none'"), (b"x-frame-options", b"DENY")]


def test_the_500_of_a_failing_handler_refuses_framing_too():
    start = response_start("/failing")
    assert start["status"] == 500
    assert framing_headers(start) == [(b"content-security-policy", b"frame-ancestors 'none'"), (b"x-frame-options", b"DENY")]
