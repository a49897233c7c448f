"""What the viewer refuses before a handler trusts a request: a foreign `Host`, a write from
another origin, a body past the size limit.

Host (DNS rebinding): a page of evil.example whose name is made to resolve to 127.0.0.1 talks to
the viewer with `Host: evil.example:PORT`; only the names the viewer was started on are served
(`ServedHosts`), each with the bound port. On a wildcard address (0.0.0.0, ::) any IP literal
is served too: a rebinding page always names the viewer by a domain, never by an address.

Writes (CSRF): a form or a no-cors fetch of any page can POST without a preflight, but only as
text/plain, form or multipart, and always with its own `Origin`. `POST /api/reviews` therefore
needs `application/json`, no foreign `Origin` or `Sec-Fetch-Site`, and the per-process token the
viewer embeds in its pages (`<meta name="apor-token">`, sent back by review.js as `X-APOR-Token`);
a custom header is itself one a foreign page cannot send without a preflight the viewer never
answers.

Framing (clickjacking): a foreign page could show the review page in an invisible frame and have
the user click "save" there, the page's own token included. Every response says no page may frame
it, in both forms browsers read: `X-Frame-Options: DENY` and CSP `frame-ancestors 'none'`.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import socket
from dataclasses import dataclass

from starlette.requests import Request
from starlette.responses import PlainTextResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

TOKEN_HEADER = "x-apor-token"
#: A review is under 3 kB (note at most 2,000 characters); anything far past it is not one.
MAX_BODY_BYTES = 16 * 1024
#: Seconds a request body may take to arrive (a review is one small packet).
BODY_TIMEOUT_S = 10


class BodyTooLarge(Exception):
    """The request body passed `MAX_BODY_BYTES` (what was read of it is dropped)."""


class BodyTooSlow(Exception):
    """The request body did not arrive within `BODY_TIMEOUT_S` (a client holding the connection)."""


def _ip(name: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(name)
    except ValueError:
        return None


def _port(text: str) -> int:
    """A TCP port written in ASCII digits, 0-65535; -1 for anything else (`str.isdigit` also takes
    `²` and other digits `int` refuses, and thousands of digits `int` refuses too)."""
    if not (0 < len(text) <= 5 and text.isascii() and text.isdigit()):
        return -1
    port = int(text)
    return port if port <= 65535 else -1


def _split_host(host: str) -> tuple[str, int]:
    """("name", port) of a `Host` value: `name:port`, `[v6]:port`, or a name alone (port 80); port -1
    when it is not one."""
    if host.startswith("["):
        name, _, rest = host[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port = host.partition(":") if host.count(":") <= 1 else (host, "", "")
    return name, _port(port) if port else 80


@dataclass(frozen=True)
class ServedHosts:
    """The `Host` values a viewer bound to (address, port) answers: the name asked for on the
    command line and the address it resolved to; for a loopback address also localhost,
    127.0.0.1 and ::1; for a wildcard address (0.0.0.0, ::) also this machine's names and any IP
    literal. Always with the bound port."""

    names: frozenset[str]
    port: int
    any_address: bool

    @classmethod
    def of(cls, asked: str, bound: str, port: int) -> ServedHosts:
        names = {asked.strip("[]"), bound}
        address = _ip(bound)
        wildcard = address is not None and address.is_unspecified
        if address is not None and (address.is_loopback or wildcard):
            names |= {"localhost", "127.0.0.1", "::1"}
        if wildcard:
            names |= {socket.gethostname(), socket.getfqdn()}
        return cls(frozenset(n.lower() for n in names if n), port, wildcard)

    def serves(self, host: str) -> bool:
        name, port = _split_host(host.lower())
        return port == self.port and (name in self.names or (self.any_address and _ip(name) is not None))


class HostGuard:
    """ASGI middleware: 400 for a request whose `Host` the viewer does not serve. The hosts are
    `app.state.served_hosts` (a ServedHosts, set once the socket is bound); an app that was never
    bound serves nothing."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            served: ServedHosts | None = getattr(scope["app"].state, "served_hosts", None)
            host = dict(scope["headers"]).get(b"host", b"").decode("latin-1")
            if served is None or not served.serves(host):
                await PlainTextResponse("this viewer does not serve that host name", status_code=400)(scope, receive, send)
                return
        await self.app(scope, receive, send)


FRAME_ANCESTORS = "frame-ancestors 'none'"


def _with_frame_ancestors(policy: bytes) -> bytes:
    """A Content-Security-Policy value whose frame-ancestors directive, if any, is replaced by 'none'."""
    directives = [d.strip() for d in policy.decode("latin-1").split(";") if d.strip()]
    kept = [d for d in directives if d.split()[0].lower() != "frame-ancestors"]
    return "; ".join([*kept, FRAME_ANCESTORS]).encode("latin-1")


def _refuse_framing(headers: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    """A response's headers with X-Frame-Options DENY and every Content-Security-Policy saying
    `frame-ancestors 'none'` (one added when there is none): a browser enforces every policy it
    is sent, so none may allow a frame."""
    out = [(k, v) for k, v in headers if k.lower() != b"x-frame-options"]
    out = [(k, _with_frame_ancestors(v) if k.lower() == b"content-security-policy" else v) for k, v in out]
    if not any(k.lower() == b"content-security-policy" for k, _ in out):
        out.append((b"content-security-policy", FRAME_ANCESTORS.encode()))
    return [*out, (b"x-frame-options", b"DENY")]


class FrameRefusal:
    """ASGI middleware: every HTTP response (errors and static files included) refuses to be framed."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_refusing_frames(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": _refuse_framing(list(message.get("headers", [])))}
            await send(message)

        await self.app(scope, receive, send_refusing_frames)


def refuse_foreign_write(request: Request, token: str) -> str | None:
    """Why a write request cannot be trusted as coming from the viewer's own page, or None."""
    media_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media_type != "application/json":
        return f"Content-Type must be application/json (got {media_type or 'none'!r})"
    site = request.headers.get("sec-fetch-site")
    if site is not None and site != "same-origin":
        return f"a {site} request may not write reviews"
    origin = request.headers.get("origin")
    if origin is not None and origin.lower() != f"http://{request.headers.get('host', '').lower()}":
        return f"origin {origin!r} may not write reviews"
    sent = request.headers.get(TOKEN_HEADER, "")
    if not hmac.compare_digest(sent.encode("utf-8", "replace"), token.encode()):
        return f"missing or wrong {TOKEN_HEADER} header (send the token of the viewer's page)"
    return None


async def read_body(request: Request, limit: int = MAX_BODY_BYTES) -> bytes:
    """The request body, or BodyTooLarge as soon as it passes `limit` bytes (a Content-Length
    above it is refused before a byte is read, a chunked body once the chunks add up past it),
    or BodyTooSlow when it has not all come within BODY_TIMEOUT_S."""
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        raise BodyTooLarge
    body = bytearray()
    try:
        async with asyncio.timeout(BODY_TIMEOUT_S):
            async for chunk in request.stream():
                body += chunk
                if len(body) > limit:
                    raise BodyTooLarge
    except TimeoutError:
        raise BodyTooSlow(f"the body did not arrive within {BODY_TIMEOUT_S} s") from None
    return bytes(body)
