"""Generation throughput: the pipeline against a bare request loop, on the same server, in one run.

    python bench/bench_generation.py overhead      # paper scale (900 arrangements), instant test server
    python bench/bench_generation.py utilisation   # a few arrangements on the embedded llama.cpp server
    python bench/bench_generation.py gpu-sim       # paper scale, simulated GPU server: adaptive vs fixed limits

overhead: the full stage 3 (prompts, schema, validation, cache writes, concurrency) for the
paper-scale config against the fault-free instant test server on 127.0.0.1, versus a bare
httpx2 loop replaying exactly the same request bodies at the same concurrency. Prints both wall
times, their ratio, and our client-side time per request. Aim: paper scale under 60 s.

utilisation: completion tokens/s through the pipeline divided by completion tokens/s of a bare
loop sending the same requests to the same embedded server, one environment (its arrangements
follow each other: one request in flight). Aim: >= 0.95.

gpu-sim: paper-scale stage 3 against a simulated continuous-batching GPU server on 127.0.0.1
(tests/support/batching_server.py: C completion tokens/s in all, S per request), with the default
settings (adaptive in-flight limit) and with each fixed concurrency of 4, 16, 64, 256. Prints
the tokens/s of each, the defaults over the best fixed one (aim >= 0.8) and the share of the
server's capacity used; then the same with the overload mode (HTTP 429 + Retry-After above
N = 32 decoding): the defaults over a fixed 32 (aim >= 0.8), and their failed requests (aim 0);
then against the same server listening with a backlog of 5 (its accept queue overflows when
slow start opens dozens of connections at once): the defaults over a fixed 256 (aim >= 0.8).
Every run must produce the same arrangements (answers do not depend on the concurrency).

The embedded engine's own figures (the mini preset's stage 3 against the previous engine, where
a request's time goes) are bench/bench_embedded.py's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import sqlite3
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.batching_server import batching_server_process  # noqa: E402
from support.fault_server import FaultConfig, FaultServer  # noqa: E402
from support.project_copy import copy_project  # noqa: E402

from apor.config import LLMSettings, RunConfig, load_config  # noqa: E402
from apor.llm.dialects import wire_body  # noqa: E402
from apor.llm.embedded import EmbeddedServer  # noqa: E402
from apor.runner import generate  # noqa: E402


def fresh_config(preset: str, **llm: object) -> RunConfig:
    project = copy_project(Path(tempfile.mkdtemp(prefix="apor-bench-")))
    config = load_config(project / "configs" / preset)
    return config.model_copy(update={"llm": config.llm.model_copy(update=llm)})


def sent_bodies(config: RunConfig, dialect: str) -> list[dict]:
    """The wire bodies the pipeline sent, rebuilt from its cache (which stores each request's
    identity), so the bare loop replays exactly the same work."""
    with sqlite3.connect(config.path("cache")) as db:
        identities = [json.loads(r) for (r,) in db.execute("SELECT request FROM answers ORDER BY rowid")]
    return [wire_body(dialect, **identity) for identity in identities]


async def bare_loop(url: str, bodies: list[dict], concurrency: int, headers: dict | None = None) -> tuple[float, int]:
    """Send every body with plain httpx2 at `concurrency`; (wall seconds, completion tokens)."""
    queue = list(bodies)
    tokens = 0

    async def worker(client: httpx2.AsyncClient) -> None:
        nonlocal tokens
        while queue:
            body = queue.pop(0)  # in the pipeline's order
            response = await client.post(f"{url}/chat/completions", json=body)
            response.raise_for_status()
            tokens += response.json().get("usage", {}).get("completion_tokens", 0)

    start = time.perf_counter()
    async with httpx2.AsyncClient(timeout=600, headers=headers) as client:
        await asyncio.gather(*(worker(client) for _ in range(concurrency)))
    return time.perf_counter() - start, tokens


def overhead() -> None:
    with FaultServer(FaultConfig.instant()) as server:
        # A fixed 4 in flight, so the bare loop can replay the bodies at the same concurrency.
        config = fresh_config("apor.yaml", base_urls=[server.url], model=server.model, dialect="json_schema",
                              concurrency=4)
        start = time.perf_counter()
        result = generate(config, progress=False).result
        ours = time.perf_counter() - start
        n_requests = server.stats.completions
        bodies = sent_bodies(config, "json_schema")
        bare, _ = asyncio.run(bare_loop(server.url, bodies, config.llm.concurrency))
    n = len(result.arrangements) + len(result.failures)
    print(f"paper-scale generation: {n} arrangements, {n_requests} requests, instant server on 127.0.0.1")
    print(f"  pipeline wall time        {ours:8.2f} s   (aim < 60 s)")
    print(f"  bare httpx2 loop, same bodies {bare:5.2f} s")
    print(f"  ratio pipeline / bare     {ours / bare:8.2f}")
    print(f"  client-side time/request  {(ours - bare) / max(n_requests, 1) * 1000:8.2f} ms (pipeline minus bare, per request)")


def embedded_config(server: EmbeddedServer, arrangements: int, seed_offset: int = 0) -> RunConfig:
    """The mini preset on `server`, cut to one kitchen of the `room` profile: `arrangements` in a
    row, no re-prompt or restart."""
    config = fresh_config("mini.yaml", base_urls=server.base_urls, model=server.model, dialect="json_schema",
                          concurrency=1)
    return config.model_copy(update={"seed": config.seed + seed_offset, "profiles": ["room"], "generation":
                             config.generation.model_copy(update={"arrangements_per_env": arrangements,
                                                                  "max_repairs": 0, "max_restarts": 0})})


def warm_up(server: EmbeddedServer) -> None:
    """Two full-size arrangements of another seed (weights paged in): the server's first large
    prompt is slower (buffers grow), and that is start-up, not what a request costs."""
    generate(embedded_config(server, 2, seed_offset=1), progress=False)


def utilisation(arrangements: int) -> None:
    server = EmbeddedServer.from_settings(LLMSettings(), instances=1)  # one environment: one request at a time
    asyncio.run(server.start())
    os.environ["APOR_LLM_API_KEY"] = server.api_key  # the pipeline reaches it as a remote endpoint
    try:
        warm_up(server)
        config = embedded_config(server, arrangements)
        start = time.perf_counter()
        generated = generate(config, progress=False).result
        ours = time.perf_counter() - start
        ours_tokens = sum(a.provenance.completion_tokens for a in generated.arrangements)
        bodies = sent_bodies(config, "json_schema")
        bare, bare_tokens = asyncio.run(bare_loop(server.base_urls[0], bodies, 1, server.auth_headers()))
    finally:
        server.stop()
    print(f"embedded server ({server.model}): {len(bodies)} requests, same bodies both ways")
    print(f"  pipeline  {ours_tokens:5d} tokens in {ours:6.1f} s = {ours_tokens / ours:6.2f} tok/s")
    print(f"  bare loop {bare_tokens:5d} tokens in {bare:6.1f} s = {bare_tokens / bare:6.2f} tok/s")
    print(f"  utilisation (pipeline tok/s / bare tok/s) = {(ours_tokens / ours) / (bare_tokens / bare):.3f}   (aim >= 0.95)")


def simulated_run(
    capacity: float, per_request: float, concurrency: int | None, overload_above: int | None, backlog: int | None = None
) -> dict:
    """Paper-scale generation against a fresh simulated GPU server; what it achieved."""
    with batching_server_process(capacity, per_request, overload_above=overload_above, backlog=backlog) as server:
        config = fresh_config("apor.yaml", base_urls=[server.url], model=server.model, dialect="json_schema",
                              concurrency=concurrency)
        limits = LimitLog()
        start = time.perf_counter()
        with limits.recording():
            result = generate(config, progress=False).result
        wall = time.perf_counter() - start
        books = server.books()
    failed = sum(any("request failed" in r for r in f.reasons) for f in result.failures)
    return {
        "tokens_per_s": books["tokens"] / wall, "wall_s": wall, "requests": books["answered"],
        "peak": books["peak_in_flight"], "refused": books["rejected"], "failed": failed, "limits": limits.summary(),
        "reconnects": limits.reconnects,
        "arrangements": [a.model_dump_json() for a in result.arrangements],
    }


class LimitLog(logging.Handler):
    """The client's in-flight limit decisions and its reconnects at once (connections the server
    did not accept), from its log lines, and nothing else of its log."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.limits: list[int] = []
        self.reconnects = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "in-flight limit" in record.msg:
            self.limits.append(int(record.args[-1]))
        elif "not accepted" in record.msg:
            self.reconnects += 1

    @contextmanager
    def recording(self) -> Iterator[None]:
        llm_log = logging.getLogger("apor.llm")
        level, propagate = llm_log.level, llm_log.propagate
        llm_log.addHandler(self)
        llm_log.setLevel(logging.DEBUG)
        llm_log.propagate = False  # the 429s the overload mode answers are expected: do not print them
        try:
            yield
        finally:
            llm_log.removeHandler(self)
            llm_log.setLevel(level)
            llm_log.propagate = propagate

    def summary(self) -> str:
        if not self.limits:
            return "fixed"
        path = " ".join(str(n) for n in self.limits[:12]) + (" ..." if len(self.limits) > 12 else "")
        return f"limit {path}, last {self.limits[-1]}"


def gpu_sim(capacity: float, per_request: float) -> None:
    def line(label: str, run: dict) -> str:
        return (f"  {label:<20} {run['tokens_per_s']:6.0f} tok/s {run['wall_s']:6.1f} s, {run['requests']} answers, "
                f"peak {run['peak']} in flight, {run['refused']} refused (429), {run['failed']} failed requests, "
                f"{run['reconnects']} reconnects; {run['limits']}")

    print(f"gpu-sim: paper scale against a simulated continuous-batching server, C = {capacity:g} tok/s, "
          f"S = {per_request:g} tok/s per request (its knee: {capacity / per_request:g} in flight)")
    fixed = {n: simulated_run(capacity, per_request, n, None) for n in (4, 16, 64, 256)}
    for n, run in fixed.items():
        print(line(f"fixed {n}", run))
    default = simulated_run(capacity, per_request, None, None)
    print(line("defaults (adaptive)", default))
    best = max(fixed, key=lambda n: fixed[n]["tokens_per_s"])
    ratio = default["tokens_per_s"] / fixed[best]["tokens_per_s"]
    print(f"  best fixed: {best}; defaults / best fixed = {ratio:.2f} (aim >= 0.8); "
          f"share of the server's capacity used: defaults {default['tokens_per_s'] / capacity:.1%}, "
          f"best fixed {fixed[best]['tokens_per_s'] / capacity:.1%}")

    overload = 32
    print(f"overload mode: HTTP 429 + Retry-After: 1 above {overload} decoding")
    pinned = simulated_run(capacity, per_request, overload, overload)
    adaptive = simulated_run(capacity, per_request, None, overload)
    print(line(f"fixed {overload}", pinned))
    print(line("defaults (adaptive)", adaptive))
    print(f"  defaults / fixed {overload} = {adaptive['tokens_per_s'] / pinned['tokens_per_s']:.2f} (aim >= 0.8); "
          f"failed requests: {adaptive['failed']} (aim 0)")

    backlog = 5
    print(f"small accept queue: listen backlog {backlog} (cpp-httplib, llama.cpp's server, listens with 128)")
    wide = simulated_run(capacity, per_request, 256, None, backlog)
    eased = simulated_run(capacity, per_request, None, None, backlog)
    print(line("fixed 256", wide))
    print(line("defaults (adaptive)", eased))
    print(f"  defaults / fixed 256 = {eased['tokens_per_s'] / wide['tokens_per_s']:.2f} (aim >= 0.8); "
          f"failed requests: {eased['failed']} (aim 0)")
    runs = [*fixed.values(), default, pinned, adaptive, wide, eased]
    same = all(run["arrangements"] == default["arrangements"] for run in runs)
    print(f"  every run produced the same {len(default['arrangements'])} arrangements: {same}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["overhead", "utilisation", "gpu-sim"], nargs="?", default="overhead")
    parser.add_argument("--arrangements", type=int, default=4, help="utilisation: arrangements")
    parser.add_argument("--capacity", type=float, default=20_000, help="gpu-sim: server tokens/s in all")
    parser.add_argument("--per-request", type=float, default=200, help="gpu-sim: tokens/s of one request at most")
    args = parser.parse_args()
    if args.what == "overhead":
        overhead()
    elif args.what == "utilisation":
        utilisation(args.arrangements)
    else:
        gpu_sim(args.capacity, args.per_request)
