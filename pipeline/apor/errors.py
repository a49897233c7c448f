"""Errors the CLI turns into one clear line and a non-zero exit."""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from apor.visible import escape_controls


class AporError(Exception):
    """Any expected failure: bad input, an unreachable server, an invalid dataset."""


class DataInvalid(AporError):
    """Data that was read is not valid: a dataset breaking its invariants, predictions that
    cannot be scored, a committed schema that is stale."""


class InputError(AporError):
    """A bad input file: names the file and the field, on one line. The file name, the field and
    the message may quote the file (a key, a value), so their control characters are escaped
    (a newline in a file name would otherwise fake a line of output); the attributes keep them."""

    def __init__(self, path: Path | str, field: str | None, message: str):
        self.path, self.field, self.message = Path(path), field, message
        where = f"{self.path}" + (f": field '{field}'" if field else "")
        super().__init__(escape_controls(f"{where}: {message}"))

    @classmethod
    def not_utf8(cls, path: Path | str, exc: UnicodeDecodeError) -> InputError:
        byte = exc.object[exc.start]
        return cls(path, None, f"not UTF-8 text (byte 0x{byte:02x} at offset {exc.start}); save the file as UTF-8")


class ReviewsUnreadable(InputError):
    """A dataset's review store (reviews/reviews.sqlite) is not a readable SQLite database."""


class OutputError(AporError):
    """The dataset folder cannot be written: another run holds it, it is not an APOR dataset (so
    replacing it could destroy something else), or its disk refuses writes (read-only, full)."""


class SettingError(AporError):
    """A bad setting from the environment: names the variable (never repeats a secret value)."""

    def __init__(self, variable: str, message: str):
        self.variable = variable
        super().__init__(f"{variable}: {message}")


def format_validation_error(exc: ValidationError, prefix: str = "") -> tuple[str, str]:
    """The first error of a pydantic ValidationError as (dotted field path, message)."""
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    field = ".".join(p for p in (prefix, loc) if p) or None
    return field or "(root)", first["msg"]
