"""The viewer's web app (Starlette, Jinja2 templates, static CSS and JS beside this file) and its server.

`create_app` reads the dataset (and scores `--predictions`) before anything listens, so a bad
folder or a predictions file `apor score` would refuse stops `apor view` with that one message.
`serve` binds the socket itself (127.0.0.1 unless told otherwise; port 0 = any free port), prints
the URL and runs uvicorn on it until Ctrl-C.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from pathlib import Path

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.templating import Jinja2Templates

from apor.dataset import RAW
from apor.errors import AporError, ReviewsUnreadable
from apor.reviews import ReviewStore
from apor.view import api, pages
from apor.view.data import DatasetView
from apor.view.predictions import Predictions

HERE = Path(__file__).parent
DEFAULT_HOST = "127.0.0.1"


def fidelity_charts(data: DatasetView) -> dict[str, Path]:
    """The fidelity report's chart by file name, when the dataset has one (it needs matplotlib)."""
    chart = data.layout.fidelity_chart
    return {chart.name: chart} if chart.is_file() else {}


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.0f} %"


def _number(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def create_app(dataset: Path | str, predictions: Path | str | None = None, variant: str | None = None) -> Starlette:
    """The app for one dataset folder; `predictions` are scored on `variant` (default: the reduced one)."""
    data = DatasetView(dataset)
    templates = Jinja2Templates(directory=str(HERE / "templates"))
    templates.env.filters.update(percent=_percent, number=_number)
    app = Starlette(
        routes=[
            Route("/", pages.index),
            Route("/environment/{env_id}", pages.environment),
            Route("/arrangement/{arrangement_id}", pages.arrangement),
            Route("/scenario/{scenario_id}", pages.scenario),
            Route("/arrangements", pages.arrangements),
            Route("/scenarios", pages.scenarios),
            Route("/search", pages.search),
            Route("/review", pages.review),
            Route("/fidelity/{name}", pages.fidelity_chart),
            Route("/api/reviews", api.post_review, methods=["POST"]),
            Route("/api/reviews", api.list_reviews, methods=["GET"]),
            Mount("/static", StaticFiles(directory=str(HERE / "static")), name="static"),
        ],
        exception_handlers={pages.NotFound: _not_found, 404: _not_found, ReviewsUnreadable: _reviews_unreadable},
    )
    app.state.data = data
    app.state.templates = templates
    app.state.reviews = ReviewStore.of(data.layout)
    # what reviews.arrangement_hashes reads from the file, taken from the arrangements loaded above
    app.state.review_hashes = {aid: a.provenance.request_hash for aid, a in data.arrangements[RAW].items()}
    app.state.fidelity_charts = fidelity_charts(data)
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


def _guess(request: Request) -> str:
    """The id the missing page was about, to pre-fill the search box."""
    return next(iter(request.path_params.values()), "") if request.path_params else request.url.path.rsplit("/", 1)[-1]


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); port 0 picks a free one."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on sockets that say they are TCP, and
    # without it every page waits ~40 ms for a delayed ACK between the headers and the body.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise AporError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def serve(app: Starlette, host: str = DEFAULT_HOST, port: int = 8765, echo: Callable[[str], None] = print) -> None:
    """Serve `app` on (host, port) until interrupted; `echo` gets the URL once the socket listens."""
    import uvicorn

    sock = bind(host, port)
    echo(url_of(sock))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False))
    server.run(sockets=[sock])
