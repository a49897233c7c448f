"""The eval output folder: where every file of `apor eval` lives (one place), as DatasetLayout
is for a dataset.

    datasets/<name>.eval/          beside the dataset, never inside it (datasets are swapped atomically)
      manifest.json                the EvalConfig (canonical) and its hash, the models, the LLM, every file's sha256
      metrics.parquet              one row per (model, seed, scenario)
      predictions/<model>-seed<k>.parquet    a seeded model's answers; <model>.parquet for a fixed one
      sweep.parquet  sweep.md      the offline tau sweep
      report.md  eval.json         the tables and the numbers behind them
      charts/*.png
"""

from __future__ import annotations

from pathlib import Path


class EvalLayout:
    def __init__(self, root: Path | str):
        self.root = Path(root)

    @classmethod
    def beside(cls, dataset_dir: Path | str) -> EvalLayout:
        """`<dataset>.eval` next to the dataset folder."""
        dataset_dir = Path(dataset_dir)
        return cls(dataset_dir.parent / f"{dataset_dir.name}.eval")

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.parquet"

    @property
    def predictions_dir(self) -> Path:
        return self.root / "predictions"

    def predictions(self, model: str, seed: int | None) -> Path:
        """A model's answers: one file per seed, or one for a model whose answers ignore the seed (None)."""
        return self.predictions_dir / (f"{model}.parquet" if seed is None else f"{model}-seed{seed}.parquet")

    def seeded_predictions(self, model: str) -> list[Path]:
        return sorted(self.predictions_dir.glob(f"{model}-seed*.parquet"))

    @property
    def sweep(self) -> Path:
        return self.root / "sweep.parquet"

    @property
    def sweep_report(self) -> Path:
        return self.root / "sweep.md"

    @property
    def report(self) -> Path:
        return self.root / "report.md"

    @property
    def summary(self) -> Path:
        return self.root / "eval.json"

    def chart(self, name: str) -> Path:
        return self.root / "charts" / f"{name}.png"

    def relative(self, path: Path) -> str:
        return Path(path).relative_to(self.root).as_posix()
