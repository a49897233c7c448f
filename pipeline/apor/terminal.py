"""What the commands print: every line passes `echo`, since it may quote a file, a server or a
URL (`for_terminal`: no control sequence reaches the terminal, no credential)."""

from __future__ import annotations

import typer

from apor.llm.untrusted import for_terminal


def echo(text: str, *, err: bool = False, nl: bool = True, fg: str | None = None) -> None:
    """Print `text` made fit for the terminal (stderr with `err`, in colour `fg`)."""
    typer.secho(for_terminal(text), err=err, nl=nl, fg=fg)
