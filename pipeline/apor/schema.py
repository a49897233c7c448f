"""The benchmark's vocabulary: variant and split names, scenario modes, complexity terciles.

Ground floor (imports nothing of apor): the stages, the validator, the scorer and the dataset
layout all take their names from here, so none of them imports another for a word.

    >>> reduced_variant_name(0.4), reduced_variant_name(0.405), DEFAULT_REDUCED
    ('reduced40', 'reduced40.5', 'reduced40')
    >>> CLEAN_MODES
    ('empty', 'missing1', 'placed5_correct', 'placed10_correct', 'placed15_correct')
    >>> ERROR_MODES, PAIRED_MODE["placed10_err2"]
    (('placed5_err1', 'placed10_err2', 'placed15_err3'), 'placed10_correct')
    >>> round_half_up(0.4, 5), round_half_up(0.4, 4), round_half_up(0.5, 1), round_half_up(0.4, 0)
    (2, 2, 1, 0)
"""

from __future__ import annotations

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
#: (k, clean mode, corrupted mode) for the paper's correct-vs-corrupted table (k = 5, 10)
MODE_PAIRS: tuple[tuple[int, str, str], ...] = tuple((k, correct_mode(k), error_mode(k)) for k in (5, 10))

# ------------------------------------------------------------------ environments

TERCILES: tuple[str, ...] = ("low", "mid", "high")
