"""The embedded LLM's engine, named once, and the program one instance of it runs.

The engine is llama.cpp's own server as the xllamacpp wheel ships it: prebuilt for Linux x86_64
with portable AVX2 kernels, taken from the package registry like any other dependency (nothing
is compiled at install time). It is pinned to one version (XLLAMACPP_VERSION, and the `local`
extra of pyproject.toml): another llama.cpp samples other answers from the same weights, and
the answers are cached under a model alias that names the engine (ENGINE).

    python -I .../apor/llm/engine.py --parent PID --model GGUF --alias NAME --chat-template T \
        --host H --port P --ctx-size N --threads T

runs one instance: it loads the model, serves llama.cpp's OpenAI-compatible HTTP API on H:P
with one slot and no prompt cache (llm/embedded.py says why), and stops on SIGTERM (the signal's
default action: nothing of the instance needs saving). It refuses every request, /v1/models
included, without the key in APOR_ENGINE_API_KEY (a bearer token): a web page in the user's
browser can reach 127.0.0.1 too. It dies with its parent (PR_SET_PDEATHSIG, Linux), and exits
at once when the parent is already gone. Only llm/embedded.py starts it, by file name and with
`python -I`, so nothing of the caller's sys.path or PYTHON* variables matters: this file imports
the standard library and xllamacpp only.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import sys
from importlib import metadata

PACKAGE = "xllamacpp"
XLLAMACPP_VERSION = "2026.10.11549"
#: The engine part of every embedded model alias: a new engine version is a new alias.
ENGINE = f"{PACKAGE}-{XLLAMACPP_VERSION}"
INSTALL_HINT = f"`make install`, or pip install '{PACKAGE}=={XLLAMACPP_VERSION}'"
#: The environment variable that hands an instance its API key (not argv: /proc/PID/cmdline is world-readable).
API_KEY_VARIABLE = "APOR_ENGINE_API_KEY"

#: Sampling settings that shape answers, the same for every alias (changing one is a new ENGINE):
#: llama-cpp-python's server, the first engine, penalised repeats by default and llama.cpp's
#: server does not; kept (without it the mini preset had 19 of 30 arrangements degenerate on
#: llama.cpp's server, against 12).
REPEAT_PENALTY = 1.1
REPEAT_LAST_N = 64


def version_problem() -> str | None:
    """What is wrong with the xllamacpp this interpreter finds, None when it is the pinned one."""
    try:
        found = metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        return f"the embedded LLM's engine, {PACKAGE}, is not installed"
    if found != XLLAMACPP_VERSION:
        return f"{PACKAGE} {found} is installed, but the embedded model runs on {ENGINE} only"
    return None


def engine_environment(environment: dict[str, str]) -> dict[str, str]:
    """The environment an instance runs in: `environment` without ggml's GGML_* variables, which
    ggml reads at run time (GGML_CPU_TILED_MM, GGML_CPU_DISABLE_FUSION, ...) and which would
    change the arithmetic, so the answers, under the same cache key."""
    return {k: v for k, v in environment.items() if not k.startswith("GGML_")}


def _die_with(parent: int) -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the parent's atexit hook and close() still stop the instance
    if os.getppid() != parent:
        sys.exit(1)  # the parent died before the setting took effect


def _arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="engine.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--parent", type=int, required=True, help="pid to die with")
    parser.add_argument("--model", required=True, help="GGUF file")
    parser.add_argument("--alias", required=True, help="the model name the server lists and answers as")
    parser.add_argument("--chat-template", required=True, help="a llama.cpp built-in template name")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--ctx-size", type=int, required=True)
    parser.add_argument("--threads", type=int, default=1)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = _arguments(argv)
    _die_with(args.parent)
    key = os.environ.pop(API_KEY_VARIABLE, "")
    if not key:
        sys.exit(f"{API_KEY_VARIABLE} is not set: an instance never serves without a key")
    if problem := version_problem():  # this interpreter's (-I) may find another than the caller's
        sys.exit(f"{problem}: {INSTALL_HINT}")
    import xllamacpp
    params = xllamacpp.CommonParams()
    params.model.path = args.model
    params.model_alias = {args.alias}
    params.use_jinja = False
    params.chat_template = args.chat_template
    params.hostnames = [args.host]
    params.port = args.port
    params.api_keys = [key]
    params.ui = False
    params.n_parallel = 1
    params.n_ctx = args.ctx_size
    # Every prompt evaluated whole: reusing a cached prefix changes the last bits of the logits
    # (the rest is evaluated in other batches), so answers would depend on the order of requests.
    params.cache_prompt = False
    params.cache_ram_mib = 0
    params.cpuparams.n_threads = args.threads
    params.cpuparams_batch.n_threads = args.threads
    params.sampling.penalty_repeat = REPEAT_PENALTY
    params.sampling.penalty_last_n = REPEAT_LAST_N
    try:
        _server = xllamacpp.Server(params)  # serves from its own threads for as long as it is referenced
    except RuntimeError as exc:  # its own log, above, says why (a port taken, a bad model file)
        sys.exit(f"the engine did not start: {exc}")
    while True:
        signal.pause()  # SIGTERM's default action ends the process


if __name__ == "__main__":
    main()
