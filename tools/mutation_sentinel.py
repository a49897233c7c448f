"""A pytest plugin for `make mutation` (tools/mutation.py): stop any run whose module under test
is not mutmut's mutated copy. The editable install points at pipeline/; were it imported, every
mutant would look like a survivor and the killed share would be a lie."""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import pytest


def pytest_configure(config: pytest.Config) -> None:
    name = os.environ.get("APOR_MUTATION_MODULE")
    if not name:
        raise pytest.UsageError("mutation_sentinel: APOR_MUTATION_MODULE is not set (run it through `make mutation`)")
    mutated = (Path.cwd() / "src").resolve()  # mutmut runs pytest in mutants/, the copy is mutants/src
    imported = Path(importlib.import_module(name).__file__).resolve()
    if not imported.is_relative_to(mutated):
        raise pytest.UsageError(f"mutation_sentinel: the tests import {name} from {imported}, not the mutated copy under {mutated}")
