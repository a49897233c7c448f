"""The `apor eval` and `apor score` commands (registered in cli.py).

    apor eval --dataset D [--config configs/eval.yaml] [--models pem,cslm,apollo] [--seeds 42-46]
              [--limit N] [--tau T] [--variant V] [--generation-config PATH] [--parsec PATH] [--out DIR]
              [--no-progress]
    apor eval --dataset D --sweep [--out DIR]      # the tau sweep from DIR's predictions, no LLM call
    apor eval --list-models                        # the registry

The eval config (EvalConfig, configs/eval.yaml) says everything; a flag overrides its field.
On a PARSEC dataset (`apor import parsec`) it prints Table II too, and tau unset is 0.15 (the paper's).
The code-form baselines (and APOLLO, through CSLM) read PARSEC's prompt texts from a PARSEC checkout:
`--parsec`, else APOR_PARSEC_DIR, else the config's `parsec` (apor.parsec.source.locate).
"""

from __future__ import annotations

import re
from pathlib import Path

import typer

from apor.errors import AporError
from apor.eval.config import DEFAULT_EVAL_CONFIG, MAX_SEEDS, SEED_LIMIT
from apor.eval.echo import quoted
from apor.terminal import echo, on_stop


class OptionError(AporError):
    """A command-line value that cannot be used; names the flag."""


def parse_seeds(text: str) -> list[int]:
    """"42-46" -> [42, ..., 46]; "42,44" -> [42, 44]. OptionError naming --seeds for anything else,
    for a seed outside 0 .. SEED_LIMIT - 1, and for more than MAX_SEEDS seeds (counted before a
    range is expanded, so `1-100000000` costs nothing)."""
    seeds: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"([0-9]+)(?:\s*-\s*([0-9]+))?", part.strip())  # ASCII digits: int() takes others too
        if m is None:
            raise OptionError(f"--seeds: bad value {quoted(text)}; use a range like 42-46 or a list like 42,43")
        lo = _seed(m.group(1))
        hi = lo if m.group(2) is None else _seed(m.group(2))
        if hi < lo:
            raise OptionError(f"--seeds: the range {quoted(part.strip())} is empty")
        if len(seeds) + hi - lo + 1 > MAX_SEEDS:
            raise OptionError(f"--seeds: {quoted(text)} asks for more than {MAX_SEEDS:,} seeds")
        seeds += range(lo, hi + 1)
    return list(dict.fromkeys(seeds))


def _seed(digits: str) -> int:
    # The length first: Python refuses int() of a string of thousands of digits.
    if len(digits) > len(str(SEED_LIMIT)) or int(digits) >= SEED_LIMIT:
        raise OptionError(f"--seeds: {quoted(digits)} is out of range (a seed is from 0 to {SEED_LIMIT - 1:,})")
    return int(digits)


def eval_command(
    dataset: Path | None = typer.Option(None, "--dataset", "-d", help="An exported dataset folder (datasets/<name>)."),
    config: Path = typer.Option(DEFAULT_EVAL_CONFIG, "--config", "-c", help="The eval config (EvalConfig); `eval`, or no configs/eval.yaml here: the bundled one."),
    models: str | None = typer.Option(None, "--models", "-m", help="Comma-separated model names (see --list-models)."),
    seeds: str | None = typer.Option(None, "--seeds", help=f"Seeds: a range (42-46) or a list (42,43); at most {MAX_SEEDS}, each below 2**32."),
    limit: int | None = typer.Option(None, "--limit", "-n", min=1, help="Only the first N target arrangements (profile-interleaved)."),
    tau: float | None = typer.Option(None, "--tau", min=0.0, help="APOLLO routes objects whose PEM margin is below tau (default: the config's, else the dataset's: 0.05 on APOR, 0.15 on PARSEC)."),
    variant: str | None = typer.Option(None, "--variant", help="Scenario variant (default: the dataset's reduced one)."),
    generation_config: Path | None = typer.Option(None, "--generation-config", help="The run preset (a file or a bundled preset's name): cache, prompts, endpoint."),
    parsec: Path | None = typer.Option(None, "--parsec", help="A checkout of PARSEC's code (kartikvrama/parsec at the pinned commit), where the code-form baselines' prompt texts are read (default: APOR_PARSEC_DIR, the config's parsec.path, else a clone in the user's cache)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Output folder: new, empty or an earlier eval's (default: <dataset>.eval beside the dataset)."),
    sweep: bool = typer.Option(False, "--sweep", help="Only the offline tau sweep from --out's PEM and CSLM predictions (no LLM call)."),
    list_models: bool = typer.Option(False, "--list-models", help="Print the models apor eval knows and stop."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the live progress bars."),
) -> None:
    """Evaluate models on a dataset: per-scenario metrics (Parquet), Tables III-VI, charts, a manifest."""
    from apor.eval.config import load_eval_config
    from apor.eval.kept import SAME_SETTINGS
    from apor.eval.layout import EvalLayout
    from apor.eval.models import REGISTRY, describe
    from apor.eval.report.tables import table_ii, table_iii
    from apor.eval.run import run_eval, run_sweep

    if list_models:
        echo(describe())
        return
    if dataset is None:
        raise OptionError("--dataset: missing (the dataset folder to evaluate)")
    overrides: dict[str, object] = {}
    if models is not None:
        overrides["models"] = [m for m in models.split(",") if m.strip()]
    if seeds is not None:
        overrides["seeds"] = parse_seeds(seeds)
    for name, value in (("limit", limit), ("tau", tau), ("variant", variant), ("generation_config", generation_config)):
        if value is not None:
            overrides[name] = value
    cfg = load_eval_config(config, overrides)
    if sweep:
        layout = EvalLayout(out) if out is not None else EvalLayout.beside(dataset)
        result = run_sweep(dataset, layout, variant=cfg.variant, tau=cfg.explicit_tau, cache=cfg.response_cache())
        echo(result.markdown)
        echo(f"best tau {result.best_tau:.2f}  ->  {layout.sweep_report}")
        return
    where = "--models" if models is not None else f"{config}: field 'models'"
    folder = out if out is not None else EvalLayout.beside(dataset).root
    cache = cfg.response_cache() if any(REGISTRY[m].needs_llm for m in cfg.models if m in REGISTRY) else None
    on_stop(f"apor eval writes {folder} only once every model has answered, so a stop before that leaves it as it was"
            + (f"; the LLM answers received are kept in {cache}: the same command resumes from them" if cache else ""))
    outcome = run_eval(dataset, cfg, out, progress=progress, where=where, parsec_dir=parsec)
    runs = {REGISTRY[m].label: list(by_seed.values()) for m, by_seed in outcome.reports.items()}
    echo(table_iii(runs))
    if outcome.inputs.parsec:
        echo(table_ii(runs))
    if outcome.kept:
        echo(f"kept from the earlier run in {outcome.layout.root} (same {SAME_SETTINGS}): "
             f"{', '.join(REGISTRY[m].label for m in outcome.kept)}")
    if outcome.removed:
        echo(f"removed {len(outcome.removed)} file(s) of the earlier run, which had other settings "
             f"({outcome.replaced}): {', '.join(outcome.removed)}")
    echo(f"report: {outcome.report_path}  ({len(outcome.files)} files in {outcome.layout.root})")


def score_command(
    predictions: Path = typer.Argument(..., help="Parquet or CSV with scenario_id, instance_id, surface_id."),
    dataset: Path = typer.Option(..., "--dataset", "-d", help="A dataset folder."),
    variant: str | None = typer.Option(None, help="Scenario variant (default: the dataset's reduced one)."),
    json_path: Path | None = typer.Option(None, "--json", help="Also write the summary as JSON here."),
    allow_missing: bool = typer.Option(False, "--allow-missing", help="Count missing actionable objects as wrong."),
) -> None:
    """Score anyone's predictions: the paper's metrics (pa_mix, pa_place, pa_abs), PARSEC's (SED, IPC, IGO, placement
    accuracy) and the accuracy on objects seen and unseen in the history."""
    echo(run_score_command(predictions, dataset, variant=variant, json_path=json_path, allow_missing=allow_missing))


def run_score_command(
    predictions: Path, dataset: Path, variant: str | None = None, json_path: Path | None = None, allow_missing: bool = False,
) -> str:
    """What `apor score` does: score, write the JSON report if asked, return the Markdown to print.

    Raises AporError subclasses (OutputError, InputError, InvalidPredictionsError) for the CLI to show."""
    from apor.dataset import DatasetLayout
    from apor.eval.report.documents import score_markdown
    from apor.eval.score import score_predictions
    from apor.io import write_text
    from apor.outputs import refuse_unsafe_output

    if json_path is not None:
        refuse_unsafe_output(json_path, "--json", reads={"PREDICTIONS": predictions})

    variant = variant or DatasetLayout.discover(dataset).reduced_variant
    report = score_predictions(dataset, predictions, variant=variant, allow_missing=allow_missing)
    if json_path is not None:
        write_text(report.to_json(), Path(json_path))
    return score_markdown(report, label=Path(predictions).stem)
