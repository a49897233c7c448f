"""Derived random generators: one stream per (master seed, entity, purpose).

No stage draws from a shared global stream, so a result never depends on processing order,
concurrency or which other profiles exist.
"""

from __future__ import annotations

import hashlib
import random


def derive_seed(master_seed: int, *parts: object) -> int:
    """A 63-bit integer seed from the master seed and any identifying parts."""
    text = "\x1f".join([str(master_seed), *map(str, parts)])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def derive_rng(master_seed: int, *parts: object) -> random.Random:
    """A private `random.Random` for one entity and one purpose (`derive_rng(7, env_id, "pool")`)."""
    return random.Random(derive_seed(master_seed, *parts))
