"""The `apor` command line: parses options and calls the runners; no logic of its own."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from apor.config import RunConfig, load_config
from apor.errors import AporError
from apor.inputs import input_schemas

app = typer.Typer(help="Regenerate the APOR benchmark and score predictions on it.", no_args_is_help=True)

ConfigOption = typer.Option(Path("configs/apor.yaml"), "--config", "-c", help="Run preset (YAML).")


def _config(path: Path) -> RunConfig:
    return load_config(path)


def _report(counts: dict[str, int], where: Path) -> None:
    typer.echo(", ".join(f"{k}: {v}" for k, v in counts.items()) + f"  ->  {where}")


@app.command("validate-inputs")
def validate_inputs(config: Path = ConfigOption) -> None:
    """Check catalogs/ and profiles/; exit non-zero naming the file and field of the first problem."""
    from apor.runner import load_inputs

    inputs = load_inputs(_config(config))
    typer.echo(
        f"ok: {len(inputs.catalog.furniture)} furniture pieces, {len(inputs.catalog.rooms)} rooms, "
        f"{len(inputs.catalog.objects)} objects, {len(inputs.profiles)} profiles"
    )


@app.command()
def schemas(
    root: Path = typer.Option(Path("."), help="Project root."),
    check: bool = typer.Option(False, "--check", help="Exit non-zero if a committed schema is stale."),
) -> None:
    """Write (or --check) the JSON Schemas of the YAML inputs, generated from the records."""
    stale = []
    for rel, text in input_schemas().items():
        path = root / rel
        if check:
            if not path.exists() or path.read_text() != text:
                stale.append(rel)
        else:
            path.write_text(text)
            typer.echo(f"wrote {path}")
    if stale:
        raise AporError(f"stale JSON Schema(s): {', '.join(stale)}; run `apor schemas`")


@app.command()
def catalogs(config: Path = ConfigOption) -> None:
    """Stage 1: write catalog/objects, furniture and surfaces Parquet files."""
    from apor.runner import run_catalogs

    cfg = _config(config)
    _report(run_catalogs(cfg), cfg.dataset_dir / "catalog")


@app.command()
def environments(config: Path = ConfigOption) -> None:
    """Stage 2: write profiles, users and environments Parquet files."""
    from apor.runner import run_environments

    cfg = _config(config)
    _report(run_environments(cfg), cfg.dataset_dir)


def main() -> None:
    """Entry point: expected failures (AporError) become one red line and exit code 2, no traceback."""
    try:
        app()
    except AporError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)
