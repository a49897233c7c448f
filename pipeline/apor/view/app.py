"""The viewer's web app (Starlette, Jinja2 templates, static CSS and JS beside this file) and its server.

`create_app` reads the dataset (and scores `--predictions`) before anything listens, so a bad
folder or a predictions file `apor score` would refuse stops `apor view` with that one message.
`serve` binds the socket itself (127.0.0.1 unless told otherwise; port 0 = any free port; an empty
host or a port outside 0-65535 is an AporError), warns when the address is not loopback (the
review API has no login), prints the URL and runs uvicorn on it until Ctrl-C, with the bounds
of connections.py. Only requests naming the bound address in `Host` are served, and every
response, a 500 included, refuses to be framed (guard.py).

Every string a template prints passes `isolate_bidi`: one carrying bidirectional controls (an
override U+202E in a profile name, say) is wrapped in a first-strong isolate, U+2068 ... U+2069,
which is what `<bdi>` does and works inside attributes too, so it cannot reorder the page around
it; isolate controls of its own, which could close that isolate early, are shown as escapes.
"""

from __future__ import annotations

import ipaddress
import re
import secrets
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

import uvicorn
from markupsafe import Markup, escape
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.templating import Jinja2Templates

from apor.dataset import RAW
from apor.errors import AporError, ReviewsUnreadable
from apor.ports import check_ports
from apor.llm.untrusted import escape_controls
from apor.reviews import ReviewStore
from apor.view import api, pages
from apor.view.connections import BACKLOG, lifespan, uvicorn_config
from apor.view.data import DatasetView
from apor.view.guard import FrameRefusal, HostGuard, ServedHosts
from apor.view.predictions import Predictions

HERE = Path(__file__).parent
DEFAULT_HOST = "127.0.0.1"
_BIDI = re.compile("[\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")
_ISOLATES = "\u2066\u2067\u2068\u2069"


def fidelity_charts(data: DatasetView) -> dict[str, Path]:
    """The fidelity report's chart by file name, when the dataset has one (it needs matplotlib)
    and its bytes are the ones its manifest lists."""
    chart = data.layout.fidelity_chart
    return {chart.name: chart} if data.listed_content(chart) is not None else {}


def isolate_bidi(value: object) -> object:
    """What a template prints: a string with bidi controls, isolated (see the module docstring)."""
    if isinstance(value, str) and not isinstance(value, Markup) and _BIDI.search(value):
        return f"\u2068{escape_controls(value, keep=''.join(set(value) - set(_ISOLATES)))}\u2069"
    return value


def _segment(value: object) -> str:
    """An id as one URL path segment (`/`, `?`, `#` and `%` quoted too): routes take `{id:path}`."""
    return quote(str(value), safe="")


def _verbatim(value: object) -> Markup:
    """A value printed escaped but not isolated: attribute values scripts or forms send back."""
    return escape(value)


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.0f} %"


def _number(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def create_app(dataset: Path | str, predictions: Path | str | None = None, variant: str | None = None) -> Starlette:
    """The app for one dataset folder; `predictions` are scored on `variant` (default: the reduced
    one). It serves nothing until `server_for` (or `serve`) binds it to an address."""
    data = DatasetView(dataset)
    templates = Jinja2Templates(directory=str(HERE / "templates"))
    templates.env.filters.update(percent=_percent, number=_number, segment=_segment, verbatim=_verbatim)
    templates.env.finalize = isolate_bidi
    write_token = secrets.token_urlsafe(32)  # per process: a page of another viewer cannot write here
    templates.env.globals.update(write_token=write_token, dataset_change=data.change, change_message=data.change_message)
    app = Starlette(
        routes=[
            Route("/", pages.index),
            Route("/environment/{env_id:path}", pages.environment),
            Route("/arrangement/{arrangement_id:path}", pages.arrangement),
            Route("/scenario/{scenario_id:path}", pages.scenario),
            Route("/arrangements", pages.arrangements),
            Route("/scenarios", pages.scenarios),
            Route("/search", pages.search),
            Route("/review", pages.review),
            Route("/fidelity/{name}", pages.fidelity_chart),
            Route("/api/reviews", api.post_review, methods=["POST"]),
            Route("/api/reviews", api.list_reviews, methods=["GET"]),
            Mount("/static", StaticFiles(directory=str(HERE / "static")), name="static"),
        ],
        middleware=[Middleware(HostGuard)],
        lifespan=lifespan,
        exception_handlers={
            pages.NotFound: _not_found, 404: _not_found, ReviewsUnreadable: _reviews_unreadable,
            pages.DatasetGone: _dataset_gone,
        },
    )
    app.state.data = data
    app.state.templates = templates
    app.state.write_token = write_token
    app.state.reviews = ReviewStore.of(data.layout)
    # what reviews.arrangement_hashes reads from the file, taken from the arrangements loaded above
    app.state.review_hashes = {aid: a.provenance.request_hash for aid, a in data.arrangements[RAW].items()}
    app.state.fidelity_charts = charts = fidelity_charts(data)
    app.state.fidelity_section = pages.fidelity_section(templates, data, charts)
    app.state.predictions = (
        Predictions.load(data.layout.root, Path(predictions), variant or data.reduced) if predictions else None
    )
    return app


async def _not_found(request: Request, exc: Exception) -> Response:
    what = exc.what if isinstance(exc, pages.NotFound) else f"page {request.url.path!r}"
    if isinstance(exc, HTTPException) and request.url.path.startswith("/static/"):
        return Response("not found", status_code=404)
    return request.app.state.templates.TemplateResponse(
        request, "not_found.html", {"data": request.app.state.data, "what": what, "query": _guess(request)}, status_code=404
    )


async def _reviews_unreadable(request: Request, exc: Exception) -> Response:
    """A damaged review store: its message (503: the dataset's pages without reviews still work)."""
    if request.url.path.startswith("/api/"):
        return JSONResponse({"error": str(exc)}, status_code=503)
    return request.app.state.templates.TemplateResponse(
        request, "reviews_unreadable.html", {"data": request.app.state.data, "message": str(exc)}, status_code=503
    )


async def _dataset_gone(request: Request, exc: Exception) -> Response:
    """The dataset folder is gone: 410, the page's banner says what to do."""
    return request.app.state.templates.TemplateResponse(
        request, "dataset_gone.html", {"data": request.app.state.data}, status_code=410
    )


def _guess(request: Request) -> str:
    """The id the missing page was about, to pre-fill the search box."""
    return next(iter(request.path_params.values()), "") if request.path_params else request.url.path.rsplit("/", 1)[-1]


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); port 0 picks a free one. AporError for an empty
    host (which would mean every interface), a port outside 0-65535 or an address that cannot
    be bound."""
    if not host.strip():
        raise AporError(f"--host {host!r}: empty; give an address (127.0.0.1 is the default, 0.0.0.0 every interface)")
    check_ports(port)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on sockets that say they are TCP, and
    # without it every page waits ~40 ms for a delayed ACK between the headers and the body.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host.strip("[]"), port))
        sock.listen(BACKLOG)
    except OSError as exc:
        sock.close()
        raise AporError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def is_loopback(sock: socket.socket) -> bool:
    return ipaddress.ip_address(sock.getsockname()[0]).is_loopback


def server_for(app: Starlette, sock: socket.socket, asked_host: str | None = None) -> uvicorn.Server:
    """uvicorn serving `app` on the bound `sock` (run it with `sockets=[sock]`): only `Host`
    headers naming that address (or `asked_host`, the name it was bound by) are answered, every
    response refuses to be framed (outside Starlette's own error handler, so its 500 does too), and
    connections are bounded as connections.py says."""
    bound, port = sock.getsockname()[:2]
    app.state.served_hosts = ServedHosts.of(asked_host or bound, bound, port)
    return uvicorn.Server(uvicorn_config(FrameRefusal(app)))


def serve(
    app: Starlette, host: str = DEFAULT_HOST, port: int = 8765, echo: Callable[[str], None] = print,
    warn: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
) -> None:
    """Serve `app` on (host, port) until interrupted; `echo` gets the URL once the socket listens,
    `warn` one line first when the address is not loopback."""
    sock = bind(host, port)
    if not is_loopback(sock):
        warn(f"warning: listening on {sock.getsockname()[0]}, not a loopback address: anyone who can reach it can "
             "browse the dataset and add reviews (the review API is unauthenticated)")
    echo(url_of(sock))
    server_for(app, sock, host).run(sockets=[sock])
