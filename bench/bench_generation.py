"""Generation throughput: the pipeline against a bare request loop, on the same server, in one run.

    python bench/bench_generation.py overhead      # paper scale (900 arrangements), instant test server
    python bench/bench_generation.py utilisation   # a few arrangements on the embedded llama-cpp-python server

overhead: the full stage 3 (prompts, schema, validation, cache writes, concurrency) for the
paper-scale config against the fault-free instant test server on 127.0.0.1, versus a bare
httpx loop replaying exactly the same request bodies at the same concurrency. Prints both wall
times, their ratio, and our client-side time per request. Aim: paper scale under 60 s.

utilisation: completion tokens/s through the pipeline divided by completion tokens/s of a bare
loop sending the same requests to the same embedded server. Aim: >= 0.95.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fault_server import FaultConfig, FaultServer  # noqa: E402
from project_copy import copy_project  # noqa: E402

from apor.config import LLMSettings, RunConfig, load_config  # noqa: E402
from apor.llm.dialects import wire_body  # noqa: E402
from apor.llm.server import EmbeddedServer  # noqa: E402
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


async def bare_loop(url: str, bodies: list[dict], concurrency: int) -> tuple[float, int]:
    """Send every body with plain httpx at `concurrency`; (wall seconds, completion tokens)."""
    queue = list(bodies)
    tokens = 0

    async def worker(client: httpx.AsyncClient) -> None:
        nonlocal tokens
        while queue:
            body = queue.pop(0)  # the pipeline's order: llama.cpp reuses the previous prompt's prefix
            response = await client.post(f"{url}/chat/completions", json=body)
            response.raise_for_status()
            tokens += response.json().get("usage", {}).get("completion_tokens", 0)

    start = time.perf_counter()
    async with httpx.AsyncClient(timeout=600) as client:
        await asyncio.gather(*(worker(client) for _ in range(concurrency)))
    return time.perf_counter() - start, tokens


def overhead() -> None:
    with FaultServer(FaultConfig.instant()) as server:
        config = fresh_config("apor.yaml", base_urls=[server.url], model=server.model, dialect="json_schema")
        start = time.perf_counter()
        result = generate(config, progress=False).result
        ours = time.perf_counter() - start
        n_requests = server.stats.completions
        bodies = sent_bodies(config, "json_schema")
        bare, _ = asyncio.run(bare_loop(server.url, bodies, config.llm.concurrency))
    n = len(result.arrangements) + len(result.failures)
    print(f"paper-scale generation: {n} arrangements, {n_requests} requests, instant server on 127.0.0.1")
    print(f"  pipeline wall time        {ours:8.2f} s   (aim < 60 s)")
    print(f"  bare httpx loop, same bodies {bare:5.2f} s")
    print(f"  ratio pipeline / bare     {ours / bare:8.2f}")
    print(f"  client-side time/request  {(ours - bare) / max(n_requests, 1) * 1000:8.2f} ms (pipeline minus bare, per request)")


def utilisation(arrangements: int) -> None:
    server = EmbeddedServer.from_settings(LLMSettings())
    asyncio.run(server.start())
    try:
        # Before each side, one unrelated request: it warms the server (weights paged in) and
        # clears llama.cpp's prompt cache, so neither side starts with the other's prefix cached.
        reset = wire_body("json_object", model=server.model, messages=[{"role": "user", "content": "Say ok."}],
                          schema=None, temperature=0.0, top_p=1.0, max_tokens=8, seed=1)
        asyncio.run(bare_loop(server.base_urls[0], [reset], 1))
        config = fresh_config(
            "mini.yaml", base_urls=server.base_urls, model=server.model, dialect="json_object", concurrency=1,
        )
        config = config.model_copy(update={"profiles": ["room"], "generation": config.generation.model_copy(
            update={"arrangements_per_env": arrangements, "max_repairs": 0, "max_restarts": 0})})
        # One full-size arrangement of another seed first: the server's first large prompt is
        # slower (buffers grow), and that is start-up, not what either side costs per request.
        warm_up = fresh_config("mini.yaml", base_urls=server.base_urls, model=server.model, dialect="json_object")
        generate(warm_up.model_copy(update={"seed": config.seed + 1, "profiles": ["room"], "generation":
                 config.generation.model_copy(update={"arrangements_per_env": 2})}), progress=False)
        asyncio.run(bare_loop(server.base_urls[0], [reset], 1))
        start = time.perf_counter()
        generated = generate(config, progress=False).result
        ours = time.perf_counter() - start
        ours_tokens = sum(a.provenance.completion_tokens for a in generated.arrangements)
        bodies = sent_bodies(config, "json_object")
        asyncio.run(bare_loop(server.base_urls[0], [reset], 1))
        bare, bare_tokens = asyncio.run(bare_loop(server.base_urls[0], bodies, 1))
    finally:
        server.stop()
    print(f"embedded server ({server.model}): {len(bodies)} requests, same bodies both ways")
    print(f"  pipeline  {ours_tokens:5d} tokens in {ours:6.1f} s = {ours_tokens / ours:6.2f} tok/s")
    print(f"  bare loop {bare_tokens:5d} tokens in {bare:6.1f} s = {bare_tokens / bare:6.2f} tok/s")
    print(f"  utilisation (pipeline tok/s / bare tok/s) = {(ours_tokens / ours) / (bare_tokens / bare):.3f}   (aim >= 0.95)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["overhead", "utilisation"], nargs="?", default="overhead")
    parser.add_argument("--arrangements", type=int, default=4, help="utilisation: arrangements to generate")
    args = parser.parse_args()
    overhead() if args.what == "overhead" else utilisation(args.arrangements)
