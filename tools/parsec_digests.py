"""Regenerate tests/data/parsec_prompt_digests.txt from a checkout of PARSEC's code:

    python tools/parsec_digests.py PATH/TO/PARSEC [--out tests/data/parsec_prompt_digests.txt]

Every string literal of PARSEC's prompt-building files (PROMPT_BUILDING: the three LLM
baselines' folders and their run_*.py scripts), read with `ast` (never imported or run), is
normalised and cut into runs of 8 words (apor.parsec.literals.run_digests); the file holds the
sha256 of each run, one per line, sorted, and none of the text. tests/integration/
test_parsec_digests.py fails when a git-tracked file of APOR has a run with one of these digests.
Run it again when the pinned commit (apor.parsec.source.PARSEC_COMMIT) changes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from apor.parsec.literals import LiteralMissing, digests_of, every_literal, parse

PROMPT_BUILDING = ("tidybot_core/*.py", "contextsortlm_core/*.py", "apricot_noquery_core/*.py",
                   "run_tidybot.py", "run_contextsortlm.py", "run_apricot_noquery.py")
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "parsec_prompt_digests.txt"


def prompt_building_files(checkout: Path) -> list[Path]:
    return sorted({p for pattern in PROMPT_BUILDING for p in checkout.glob(pattern) if p.is_file()})


def prompt_digests(checkout: Path) -> set[str]:
    """The run digests of every string literal of the checkout's PROMPT_BUILDING files."""
    files = prompt_building_files(checkout)
    if not files:
        raise SystemExit(f"{checkout}: none of {', '.join(PROMPT_BUILDING)} (not a PARSEC checkout?)")
    try:
        return {d for path in files for d in digests_of(every_literal(parse(path.read_bytes(), str(path))))}
    except LiteralMissing as exc:
        raise SystemExit(f"{checkout}: {exc}") from None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkout", type=Path, help="a checkout of kartikvrama/parsec")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the digest file to write")
    args = parser.parse_args(argv)
    digests = sorted(prompt_digests(args.checkout))
    args.out.write_text("".join(f"{d}\n" for d in digests), encoding="ascii")
    print(f"{len(digests)} digests of {len(prompt_building_files(args.checkout))} files -> {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
