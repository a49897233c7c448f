"""The viewer's pages: each handler looks records up by the id in its URL and renders a template.

    /                               profiles, users, rooms, counts, fidelity and review summaries
    /environment/{env_id}           furniture boxes, surfaces by level
    /arrangement/{id}?variant=      the drawing with objects and the UNPLACED tray, neighbours, scenarios, provenance
    /scenario/{id}?variant=         partial scene, actionable objects, goal, injected errors (and predictions)
    /arrangements?variant=&profile=&room=&user=&object=&surface=
    /scenarios?variant=&profile=&room=&mode=&user=&target=
    /search?q=                      any id; a single exact hit redirects to its page
    /review?reviewer=&profile=&after=   review mode, one arrangement after another
    /fidelity/fidelity.png          the fidelity chart, with the bytes the manifest lists (sha256)

An unknown id raises NotFound, which app.py renders as a 404 page with a search box; a dataset
folder deleted since the viewer read it raises DatasetGone (a 410 page), one replaced since shows a
banner on every page (base.html).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from urllib.parse import urlencode

from jinja2.exceptions import UndefinedError
from markupsafe import Markup, escape
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response
from starlette.templating import Jinja2Templates

from apor.dataset import RAW
from apor.fidelity import FidelityReport, verdict
from apor.models import UNPLACED, Arrangement, Scenario
from apor.reviews import STALE_NOTE, CurrentReviews, current_reviews, skipped_note, summarize_reviews
from apor.view.data import DELETED, DatasetView
from apor.view.drawing import Drawing, Item, draw, object_title
from apor.view.predictions import Predictions

PAGE_SIZE = 200


class NotFound(Exception):
    """An id, variant or file the dataset does not have; `what` says which."""

    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


class DatasetGone(Exception):
    """The dataset folder was deleted or moved since the viewer read it; the message says so."""


def _data(request: Request) -> DatasetView:
    data: DatasetView = request.app.state.data
    if data.change() == DELETED:
        raise DatasetGone(data.change_message(DELETED))
    return data


def _render(request: Request, template: str, **context: object) -> Response:
    return request.app.state.templates.TemplateResponse(request, template, {"data": _data(request), **context})


def _variant(request: Request, default: str) -> str:
    variant = request.query_params.get("variant") or default
    if variant not in _data(request).variants:
        raise NotFound(f"variant {variant!r} (this dataset has {', '.join(_data(request).variants)})")
    return variant


def _items(data: DatasetView, placements: Mapping[str, tuple[str, str]], marks: Mapping[str, tuple[str, ...]] | None = None,
           notes: Mapping[str, str] | None = None) -> list[Item]:
    """Items for {instance_id: (object_id, surface_id)}, with optional marks and notes per instance."""
    marks, notes = marks or {}, notes or {}
    return [
        Item(iid, oid, sid, marks.get(iid, ()), notes.get(iid, ""), object_title(data.objects.get(oid), oid))
        for iid, (oid, sid) in placements.items()
    ]


def arrangement_drawing(data: DatasetView, arrangement: Arrangement) -> Drawing:
    env = data.environments[arrangement.env_id]
    placements = {p.instance_id: (p.object_id, p.surface_id) for p in arrangement.placements}
    return draw(env, data.surfaces, data.furniture, _items(data, placements))


def _page(request: Request, rows: list) -> tuple[list, dict[str, object]]:
    """One page of `rows` and what the template needs to link the others."""
    try:
        offset = max(int(request.query_params.get("offset", "0")), 0)
    except ValueError:
        offset = 0
    params = {k: v for k, v in request.query_params.items() if k != "offset" and v}

    def link(at: int) -> str:
        return f"{request.url.path}?{urlencode({**params, 'offset': at})}"

    nav = {
        "total": len(rows), "first": offset + 1, "last": min(offset + PAGE_SIZE, len(rows)),
        "prev": link(max(offset - PAGE_SIZE, 0)) if offset > 0 else None,
        "next": link(offset + PAGE_SIZE) if offset + PAGE_SIZE < len(rows) else None,
    }
    return rows[offset : offset + PAGE_SIZE], nav


# ------------------------------------------------------------------ pages


async def _current_reviews(request: Request) -> CurrentReviews:
    stored = await run_in_threadpool(request.app.state.reviews.read)  # SQLite may wait on a lock
    return current_reviews(stored.reviews, request.app.state.review_hashes, stored.skipped)


async def index(request: Request) -> Response:
    data = _data(request)
    stored = await _current_reviews(request)
    return _render(
        request, "index.html", per_profile=data.profile_rows, reviews=summarize_reviews(stored.reviews),
        stale_note=STALE_NOTE.format(stale=stored.stale) if stored.stale else "",
        skipped_note=skipped_note(stored.skipped) if stored.skipped else "",
        fidelity_section=request.app.state.fidelity_section, predictions=request.app.state.predictions,
    )


def fidelity_section(templates: Jinja2Templates, data: DatasetView, charts: Mapping[str, Path]) -> Markup:
    """The index's "Profile fidelity" section, rendered once (stats.json does not change under a
    viewer). A section whose shape this viewer cannot read (hand-edited, from another version)
    is said to be unreadable, and the rest of the index renders as usual."""
    fidelity = data.stats.get("fidelity")
    template = templates.get_template("_fidelity.html")
    if not fidelity:
        return Markup(template.render(data=data, report=None))
    try:
        report = FidelityReport.from_stats(data.stats)
        return Markup(template.render(data=data, report=report, verdict=verdict(report), charts=charts))
    except (LookupError, TypeError, ValueError, AttributeError, ZeroDivisionError, UndefinedError) as exc:
        return Markup('<h2>Profile fidelity</h2>\n<p class="error">The fidelity report in stats.json is unreadable '
                      f"({escape(type(exc).__name__)}: {escape(str(exc))}); <code>apor fidelity</code> measures it again "
                      "from the files.</p>")


async def environment(request: Request) -> Response:
    data = _data(request)
    env_id = request.path_params["env_id"]
    env = data.environments.get(env_id)
    if env is None:
        raise NotFound(f"environment {env_id!r}")
    return _render(
        request, "environment.html", env=env, drawing=draw(env, data.surfaces, data.furniture),
        arrangements=data.environment_arrangements(env), failures=data.failures_of(env_id),
        user=data.users.get(env.user_id), profile=data.profiles.get(env.profile_id),
    )


async def arrangement(request: Request) -> Response:
    data = _data(request)
    variant = _variant(request, RAW)
    arrangement_id = request.path_params["arrangement_id"]
    a = data.arrangement(variant, arrangement_id)
    if a is None:
        raise NotFound(f"arrangement {arrangement_id!r} in variant {variant}")
    prev, next_ = data.neighbours(a, variant)
    return _render(
        request, "arrangement.html", a=a, variant=variant, drawing=arrangement_drawing(data, a),
        env=data.environments[a.env_id], prev=prev, next=next_,
        scenarios={v: data.scenarios_of[v].get(a.arrangement_id, []) for v in data.variants},
        user=data.users.get(a.user_id), profile=data.profiles.get(a.profile_id),
    )


def _scenario_drawings(data: DatasetView, s: Scenario, predicted) -> tuple[Drawing, Drawing]:
    """(the partial scene with injected errors marked, the goal with actionable objects marked)."""
    env = data.environments[s.env_id]
    errors = {e.instance_id: e for e in s.injected_errors}
    partial = {p.instance_id: (p.object_id, p.surface_id) for p in s.partial}
    partial_drawing = draw(env, data.surfaces, data.furniture, _items(
        data, partial,
        marks={iid: ("error",) if iid in errors else ("partial",) for iid in partial},
        notes={iid: f"truly on {e.true_surface_id}" for iid, e in errors.items()},
    ))
    actionable = {a.instance_id for a in s.actionable}
    goal = {p.instance_id: (p.object_id, p.surface_id) for p in s.goal}
    marks: dict[str, tuple[str, ...]] = {}
    notes: dict[str, str] = {}
    for iid in goal:
        if iid not in actionable:
            marks[iid] = ("context",)
        elif predicted is None:
            marks[iid] = ("actionable",)
        elif iid in predicted.right:
            marks[iid] = ("actionable", "right")
        else:
            marks[iid] = ("actionable", "wrong")
            notes[iid] = f"predicted {predicted.surfaces[iid]}"
    return partial_drawing, draw(env, data.surfaces, data.furniture, _items(data, goal, marks, notes))


async def scenario(request: Request) -> Response:
    data = _data(request)
    variant = _variant(request, data.reduced)
    scenario_id = request.path_params["scenario_id"]
    found = data.scenario(variant, scenario_id)
    if found is None:
        raise NotFound(f"scenario {scenario_id!r} in variant {variant}")
    key, s = found
    predictions: Predictions | None = request.app.state.predictions
    predicted = predictions.of(s) if predictions else None
    partial_drawing, goal_drawing = _scenario_drawings(data, s, predicted)
    goal = {p.instance_id: p.surface_id for p in s.goal}
    return _render(
        request, "scenario.html", s=s, key=key, variant=variant, partial=partial_drawing, goal_drawing=goal_drawing,
        goal=goal, predicted=predicted, predictions=predictions, unplaced=UNPLACED,
        other_variants=[v for v in data.variants if v != variant and scenario_id in data.scenario_keys[v]],
    )


async def arrangements(request: Request) -> Response:
    data = _data(request)
    variant = _variant(request, RAW)
    q = request.query_params
    filters = {k: q.get(k, "") for k in ("profile", "room", "user", "object", "surface")}
    rows = data.filter_arrangements(
        variant, profile=filters["profile"], room=filters["room"], user=filters["user"],
        object_id=filters["object"], surface=filters["surface"],
    )
    shown, nav = _page(request, rows)
    return _render(request, "arrangements.html", rows=shown, nav=nav, variant=variant, filters=filters)


async def scenarios(request: Request) -> Response:
    data = _data(request)
    variant = _variant(request, data.reduced)
    q = request.query_params
    filters = {k: q.get(k, "") for k in ("profile", "room", "mode", "user", "target")}
    rows = data.filter_scenarios(
        variant, profile=filters["profile"], room=filters["room"], mode=filters["mode"], user=filters["user"],
        target=filters["target"],
    )
    shown, nav = _page(request, rows)
    return _render(request, "scenarios.html", rows=shown, nav=nav, variant=variant, filters=filters)


async def search(request: Request) -> Response:
    query = request.query_params.get("q", "")
    exact, partial = _data(request).search(query)
    if len(exact) == 1:
        return RedirectResponse(exact[0].url, status_code=303)
    return _render(request, "search.html", query=query, exact=exact, partial=partial)


async def review(request: Request) -> Response:
    """Review mode: without a reviewer, the name form; else the next arrangement (raw variant, in
    file order, optionally of one profile, after `after`) that this reviewer has not reviewed."""
    data = _data(request)
    q = request.query_params
    reviewer, profile, after = q.get("reviewer", "").strip(), q.get("profile", ""), q.get("after", "")
    if not reviewer:
        return _render(request, "review_start.html", profile=profile)
    done = {r.arrangement_id for r in (await _current_reviews(request)).reviews if r.reviewer == reviewer}
    ordered = data.filter_arrangements(RAW, profile=profile)
    start = next((i + 1 for i, a in enumerate(ordered) if a.arrangement_id == after), 0)
    queue = [a for a in ordered[start:] + ordered[:start] if a.arrangement_id not in done]
    current = queue[0] if queue else None
    context: dict[str, object] = {"reviewer": reviewer, "profile": profile, "left": len(queue), "done": len(done)}
    if current is not None:
        context.update(
            a=current, drawing=arrangement_drawing(data, current), user=data.users.get(current.user_id),
            profile_record=data.profiles.get(current.profile_id), env=data.environments[current.env_id],
        )
    return _render(request, "review.html", **context)


async def fidelity_chart(request: Request) -> Response:
    """The chart, when its bytes are (still) the ones the dataset's manifest lists."""
    name = request.path_params["name"]
    charts: dict[str, Path] = request.app.state.fidelity_charts
    content = _data(request).listed_content(charts[name]) if name in charts else None
    if content is None:
        raise NotFound(f"chart {name!r}")
    return Response(content, media_type="image/png")
