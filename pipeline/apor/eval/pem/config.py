"""PEM's settings and its one error: the paper's hyper-parameters and how the batched trainer runs
(PEMConfig), the parameter names every trainer shares (PARAM_NAMES), and PEMError for scenarios
that cannot form a problem. Imports nothing of the other PEM modules."""

from __future__ import annotations

from dataclasses import dataclass

from apor.errors import AporError

PARAM_NAMES: tuple[str, ...] = ("E_o", "E_s", "K", "b", "e_empty")


class PEMError(AporError):
    """Scenarios that cannot form a PEM problem (inconsistent history or surfaces, unknown surface)."""


@dataclass(frozen=True)
class PEMConfig:
    """The paper's hyper-parameters (Implementation details), plus how the batched trainer runs."""

    dim: int = 32
    epochs: int = 60
    batch_size: int = 16
    lr: float = 0.01
    weight_decay: float = 0.001  # L2 in the gradient, as torch.optim.Adam(weight_decay=...)
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    c_max: int = 8  # synthetic partial scenes per demonstration (at most)
    r_max: int = 6  # removals per synthetic scene (at most)
    init_std: float = 0.1  # N(0, init_std^2) for E_o, E_s, K, e_empty; b starts at 0
    seeds: tuple[int, ...] = (42, 43, 44, 45, 46)
    dtype: str = "float32"  # torch's default; float64 for exact cross-checks
    chunk_size: int = 48  # models per padded chunk of the batched trainer (cache-sized)
    workers: int = 2  # worker processes for the chunks (1: in this process)

