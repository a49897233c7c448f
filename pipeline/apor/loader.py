"""Load a split of an APOR dataset folder as a pandas DataFrame (`apor.load`).

    >>> import apor
    >>> clean = apor.load("datasets/apor-mini")                         # the reduced variant's clean scenarios
    >>> errors = apor.load("datasets/apor-mini", split="errors")        # corrupted partial scenes
    >>> raw = apor.load("datasets/apor-mini", variant="raw", split="arrangements")

Nested columns (goal, partial, actionable, history, ...) come back as arrays of dicts, as pandas
reads any Parquet list<struct>. The files are plain Parquet: pyarrow, DuckDB, polars and
Hugging Face `datasets` read them directly (see the dataset card).
"""

from __future__ import annotations

from pathlib import Path

from apor.dataset import DatasetLayout
from apor.schema import RAW, SPLITS

LOADABLE_SPLITS: tuple[str, ...] = (*SPLITS, "arrangements")


def load(path: str | Path, variant: str | None = None, split: str = "clean"):
    """The scenarios (split "clean" or "errors") or the arrangements (split "arrangements") of one
    variant ("raw" or the reduced variant; default: the dataset's reduced one, as its manifest
    names it) of the dataset folder `path`, as a pandas.DataFrame."""
    import pandas as pd

    layout = DatasetLayout.discover(path)
    variant = variant or layout.reduced_variant
    if variant not in (RAW, layout.reduced_variant):
        raise ValueError(f"unknown variant {variant!r}; {path} has {layout.reduced_variant} and {RAW}")
    if split not in LOADABLE_SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(LOADABLE_SPLITS)}")
    file = layout.arrangements(variant) if split == "arrangements" else layout.scenarios(variant, split)
    if not file.exists():
        raise FileNotFoundError(f"{file} not found; is {path} an APOR dataset folder?")
    return pd.read_parquet(file, engine="pyarrow")
