"""Where requests go: the `Endpoint` protocol, remote OpenAI-compatible servers, and URLs.

- `Endpoint` is what the client needs of a server: its base URLs (ending in /v1), the model
  name, how many requests each URL may have in flight (and whether that limit adapts), the
  headers that authenticate, and one phrase to describe it and one hint for when it fails.
  `start()` and `close()` are idempotent.
- `RemoteEndpoint` is one or more servers named by APOR_LLM_URL; `start()` lists their models.
- The embedded llama.cpp server is llm/embedded.py; `endpoint_for` picks one of the two.
- `probe_endpoint` chooses each URL's structured-output dialect (llm/dialects.py): the one
  configured, or the first whose probe answer validates; EndpointDown when none works.
- `display_url` is a URL fit for messages and logs (no user:password); `normalize_base_url`
  turns an APOR_LLM_URL entry into a base URL or raises EndpointSettingError naming it.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable
from urllib.parse import urlsplit, urlunsplit

import httpx2

from apor.config import LLMSettings
from apor.llm.dialects import ProbeAnswer, ProbeReport, UrlProbe, probe_dialect
from apor.llm.embedded import EmbeddedServer
from apor.llm.errors import EndpointDown, EndpointSettingError
from apor.llm.untrusted import DeadlineExceeded, ResponseTooLarge, escape_controls, fetch, safe_to_show

# ------------------------------------------------------------------------------- URLs


def normalize_base_url(url: str) -> str:
    """`http://host:8000` -> `http://host:8000/v1`; a URL that already has a path is kept.
    EndpointSettingError, naming APOR_LLM_URL, for anything that is not a valid http(s) URL."""
    url = url.strip().rstrip("/")
    try:
        parts = urlsplit(url)
        parts.port  # noqa: B018 - raises ValueError for a port that is not a number in range
        httpx2.URL(url)
    except (ValueError, httpx2.InvalidURL) as exc:
        raise EndpointSettingError(f"APOR_LLM_URL entry {display_url(url)!r} is not a valid URL ({exc})") from None
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise EndpointSettingError(
            f"APOR_LLM_URL entry {display_url(url)!r} is not an http(s) URL (example: http://gpu-box:8000/v1)"
        )
    if parts.path in ("", "/"):
        url = urlunsplit((parts.scheme, parts.netloc, "/v1", "", ""))
    return url


def display_url(url: str) -> str:
    """The URL without any user:password part, for messages and logs (even when it is malformed)."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return escape_controls(re.sub(r"//[^/?#]*@", "//", url))
    if "@" not in parts.netloc:
        return url
    return urlunsplit((parts.scheme, parts.netloc.rsplit("@", 1)[1], parts.path, parts.query, parts.fragment))


# ------------------------------------------------------------------------------- endpoints


@runtime_checkable
class Endpoint(Protocol):
    """Where requests go. `start()` and `close()` are idempotent."""

    kind: str  # "embedded" | "remote"

    @property
    def base_urls(self) -> list[str]:
        """Base URLs ending in /v1 (known after `start()` for the embedded server)."""

    @property
    def model(self) -> str | None:
        """The model name sent to the server (None until `start()` discovered it)."""

    @property
    def url_count(self) -> int:
        """How many base URLs it serves from, known before `start()` (the embedded server's
        URLs are not): what `LLMClient.capacity` counts."""

    @property
    def max_in_flight(self) -> int:
        """Requests in flight at once per base URL, at most."""

    @property
    def adaptive(self) -> bool:
        """True: the client adapts each URL's limit up to max_in_flight (llm/limiter.py);
        False: the limit is max_in_flight."""

    def auth_headers(self) -> dict[str, str]: ...

    def describe(self) -> str:
        """One phrase naming the endpoint, for messages."""

    def hint(self) -> str:
        """What the user can change when the endpoint fails."""

    async def start(self) -> None: ...

    async def close(self) -> None: ...


@dataclass(frozen=True)
class ListedModels:
    status: int | None  # HTTP status of GET /models, None when unreachable
    ids: tuple[str, ...] = ()
    detail: str = ""


async def list_models(
    http: httpx2.AsyncClient,
    base_url: str,
    headers: dict[str, str],
    *,
    deadline_s: float,
    max_bytes: int,
    attempts: int = 3,
    backoff_s: float = 0.5,
) -> ListedModels:
    """GET {base_url}/models, each attempt bounded as a whole (see untrusted.fetch), with a few
    quick retries on connection errors and 5xx. `detail` is the server's text as it came."""
    last = ListedModels(None, detail="not tried")
    for attempt in range(attempts):
        if attempt:
            await asyncio.sleep(backoff_s * 2 ** (attempt - 1))
        try:
            response = await fetch(
                http, "GET", f"{base_url}/models", headers=headers, deadline_s=deadline_s, max_bytes=max_bytes
            )
        except (httpx2.TimeoutException, DeadlineExceeded):
            last = ListedModels(None, detail="timed out")
            continue
        except ResponseTooLarge as exc:
            return ListedModels(200, detail=f"GET /models: {exc}")
        except httpx2.TransportError as exc:
            last = ListedModels(None, detail=f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
            continue
        if response.status_code == 200:
            try:
                data = response.json()
                listed = data.get("data") or [] if isinstance(data, dict) else None
                if not isinstance(listed, list):
                    raise ValueError("not a list")
            except ValueError:
                return ListedModels(200, detail="GET /models answered something that is not a model list")
            return ListedModels(200, tuple(str(m["id"]) for m in listed if isinstance(m, dict) and "id" in m))
        last = ListedModels(response.status_code, detail=response.text[:200])
        if response.status_code < 500:
            break
    return last


class RemoteEndpoint:
    """One or more OpenAI-compatible servers named by `settings.base_urls` (APOR_LLM_URL).

    `start()` lists the models of every URL (GET /v1/models): it checks that each URL answers
    and, when `settings.model` is unset, takes the first model id of the first URL.
    """

    kind = "remote"

    def __init__(self, settings: LLMSettings):
        if not settings.base_urls:
            raise ValueError("RemoteEndpoint needs at least one base URL")
        self._settings = settings
        self._urls = [normalize_base_url(u) for u in settings.base_urls]
        self._model = settings.model
        self.listed: dict[str, tuple[str, ...]] = {}
        self.notes: list[str] = []
        self._started = False

    def __repr__(self) -> str:
        return f"RemoteEndpoint(urls={[display_url(u) for u in self._urls]}, model={self._model!r})"

    @property
    def base_urls(self) -> list[str]:
        return list(self._urls)

    @property
    def model(self) -> str | None:
        return self._model

    @property
    def url_count(self) -> int:
        return len(self._urls)

    @property
    def max_in_flight(self) -> int:
        return self._settings.concurrency or self._settings.max_concurrency

    @property
    def adaptive(self) -> bool:
        return self._settings.concurrency is None  # llm.concurrency pins the limit

    def auth_headers(self) -> dict[str, str]:
        key = self._settings.api_key
        return {"Authorization": f"Bearer {key}"} if key else {}

    def _untrusted(self, text: str) -> str:
        return safe_to_show(text, self._settings.api_key)

    def describe(self) -> str:
        urls = ", ".join(display_url(u) for u in self._urls)
        return f"the LLM endpoint {urls}"

    def hint(self) -> str:
        return (
            "Check APOR_LLM_URL (a comma-separated list of OpenAI-compatible base URLs, e.g. "
            "http://gpu-box:8000/v1; unset it to use the embedded local model), APOR_LLM_MODEL "
            f"(now {self._model or 'unset: the first model the server lists'}) and APOR_LLM_API_KEY."
        )

    async def start(self) -> None:
        if self._started:
            return
        settings = self._settings
        timeout = httpx2.Timeout(min(30.0, settings.request_timeout_s))
        async with httpx2.AsyncClient(timeout=timeout) as http:
            for url in self._urls:
                listed = await list_models(
                    http,
                    url,
                    self.auth_headers(),
                    deadline_s=min(30.0, settings.request_timeout_s),
                    max_bytes=settings.max_response_bytes,
                    backoff_s=min(0.5, settings.backoff_base_s),
                )
                said = f" ({self._untrusted(listed.detail)})" if listed.detail else ""
                if listed.status is None:
                    raise EndpointDown(f"The LLM endpoint {display_url(url)} cannot be reached{said}. {self.hint()}")
                if listed.status in (401, 403):
                    raise EndpointDown(
                        f"The LLM endpoint {display_url(url)} refused GET /models with HTTP {listed.status} "
                        f"(unauthorized){said}. Set APOR_LLM_API_KEY to the server's key. {self.hint()}"
                    )
                if listed.status != 200:
                    self.notes.append(f"{display_url(url)}: GET /models answered HTTP {listed.status}{said}")
                    if self._model is None:
                        raise EndpointDown(
                            f"The LLM endpoint {display_url(url)} answered HTTP {listed.status} to GET /models{said}, "
                            f"so its model is unknown: set APOR_LLM_MODEL. {self.hint()}"
                        )
                    continue
                self.listed[url] = listed.ids
                if self._model is None:
                    if not listed.ids:
                        raise EndpointDown(
                            f"The LLM endpoint {display_url(url)} lists no models{said}: set APOR_LLM_MODEL. {self.hint()}"
                        )
                    self._model = listed.ids[0]
                elif listed.ids and self._model not in listed.ids:
                    self.notes.append(
                        self._untrusted(
                            f"{display_url(url)} does not list model {self._model!r} (it lists {', '.join(listed.ids)})"
                        )
                    )
        self._started = True

    async def close(self) -> None:
        self._started = False


def endpoint_for(settings: LLMSettings) -> Endpoint:
    """The remote endpoint(s) of `settings.base_urls`, or the embedded server when there are none."""
    if settings.base_urls:
        return RemoteEndpoint(settings)
    return EmbeddedServer.from_settings(settings)


async def probe_endpoint(
    endpoint: Endpoint,
    dialect: str,
    send: Callable[[str, dict], Awaitable[ProbeAnswer]],
    *,
    exhaustive: bool,
    secret: str | None,
) -> tuple[ProbeReport, dict[str, str]]:
    """The dialect of each of the started `endpoint`'s URLs: `dialect` unless it is "auto", else
    probed with `send(url, body)` (see dialects.probe_dialect; `exhaustive` tries them all).
    Returns the report and the dialect of each base URL; EndpointDown, without `secret`, when
    no dialect works at a URL."""
    report = ProbeReport(
        endpoint=endpoint.kind,
        description=endpoint.describe(),
        model=endpoint.model or "",
        startup_s=getattr(endpoint, "startup_s", None),
        notes=list(getattr(endpoint, "notes", [])),
    )
    dialects: dict[str, str] = {}
    for url in endpoint.base_urls:
        if dialect != "auto":
            probed = UrlProbe(url=display_url(url), dialect=dialect, how="configured")
        else:
            probed = await probe_dialect(
                display_url(url), report.model, lambda body, u=url: send(u, body), exhaustive=exhaustive
            )
            if probed.dialect is None:
                tried = "; ".join(f"{o.dialect}: {o.outcome} ({o.detail})" for o in probed.outcomes)
                raise EndpointDown(
                    safe_to_show(
                        f"{endpoint.describe()}: no structured-output dialect works at {display_url(url)} "
                        f"({tried}). {endpoint.hint()}",
                        secret,
                    )
                )
        dialects[url] = probed.dialect  # type: ignore[assignment]
        report.urls.append(probed)
    return report, dialects
