"""What the commands print: every line passes `echo`, since it may quote a file, a server or a
URL (`for_terminal`: no control sequence reaches the terminal, no credential).

`on_stop(kept)`: a command says what it keeps if Ctrl-C or SIGTERM stops it; `apor` prints that
as one line, `stop_line()`, when it is stopped."""

from __future__ import annotations

import typer

from apor.llm.untrusted import for_terminal

_kept = ["nothing half-written is left"]  # the running command's, once it says


def echo(text: str, *, err: bool = False, nl: bool = True, fg: str | None = None) -> None:
    """Print `text` made fit for the terminal (stderr with `err`, in colour `fg`)."""
    typer.secho(for_terminal(text), err=err, nl=nl, fg=fg)


def on_stop(kept: str) -> None:
    """What the running command keeps if it is stopped (replaces the default)."""
    _kept[0] = kept


def stop_line() -> str:
    return f"stopped: {_kept[0]}"
