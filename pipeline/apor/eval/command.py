"""The `apor eval` command (registered in cli.py with `app.command("eval")(eval_command)`).

    apor eval --dataset D [--models pem,cslm,apollo] [--seeds 42-46] [--limit N] [--tau 0.05]
              [--out DIR] [--config PATH] [--variant reduced40] [--no-progress]
    apor eval --dataset D --sweep [--out DIR]      # the tau sweep from DIR's predictions, no LLM call

The config supplies the LLM settings (`llm`, with APOR_LLM_URL / APOR_LLM_MODEL applied), the
response cache (`paths.cache`) and the prompts folder (`paths.prompts`).
"""

from __future__ import annotations

from pathlib import Path

import typer

# apor.eval.apollo.DEFAULT_TAU (the paper's APOR threshold), repeated here so that registering the
# command imports nothing heavy: the evaluation modules (numpy, pandas, the LLM client) load on use.
DEFAULT_TAU = 0.05


def eval_command(
    dataset: Path = typer.Option(..., "--dataset", "-d", help="An exported dataset folder (datasets/<name>)."),
    models: str = typer.Option("pem,cslm,apollo", "--models", "-m", help="Comma-separated: pem, cslm, apollo."),
    seeds: str = typer.Option("42-46", "--seeds", help="PEM seeds: a range (42-46) or a list (42,43)."),
    limit: int | None = typer.Option(None, "--limit", "-n", min=1, help="Only the first N target arrangements (profile-interleaved)."),
    tau: float = typer.Option(DEFAULT_TAU, "--tau", min=0.0, help="APOLLO routes objects whose PEM margin is below tau."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Output folder (default: <dataset>.eval beside the dataset)."),
    config: Path = typer.Option(Path("configs/apor.yaml"), "--config", "-c", help="Run preset: LLM settings, cache, prompts."),
    variant: str | None = typer.Option(None, "--variant", help="Scenario variant (default: the dataset's reduced one)."),
    sweep: bool = typer.Option(False, "--sweep", help="Only the offline tau sweep from --out's PEM and CSLM predictions (no LLM call)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the live progress bars."),
) -> None:
    """Evaluate PEM, CSLM and APOLLO: per-scenario metrics (Parquet), Tables III-V, runtime and charts."""
    from apor.config import load_config
    from apor.eval.report import default_out_dir, parse_models, parse_seeds, profile_names, run_eval, run_sweep, table_iii

    from apor.dataset import DatasetLayout

    variant = variant or DatasetLayout.discover(dataset).reduced_variant
    out_dir = out if out is not None else default_out_dir(dataset)
    if sweep:
        result = run_sweep(dataset, out_dir, variant=variant, tau=tau)
        typer.echo(result.markdown)
        typer.echo(f"best tau {result.best_tau:.2f}  ->  {out_dir / 'sweep.md'}")
        return
    names, seed_list = parse_models(models), parse_seeds(seeds)
    needs_llm = "cslm" in names or "apollo" in names
    cfg = load_config(config) if needs_llm else None
    outcome = run_eval(
        dataset,
        models=names,
        seeds=seed_list,
        variant=variant,
        limit=limit,
        tau=tau,
        llm_settings=cfg.llm if cfg else None,
        cache_path=cfg.path("cache") if cfg else None,
        out_dir=out_dir,
        progress=progress,
        prompts_dir=cfg.path("prompts") if cfg else None,
    )
    typer.echo(table_iii(outcome.reports, profile_names(dataset)))
    typer.echo(f"report: {outcome.report_path}  ({len(outcome.files)} files in {outcome.out_dir})")
