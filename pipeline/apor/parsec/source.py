"""Where PARSEC's code comes from (kartikvrama/parsec, MIT licence), pinned and verified: the
code-form baselines read their prompt texts from it (eval/codeform/texts.py) and
`apor import parsec` its labels/ folder. APOR ships none of PARSEC's text.

    checkout = locate(ParsecSettings(), explicit=Path("parsec"))   # --parsec, if given
    data = checkout.read("tidybot_core/prompt_template_tidybot.py")  # bytes, sha256-checked

Where the checkout is, in this order:

1. `explicit` (the `--parsec PATH` flag), else APOR_PARSEC_DIR, else the settings' `path`;
2. else the clone in the user's cache, `$XDG_CACHE_HOME/apor/parsec/<commit>` (XDG_CACHE_HOME
   unset or relative: `~/.cache`);
3. else `git clone` of the settings' `source` into that cache folder, then a checkout of
   `commit`: once, into a hidden folder renamed into place when complete, so an interrupted
   clone leaves nothing that looks like a checkout.

What is checked: a checkout with `.git` must be at `commit` (`git rev-parse HEAD`); every file
read is checked against its sha256 in PINNED (a digest is a fact, so this holds for a copy
without `.git` too). Any refusal is one ParsecSourceError line that says what to do, before
anything of the run is written.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from apor.errors import AporError

PARSEC_REPOSITORY = "kartikvrama/parsec"
PARSEC_SOURCE = f"https://github.com/{PARSEC_REPOSITORY}.git"
PARSEC_COMMIT = "bf9f3688d81a6a6f440e08bc28392f8601e2a946"
#: PARSEC's licence (MIT), at the pinned commit.
PARSEC_LICENSE_URL = f"https://github.com/{PARSEC_REPOSITORY}/blob/{PARSEC_COMMIT}/LICENSE"
ENV_VAR = "APOR_PARSEC_DIR"

#: sha256 of every file of PARSEC's that APOR reads, as it is at PARSEC_COMMIT.
PINNED: dict[str, str] = {
    "tidybot_core/prompt_template_tidybot.py": "d93dedd738fddc0b67f51b0b44aa93308a163258dc5cd1a8d6ec2073b4918368",
    "tidybot_core/utils_tidybot.py": "e6d76606cd78ed48c71421743e60f9b33077402d21bb6bccf624fb77f95ab03f",
    "contextsortlm_core/prompt_template_contextsortlm.py": "71e6b4f014d5053099a3d4e2f5110c650152f027b04e723d624f99ded11a5513",
    "contextsortlm_core/utils_contextsortlm.py": "42f8d1bcbdcd6034624f0408aebff06ae7136e392910db58d0c326ad1bab6e3f",
    "run_contextsortlm.py": "44a97eaeec795e5aa3328e4a89f26747d033d5f4f5a75f0308a32b2da9384032",
    "apricot_noquery_core/prompt_template_apricot_noquery.py": "acb9072625ae52ddff91cbf3e8c41de7e311878d92a887ae429564e2cc7051fa",
    "apricot_noquery_core/utils_apricot_noquery.py": "3f359773b446fde9e7bafc5ac73a00db0e343b8ecb245d62f8d8b0e0f0f23e02",
    "labels/surface_labels_2024_02_29.json": "47d91587b9b555073a1b4442b028025be2cf45c27b73fa8a3a2486b8f5040130",
    "labels/object_labels_2024_06_26.csv": "b7387183ed6f4b886b90ae3d29939316cde72bfa1d42e57851e07fa4b56a7348",
}
LABELS = "labels"
#: A clone that takes longer than this is refused (a stalled connection must not hang a run).
CLONE_TIMEOUT_S = 600


class ParsecSourceError(AporError):
    """No usable PARSEC checkout: what is wrong, then what to do."""

    def __init__(self, problem: str, commit: str = PARSEC_COMMIT):
        super().__init__(f"{problem}; clone {PARSEC_REPOSITORY} at {commit} and pass --parsec PATH")


class ParsecSettings(BaseModel):
    """The eval config's `parsec:` section."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: str = Field(PARSEC_SOURCE, min_length=1, description="The git URL (or folder) to clone PARSEC from.")
    commit: str = Field(PARSEC_COMMIT, pattern=r"^[0-9a-f]{40}$", description="The commit a checkout must be at (40 hex digits).")
    path: Path | None = Field(None, description="A local checkout (APOR_PARSEC_DIR and --parsec override it); unset: the clone in the user's cache.")


@dataclass(frozen=True)
class Checkout:
    """A PARSEC checkout whose commit was checked; `read` checks each file against `pins`."""

    root: Path
    commit: str
    pins: dict[str, str] = field(default_factory=lambda: dict(PINNED))

    def read(self, relative: str) -> bytes:
        """The bytes of `relative`, refused unless their sha256 is the pinned one."""
        path = self.root / relative
        wanted = self.pins.get(relative)
        if wanted is None:
            raise ValueError(f"{relative} has no pinned sha256")  # a file APOR reads is always pinned
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise ParsecSourceError(f"{path}: missing from the PARSEC checkout", self.commit) from None
        except OSError as exc:
            raise ParsecSourceError(f"{path}: cannot be read ({exc.strerror})", self.commit) from None
        if hashlib.sha256(data).hexdigest() != wanted:
            raise ParsecSourceError(f"{path}: not the file of PARSEC at {self.commit[:12]} (its sha256 differs)", self.commit)
        return data

    def folder(self, relative: str) -> Path:
        """`relative`, a folder of the checkout, once every pinned file under it is checked."""
        for name in sorted(self.pins):
            if name.startswith(f"{relative}/"):
                self.read(name)
        return self.root / relative


def cache_folder(commit: str) -> Path:
    """Where the clone of `commit` lives: $XDG_CACHE_HOME/apor/parsec/<commit>, or ~/.cache/... ."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    if not Path(base).is_absolute():  # the XDG rule: a relative value is ignored
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:
            raise ParsecSourceError("no home folder to cache PARSEC in (HOME unset); set XDG_CACHE_HOME", commit) from None
    return Path(base) / "apor" / "parsec" / commit


def locate(settings: ParsecSettings, explicit: Path | None = None, *, root: Path | None = None,
           pins: dict[str, str] | None = None) -> Checkout:
    """The checkout to read (see the module docstring). `root` resolves a relative settings `path`
    (the config file's folder). `pins` defaults to PINNED."""
    pins = dict(PINNED if pins is None else pins)
    given = explicit or (Path(os.environ[ENV_VAR]) if os.environ.get(ENV_VAR) else None)
    if given is None and settings.path is not None:
        given = settings.path if settings.path.is_absolute() or root is None else root / settings.path
    if given is not None:
        if not given.is_dir():
            raise ParsecSourceError(f"{given}: no such folder", settings.commit)
        return _checked(given, settings.commit, pins)
    cached = cache_folder(settings.commit)
    if not cached.exists():
        clone(settings.source, settings.commit, cached)
    elif not (cached / ".git").exists():  # every clone made here has it: something else is in the way
        raise ParsecSourceError(f"{cached}: not a clone of PARSEC (delete it to clone again)", settings.commit)
    return _checked(cached, settings.commit, pins)


def labels_folder(explicit: Path | None = None) -> Path:
    """The labels/ folder of the PARSEC checkout `locate` finds with the pinned settings (for
    `apor import parsec` without --labels), its label files checked."""
    return locate(ParsecSettings(), explicit).folder(LABELS)


def _checked(root: Path, commit: str, pins: dict[str, str]) -> Checkout:
    if (root / ".git").exists():
        head = _git(["-C", str(root), "rev-parse", "--verify", "HEAD"], commit, f"{root}: cannot read its commit").strip()
        if head != commit:
            raise ParsecSourceError(f"{root}: at commit {head[:12]}, not {commit[:12]}", commit)
    return Checkout(root, commit, pins)


def clone(source: str, commit: str, dest: Path) -> None:
    """`git clone source` at `commit` into `dest` (absent), through a hidden folder beside it."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".partial", dir=dest.parent))
    except OSError as exc:
        raise ParsecSourceError(f"cannot write the cache folder {dest.parent} ({exc.strerror}); "
                                "set XDG_CACHE_HOME to a writable folder", commit) from None
    try:
        _git(["clone", "--quiet", "--no-checkout", "--", source, str(work)], commit, f"git clone {source} failed")
        _git(["-C", str(work), "checkout", "--quiet", "--detach", commit], commit, f"{source} has no commit {commit[:12]}")
        try:
            work.rename(dest)
        except OSError:
            if not dest.is_dir():  # else another run's clone won the race: use it
                raise ParsecSourceError(f"cannot move the clone into {dest}", commit) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _git(args: list[str], commit: str, failure: str) -> str:
    """git's output; a ParsecSourceError with `failure` and git's last line when it fails."""
    env = {**os.environ, "GIT_TERMINAL_PROMPT": "0"}  # never wait for a password
    try:
        done = subprocess.run(["git", *args], capture_output=True, text=True, env=env, timeout=CLONE_TIMEOUT_S)
    except FileNotFoundError:
        raise ParsecSourceError("git is not installed (it fetches and checks PARSEC's code)", commit) from None
    except subprocess.TimeoutExpired:
        raise ParsecSourceError(f"{failure}: no answer within {CLONE_TIMEOUT_S} s", commit) from None
    if done.returncode != 0:
        last = next((line.strip() for line in reversed(done.stderr.splitlines()) if line.strip()), f"exit {done.returncode}")
        raise ParsecSourceError(f"{failure} ({last})", commit)
    return done.stdout


__all__ = [
    "ENV_VAR",
    "LABELS",
    "PARSEC_COMMIT",
    "PARSEC_LICENSE_URL",
    "PARSEC_REPOSITORY",
    "PARSEC_SOURCE",
    "PINNED",
    "Checkout",
    "ParsecSettings",
    "ParsecSourceError",
    "cache_folder",
    "clone",
    "labels_folder",
    "locate",
]
