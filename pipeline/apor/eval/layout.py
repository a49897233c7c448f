"""The eval output folder: where every file of `apor eval` lives (one place), as DatasetLayout
is for a dataset.

    datasets/<name>.eval/          beside the dataset, never inside it (datasets are swapped atomically)
      manifest.json                the EvalConfig (canonical) and its hash, the models, the LLM, every file's sha256
      metrics.parquet              one row per (model, seed, scenario)
      predictions/<model>-seed<k>.parquet    a seeded model's answers; <model>.parquet for a fixed one
      sweep.parquet  sweep.md      the offline tau sweep
      report.md  eval.json         the tables and the numbers behind them
      charts/*.png

The folder is written only where nothing else is lost: a new path, an empty folder or an eval
folder of ours (its manifest says "kind": "apor-eval"), never inside a dataset folder nor on
the response cache (`refuse_foreign`, through apor.outputs). A rerun into it removes the files the earlier manifest lists that the new
run does not write (`listed_files`), and nothing else: a file apor did not list stays.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from apor.errors import OutputError
from apor.outputs import refuse_unsafe_output

#: The eval manifest's marker: what tells an eval folder of ours from any other folder.
EVAL_KIND = "apor-eval"
#: The keys of an eval manifest written before the marker existed.
UNMARKED_MANIFEST_KEYS = frozenset({"config", "config_hash", "models", "dataset", "variant", "files"})


class EvalLayout:
    def __init__(self, root: Path | str, *, default: bool = False):
        self.root = Path(root)
        self.default = default  # chosen by apor (beside the dataset), not by --out

    @classmethod
    def beside(cls, dataset_dir: Path | str) -> EvalLayout:
        """`<dataset>.eval` next to the dataset folder."""
        dataset_dir = Path(dataset_dir)
        return cls(dataset_dir.parent / f"{dataset_dir.name}.eval", default=True)

    def is_eval_folder(self) -> bool:
        """Whether the folder holds an eval manifest of ours: one marked EVAL_KIND, or one written
        before the marker (an eval manifest's keys, no `kind`, no dataset's `variants`)."""
        manifest = self._read_manifest()
        if manifest is None:
            return False
        if "kind" in manifest:
            return manifest["kind"] == EVAL_KIND
        return UNMARKED_MANIFEST_KEYS <= manifest.keys() and "variants" not in manifest

    def _read_manifest(self) -> dict | None:
        """manifest.json as a JSON object, None when it is absent, unreadable or not an object."""
        try:
            manifest = json.loads(self.manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return manifest if isinstance(manifest, dict) else None

    def marked_manifest(self) -> dict | None:
        """The folder's manifest when it is an eval manifest marked EVAL_KIND, else None."""
        manifest = self._read_manifest()
        return manifest if manifest is not None and manifest.get("kind") == EVAL_KIND else None

    def listed_files(self) -> list[str]:
        """The files (relative paths) the marked manifest lists, each a plain name inside the
        folder: an entry that is absolute, leaves the folder or names the manifest is left out,
        so what a rerun removes is only ever a file of this folder that apor wrote."""
        manifest = self.marked_manifest()
        files = manifest.get("files") if manifest is not None else None
        if not isinstance(files, dict):
            return []
        root = self.root.resolve()
        listed = []
        for rel in files:
            path = (self.root / str(rel)).resolve()
            if path != root / "manifest.json" and path.is_relative_to(root) and not Path(str(rel)).is_absolute():
                listed.append(path.relative_to(root).as_posix())
        return listed

    def remove_unlisted(self, earlier: list[str], written: list[Path]) -> list[str]:
        """Remove the files of `earlier` (listed_files before this run) that this run did not
        write; only regular files (not a link, not a folder). Returns those removed, for the
        run to name (eval.kept says when a run may replace an earlier one)."""
        kept = {self.relative(p) for p in written}
        removed = []
        for rel in earlier:
            path = self.root / rel
            if rel not in kept and path.is_file() and not path.is_symlink():
                path.unlink()
                removed.append(rel)
        return removed

    def refuse_foreign(self, cache: Path | None = None) -> None:
        """Raise OutputError, naming the folder, unless it may take an eval's files: a new path, an
        empty folder, or an eval folder of ours, and never one that `refuse_unsafe_output` refuses
        (inside a dataset folder, on `cache`: the run preset's response cache, None: the default
        preset's). Checked before anything is written, so a refusal leaves everything as it was."""
        option = "the default --out (beside the dataset)" if self.default else "--out"
        refuse_unsafe_output(self.root, option, cache=cache)
        if not os.path.lexists(self.root):
            return
        try:
            if self.root.is_dir() and (self.is_eval_folder() or next(self.root.iterdir(), None) is None):
                return
        except OSError as exc:
            raise OutputError(f"{option} {self.root} cannot be read ({exc.strerror})") from None
        what = "is not a folder" if not self.root.is_dir() else "holds files but no eval manifest of apor"
        raise OutputError(
            f"{option} {self.root} {what}; apor eval writes only into a new or empty folder or one it "
            f'wrote before (its manifest.json says "kind": "{EVAL_KIND}"), so choose another --out'
        )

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
