"""`apor view` against hostile clients and a dataset that changes under it, over real sockets to a
real `apor view` process: cross-origin writes and foreign Host headers (CSRF, DNS rebinding), Host
ports that are not ASCII digits, framing (clickjacking), a chart that is a symbolic or hard link
out of the dataset, hundreds of half-open connections with few file descriptors, oversized and
deeply nested or duplicate-key bodies, a malformed fidelity section, bad --port / --host, a
dataset replaced or deleted while served, ids with `/` and bidi controls."""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx2
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from apor.reviews import ReviewStore
from support.view_fixtures import TOKEN_HEADER, Viewer, copy_dataset, page_token

BODY = {"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "plausible", "note": ""}


@pytest.fixture
def dataset(mini_dataset: Path, tmp_path: Path) -> Path:
    return copy_dataset(mini_dataset, tmp_path / "dataset")


def apor(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=timeout)


def stored(dataset: Path) -> list:
    return ReviewStore(dataset / "reviews" / "reviews.sqlite").reviews()


def raw_request(url: str, data: bytes, timeout: float = 60) -> bytes:
    """Send `data` on a fresh connection (and nothing more) and return all that comes back
    until the server closes it."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=timeout) as sock:
        sock.sendall(data)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
        return answer


def rewrite_column(path: Path, column: str, change: dict[str, str]) -> None:
    """Replace values of one string column of a Parquet file (schema and metadata kept)."""
    table = pq.read_table(path)
    values = [change.get(v, v) for v in table.column(column).to_pylist()]
    at = table.schema.get_field_index(column)
    pq.write_table(table.set_column(at, table.schema.field(at), pa.array(values, table.schema.field(at).type)), path)


# ------------------------------------------------------------------ item 2: CSRF, rebinding, symlinks


@pytest.mark.parametrize(
    "headers",
    [
        {"content-type": "text/plain"},  # what a plain HTML form or a no-cors fetch sends, no preflight
        {"content-type": "text/plain", "origin": "https://evil.example"},
        {"content-type": "application/json", "origin": "https://evil.example", "with-token": "yes"},
        {"content-type": "application/json", "sec-fetch-site": "cross-site", "with-token": "yes"},
        {"content-type": "application/json"},  # no token
        {"content-type": "application/json", TOKEN_HEADER: "0" * 43},  # a wrong one
    ],
    ids=["form", "form-with-origin", "foreign-origin", "cross-site", "no-token", "wrong-token"],
)
def test_a_review_from_anything_but_the_viewers_page_is_refused(dataset, headers):
    with Viewer(dataset) as v:
        if headers.pop("with-token", None):
            headers[TOKEN_HEADER] = v.token()
        answer = httpx2.post(f"{v.url}api/reviews", content=json.dumps(BODY), headers=headers)
        assert answer.status_code in (403, 415), answer.text
        assert "error" in answer.json()
        # the page's own request (same origin, its token) is taken
        own = v.post_review(BODY, origin=v.url.rstrip("/"), **{"sec-fetch-site": "same-origin"})
        assert own.status_code == 201, own.text
    assert [(r.arrangement_id, r.reviewer) for r in stored(dataset)] == [("room-1-kitchen-a0", "ann")]


def test_the_write_token_is_per_process(dataset):
    with Viewer(dataset) as first, Viewer(dataset) as second:
        assert first.token() and second.token() and first.token() != second.token()
        stolen = httpx2.post(f"{second.url}api/reviews", json=BODY, headers={TOKEN_HEADER: first.token()})
        assert stolen.status_code == 403
    assert stored(dataset) == []


def test_a_foreign_host_header_is_refused(mini_dataset):
    with Viewer(mini_dataset) as v:
        port = urlsplit(v.url).port
        for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1:{port + 1}", f"127.0.0.2:{port}", ""):
            for path in ("", "api/reviews", "arrangement/room-1-kitchen-a0"):
                answer = httpx2.get(v.url + path, headers={"host": host})
                assert answer.status_code == 400, (host, path)
                assert "room-1-kitchen" not in answer.text
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
            assert httpx2.get(v.url, headers={"host": host}).status_code == 200, host


def link_chart(dataset: Path, target: Path, kind: str) -> None:
    """Put a symbolic or a hard link to `target` in place of the dataset's fidelity.png."""
    chart = dataset / "fidelity.png"
    chart.unlink()
    (chart.symlink_to if kind == "symbolic" else chart.hardlink_to)(target)


def secret_file(tmp_path: Path) -> Path:
    """A PNG-looking file outside the dataset (on its filesystem: a hard link to it can be made)."""
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"\x89PNG not yours")
    return secret


@pytest.mark.parametrize("kind", ["symbolic", "hard"])
def test_a_chart_that_links_outside_the_dataset_is_not_served(dataset, tmp_path, kind):
    link_chart(dataset, secret_file(tmp_path), kind)
    with Viewer(dataset) as v:
        assert httpx2.get(f"{v.url}fidelity/fidelity.png").status_code == 404
        assert 'src="/fidelity/fidelity.png"' not in httpx2.get(v.url).text


@pytest.mark.parametrize("kind", ["symbolic", "hard"])
def test_a_chart_replaced_by_a_link_while_served_is_not_served(dataset, tmp_path, kind):
    """Served only with the bytes the manifest lists (sha256), checked on each request."""
    listed = (dataset / "fidelity.png").read_bytes()
    with Viewer(dataset) as v:
        served = httpx2.get(f"{v.url}fidelity/fidelity.png")
        assert served.status_code == 200 and served.content == listed
        link_chart(dataset, secret_file(tmp_path), kind)
        answer = httpx2.get(f"{v.url}fidelity/fidelity.png")
        assert answer.status_code == 404 and b"not yours" not in answer.content


def test_a_host_header_whose_port_is_not_ascii_digits_is_a_400_not_a_500(mini_dataset):
    """`²` and `¹` (bytes 0xb2, 0xb9: latin-1, as a Host header is read) are digits to
    str.isdigit but not to int(); so are thousands of ASCII digits; 65536 is past the last port."""
    with Viewer(mini_dataset) as v:
        port = str(urlsplit(v.url).port).encode()
        for host in (b"127.0.0.1:\xb2", b"[::1]:\xb9", b"127.0.0.1:" + port + b"\xb2", b"127.0.0.1:" + b"9" * 5000,
                     b"127.0.0.1:65536", b"127.0.0.1:+" + port):
            answer = raw_request(v.url, b"GET / HTTP/1.1\r\nHost: " + host + b"\r\nConnection: close\r\n\r\n")
            assert answer.startswith(b"HTTP/1.1 400 "), (host[:40], answer[:300])
        assert httpx2.get(v.url).status_code == 200
    assert "Traceback" not in v.stderr and "Exception" not in v.stderr, v.stderr[-3000:]


def test_every_response_refuses_to_be_framed(dataset):
    """Clickjacking: pages, the chart, static files, redirects and every error say no page may frame them."""
    with Viewer(dataset) as v:
        answers = {path: httpx2.get(v.url + path) for path in (
            "", "review", "review?reviewer=ann", "arrangement/room-1-kitchen-a0", "fidelity/fidelity.png",
            "static/app.css", "static/review.js", "api/reviews", "search?q=room-1-kitchen-a0",
            "no-such-page", "static/no-such.css", "arrangement/no-such-arrangement")}
        answers["a foreign Host"] = httpx2.get(v.url, headers={"host": "evil.example"})
        answers["a review without a token"] = httpx2.post(f"{v.url}api/reviews", json=BODY)
        answers["PUT on /api/reviews"] = httpx2.request("PUT", f"{v.url}api/reviews")
    assert {a.status_code for a in answers.values()} >= {200, 303, 400, 403, 404, 405}
    for what, answer in answers.items():
        assert answer.headers.get_list("x-frame-options") == ["DENY"], what
        assert answer.headers.get_list("content-security-policy") == ["frame-ancestors 'none'"], what


# ------------------------------------------------------------------ item 5: many open connections


def _few_descriptors() -> None:
    """In the child: 512 open files at most (a `ulimit -n 1024` scaled down)."""
    resource.setrlimit(resource.RLIMIT_NOFILE, (512, 512))


def _open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def test_hundreds_of_half_sent_requests_neither_stop_nor_wedge_the_viewer(mini_dataset):
    with Viewer(mini_dataset, preexec_fn=_few_descriptors) as v:
        parts = urlsplit(v.url)
        half = f"GET / HTTP/1.1\r\nHost: {parts.netloc}\r\n".encode()  # a request line, one header, no end
        clients = []
        try:
            for _ in range(600):  # more than the viewer has descriptors for
                sock = socket.create_connection((parts.hostname, parts.port), timeout=60)
                sock.sendall(half)
                clients.append(sock)
            # others are still answered while every one of those is open
            for path in ("", "arrangement/room-1-kitchen-a0", "api/reviews"):
                assert httpx2.get(v.url + path, timeout=60).status_code == 200, path
            assert v.proc.poll() is None
        finally:
            for sock in clients:
                sock.close()
        # the clients left: the viewer closes its side (no connection left in CLOSE-WAIT)
        deadline = time.monotonic() + 60
        while _open_fds(v.proc.pid) > 32 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _open_fds(v.proc.pid) <= 32
        assert httpx2.get(v.url, timeout=60).status_code == 200 and v.proc.poll() is None
    assert "Too many open files" not in v.stderr and "Traceback" not in v.stderr


def test_a_request_whose_headers_never_end_is_closed(mini_dataset):
    with Viewer(mini_dataset) as v:
        parts = urlsplit(v.url)
        with socket.create_connection((parts.hostname, parts.port), timeout=120) as sock:
            sock.sendall(f"GET / HTTP/1.1\r\nHost: {parts.netloc}\r\n".encode())
            assert sock.recv(1024) == b""  # closed by the viewer, not by the 120 s of this socket


# ------------------------------------------------------------------ item 6: body size


def test_a_body_past_the_limit_is_refused_before_it_is_all_sent(dataset):
    with Viewer(dataset) as v:
        netloc = urlsplit(v.url).netloc
        head = f"POST /api/reviews HTTP/1.1\r\nHost: {netloc}\r\nContent-Type: application/json\r\n{TOKEN_HEADER}: {v.token()}\r\n"
        declared = raw_request(v.url, f"{head}Content-Length: 800000000\r\n\r\n".encode() + b"[" * 1000)
        assert declared.startswith(b"HTTP/1.1 413 "), declared[:200]
        chunk = b"2000\r\n" + b" " * 0x2000 + b"\r\n"  # 8 kB chunks, the body never ends
        chunked = raw_request(v.url, f"{head}Transfer-Encoding: chunked\r\n\r\n".encode() + chunk * 3)
        assert chunked.startswith(b"HTTP/1.1 413 "), chunked[:200]
        assert b"16384" in chunked  # says the limit
        assert v.post_review(BODY).status_code == 201  # the viewer goes on
    assert len(stored(dataset)) == 1


# ------------------------------------------------------------------ items 9 and 14: bodies, stats, options


def test_a_deeply_nested_body_is_a_422(mini_dataset):
    with Viewer(mini_dataset) as v:
        token = v.token()
        for body in (b"[" * 10_000, b'{"a":' * 2500 + b"1" + b"}" * 2500):
            answer = httpx2.post(f"{v.url}api/reviews", content=body,
                                 headers={"content-type": "application/json", TOKEN_HEADER: token})
            assert answer.status_code == 422, answer.text[:200]
            assert answer.json()["field"] == "(body)" and "nested" in answer.json()["error"]
        assert "RecursionError" not in v.stderr


def test_a_body_that_repeats_a_key_is_refused(dataset):
    body = '{"arrangement_id": "room-1-kitchen-a0", "reviewer": "ann", "verdict": "plausible", "verdict": "implausible"}'
    with Viewer(dataset) as v:
        answer = httpx2.post(f"{v.url}api/reviews", content=body,
                             headers={"content-type": "application/json", TOKEN_HEADER: v.token()})
        assert answer.status_code == 422 and answer.json()["field"] == "verdict", answer.text
        assert "more than once" in answer.json()["error"]
    assert stored(dataset) == []


def test_a_reviewer_name_with_invisible_or_control_characters_is_a_422_and_one_person_is_one_reviewer(dataset):
    """The record's own rules (models.ReviewerName): the API refuses what the store would skip."""
    review = {"arrangement_id": "room-1-kitchen-a0", "verdict": "plausible", "note": ""}
    with Viewer(dataset) as v:
        for name in ("alice\u200b", "al\x00ice", "\x1b[31malice"):
            answer = v.post_review({**review, "reviewer": name})
            assert answer.status_code == 422 and answer.json()["field"] == "reviewer", answer.text
        answer = v.post_review({**review, "reviewer": "\uff41lice ", "note": "bad\x07bell"})
        assert answer.status_code == 422 and answer.json()["field"] == "note", answer.text
        answer = v.post_review({**review, "reviewer": "\uff41lice "})  # a fullwidth a, a trailing space
        assert answer.status_code == 201 and answer.json()["reviewer"] == "alice", answer.text
    assert [r.reviewer for r in stored(dataset)] == ["alice"]


@pytest.mark.parametrize(
    "fidelity",
    ["a string", [1, 2], {"profiles": 5}, {"profiles": {"p": {"name": "x"}}},
     "keep-but-break-signatures"],
)
def test_a_malformed_fidelity_section_leaves_the_index_readable(dataset, fidelity):
    stats = json.loads((dataset / "stats.json").read_text())
    if fidelity == "keep-but-break-signatures":
        profile = next(iter(stats["fidelity"]["profiles"].values()))
        profile["signatures_passed"], profile["signatures"] = "many", [{"name": "x"}]
        fidelity = stats["fidelity"]
    stats["fidelity"] = fidelity
    (dataset / "stats.json").write_text(json.dumps(stats))
    with Viewer(dataset) as v:
        page = httpx2.get(v.url)
        assert page.status_code == 200, page.text[-500:]
        assert "fidelity report in stats.json is unreadable" in page.text
        assert "<h2>Human reviews</h2>" in page.text  # the rest of the index is there


@pytest.mark.parametrize(
    ("option", "message"),
    [(("--port", "70000"), "--port 70000: must be 0 to 65535"), (("--port", "-1"), "--port -1: must be 0 to 65535"),
     (("--host", ""), "--host '': empty")],
)
def test_a_bad_port_or_host_is_one_line_and_exit_2(mini_dataset, option, message):
    run = apor("view", str(mini_dataset), *option, timeout=60)
    assert run.returncode == 2 and run.stdout == "", run.stderr[-2000:]
    assert run.stderr.startswith(f"error: {message}") and len(run.stderr.strip().splitlines()) == 1


def test_a_non_loopback_address_warns_that_reviews_are_open_to_anyone(mini_dataset):
    with Viewer(mini_dataset, "--host", "0.0.0.0") as v:
        port = urlsplit(v.url).port
        assert httpx2.get(f"http://127.0.0.1:{port}/").status_code == 200
    assert v.stderr.startswith("warning: ") and "unauthenticated" in v.stderr and "0.0.0.0" in v.stderr
    with Viewer(mini_dataset) as loopback:
        pass
    assert "warning" not in loopback.stderr


# ------------------------------------------------------------------ item 10: a dataset changing under the viewer


def test_a_dataset_replaced_while_served_is_said_and_takes_no_reviews(dataset, mini_dataset, tmp_path):
    with Viewer(dataset) as v:
        token = v.token()
        assert v.post_review(BODY).status_code == 201
        # what `apor run` does to the folder: a new export swapped in under the same name
        fresh = copy_dataset(mini_dataset, tmp_path / "fresh")
        shutil.copytree(dataset / "reviews", fresh / "reviews")
        dataset.rename(tmp_path / "old")
        fresh.rename(dataset)
        answer = httpx2.post(f"{v.url}api/reviews", json=BODY, headers={TOKEN_HEADER: token})
        assert answer.status_code == 409 and "restart" in answer.json()["error"], answer.text
        page = httpx2.get(v.url)
        assert "changed on disk" in page.text and 'class="banner' in page.text
    assert len(stored(dataset)) == 1


def test_a_dataset_deleted_while_served_is_said_and_never_recreated(dataset):
    with Viewer(dataset) as v:
        token = v.token()
        shutil.rmtree(dataset)
        answer = httpx2.post(f"{v.url}api/reviews", json=BODY, headers={TOKEN_HEADER: token})
        assert answer.status_code == 410 and "gone" in answer.json()["error"], answer.text
        for path in ("", "arrangement/room-1-kitchen-a0", "review?reviewer=ann", "api/reviews"):
            assert httpx2.get(v.url + path).status_code == 410, path
    assert not dataset.exists()


# ------------------------------------------------------------------ item 14: ids in links, bidi controls


def test_an_id_with_a_slash_links_to_its_page(dataset):
    path = dataset / "scenarios" / "raw" / "clean.parquet"
    first = pq.read_table(path, columns=["scenario_id"]).column("scenario_id")[0].as_py()
    odd = "odd/id?x=1#y %"
    rewrite_column(path, "scenario_id", {first: odd})
    with Viewer(dataset) as v:
        listed = httpx2.get(f"{v.url}scenarios", params={"variant": "raw"}).text
        link = "/scenario/odd%2Fid%3Fx%3D1%23y%20%25?variant=raw"
        assert f'href="{link}"' in listed
        page = httpx2.get(v.url.rstrip("/") + link)
        assert page.status_code == 200 and "<code>odd/id?x=1#y %</code>" in page.text
        hop = httpx2.get(f"{v.url}search", params={"q": odd})
        assert hop.status_code == 303 and httpx2.get(v.url.rstrip("/") + hop.headers["location"]).status_code == 200


BIDI = re.compile("[\u202a-\u202e\u2066-\u2069\u200e\u200f\u061c]")


def unisolated(html: str) -> list[str]:
    """Bidi controls of `html` outside a first-strong isolate (U+2068 ... U+2069)."""
    return BIDI.findall(re.sub("\u2068[^\u2068\u2069]*\u2069", "", html))


def test_bidi_controls_from_the_dataset_are_isolated(dataset):
    name = pq.read_table(dataset / "profiles.parquet").column("name")[0].as_py()
    rewrite_column(dataset / "profiles.parquet", "name", {name: f"{name}\u202e evil"})
    path = dataset / "scenarios" / "raw" / "clean.parquet"
    first = pq.read_table(path, columns=["scenario_id"]).column("scenario_id")[0].as_py()
    rewrite_column(path, "scenario_id", {first: "\u2067x\u202ey"})
    with Viewer(dataset) as v:
        index = httpx2.get(v.url).text
        assert f"{name}\u202e evil" in index and unisolated(index) == []
        listed = httpx2.get(f"{v.url}scenarios", params={"variant": "raw"}).text
        assert "x\u202ey" in listed and unisolated(listed) == []
