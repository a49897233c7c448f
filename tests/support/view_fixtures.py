"""For the viewer's tests: a mini dataset generated against the test server (no LLM), `apor view`
run as a real server process, and the room drawing read back from the HTML."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections import defaultdict
from html.parser import HTMLParser
from pathlib import Path

import httpx2
from support.fault_server import FaultConfig, FaultServer
from support.project_copy import copy_project

#: The header review.js sends the page's write token in (the contract of apor.view.guard).
TOKEN_HEADER = "X-APOR-Token"


def build_mini_dataset(dest: Path, copy: bool = True) -> Path:
    """`apor run` of the mini preset against the fault-free test server; the dataset folder.
    Without `copy`, `dest` is a project copied before (its config perhaps edited since): run it again."""
    project = copy_project(dest) if copy else dest
    mini = project / "configs/mini.yaml"
    if copy:
        mini.write_text(mini.read_text().replace("llm:\n", "llm:\n  dialect: json_schema\n"))
    with FaultServer(FaultConfig()) as server:
        env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        env.pop("APOR_LLM_API_KEY", None)
        run = subprocess.run(
            [sys.executable, "-m", "apor", "run", "--config", str(mini), "--no-progress"],
            env=env, capture_output=True, text=True, timeout=600,
        )
    assert run.returncode == 0, run.stderr[-3000:]
    return project / "datasets" / "apor-mini"


def copy_dataset(dataset: Path, dest: Path) -> Path:
    shutil.copytree(dataset, dest)
    return dest


class Viewer:
    """`apor view DATASET --port 0 ...` in a child process; `url` is what it printed, `stderr` what
    it wrote there (once stopped). Stops itself at the end of the `with` block; `popen` goes to
    subprocess.Popen (e.g. a preexec_fn lowering its limits)."""

    def __init__(self, dataset: Path, *args: str, **popen: object):
        self.cmd = [sys.executable, "-m", "apor", "view", str(dataset), "--port", "0", *args]
        self.popen = popen
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.stderr = ""
        self._token = ""

    def __enter__(self) -> Viewer:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **self.popen)
        self.url = self.proc.stdout.readline().strip()
        if not self.url:
            self.proc.wait(timeout=60)
            raise AssertionError(f"apor view did not start: {self.proc.stderr.read()[-3000:]}")
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=30)
        self.stderr = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()

    def token(self) -> str:
        """The write token the viewer's pages carry (review.js sends it back with each review)."""
        self._token = self._token or page_token(httpx2.get(self.url, timeout=60).text)
        return self._token

    def post_review(self, body: object, **headers: str) -> httpx2.Response:
        """POST /api/reviews as the viewer's own page does: JSON with the page's token."""
        return httpx2.post(f"{self.url}api/reviews", json=body, headers={TOKEN_HEADER: self.token(), **headers}, timeout=60)


def page_token(html: str) -> str:
    """The write token in a page of the viewer ("" when it carries none)."""
    found = re.search(r'<meta name="apor-token" content="([^"]+)">', html)
    return found.group(1) if found else ""


class _Drawing(HTMLParser):
    """Collects, per `data-surface` element, the `data-instance` chips inside it (with their classes)."""

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[tuple[str, str | None]] = []
        self.on: dict[str, dict[str, set[str]]] = defaultdict(dict)

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = dict(attrs)
        surface = a.get("data-surface")
        if surface is None and self.stack:
            surface = self.stack[-1][1]
        if tag not in ("input", "br", "img", "meta", "link"):
            self.stack.append((tag, surface))
        if "data-instance" in a and surface is not None and "obj" in (a.get("class") or "").split():
            self.on[surface][a["data-instance"]] = set((a.get("class") or "").split())

    def handle_endtag(self, tag: str) -> None:
        while self.stack:
            if self.stack.pop()[0] == tag:
                break


def drawn(html: str) -> dict[str, dict[str, set[str]]]:
    """{surface_id or "UNPLACED": {instance_id: CSS classes}} of every room drawing in `html`."""
    parser = _Drawing()
    parser.feed(html)
    return dict(parser.on)


def section(html: str, heading: str) -> str:
    """The HTML from the <h2> starting with `heading` to the next <h2>."""
    start = html.index(f"<h2>{heading}")
    end = html.find("<h2>", start + 4)
    return html[start : end if end >= 0 else len(html)]
