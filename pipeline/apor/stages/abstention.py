"""Stage 4: controlled abstention (the reduced variant, `reduced40` at the paper's ratio 0.4).

Of the n objects the model left UNPLACED in an arrangement, keep round_half_up(ratio * n) chosen at
random and drop the others from the arrangement (paper, "Controlled Abstention"). Placed objects
are untouched and the order of the placements is preserved, so the reduced arrangement is a
subsequence of the raw one with exactly the same placed objects.

    >>> round_half_up(0.4, 5), round_half_up(0.4, 4), round_half_up(0.5, 1), round_half_up(0.4, 0)
    (2, 2, 1, 0)
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from decimal import Decimal

from apor.models import UNPLACED, Arrangement
from apor.schema import round_half_up
from apor.seeding import derive_rng

REDUCE_PURPOSE = "reduce"


def reduce_unplaced(arrangement: Arrangement, ratio: float | Decimal, rng: random.Random) -> Arrangement:
    """Keep round_half_up(ratio * n) of the arrangement's n UNPLACED objects, chosen with `rng`.

    The choice is drawn over the unplaced instance ids in sorted order, so it depends only on the
    generator and the set of unplaced objects, not on the order the model listed them in."""
    unplaced = sorted(p.instance_id for p in arrangement.placements if p.surface_id == UNPLACED)
    keep = set(rng.sample(unplaced, round_half_up(ratio, len(unplaced))))
    placements = [p for p in arrangement.placements if p.surface_id != UNPLACED or p.instance_id in keep]
    return arrangement.model_copy(update={"placements": placements})


def reduce_all(arrangements: Sequence[Arrangement], ratio: float | Decimal, master_seed: int) -> list[Arrangement]:
    """`reduce_unplaced` over every arrangement, each with its own generator
    derive_rng(master_seed, arrangement_id, "reduce"); same order as the input."""
    return [
        reduce_unplaced(a, ratio, derive_rng(master_seed, a.arrangement_id, REDUCE_PURPOSE)) for a in arrangements
    ]
