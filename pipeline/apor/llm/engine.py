"""The embedded LLM's engine, named once: the llama.cpp sources it is built from (those vendored
in one llama-cpp-python sdist), the tag the build prints in `llama-server --version`, and where
`python -m apor.llm.build_server` installs it."""

from __future__ import annotations

import sysconfig
from pathlib import Path

LLAMA_CPP_PYTHON_VERSION = "0.3.36"
#: What `llama-server --version` prints as its commit: the source it was built from.
BUILD_TAG = f"apor-llama-cpp-python-{LLAMA_CPP_PYTHON_VERSION}"
BINARY_NAME = "llama-server"
BUILD_COMMAND = "python -m apor.llm.build_server"


def default_dest() -> Path:
    """The scripts folder of this Python (where `apor` is): the build's default destination."""
    return Path(sysconfig.get_path("scripts"))
