"""APOR: regenerate the benchmark and score predictions on it. The Python API (docs/python.md):
`apor.load` (a split as a DataFrame), `apor.score` (predictions scored, the tables as DataFrames)
and `apor.evaluate` (models evaluated in memory); the last two import the evaluation stack on
first use, so `import apor` (and the `apor` command) stays light."""

from apor.loader import load  # noqa: F401  (apor.load; pandas is imported on first call)

_API = ("score", "evaluate", "Scores", "Evaluation")


def __getattr__(name: str):
    if name in _API:
        from apor import api

        return getattr(api, name)
    raise AttributeError(f"module 'apor' has no attribute {name!r}")


__all__ = ["load", *_API]
