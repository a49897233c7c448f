"""The benchmark's vocabulary: variant and split names, scenario modes, complexity terciles.

Ground floor (imports nothing of apor): the stages, the validator, the scorer and the dataset
layout all take their names and rules from here (the split of a mode, the feasible modes of a
target, the id column of profiles.parquet), so none of them imports another for a word.

    >>> reduced_variant_name(0.4), reduced_variant_name(0.405), DEFAULT_REDUCED
    ('reduced40', 'reduced40.5', 'reduced40')
    >>> CLEAN_MODES
    ('empty', 'missing1', 'placed5_correct', 'placed10_correct', 'placed15_correct')
    >>> ERROR_MODES, PAIRED_MODE["placed10_err2"]
    (('placed5_err1', 'placed10_err2', 'placed15_err3'), 'placed10_correct')
    >>> split_of("missing1"), split_of("placed5_err1"), split_of("placed7_correct")
    ('clean', 'errors', None)
    >>> feasible_modes(n_objects=12, n_placed=11, n_surfaces=3)
    ('empty', 'missing1', 'placed5_correct', 'placed5_err1', 'placed10_correct', 'placed10_err2')
    >>> feasible_modes(n_objects=3, n_placed=0, n_surfaces=1), feasible_modes(0, 0, 4)
    (('empty',), ())
    >>> profile_id_column(["id", "name"]), profile_id_column(["profile_id"]), profile_id_column(["name"])
    ('id', 'profile_id', None)
    >>> round_half_up(0.4, 5), round_half_up(0.4, 4), round_half_up(0.5, 1), round_half_up(0.4, 0)
    (2, 2, 1, 0)
"""

from __future__ import annotations

from collections.abc import Iterable
from decimal import ROUND_HALF_UP, Decimal

# ------------------------------------------------------------------ variants and splits

RAW = "raw"
SPLITS: tuple[str, ...] = ("clean", "errors")
#: the paper's abstention ratio: the share of UNPLACED objects the reduced variant keeps
DEFAULT_ABSTENTION_RATIO = 0.4


def _exact(ratio: float | int | Decimal) -> Decimal:
    """The decimal the user wrote: 0.4 -> Decimal('0.4'), not 0.40000000000000002220446..."""
    if isinstance(ratio, Decimal):
        return ratio
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)):
        raise TypeError(f"ratio must be a number, got {type(ratio).__name__}")
    return Decimal(repr(ratio)) if isinstance(ratio, float) else Decimal(ratio)


def reduced_variant_name(ratio: float | int | Decimal) -> str:
    """`reduced40` for 0.4; exact decimals, so 0.405 is `reduced40.5`, never a twin of 0.4."""
    percent = (_exact(ratio) * 100).normalize()
    return f"reduced{percent:f}"


DEFAULT_REDUCED = reduced_variant_name(DEFAULT_ABSTENTION_RATIO)


def round_half_up(ratio: float | int | Decimal, n: int) -> int:
    """round(ratio * n) with halves rounded up, in exact decimal arithmetic (no float surprises):
    how many of n UNPLACED objects the reduced variant keeps."""
    r = _exact(ratio)
    if not Decimal(0) <= r <= Decimal(1):
        raise ValueError(f"ratio must be in [0, 1], got {ratio}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    return int((r * n).to_integral_value(rounding=ROUND_HALF_UP))


# ------------------------------------------------------------------ scenario modes

PLACED_KS: tuple[int, ...] = (5, 10, 15)
ERRORS_PER_K: dict[int, int] = {5: 1, 10: 2, 15: 3}


def correct_mode(k: int) -> str:
    return f"placed{k}_correct"


def error_mode(k: int) -> str:
    return f"placed{k}_err{ERRORS_PER_K[k]}"


CLEAN_MODES: tuple[str, ...] = ("empty", "missing1", *(correct_mode(k) for k in PLACED_KS))
ERROR_MODES: tuple[str, ...] = tuple(error_mode(k) for k in PLACED_KS)
MODES: tuple[str, ...] = CLEAN_MODES + ERROR_MODES
#: error mode -> the clean mode that shares its k in-scene objects
PAIRED_MODE: dict[str, str] = {error_mode(k): correct_mode(k) for k in PLACED_KS}
#: mode -> (k, n_errors)
MODE_SHAPE: dict[str, tuple[int | None, int]] = {
    "empty": (None, 0),
    "missing1": (None, 0),
    **{correct_mode(k): (k, 0) for k in PLACED_KS},
    **{error_mode(k): (k, ERRORS_PER_K[k]) for k in PLACED_KS},
}


#: How a dataset's scenarios are built (its run config's `scenario_rule`): APOR's modes above, or
#: PARSEC's removal series (`apor import parsec`): one `removed<m>` scenario per number m of the
#: goal's objects removed, m = 1..n, all clean.
SCENARIO_RULES: tuple[str, ...] = ("apor", "parsec")


def removed_mode(m: int) -> str:
    """PARSEC's scenario with the first m objects of its goal's removal order removed.

    >>> removed_mode(3), removed_count("removed3"), removed_count("removed0"), removed_count("empty")
    ('removed3', 3, None, None)
    """
    return f"removed{m}"


def removed_count(mode: str) -> int | None:
    """m of a `removed<m>` mode (m >= 1), None for any other mode."""
    digits = mode.removeprefix("removed")
    if digits == mode or not (digits.isascii() and digits.isdigit()) or digits.startswith("0"):
        return None
    return int(digits)


def split_of(mode: str, rule: str = "apor") -> str | None:
    """The split a mode's scenarios are written to (clean or errors) under `rule`; None for a mode
    outside that rule's vocabulary.

    >>> split_of("missing1"), split_of("placed5_err1"), split_of("removed2"), split_of("removed2", "parsec")
    ('clean', 'errors', None, 'clean')
    """
    if rule == "parsec":
        return "clean" if removed_count(mode) is not None else None
    if mode in CLEAN_MODES:
        return "clean"
    return "errors" if mode in ERROR_MODES else None


def feasible_modes(n_objects: int, n_placed: int, n_surfaces: int, rule: str = "apor") -> tuple[str, ...]:
    """The modes built for a target of `n_objects` objects, `n_placed` of them not UNPLACED, in an
    environment of `n_surfaces` real surfaces (that has a history, i.e. >= 2 arrangements), in
    build order. The rule: a mode is feasible only if its actionable list is non-empty (nothing to
    predict cannot be scored); empty needs an object, missing1 a placed one, placed{k}_correct more
    than k placed, and placed{k}_err{e} its _correct twin and a wrong real surface to show. Under
    PARSEC's rule, removed1 .. removed<n_objects>."""
    if rule == "parsec":
        return tuple(removed_mode(m) for m in range(1, n_objects + 1))
    modes = ["empty"] if n_objects >= 1 else []
    if n_placed >= 1:  # actionable: the one moved away, and every UNPLACED object
        modes.append("missing1")
    for k in PLACED_KS:
        if n_placed > k:  # actionable: the n_objects - k objects not shown
            modes.append(correct_mode(k))
            if n_surfaces >= 2:
                modes.append(error_mode(k))
    return tuple(modes)


#: (k, clean mode, corrupted mode) for the paper's correct-vs-corrupted table (k = 5, 10)
MODE_PAIRS: tuple[tuple[int, str, str], ...] = tuple((k, correct_mode(k), error_mode(k)) for k in (5, 10))

# ------------------------------------------------------------------ profiles

#: profiles.parquet names its id `id` (the Profile record's field); `profile_id` is accepted too
PROFILE_ID_COLUMNS: tuple[str, ...] = ("id", "profile_id")


def profile_id_column(columns: Iterable[str]) -> str | None:
    """The column of a profiles table that holds the profile ids (None when it has neither)."""
    names = set(columns)
    return next((c for c in PROFILE_ID_COLUMNS if c in names), None)


# ------------------------------------------------------------------ environments

TERCILES: tuple[str, ...] = ("low", "mid", "high")
