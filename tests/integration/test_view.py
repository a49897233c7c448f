"""`apor view` over real HTTP: every page linkable by id draws what the files hold, search and
filters, 404s with a search box, predictions scored as `apor score` scores them (and refused as it
refuses them), the reviews API (422s naming the field, concurrent reviewers losing nothing),
`apor reviews export`, and `apor validate` still passing with reviews present."""

from __future__ import annotations

import html
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx2
import pandas as pd
import pyarrow.parquet as pq
import pytest

from apor.checks.dataset import validate_dataset
from apor.dataset import RAW, DatasetLayout, read_arrangements, read_environments
from apor.eval.score import load_scenarios, score_predictions
from apor.fidelity import FidelityReport, verdict
from apor.models import UNPLACED
from support.view_fixtures import TOKEN_HEADER, Viewer, build_mini_dataset, copy_dataset, drawn, section

REDUCED = "reduced40"


@pytest.fixture(scope="module")
def viewer(mini_dataset: Path):
    with Viewer(mini_dataset) as v:
        yield v


@pytest.fixture(scope="module")
def http(viewer: Viewer):
    # with the page's write token, as review.js sends it (test_view_security.py: without it)
    with httpx2.Client(base_url=viewer.url, follow_redirects=False, timeout=30, headers={TOKEN_HEADER: viewer.token()}) as client:
        yield client


@pytest.fixture(scope="module")
def records(mini_dataset: Path):
    layout = DatasetLayout.discover(mini_dataset)
    return {
        "arrangements": {v: {a.arrangement_id: a for a in read_arrangements(layout, v)} for v in layout.variants},
        "environments": {e.env_id: e for e in read_environments(layout)},
        "scenarios": load_scenarios(mini_dataset, REDUCED),
    }


def apor(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=300)


def test_binds_localhost_by_default(viewer: Viewer):
    assert viewer.url.startswith("http://127.0.0.1:")


def test_index_lists_every_profile_with_its_summary_and_users(http, mini_dataset):
    page = http.get("/")
    assert page.status_code == 200
    profiles = pq.read_table(mini_dataset / "profiles.parquet").to_pylist()
    for p in profiles:
        assert p["summary"] in page.text and f'href="/arrangements?profile={p["id"]}"' in page.text
    for u in pq.read_table(mini_dataset / "users.parquet").column("user_id").to_pylist():
        assert f'href="/arrangements?user={u}"' in page.text
    assert "No reviews yet" in page.text
    # every export carries the fidelity report (stats.json) and its chart
    fidelity = FidelityReport.from_stats(json.loads((mini_dataset / "stats.json").read_text()))
    assert f"<b>{html.escape(verdict(fidelity))}</b>" in page.text and 'src="/fidelity/fidelity.png"' in page.text
    for p in fidelity.profiles.values():
        assert f"<td>{p.name}</td>" in page.text and f"{p.signatures_passed} / {p.signatures_total}" in page.text
    chart = httpx2.get(f"{http.base_url}fidelity/fidelity.png")
    assert chart.status_code == 200 and chart.content == (mini_dataset / "fidelity.png").read_bytes()


def test_environment_page_draws_every_surface_by_level(http, records, mini_dataset):
    env = next(iter(records["environments"].values()))
    page = http.get(f"/environment/{env.env_id}")
    assert page.status_code == 200
    surfaces = {r["surface_id"]: r for r in pq.read_table(mini_dataset / "catalog/surfaces.parquet").to_pylist()}
    for sid in env.surface_ids:
        start = page.text.index(f'data-surface="{sid}"')
        piece = page.text.rindex('<section class="piece"', 0, start)
        level = page.text.rindex('<div class="level level-', piece, start)
        assert page.text[level:].startswith(f'<div class="level level-{surfaces[sid]["level"]}')
        tag_end = page.text.index(">", start)
        assert ("enclosed" in page.text[page.text.rindex("<", 0, start):tag_end]) == surfaces[sid]["enclosed"]
    for fid in env.furniture_ids:
        assert f"<h4>{fid} " in page.text


def test_arrangement_page_puts_every_object_on_its_surface(http, records):
    for variant in (RAW, REDUCED):
        a = next(a for a in records["arrangements"][variant].values() if a.n_unplaced)
        page = http.get(f"/arrangement/{a.arrangement_id}", params={"variant": variant})
        assert page.status_code == 200
        on = drawn(page.text)
        want: dict[str, set[str]] = {}
        for p in a.placements:
            want.setdefault(p.surface_id, set()).add(p.instance_id)
        assert {s: set(items) for s, items in on.items()} == want
        assert UNPLACED in on  # the tray
        assert a.provenance.request_hash in page.text and a.provenance.model in page.text


def test_arrangement_links_its_neighbours_and_scenarios(http, records):
    a1 = records["arrangements"][RAW]["room-1-kitchen-a1"]
    page = http.get(f"/arrangement/{a1.arrangement_id}").text
    assert 'rel="prev" href="/arrangement/room-1-kitchen-a0?variant=raw"' in page
    assert 'rel="next" href="/arrangement/room-1-kitchen-a2?variant=raw"' in page
    last = http.get("/arrangement/room-1-kitchen-a2").text
    assert "last of its environment" in last
    for s in records["scenarios"]["clean"] + records["scenarios"]["errors"]:
        if s.target_arrangement_id == "room-1-kitchen-a2":
            assert f'href="/scenario/{s.scenario_id}?variant={REDUCED}"' in last


def test_scenario_page_shows_partial_scene_errors_actionable_and_goal(http, records):
    s = next(s for s in records["scenarios"]["errors"] if s.injected_errors)
    page = http.get(f"/scenario/{s.scenario_id}")
    assert page.status_code == 200
    partial = drawn(section(page.text, "Partial scene"))
    shown = {(sid, iid) for sid, items in partial.items() for iid in items}
    assert shown == {(p.surface_id, p.instance_id) for p in s.partial}
    for e in s.injected_errors:
        assert "error" in partial[e.shown_surface_id][e.instance_id]
        assert f"truly on {e.true_surface_id}" in page.text
    goal = drawn(section(page.text, "Goal"))
    actionable = {a.instance_id for a in s.actionable}
    for p in s.goal:
        marks = goal[p.surface_id][p.instance_id]
        assert ("actionable" in marks) == (p.instance_id in actionable)
    table = section(page.text, "Actionable objects")
    assert all(f'data-instance="{iid}"' in table for iid in actionable)


def test_search_redirects_an_exact_id_and_lists_partial_matches(http, records):
    s = records["scenarios"]["clean"][0]
    hop = http.get("/search", params={"q": s.scenario_id})
    assert hop.status_code == 303 and hop.headers["location"] == f"/scenario/{s.scenario_id}"
    hop = http.get("/search", params={"q": "room-1-kitchen-a0"})
    assert hop.headers["location"] == "/arrangement/room-1-kitchen-a0"
    hop = http.get("/search", params={"q": "room-1-kitchen"})
    assert hop.headers["location"] == "/environment/room-1-kitchen"
    listed = http.get("/search", params={"q": "ROOM-1-kitchen-a2-"})  # case-insensitive, no exact hit
    assert listed.status_code == 200
    a2 = [x.scenario_id for x in records["scenarios"]["clean"] if x.target_arrangement_id == "room-1-kitchen-a2"]
    assert a2 and all(f'href="/scenario/{sid}">{sid}</a>' in listed.text for sid in a2)
    assert "room-1-kitchen-a1-" not in listed.text


def test_filters_by_profile_room_mode_and_variant(http, records):
    page = http.get("/scenarios", params={"variant": RAW, "mode": "missing1", "profile": "lowreach"}).text
    ids = {s.scenario_id for s in records["scenarios"]["clean"] if s.mode == "missing1" and s.profile_id == "lowreach"}
    assert ids and all(f">{sid}</a>" in page for sid in ids)
    assert "placed5_correct</a>" not in page and "room-1-kitchen" not in page
    assert f"?variant={RAW}" in page
    page = http.get("/arrangements", params={"profile": "taxonomic", "room": "kitchen"}).text
    assert ">taxonomic-1-kitchen-a0</a>" in page and "lowreach-1" not in page


def test_unknown_ids_give_a_404_page_with_a_search_box(http):
    for url in ("/arrangement/nobody-kitchen-a9", "/scenario/nope", "/environment/nope", "/scenario/x?variant=reduced99",
                "/no/such/page"):
        page = http.get(url)
        assert page.status_code == 404, url
        assert '<form class="search big" action="/search"' in page.text
        assert "Traceback" not in page.text


# ------------------------------------------------------------------ predictions


def _predictions(dataset: Path, out: Path, right_share: float = 0.5) -> Path:
    """Predictions for every reduced40 scenario: the goal for about `right_share` of the objects,
    another surface of S+ for the rest."""
    rows = []
    for split in load_scenarios(dataset, REDUCED).values():
        for s in split:
            goal = {p.instance_id: p.surface_id for p in s.goal}
            for n, a in enumerate(s.actionable):
                wrong = next(x for x in s.surfaces if x != goal[a.instance_id])
                rows.append((s.scenario_id, a.instance_id, goal[a.instance_id] if (n % 2 == 0) else wrong))
    pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"]).to_parquet(out)
    return out


def test_predictions_colour_objects_and_show_the_scorers_numbers(mini_dataset, records, tmp_path):
    path = _predictions(mini_dataset, tmp_path / "predictions.parquet")
    report = score_predictions(mini_dataset, path, variant=REDUCED)
    scores = {s.scenario_id: s for s in report.scenarios}
    with Viewer(mini_dataset, "--predictions", str(path)) as v, httpx2.Client(base_url=v.url) as http:
        for s in records["scenarios"]["clean"][:6] + records["scenarios"]["errors"][:3]:
            page = http.get(f"/scenario/{s.scenario_id}").text
            score = scores[s.scenario_id]
            for metric in ("pa_mix", "pa_place", "pa_abs"):
                value = getattr(score, metric)
                shown = "–" if value is None else f"{value:.2f}"
                assert f"<span>{metric}</span><b>{shown}</b>" in page
            goal = drawn(section(page, "Goal"))
            right = sum("right" in marks for items in goal.values() for marks in items.values())
            wrong = sum("wrong" in marks for items in goal.values() for marks in items.values())
            assert right == score.correct_place + score.correct_abs
            assert right + wrong == len(s.actionable)
        raw = http.get(f"/scenario/{s.scenario_id}", params={"variant": RAW}).text
        assert "has no predictions for this scenario" in raw  # they predict reduced40


def test_predictions_refused_by_apor_score_are_refused_at_start_with_the_same_message(mini_dataset, tmp_path):
    good = _predictions(mini_dataset, tmp_path / "good.parquet")
    frame = pd.read_parquet(good)
    frame.loc[3, "surface_id"] = "moon.crater"
    frame = frame.drop(index=7)
    bad = tmp_path / "bad.parquet"
    frame.to_parquet(bad)
    scored = apor("score", str(bad), "--dataset", str(mini_dataset))
    viewed = apor("view", str(mini_dataset), "--port", "0", "--predictions", str(bad))
    assert scored.returncode == viewed.returncode == 1  # data invalid: predictions refused
    assert "surface_id outside the scenario's surfaces" in scored.stderr
    assert viewed.stderr == scored.stderr and viewed.stdout == ""


def test_a_folder_that_is_not_a_dataset_is_refused_at_start(tmp_path):
    (tmp_path / "empty").mkdir()
    run = apor("view", str(tmp_path / "empty"), "--port", "0")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.startswith(f"error: {tmp_path / 'empty' / 'manifest.json'}: missing; is ")


# ------------------------------------------------------------------ reviews


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"reviewer": "ann", "verdict": "plausible", "note": ""}, "arrangement_id"),
        ({"arrangement_id": "room-1-kitchen-a0", "verdict": "plausible"}, "reviewer"),
        ({"arrangement_id": "room-1-kitchen-a0", "reviewer": "  ", "verdict": "plausible"}, "reviewer"),
        ({"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "maybe"}, "verdict"),
        ({"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "unsure", "note": 3}, "note"),
        ({"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "unsure", "score": 1}, "score"),
        ({"arrangement_id": "nobody-kitchen-a7", "reviewer": "ann", "verdict": "unsure"}, "arrangement_id"),
        (["not", "an", "object"], "(body)"),
    ],
)
def test_a_malformed_review_is_refused_with_422_naming_the_field(http, body, field):
    answer = http.post("/api/reviews", json=body)
    assert answer.status_code == 422
    assert answer.json()["field"] == field and f"'{field}'" in answer.json()["error"]


def test_a_review_that_is_not_json_is_refused(http):
    answer = http.post("/api/reviews", content=b"{verdict: plausible", headers={"content-type": "application/json"})
    assert answer.status_code == 422 and answer.json()["field"] == "(body)"


def test_two_reviewers_at_once_lose_nothing_and_the_dataset_stays_valid(mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    ids = sorted(pq.read_table(dataset / "arrangements/raw.parquet").column("arrangement_id").to_pylist())
    sent = [(reviewer, a, ("plausible", "implausible", "unsure")[n % 3]) for reviewer in ("ann", "bob") for n, a in enumerate(ids)]
    # Two servers on one dataset (two reviewers, two processes), eight threads posting to each.
    with Viewer(dataset) as first, Viewer(dataset) as second:
        def post(item: tuple[str, str, str]) -> int:
            reviewer, arrangement_id, verdict = item
            body = {"arrangement_id": arrangement_id, "reviewer": reviewer, "verdict": verdict, "note": f"n {arrangement_id}"}
            return (first if reviewer == "ann" else second).post_review(body).status_code

        with ThreadPoolExecutor(16) as pool:
            statuses = list(pool.map(post, sent * 2))  # everything twice: append-only keeps both
        assert statuses == [201] * len(sent) * 2
        stored = httpx2.get(f"{first.url}api/reviews").json()
    assert sorted((r["reviewer"], r["arrangement_id"], r["verdict"]) for r in stored) == sorted(sent * 2)
    assert (dataset / "reviews" / "reviews.sqlite").is_file()
    assert validate_dataset(dataset) == []
    checked = apor("validate", str(dataset))
    assert checked.returncode == 0, checked.stdout[-2000:]
    # the fidelity report adds the reviews: both reviewers gave every arrangement the same verdict
    report = apor("fidelity", str(dataset), "--json", str(tmp_path / "fidelity.json"))
    assert report.returncode == 0, report.stderr
    assert "## Human reviews" in report.stdout
    reviews = json.loads((tmp_path / "fidelity.json").read_text())["reviews"]
    assert len(reviews) == 10 and all(r["reviewers"] == 2 and r["agreement"] == 1.0 for r in reviews.values())


def test_reviews_export_writes_the_stored_rows(mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    out = tmp_path / "reviews.parquet"
    refused = apor("reviews", "export", str(dataset), "--out", str(out))
    assert refused.returncode == 2 and "no reviews yet" in refused.stderr and not out.exists()
    assert "Human reviews" not in apor("fidelity", str(dataset)).stdout
    with Viewer(dataset) as v:
        for verdict in ("implausible", "plausible"):
            body = {"arrangement_id": "exclusionist-1-kitchen-a1", "reviewer": "cy", "verdict": verdict, "note": "shelf"}
            assert v.post_review(body).status_code == 201
        index = httpx2.get(v.url).text
    assert "<td>exclusionist</td>" in index and "100 %" in index  # the latest verdict counts
    run = apor("reviews", "export", str(dataset), "--out", str(out))
    assert run.returncode == 0, run.stderr
    table = pq.read_table(out)
    assert table.column_names == ["arrangement_id", "profile_id", "request_hash", "reviewer", "verdict", "note", "created_at"]
    rows = table.to_pylist()
    reviewed = read_arrangements(DatasetLayout.discover(dataset), RAW)
    assert {r["request_hash"] for r in rows} == {
        a.provenance.request_hash for a in reviewed if a.arrangement_id == "exclusionist-1-kitchen-a1"
    }
    assert [(r["arrangement_id"], r["profile_id"], r["reviewer"], r["verdict"], r["note"]) for r in rows] == [
        ("exclusionist-1-kitchen-a1", "exclusionist", "cy", "implausible", "shelf"),
        ("exclusionist-1-kitchen-a1", "exclusionist", "cy", "plausible", "shelf"),
    ]
    assert str(table.schema.field("created_at").type) == "timestamp[us, tz=UTC]"
    assert rows[0]["created_at"] <= rows[1]["created_at"]


def test_host_option_binds_the_address_given(mini_dataset):
    with Viewer(mini_dataset, "--host", "127.0.0.2") as v:
        assert v.url.startswith("http://127.0.0.2:")
        assert httpx2.get(v.url).status_code == 200


def test_browsing_writes_nothing_into_the_dataset(mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    before = sorted(p.relative_to(dataset) for p in dataset.rglob("*"))
    with Viewer(dataset) as v:
        for url in ("", "review?reviewer=ann", "arrangement/room-1-kitchen-a0"):
            assert httpx2.get(v.url + url).status_code == 200
    assert sorted(p.relative_to(dataset) for p in dataset.rglob("*")) == before


def test_a_review_that_cannot_be_stored_gets_503_naming_the_store(mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    (dataset / "reviews").write_text("a file where the reviews folder should be")
    with Viewer(dataset) as v:
        body = {"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "plausible"}
        answer = v.post_review(body)
        assert answer.status_code == 503 and "reviews/reviews.sqlite" in answer.json()["error"]
        assert httpx2.get(v.url).status_code == 200  # browsing goes on


@pytest.mark.parametrize(
    ("command", "damaged"),
    [("view", "environments.parquet"), ("view", "arrangements/raw.parquet"), ("view", "profiles.parquet"),
     ("fidelity", "arrangements/raw.parquet"), ("fidelity", "profiles.parquet")],  # what each reads
)
def test_a_damaged_parquet_file_is_one_line_naming_it(mini_dataset, tmp_path, command, damaged):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    (dataset / damaged).write_bytes(b"PAR1x")  # 5 bytes: no footer
    run = apor(command, str(dataset), *(["--port", "0"] if command == "view" else []))
    assert run.returncode == 2 and run.stdout == "" and "Traceback" not in run.stderr, run.stdout[-2000:]
    assert run.stderr.startswith(f"error: {dataset / damaged}: not a readable Parquet file (")
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_damaged_review_store_is_one_line_and_the_viewer_shows_it(mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    store = dataset / "reviews" / "reviews.sqlite"
    store.parent.mkdir()
    store.write_text("garbage")
    expected = f"error: {store}: the review store is damaged ("
    for args in (("fidelity", str(dataset), "--json", str(tmp_path / "f.json")),
                 ("reviews", "export", str(dataset), "--out", str(tmp_path / "r.parquet"))):
        run = apor(*args)
        assert run.returncode == 2 and run.stdout == "" and "Traceback" not in run.stderr, run.stderr[-2000:]
        assert run.stderr.startswith(expected) and f"mv {store} {store}.damaged" in run.stderr
        assert len(run.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "f.json").exists() and not (tmp_path / "r.parquet").exists()
    with Viewer(dataset) as v:
        for path in ("", "review?reviewer=ann"):
            page = httpx2.get(v.url + path)
            assert page.status_code == 503 and html.escape(f"{store}: the review store is damaged") in page.text
        listed = httpx2.get(f"{v.url}api/reviews")
        assert listed.status_code == 503 and listed.json()["error"].startswith(f"{store}: the review store is damaged")
        body = {"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "plausible"}
        assert v.post_review(body).status_code == 503
        assert httpx2.get(f"{v.url}arrangement/room-1-kitchen-a0").status_code == 200  # browsing goes on
    assert store.read_text() == "garbage"


def test_reviews_of_arrangements_a_rerun_regenerated_are_stale(tmp_path):
    """A rerun of the dataset name with other settings (max_tokens: every request differs) carries
    reviews/ over; the old verdicts are then stale: left out of the summary and the export, counted."""
    dataset = build_mini_dataset(tmp_path / "project")
    with Viewer(dataset) as v:
        for arrangement_id in ("room-1-kitchen-a0", "room-1-kitchen-a1"):
            body = {"arrangement_id": arrangement_id, "reviewer": "ann", "verdict": "plausible"}
            assert v.post_review(body).status_code == 201
    assert "## Human reviews" in apor("fidelity", str(dataset)).stdout

    mini = tmp_path / "project" / "configs/mini.yaml"
    mini.write_text(mini.read_text().replace("max_tokens: 400", "max_tokens: 399"))
    build_mini_dataset(tmp_path / "project", copy=False)
    assert (dataset / "reviews" / "reviews.sqlite").is_file()  # carried over by the re-export

    out = tmp_path / "reviews.parquet"
    exported = apor("reviews", "export", str(dataset), "--out", str(out))
    assert exported.returncode == 0, exported.stderr
    assert exported.stdout.startswith("0 review(s)") and "2 stale review(s) left out" in exported.stdout
    assert pq.read_table(out).num_rows == 0
    report = apor("fidelity", str(dataset), "--json", str(tmp_path / "f.json"))
    assert report.returncode == 0, report.stderr
    assert "Not counted: 2 stale review(s)" in report.stdout and "| Room |" not in report.stdout.split("## Human reviews")[1]
    written = json.loads((tmp_path / "f.json").read_text())
    assert written["reviews"] == {} and written["stale_reviews"] == 2
    with Viewer(dataset) as v:
        assert "Not counted: 2 stale review(s)" in httpx2.get(v.url).text
        assert "room-1-kitchen-a0" in httpx2.get(f"{v.url}review?reviewer=ann&profile=room").text  # to review again
