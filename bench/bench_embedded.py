"""The embedded default LLM's first run: the engine issue 21 started from (llama-cpp-python's server,
the base commit's) against this tree's, measured in one run.

    python bench/bench_embedded.py mini [--base DIR]     # stage 3 of the mini preset, old vs new
    python bench/bench_embedded.py breakdown             # where a request's time goes on the engine
    python bench/bench_embedded.py install [--base DIR]  # fresh venv, empty pip cache: old vs new install

mini: `make apor-mini`'s stage 3 (configs/mini.yaml: 10 environments, 30 arrangements), each in a
child process with a fresh project copy and cache: first the code of the base commit (--base, a
git worktree of it: llama-cpp-python's server, one request at a time), then this tree's
(llama.cpp's server from the xllamacpp wheel: one single-threaded instance per CPU,
llm/embedded.py). Prints both wall times,
completion tokens/s, failed and degenerate arrangements, and the ratios new / old. Then the new
engine again into another fresh cache: the two arrangement lists must be equal (byte-identical
answers whichever instance answered which request, in whatever order).

breakdown: the mini preset's requests, replayed one at a time to one fresh engine
instance: its own timings (prompt evaluation, decoding) against the client's wall time per
request, so prompt vs decode vs HTTP is seen.

install: `make install`'s steps (a fresh venv, pip upgraded, `pip install -e '.[dev,local,report]'`)
with PIP_NO_CACHE_DIR=1, for the base tree (llama-cpp-python built from source with the portable
flags, as its Makefile did) and for this tree (the engine is a prebuilt wheel). Prints both and
the ratio.

Other jobs on the machine change every figure: each line says the load average (uptime).
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx2

ROOT = Path(__file__).resolve().parents[1]
BASE_COMMIT = "12bb8a8"  # the last commit with llama-cpp-python as the embedded engine
PORTABLE_CMAKE_ARGS = "-DGGML_NATIVE=OFF -DGGML_AVX2=ON -DGGML_FMA=ON -DGGML_F16C=ON"  # the base Makefile's


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


# Run in a child with `root`'s code: the mini preset's stage 3 into a fresh copy and cache.
_CHILD = """\
import json, sys, tempfile, time
from collections import Counter
from pathlib import Path
root, cache_dir = Path(sys.argv[1]), sys.argv[2]
sys.path[:0] = [str(root / "pipeline"), str(root / "tests")]
from support.project_copy import copy_project
from apor.config import load_config
from apor.fidelity import DEGENERATE_MIN_PLACED
from apor.runner import generate
from apor.models import UNPLACED
project = copy_project(Path(tempfile.mkdtemp(prefix="apor-bench-embedded-", dir=cache_dir)))
config = load_config(project / "configs" / "mini.yaml")
start = time.perf_counter()
result = generate(config, progress=False).result
wall = time.perf_counter() - start
def degenerate(a):
    surfaces = Counter(p.surface_id for p in a.placements if p.surface_id != UNPLACED)
    placed = sum(surfaces.values())
    return (a.placements and placed == 0) or (placed >= DEGENERATE_MIN_PLACED and len(surfaces) == 1)
print(json.dumps({
    "wall_s": wall, "cache": str(config.path("cache")),
    "arrangements": [a.model_dump_json() for a in result.arrangements],
    "failed": len(result.failures),
    "degenerate": sum(bool(degenerate(a)) for a in result.arrangements),
    "completion_tokens": sum(a.provenance.completion_tokens for a in result.arrangements),
    "model": result.requested_model,
}))
"""


def run_mini(root: Path, workdir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APOR_LLM_") and k != "PYTHONPATH"}
    done = subprocess.run([sys.executable, "-c", _CHILD, str(root), str(workdir)], env=env, capture_output=True,
                          text=True, check=False)  # fmt: skip
    if done.returncode != 0:
        sys.exit(f"the mini run of {root} failed:\n{done.stderr[-3000:]}")
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    with sqlite3.connect(figures["cache"]) as db:
        figures["all_completion_tokens"] = db.execute("SELECT sum(completion_tokens) FROM answers").fetchone()[0]
    return figures


def mini(base: Path) -> None:
    if importlib.util.find_spec("llama_cpp") is None:
        sys.exit("bench_embedded.py mini runs the base commit's engine, llama-cpp-python's server, with this "
                 "Python: install it first (CMAKE_ARGS=\"" + PORTABLE_CMAKE_ARGS + "\" pip install "
                 "'llama-cpp-python[server]==0.3.36'); make bench leaves this bench out for that reason")
    with tempfile.TemporaryDirectory(prefix="apor-bench-embedded-") as tmp:
        runs = {}
        for label, root in (("old", base), ("new", ROOT), ("new again", ROOT)):
            before = load()
            run = runs[label] = run_mini(root, Path(tmp))
            print(f"  {label:<9} {run['model']}: stage 3 {run['wall_s']:6.1f} s, "
                  f"{run['all_completion_tokens'] / run['wall_s']:5.1f} completion tok/s, "
                  f"{len(run['arrangements'])} arrangements, {run['failed']} failed, {run['degenerate']} degenerate "
                  f"({before}; after: {load()})", flush=True)  # fmt: skip
    old, new = runs["old"], runs["new"]
    print(f"  new / old: stage-3 wall time {new['wall_s'] / old['wall_s']:.2f} (aim <= 0.5), completion tok/s "
          f"{(new['all_completion_tokens'] / new['wall_s']) / (old['all_completion_tokens'] / old['wall_s']):.2f}")
    same = new["arrangements"] == runs["new again"]["arrangements"]
    print(f"  two fresh runs of the new engine gave the same {len(new['arrangements'])} arrangements: {same}")


def mini_bodies() -> tuple[list[dict], str]:
    """The wire bodies of the mini preset's stage 3 (a run of this tree, its cache read back)."""
    with tempfile.TemporaryDirectory(prefix="apor-bench-embedded-") as tmp:
        run = run_mini(ROOT, Path(tmp))
        sys.path.insert(0, str(ROOT / "pipeline"))
        from apor.llm.dialects import wire_body

        with sqlite3.connect(run["cache"]) as db:
            identities = [json.loads(r) for (r,) in db.execute("SELECT request FROM answers ORDER BY rowid")]
    return [wire_body("json_schema", **identity) for identity in identities], run["model"]


async def replay(url: str, headers: dict[str, str], bodies: list[dict]) -> dict:
    """Send every body, one at a time; sum the server's timings and the client's wall time."""
    books = {"prompt_n": 0, "prompt_ms": 0.0, "predicted_n": 0, "predicted_ms": 0.0, "client_s": 0.0}
    async with httpx2.AsyncClient(timeout=900, trust_env=False, headers=headers) as http:
        for body in bodies:
            start = time.perf_counter()
            response = await http.post(f"{url}/chat/completions", json=body)
            books["client_s"] += time.perf_counter() - start
            response.raise_for_status()
            timings = response.json()["timings"]
            for key in ("prompt_n", "prompt_ms", "predicted_n", "predicted_ms"):
                books[key] += timings[key]
    return books


def breakdown() -> None:
    sys.path.insert(0, str(ROOT / "pipeline"))
    from apor.config import LLMSettings
    from apor.llm.embedded import EmbeddedServer

    bodies, model = mini_bodies()
    print(f"breakdown: the {len(bodies)} requests of the mini preset ({model}), replayed to one instance ({load()})")
    server = EmbeddedServer.from_settings(LLMSettings(), instances=1)
    asyncio.run(server.start())
    try:
        books = asyncio.run(replay(server.base_urls[0], server.auth_headers(), bodies))
    finally:
        server.stop()
    n = len(bodies)
    outside = books["client_s"] - (books["prompt_ms"] + books["predicted_ms"]) / 1000
    print(f"  per request: prompt {books['prompt_n'] / n:5.0f} tokens in {books['prompt_ms'] / n / 1000:5.2f} s, "
          f"decoding {books['predicted_n'] / n:5.0f} tokens in {books['predicted_ms'] / n / 1000:5.2f} s "
          f"({books['predicted_n'] / books['predicted_ms'] * 1000:5.1f} tok/s, grammar included), outside the "
          f"server's timings (HTTP, JSON) {outside / n:5.2f} s; {books['client_s'] / n:5.2f} s in all ({load()})")


def timed_install(root: Path, work: Path, old: bool) -> float:
    """A fresh venv in `work` and the install `make install` does for `root`, with no pip cache."""
    venv = work / "venv"
    env = {**{k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}, "PIP_NO_CACHE_DIR": "1"}
    if old:
        env["CMAKE_ARGS"] = PORTABLE_CMAKE_ARGS
    python = venv / "bin" / "python"
    start = time.perf_counter()
    steps = [[sys.executable, "-m", "venv", str(venv)],
             [str(python), "-m", "pip", "install", "--quiet", "--upgrade", "pip"],
             [str(python), "-m", "pip", "install", "--quiet", "-e", ".[dev,local,report]"]]  # fmt: skip
    for step in steps:
        subprocess.run(step, cwd=root, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def install(base: Path) -> None:
    times = {}
    for label, root, old in (("old", base, True), ("new", ROOT, False)):
        with tempfile.TemporaryDirectory(prefix="apor-bench-install-") as tmp:
            before = load()
            times[label] = timed_install(root, Path(tmp), old)
            print(f"  {label}: {times[label]:6.0f} s ({before}; after: {load()})", flush=True)
    print(f"  new / old install time: {times['new'] / times['old']:.2f} (aim <= 0.7)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["mini", "breakdown", "install"])
    parser.add_argument("--base", type=Path, help=f"a git worktree of {BASE_COMMIT} (made under /tmp if not given)")
    args = parser.parse_args()
    base = args.base
    if args.what != "breakdown" and base is None:
        base = Path(tempfile.gettempdir()) / f"apor-base-{BASE_COMMIT}"
        if not base.exists():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), BASE_COMMIT], check=True)
    {"mini": lambda: mini(base), "breakdown": breakdown, "install": lambda: install(base)}[args.what]()
