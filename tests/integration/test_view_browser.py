"""`apor view` in a real browser: Debian's Chromium, headless, driven by Playwright (pointed at the
system binary; no browser download). Opens the index, follows links to an environment, an
arrangement and a scenario, reviews an arrangement through the page, and checks the stored row
and `apor reviews export`; a foreign page that frames the review page gets no review page."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from apor.reviews import ReviewStore
from support.view_fixtures import Viewer, copy_dataset

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Chromium: apt-get install chromium (.ci/run does)")


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


def test_browse_then_review_through_the_page(browser, mini_dataset, tmp_path):
    dataset = copy_dataset(mini_dataset, tmp_path / "dataset")
    with Viewer(dataset) as viewer:
        page = browser.new_page()
        requested: list[str] = []
        page.on("request", lambda r: requested.append(r.url))
        page.goto(viewer.url)
        assert page.locator("h1").inner_text() == "apor-mini"

        # index -> a user's arrangements -> one arrangement -> its environment
        page.get_by_role("link", name="lowreach-1", exact=True).click()
        page.get_by_role("link", name="lowreach-1-kitchen-a2", exact=True).click()
        assert page.url.endswith("/arrangement/lowreach-1-kitchen-a2")
        placements = pq.read_table(dataset / "arrangements/raw.parquet").to_pylist()
        target = next(a for a in placements if a["arrangement_id"] == "lowreach-1-kitchen-a2")
        for p in target["placements"]:
            chip = page.locator(f'[data-surface="{p["surface_id"]}"] [data-instance="{p["instance_id"]}"]')
            assert chip.count() == 1 and chip.is_visible()
        page.get_by_role("link", name="lowreach-1-kitchen", exact=True).first.click()
        assert page.url.endswith("/environment/lowreach-1-kitchen")
        assert page.locator(".piece").count() == len(
            next(e for e in pq.read_table(dataset / "environments.parquet").to_pylist() if e["env_id"] == "lowreach-1-kitchen")["furniture_ids"]
        )

        # back to the arrangement, then one of its scenarios with an injected error
        page.go_back()
        page.get_by_role("link", name="placed5_err1").first.click()
        assert "/scenario/lowreach-1-kitchen-a2-placed5_err1" in page.url
        assert page.locator(".obj.error").count() == 1
        assert page.locator("table.actionable tbody tr").count() > 0

        # review mode: name, then the first arrangement; mark it and move on
        page.get_by_role("link", name="review", exact=True).click()
        page.get_by_label("your name").fill("Ada")
        page.get_by_role("button", name="start").click()
        form = page.locator("#review-form")
        first = form.get_attribute("data-arrangement")
        assert page.locator(".persona").is_visible()
        page.get_by_label("implausible").check()
        page.get_by_label("note (optional)").fill("the mug sits on a high shelf")
        page.get_by_role("button", name="save and next").click()
        page.wait_for_function(f"document.querySelector('#review-form')?.dataset.arrangement !== '{first}'")
        assert page.locator("#review-form").get_attribute("data-arrangement") != first
        assert "1 reviewed" in page.locator("h1").inner_text()

        # nothing came from anywhere but the viewer
        assert requested and all(url.startswith(viewer.url) for url in requested)
        page.close()

    stored = ReviewStore(dataset / "reviews" / "reviews.sqlite").reviews()
    assert [(r.arrangement_id, r.reviewer, r.verdict, r.note) for r in stored] == [
        (first, "Ada", "implausible", "the mug sits on a high shelf")
    ]
    assert stored[0].profile_id == first.split("-")[0]
    out = tmp_path / "reviews.parquet"
    run = subprocess.run([sys.executable, "-m", "apor", "reviews", "export", str(dataset), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    rows = pq.read_table(out).to_pylist()
    assert len(rows) == 1
    assert {k: rows[0][k] for k in ("arrangement_id", "profile_id", "reviewer", "verdict", "note")} == {
        "arrangement_id": first, "profile_id": stored[0].profile_id, "reviewer": "Ada", "verdict": "implausible",
        "note": "the mug sits on a high shelf",
    }
    assert rows[0]["created_at"] == stored[0].created_at


@contextmanager
def foreign_site(html: str) -> Iterator[str]:
    """Another site on 127.0.0.1 (its own port, so another origin) serving `html` at every path; its URL."""

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = html.encode()
            self.send_response(200)
            self.send_header("content-type", "text/html; charset=utf-8")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass  # the test's output is the assertions

    server = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def test_a_foreign_page_cannot_frame_the_review_page(browser, mini_dataset):
    """Clickjacking: a page of another origin frames /review?reviewer=... under a decoy; the
    browser refuses to show the viewer in it, so there is no form to click "save" on."""
    with Viewer(mini_dataset) as viewer:
        framed = f"{viewer.url}review?reviewer=mallory"
        page = browser.new_page()
        responses: list[int] = []
        page.on("response", lambda r: responses.append(r.status) if r.url == framed else None)
        with foreign_site(f'<h1>win a prize</h1><iframe name="victim" src="{framed}" width="900" height="700"></iframe>') as site:
            page.goto(site)  # returns once the page and its frame have loaded (or been refused)
            victim = page.frame(name="victim")
            assert victim is not None
            assert responses == [200]  # the viewer answered; the browser did not show it
            assert victim.url.startswith("chrome-error://")  # Chromium's page for a refused frame
            assert victim.locator("#review-form").count() == 0
            assert victim.locator('meta[name="apor-token"]').count() == 0
        # the same page opened on its own is the review page
        page.goto(framed)
        assert page.locator("#review-form").count() == 1
        page.close()
