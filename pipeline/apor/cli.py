"""The `apor` command line: parses options and calls the runners; no logic of its own."""

from __future__ import annotations

import importlib.metadata
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path

import typer
import typer.core

from apor.config import RunConfig, load_run_config
from apor.errors import AporError, DataInvalid, InputError
from apor.eval.command import eval_command, score_command
from apor.inputs import input_schemas
from apor.llm.errors import EndpointDown, EndpointSettingError
from apor.llm.untrusted import for_terminal
from apor.terminal import echo, on_stop, stop_line



class _WholeHelpGroup(typer.core.TyperGroup):
    """Lists each command with its help's whole first sentence, wrapped, never cut with `...`."""

    def format_commands(self, ctx: typer.Context, formatter) -> None:  # formatter: click's HelpFormatter
        rows = [(name, command.get_short_help_str(limit=10_000)) for name in self.list_commands(ctx)
                if (command := self.get_command(ctx, name)) is not None and not command.hidden]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


#: Every command group's help: plain text, so an option's name is never cut at 80 columns (rich's
#: table showed `--generation-con…`) and a switch shows no type (rich showed `<bool>`, `-v <int>`);
#: `-h` as well as `--help`.
HELP_SETTINGS: dict = {"rich_markup_mode": None, "cls": _WholeHelpGroup,
                       "context_settings": {"help_option_names": ["-h", "--help"], "max_content_width": 100}}

app = typer.Typer(help="Regenerate the APOR benchmark and score predictions on it.", no_args_is_help=True, **HELP_SETTINGS)

#: Exit codes by error type (README "Exit codes"): the first listed type the error is an
#: instance of decides. 0 is success; click's own usage errors exit 2 as well.
EXIT_CODES: tuple[tuple[type[BaseException], int], ...] = (
    (DataInvalid, 1),  # a dataset with violations, predictions refused, a stale schema
    (EndpointSettingError, 2),  # a malformed endpoint URL is a usage error, not an outage
    (EndpointDown, 3),  # the endpoint or the embedded LLM is unavailable
    (AporError, 2),  # bad input or usage: a file and field named
)


def exit_code(error: BaseException) -> int:
    return next(code for kind, code in EXIT_CODES if isinstance(error, kind))


def _version(show: bool) -> None:
    if show:
        echo(f"apor {importlib.metadata.version('apor')}")
        raise typer.Exit()


class _ForTerminal(logging.Formatter):
    """Formats every record the handler shows fit for the terminal (`for_terminal`), whichever
    logger it comes from: the HTTP library's request lines quote the endpoint URL, user-info and
    all; other lines may quote a file. The traceback is part of the formatted text, so it is made
    fit too. A formatter, not a filter: the record itself is left as it was, for every other
    handler that sees it."""

    def format(self, record: logging.LogRecord) -> str:
        return for_terminal(super().format(record))


def configure_logging(verbose: int, quiet: bool) -> None:
    """apor's log lines (the dialect probe, failed requests) on stderr through rich: warnings by
    default, info with -v, debug (other libraries' lines included) with -vv, errors only with -q.
    Python warnings (a library's, e.g. matplotlib on a glyph of a profile name) are log lines too,
    so every line shown passes the same formatter (`_ForTerminal`)."""
    from rich.console import Console
    from rich.logging import RichHandler

    if quiet:
        level = logging.ERROR
    else:
        level = {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)
    handler = RichHandler(console=Console(stderr=True), show_time=False, show_path=False, markup=False)
    handler.setFormatter(_ForTerminal("%(message)s"))
    others = logging.DEBUG if level == logging.DEBUG else max(level, logging.WARNING)
    logging.basicConfig(level=others, handlers=[handler], format="%(message)s", force=True)
    logging.getLogger("apor").setLevel(level)
    logging.captureWarnings(True)


def _show_progress(ctx: typer.Context, progress: bool | None) -> bool:
    """--progress / --no-progress when given, else shown unless -q."""
    if progress is not None:
        return progress
    return not ctx.find_root().params.get("quiet", False)


@app.callback()
def main_options(
    verbose: int = typer.Option(0, "--verbose", "-v", count=True, show_default=False,
                                help="More log lines: -v info (dialect choice), -vv debug (repeat the flag; it takes no value)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Errors only: no log lines, no progress bar."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Regenerate the APOR benchmark and score predictions on it."""
    if verbose and quiet:
        raise typer.BadParameter("--verbose and --quiet exclude each other")
    configure_logging(verbose, quiet)

ConfigOption = typer.Option(
    None, "--config", "-c",
    help="Run preset: a YAML file, or a bundled preset's name (apor, mini). "
    "Default: configs/apor.yaml here, else the bundled apor preset.",
)


def _config(path: Path | None) -> RunConfig:
    config = load_run_config(path)
    on_stop(f"nothing half-written is left; {config.dataset_dir} is as it was or complete (a dataset is replaced "
            f"whole), and the LLM answers received are kept in {config.path('cache')}: the same command resumes from them")
    return config


def _report(counts: dict[str, int | str], where: Path) -> None:
    echo(", ".join(f"{k}: {v}" for k, v in counts.items()) + f"  ->  {where}")


@app.command("validate-inputs")
def validate_inputs(config: Path | None = ConfigOption) -> None:
    """Check catalogs/ and profiles/; exit non-zero naming the file and field of the first problem."""
    from apor.runner import load_inputs

    inputs = load_inputs(_config(config))
    echo(
        f"ok: {len(inputs.catalog.furniture)} furniture pieces, {len(inputs.catalog.rooms)} rooms, "
        f"{len(inputs.catalog.objects)} objects, {len(inputs.profiles)} profiles"
    )


@app.command()
def schemas(
    root: Path = typer.Option(Path("."), help="Project root."),
    check: bool = typer.Option(False, "--check", help="Exit non-zero if a committed schema is stale."),
) -> None:
    """Write (or --check) the JSON Schemas of the YAML inputs, generated from the records."""
    from apor.outputs import refuse_unsafe_output

    schemas = input_schemas()
    if not check:
        for rel in schemas:
            refuse_unsafe_output(root / rel, "--root")
    stale = []
    for rel, text in schemas.items():
        path = root / rel
        if check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(rel)
        else:
            path.write_text(text, encoding="utf-8")
            echo(f"wrote {path}")
    if stale:
        raise DataInvalid(f"stale JSON Schema(s): {', '.join(stale)}; run `apor schemas`")


@app.command()
def init(folder: Path = typer.Argument(..., help="Working folder to create or fill (its input folders must not exist yet).")) -> None:
    """Copy the editable inputs (catalogs/, profiles/, prompts/, configs/) into FOLDER, which then works like a clone."""
    from apor.bundled import init_project
    from apor.outputs import refuse_unsafe_output

    refuse_unsafe_output(folder, "FOLDER")

    for made in init_project(folder):
        echo(f"wrote {made}/")
    echo(f"next: cd {folder} && apor run --config configs/mini.yaml")


@app.command()
def catalogs(config: Path | None = ConfigOption) -> None:
    """Stage 1: write catalog/objects, furniture and surfaces Parquet files."""
    from apor.runner import run_catalogs

    cfg = _config(config)
    _report(run_catalogs(cfg), cfg.dataset_dir / "catalog")


@app.command()
def environments(config: Path | None = ConfigOption) -> None:
    """Stage 2: write profiles, users and environments Parquet files."""
    from apor.runner import run_environments

    cfg = _config(config)
    _report(run_environments(cfg), cfg.dataset_dir)


ProgressOption = typer.Option(None, "--progress/--no-progress", help="Show the live progress bar (default: unless -q).")


@app.command()
def generate(ctx: typer.Context, config: Path | None = ConfigOption, progress: bool | None = ProgressOption) -> None:
    """Stage 3: arrangements from the LLM (arrangements/raw.parquet, failures.parquet)."""
    from apor.runner import run_generate

    cfg = _config(config)
    _report(run_generate(cfg, _show_progress(ctx, progress)), cfg.dataset_dir)


@app.command()
def reduce(config: Path | None = ConfigOption) -> None:
    """Stage 4: the controlled-abstention variant (arrangements/reduced40.parquet)."""
    from apor.runner import run_reduce

    cfg = _config(config)
    _report(run_reduce(cfg), cfg.dataset_dir)


@app.command()
def scenarios(config: Path | None = ConfigOption) -> None:
    """Stage 5: scenarios of both variants (scenarios/<variant>/{clean,errors}.parquet)."""
    from apor.runner import run_scenarios

    cfg = _config(config)
    _report(run_scenarios(cfg), cfg.dataset_dir)


@app.command()
def run(ctx: typer.Context, config: Path | None = ConfigOption, progress: bool | None = ProgressOption) -> None:
    """Every stage, then the dataset card, manifest and stats; the folder is replaced atomically."""
    from apor.card import UNPLACED_SHARE_OF_ACTIONABLE
    from apor.runner import run_all
    from apor.schema import RAW

    cfg = _config(config)
    result = run_all(cfg, _show_progress(ctx, progress))
    stats = result.stats
    evaluated = stats["by_variant"][stats["evaluation_variant"]]
    echo(f"dataset: {result.path}")
    echo(
        f"  arrangements: {stats['by_variant'][RAW]['arrangements']} "
        f"(failed: {stats['generation']['failed_arrangements']}), "
        f"{stats['evaluation_variant']} scenarios: {evaluated['scenarios']['clean']} clean, "
        f"{evaluated['scenarios']['errors']} with errors, {UNPLACED_SHARE_OF_ACTIONABLE} {evaluated['gt_unplaced_ratio']}"
    )
    from apor.fidelity import FidelityReport, verdict

    echo(verdict(FidelityReport.from_stats(stats)))


@app.command()
def validate(dataset: Path = typer.Argument(..., help="A dataset folder (datasets/<name>).")) -> None:
    """Check every invariant of an exported dataset from its files alone; exit 1 listing violations."""
    from apor.checks.dataset import validate_dataset

    if not dataset.is_dir():  # a usage error, as for every other command (exit 2), not a violation
        raise InputError(dataset, None, "dataset folder not found")
    violations = validate_dataset(dataset)
    for v in violations:
        echo(str(v))
    if violations:
        echo(f"{len(violations)} violation(s) in {dataset}", err=True, fg=typer.colors.RED)
        raise typer.Exit(1)
    echo(f"ok: {dataset} satisfies every invariant")


@app.command()
def fidelity(
    dataset: Path = typer.Argument(..., help="A dataset folder (datasets/<name>)."),
    json_path: Path | None = typer.Option(None, "--json", help="Also write the report as JSON here."),
) -> None:
    """Whether the arrangements follow their profiles: per-profile figures, signatures, separability,
    and the human reviews (`apor view`) when there are any."""
    from apor.dataset import DatasetLayout
    from apor.fidelity import fidelity_report, render_markdown
    from apor.io import write_json
    from apor.outputs import refuse_unsafe_output
    from apor.reviews import dataset_reviews, render_reviews_markdown, summarize_reviews

    if json_path is not None:
        refuse_unsafe_output(json_path, "--json")
    report = fidelity_report(dataset)
    stored = dataset_reviews(DatasetLayout.discover(dataset))
    reviews = summarize_reviews(stored.reviews)
    shown = reviews or stored.stale or stored.skipped
    if json_path is not None:
        extra = {
            "reviews": {pid: r.to_dict() for pid, r in reviews.items()},
            "stale_reviews": stored.stale,
            "skipped_review_rows": [{"row_id": s.row_id, "reason": s.reason} for s in stored.skipped],
        } if shown else {}
        write_json({**report.to_json(), **extra}, json_path)
    names = {pid: p.name for pid, p in report.profiles.items()}
    section = render_reviews_markdown(reviews, names, stored.stale, stored.skipped) if shown else ""
    echo(render_markdown(report) + section, nl=False)


app.command("score")(score_command)
app.command("eval")(eval_command)


@app.command()
def view(
    dataset: Path = typer.Argument(..., help="A dataset folder (datasets/<name>)."),
    port: int = typer.Option(8765, help="Port (0: any free one)."),
    host: str = typer.Option("127.0.0.1", help="Address to bind; anything but 127.0.0.1 exposes the reviews API."),
    predictions: Path | None = typer.Option(None, "--predictions", help="Predictions to colour and score (as `apor score`)."),
    variant: str | None = typer.Option(None, help="Scenario variant of --predictions (default: the dataset's reduced one)."),
) -> None:
    """Browse the dataset and review its arrangements in a local web page (prints its URL)."""
    from apor.view.app import create_app, serve

    serve(create_app(dataset, predictions, variant), host=host, port=port, echo=echo)


reviews_app = typer.Typer(help="Human reviews of the arrangements (made with `apor view`).", no_args_is_help=True, **HELP_SETTINGS)
app.add_typer(reviews_app, name="reviews")


@reviews_app.command("export")
def reviews_export(
    dataset: Path = typer.Argument(..., help="A dataset folder (datasets/<name>)."),
    out: Path = typer.Option(..., "--out", "-o", help="Parquet file to write."),
) -> None:
    """The current reviews as Parquet (arrangement_id, profile_id, request_hash, reviewer, verdict, note,
    created_at); reviews of arrangements regenerated since (stale) are left out and counted."""
    from apor.reviews import describe_skipped, export_reviews

    reviews = export_reviews(dataset, out)
    left_out = [f"{reviews.stale} stale review(s) left out: their arrangements were regenerated"] if reviews.stale else []
    left_out += [f"{describe_skipped(reviews.skipped)} left out"] if reviews.skipped else []
    echo(f"{len(reviews.reviews)} review(s)  ->  {out}" + (f" ({'; '.join(left_out)})" if left_out else ""))

import_app = typer.Typer(help="Import another benchmark's data into a dataset folder of this layout.", no_args_is_help=True, **HELP_SETTINGS)
app.add_typer(import_app, name="import")


@import_app.command("parsec")
def import_parsec(
    users_dir: Path = typer.Argument(..., help="Folder of PARSEC's per-user JSON files (from the zip its README links)."),
    labels: Path | None = typer.Option(None, "--labels", help="PARSEC's labels/ folder (surface and object label files); default: the PARSEC checkout's labels/ (--parsec)."),
    parsec: Path | None = typer.Option(None, "--parsec", help="A checkout of PARSEC's code at the pinned commit, whose labels/ is the default (default: APOR_PARSEC_DIR, else a clone in the user's cache)."),
    name: str = typer.Option("parsec", "--name", help="Dataset folder name under datasets/."),
    user_log: Path | None = typer.Option(
        None, "--user-log", help="PARSEC's user log: keep only users whose ACQ is PASS (and in eligible_users.txt beside it)."
    ),
    seed: int = typer.Option(42, "--seed", help="Seed of the removal orders (PARSEC's own seed by default)."),
) -> None:
    """PARSEC's crowdsourced arrangements as datasets/<name>/ (PARSEC's filter and scenarios), validated."""
    from apor.parsec.runner import import_parsec as run_import
    from apor.parsec.source import labels_folder

    result = run_import(users_dir, labels or labels_folder(parsec), name=name, user_log=user_log, seed=seed)
    _report({"users": result.users, "left out by the user log": result.users_left_out, "arrangements": result.arrangements,
             "dropped by the filter": result.dropped, "scenarios": result.scenarios}, result.path)


llm_app = typer.Typer(help="The LLM endpoint: probe it, or run the embedded server.", no_args_is_help=True, **HELP_SETTINGS)
app.add_typer(llm_app, name="llm")


@llm_app.command("probe")
def llm_probe(config: Path | None = ConfigOption) -> None:
    """Which model and structured-output dialect the endpoint speaks (starts the embedded one if needed)."""
    import asyncio

    from apor.llm.client import probe

    echo(str(asyncio.run(probe(_config(config).llm))))


@llm_app.command("serve")
def llm_serve(
    config: Path | None = ConfigOption,
    port: int | None = typer.Option(
        None, help="Port on 127.0.0.1 of the first instance; the others take the next ones (default or 0: free ones)."
    ),
) -> None:
    """Run the embedded llama.cpp server in the foreground until Ctrl-C."""
    from apor.llm.embedded import serve_forever

    serve_forever(_config(config).llm, port=port)


catalog_app = typer.Typer(help="The object catalog.", no_args_is_help=True, **HELP_SETTINGS)
app.add_typer(catalog_app, name="catalog")


@catalog_app.command("expand")
def catalog_expand(
    profile: str = typer.Option(..., "--profile", "-p", help="Profile id the new objects should serve."),
    count: int = typer.Option(10, "--count", "-n", min=1, max=100),
    config: Path | None = ConfigOption,
) -> None:
    """Ask the LLM for new objects; append the valid, new ones to catalogs/objects_llm.yaml."""
    from apor.runner import run_catalog_expand

    expansion = run_catalog_expand(_config(config), profile, count)
    for obj in expansion.added:
        echo(f"+ {obj.name} ({obj.category}, {obj.color}; {', '.join(obj.rooms)})")
    for reason in expansion.rejected:
        echo(f"- rejected {reason}")
    echo(f"{len(expansion.added)} of {count} added in {expansion.requests} request(s)")


def _interrupt_on_sigterm() -> Callable[[], bool]:
    """SIGTERM unwinds like Ctrl-C (KeyboardInterrupt), so the same clean-up runs: half-written
    `.tmp` files and `.<name>.new-*` folders are removed, the embedded server is stopped.
    Returns whether a SIGTERM came."""
    received: list[int] = []

    def interrupt(signum: int, frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the clean-up short
        received.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    return lambda: bool(received)


def main() -> None:
    """Entry point: an expected failure (AporError) becomes one red line and the exit code of
    its type (EXIT_CODES), no traceback."""
    terminated = _interrupt_on_sigterm()
    try:
        app()
    except (SystemExit, KeyboardInterrupt) as stop:
        if terminated() or isinstance(stop, KeyboardInterrupt) or stop.code == 128 + signal.SIGINT:
            echo(stop_line(), err=True)  # typer turns Ctrl-C into exit 130, silently: say what was kept
        if terminated():  # the shell's code for "ended by SIGTERM"
            sys.exit(128 + signal.SIGTERM)
        raise
    except AporError as exc:
        echo(f"error: {exc}", err=True, fg=typer.colors.RED)  # it may quote a server, a file or a URL
        sys.exit(exit_code(exc))
