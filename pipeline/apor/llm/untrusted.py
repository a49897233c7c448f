"""What a server sends is untrusted: read it within bounds, and make its text safe to show.

- `fetch` is one HTTP exchange bounded as a whole: the deadline covers connecting, sending and
  reading the entire body (httpx2's own timeouts apply to each read, so a server trickling one
  byte a second would otherwise hold a request forever), and the body may not exceed a byte
  limit, raw or decompressed. Only gzip is accepted as a content encoding, and it is inflated
  here with a bounded output, so a decompression bomb never grows past the limit in memory.
- `escape_controls` (from apor.visible) writes control and invisible formatting characters (ANSI
  and OSC escape sequences, bidi overrides) and lone surrogates as visible escapes, so a server's
  text cannot drive a terminal, hide inside failures.parquet, or make a log or the response
  cache fail to write it. It serves text read from files as well (`for_terminal`, which the
  command line applies to everything it prints and logs).
- `redact` removes a secret in every form a message may carry it: as is, inside the repr of a
  str or of bytes, JSON-escaped, or percent-encoded; `redact_credentials` removes the ones any
  text may carry without our knowing the secret: a URL's user-info, an Authorization value.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import zlib
from dataclasses import dataclass
from urllib.parse import quote

import httpx2

from apor.visible import escape_controls

ACCEPTED_ENCODING = "gzip"

# The user-info of a URL: after `//` (or a JSON-escaped `\/`), up to the last `@` before the host.
_USERINFO = re.compile(r"(?<=[/\\]/)[^\s/?#\"'<>]*@")
# A Basic authorization's value, the base64 of `user:password` (a URL's user-info goes to the
# server as one, and a careless proxy may echo the header).
_BASIC = re.compile(r"\b(Basic\s+)([A-Za-z0-9+/]+={0,2})")


class DeadlineExceeded(Exception):
    """The whole exchange took longer than its deadline."""


class ResponseTooLarge(Exception):
    """The response body is larger than the byte limit (raw or decompressed), or undecodable."""


@dataclass(frozen=True)
class Reply:
    """A complete HTTP response whose body was read within the limits."""

    status_code: int
    headers: httpx2.Headers
    content: bytes

    @property
    def text(self) -> str:
        return self.content.decode("utf-8", errors="replace")

    def json(self) -> object:
        """The body as JSON; ValueError (json.JSONDecodeError, UnicodeDecodeError, or nested past
        the recursion limit) if it is not."""
        try:
            return json.loads(self.content)
        except RecursionError:
            raise ValueError("the body nests too deeply to read") from None


async def fetch(
    http: httpx2.AsyncClient, method: str, url: str, *, deadline_s: float, max_bytes: int, **kwargs: object
) -> Reply:
    """One request, its whole response read within `deadline_s` seconds and `max_bytes` bytes.

    Raises DeadlineExceeded, ResponseTooLarge, or httpx2.TransportError (connection errors and
    httpx2's per-read timeouts)."""
    headers = httpx2.Headers(kwargs.pop("headers", None) or {})  # type: ignore[arg-type]
    headers["Accept-Encoding"] = ACCEPTED_ENCODING
    try:
        async with asyncio.timeout(deadline_s):
            async with http.stream(method, url, headers=headers, **kwargs) as response:  # type: ignore[arg-type]
                content = await _read_body(response, max_bytes)
    except TimeoutError:
        raise DeadlineExceeded(f"no complete answer within {deadline_s:g} s") from None
    return Reply(response.status_code, response.headers, content)


async def _read_body(response: httpx2.Response, max_bytes: int) -> bytes:
    declared = response.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > max_bytes:
        raise ResponseTooLarge(f"the answer announces {int(declared):,} bytes, more than the limit of {max_bytes:,} bytes")
    encoding = response.headers.get("content-encoding", "identity").strip().lower()
    if encoding not in ("identity", ACCEPTED_ENCODING, "x-gzip"):
        raise ResponseTooLarge(f"the answer uses Content-Encoding {escape_controls(encoding)[:40]!r}, not gzip")
    inflater = zlib.decompressobj(16 + zlib.MAX_WBITS) if encoding != "identity" else None
    parts: list[bytes] = []
    raw = decoded = 0
    async for chunk in response.aiter_raw():
        raw += len(chunk)
        if raw > max_bytes:
            raise ResponseTooLarge(f"the answer is larger than the limit of {max_bytes:,} bytes")
        if inflater is not None:
            try:
                # At most one byte more than the room left: the bomb stops inflating right there.
                chunk = inflater.decompress(chunk, max_bytes - decoded + 1)
            except zlib.error as exc:
                raise ResponseTooLarge(f"the gzip body is corrupt ({exc})") from None
        decoded += len(chunk)
        if decoded > max_bytes:
            raise ResponseTooLarge(f"the answer inflates past the limit of {max_bytes:,} bytes")
        parts.append(chunk)
    if inflater is not None:
        tail = inflater.flush(max_bytes - decoded + 1)
        if decoded + len(tail) > max_bytes:
            raise ResponseTooLarge(f"the answer inflates past the limit of {max_bytes:,} bytes")
        parts.append(tail)
    return b"".join(parts)


def redact_credentials(text: str) -> str:
    """`text` without the credentials it may carry unknown to us: the user-info of every URL
    (`http://alice:pw@host/v1` becomes `http://***@host/v1`) and every Basic authorization
    (`Basic ***`; only a value that is the base64 of `user:password`, so prose such as "Basic
    tidy" stays as it is)."""

    def basic(match: re.Match[str]) -> str:
        try:
            credential = base64.b64decode(match.group(2), validate=True)
        except ValueError:  # binascii.Error: not base64, so not a credential
            return match.group()
        return match.group(1) + "***" if b":" in credential else match.group()

    return _BASIC.sub(basic, _USERINFO.sub("***@", text))


def for_terminal(text: str) -> str:
    """Text from a file, a server or a message made fit to print or log: credentials redacted
    (`redact_credentials`) and control characters escaped, newlines and tabs kept (a report or a
    list of violations has several lines). A one-line message escapes the newlines of what it
    quotes itself, where it quotes it (InputError), so a file name cannot fake a line."""
    return escape_controls(redact_credentials(text), keep="\n\t")


def secret_forms(secret: str) -> list[str]:
    """The forms `secret` takes in messages, longest first: as is, in a str or bytes repr,
    JSON-escaped, percent-encoded."""
    forms = {
        secret,
        repr(secret)[1:-1],
        repr(secret.encode("utf-8", "surrogateescape"))[2:-1],
        json.dumps(secret)[1:-1],
        quote(secret, safe=""),
    }
    return sorted((f for f in forms if f), key=len, reverse=True)


def safe_to_show(text: str, secret: str | None) -> str:
    """A server's text made fit for a message, a log line or a data file: `secret` redacted in
    every form, any other credential it quotes too (`redact_credentials`), control characters
    escaped."""
    return escape_controls(redact_credentials(redact(text, secret)))


def redact(text: str, secret: str | None) -> str:
    """`text` with every form of `secret` (see `secret_forms`) replaced by ***."""
    if not secret:
        return text
    for form in secret_forms(secret):
        if form in text:
            text = text.replace(form, "***")
    return text
