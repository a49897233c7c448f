"""Training data: the seeded inputs of one model's training, shared by both trainers.

Contract: `training_set(problem, config, seed)` gives the synthetic partial scenes of the
problem's history and their training instances; `minibatch_schedule` the order in which a model
sees them; `init_params` its initial parameters. Each draws from its own stream,
derive_seed(seed, "pem", problem_id, "scenes" | "shuffle" | "init"), so a model's data never
depends on which other models are trained alongside it. `encode_scenes` turns scenes given as
(vocab index, surface index) pairs into the padded context arrays (Scenes) both trainers read.

Training instances (from the history only). For each demonstration, X = its placed instances.
Up to C_max = 8 distinct synthetic partial scenes, each moving r ~ U{1..min(r_max = 6, |X|)}
instances of X (chosen uniformly) to UNPLACED. "Up to": when the demonstration allows no more
than C_max distinct removal sets, each of them is used once; otherwise C_max distinct sets are
drawn. A demonstration with no placed instance gives one scene with nothing removed. In each
scene every instance lying on UNPLACED is one training instance: a moved one with its true
surface as target, one the demonstration itself left unplaced with target UNPLACED; its context
is that scene's ctx-by-surface, UNPLACED bucket included (so the instance itself is part of the
UNPLACED context, as at inference).

Minibatches: each epoch a fresh uniform permutation of the model's instances cut into pieces of
config.batch_size (the last piece of an epoch may be smaller). Initialisation: E_o, E_s, K and
e_empty ~ N(0, config.init_std^2), b = 0.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from apor.eval.pem.config import PEMConfig
from apor.eval.pem.problems import PEMProblem
from apor.seeding import derive_seed

@dataclass(frozen=True)
class Scenes:
    """Partial scenes as padded context lists: entry j of scene i is object obj[i, j] on surface
    surf[i, j] with weight w[i, j] = 1/|C_surface| (0 for padding)."""

    obj: np.ndarray  # (n_scenes, L) int
    surf: np.ndarray  # (n_scenes, L) int
    w: np.ndarray  # (n_scenes, L) float64
    n_empty: np.ndarray  # (n_scenes,) number of surfaces of S+ with nothing on them

    def vocab_weights(self, n_vocab: int) -> np.ndarray:
        """(n_scenes, n_vocab): sum of an object's entry weights (sum_s c_s = this @ E_o)."""
        out = np.zeros((len(self.obj), n_vocab))
        rows = np.repeat(np.arange(len(self.obj)), self.obj.shape[1])
        np.add.at(out, (rows, self.obj.ravel()), self.w.ravel())
        return out

    def surface_weights(self, n_surfaces: int, n_vocab: int) -> np.ndarray:
        """(n_scenes, n_surfaces, n_vocab): c_s = this[i, s] @ E_o (dense, for the reference)."""
        out = np.zeros((len(self.obj), n_surfaces, n_vocab))
        rows = np.repeat(np.arange(len(self.obj)), self.obj.shape[1])
        np.add.at(out, (rows, self.surf.ravel(), self.obj.ravel()), self.w.ravel())
        return out


def _encode(scene: np.ndarray, pos: np.ndarray, obj: np.ndarray, surf: np.ndarray, n_scenes: int, n_surfaces: int) -> Scenes:
    """Scenes from flat entries: entry k is object obj[k] on surf[k], at position pos[k] of scene[k]."""
    width = int(pos.max(initial=-1)) + 1 or 1
    sizes = np.bincount(scene * n_surfaces + surf, minlength=n_scenes * n_surfaces)
    out_obj = np.zeros((n_scenes, width), dtype=np.intp)
    out_surf = np.zeros((n_scenes, width), dtype=np.intp)
    out_w = np.zeros((n_scenes, width))
    out_obj[scene, pos] = obj
    out_surf[scene, pos] = surf
    out_w[scene, pos] = 1.0 / sizes[scene * n_surfaces + surf]
    n_empty = np.count_nonzero(sizes.reshape(n_scenes, n_surfaces) == 0, axis=1).astype(np.float64)
    return Scenes(out_obj, out_surf, out_w, n_empty)


def encode_scenes(scenes: Sequence[Sequence[tuple[int, int]]], n_surfaces: int) -> Scenes:
    """Padded context arrays from scenes given as (vocab index, surface index) per instance."""
    lengths = [len(s) for s in scenes]
    flat = np.array([e for s in scenes for e in s], dtype=np.intp).reshape(-1, 2)
    scene = np.repeat(np.arange(len(scenes)), lengths)
    pos = np.concatenate([np.arange(n) for n in lengths]) if scenes else np.zeros(0, np.intp)
    return _encode(scene, pos.astype(np.intp), flat[:, 0], flat[:, 1], len(scenes), n_surfaces)


@dataclass(frozen=True)
class TrainingSet:
    """Training instances of one problem: object x, target surface y, index of its scene."""

    scenes: Scenes
    x: np.ndarray
    y: np.ndarray
    scene: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


def _removal_sets(n_placed: int, config: PEMConfig, rng: np.random.Generator) -> list[tuple[int, ...]]:
    """Distinct sets of positions (in the demonstration's placed list) to move to UNPLACED."""
    if n_placed == 0:
        return [()]
    r_top = min(config.r_max, n_placed)
    n_distinct = sum(math.comb(n_placed, r) for r in range(1, r_top + 1))
    if n_distinct <= config.c_max:
        return [c for r in range(1, r_top + 1) for c in combinations(range(n_placed), r)]
    chosen: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    while len(chosen) < config.c_max:  # candidates in rounds: r ~ U{1..r_top}, then r of n uniformly
        sizes = rng.integers(1, r_top + 1, size=2 * config.c_max)
        order = np.argsort(rng.random((2 * config.c_max, n_placed)), axis=1)
        for r, row in zip(sizes, order):
            subset = tuple(sorted(row[:r].tolist()))
            if subset not in seen and len(chosen) < config.c_max:
                seen.add(subset)
                chosen.append(subset)
    return chosen


def training_set(problem: PEMProblem, config: PEMConfig, seed: int) -> TrainingSet:
    """The synthetic partial scenes of the history and their instances (see the module docstring)."""
    rng = np.random.default_rng(derive_seed(seed, "pem", problem.problem_id, "scenes"))
    u, n_s = problem.unplaced, len(problem.surfaces)
    parts: dict[str, list[np.ndarray]] = defaultdict(list)
    n_scenes = 0
    for demo in problem.history:
        obj = np.array([o for o, _ in demo], dtype=np.intp)
        surf = np.array([s for _, s in demo], dtype=np.intp)
        placed = np.flatnonzero(surf != u)
        removals = _removal_sets(len(placed), config, rng)
        moved = np.zeros((len(removals), len(demo)), dtype=bool)
        for i, removal in enumerate(removals):
            moved[i, placed[list(removal)]] = True
        scene_surf = np.where(moved, u, surf[None, :])  # (scenes, instances of the demonstration)
        rows, cols = np.nonzero(moved | (surf == u)[None, :])  # every instance lying on UNPLACED
        parts["x"].append(obj[cols])
        parts["y"].append(surf[cols])
        parts["scene"].append(rows + n_scenes)
        parts["e_scene"].append(np.repeat(np.arange(len(removals)), len(demo)) + n_scenes)
        parts["e_pos"].append(np.tile(np.arange(len(demo)), len(removals)))
        parts["e_obj"].append(np.tile(obj, len(removals)))
        parts["e_surf"].append(scene_surf.ravel())
        n_scenes += len(removals)
    cat = {k: np.concatenate(v).astype(np.intp) if v else np.zeros(0, np.intp) for k, v in parts.items()}
    if not cat:
        cat = {k: np.zeros(0, np.intp) for k in ("x", "y", "scene", "e_scene", "e_pos", "e_obj", "e_surf")}
    scenes = _encode(cat["e_scene"], cat["e_pos"], cat["e_obj"], cat["e_surf"], n_scenes, n_s)
    return TrainingSet(scenes, cat["x"], cat["y"], cat["scene"])


def minibatch_schedule(n_instances: int, config: PEMConfig, seed: int, problem_id: str) -> np.ndarray:
    """The model's minibatches in order, (epochs * ceil(N / batch_size), batch_size), -1 = padding:
    each epoch a fresh uniform permutation of the N instances cut into batch_size pieces (the
    last piece of an epoch may be smaller)."""
    rng = np.random.default_rng(derive_seed(seed, "pem", problem_id, "shuffle"))
    n_b = config.batch_size
    per_epoch = -(-n_instances // n_b)
    order = np.full((config.epochs, per_epoch * n_b), -1, dtype=np.intp)
    if n_instances:
        order[:, :n_instances] = rng.permuted(np.tile(np.arange(n_instances), (config.epochs, 1)), axis=1)
    return order.reshape(config.epochs * per_epoch, n_b)


def init_params(problem: PEMProblem, config: PEMConfig, seed: int) -> dict[str, np.ndarray]:
    """Small Gaussian start (std config.init_std), b = 0; seeded per problem."""
    rng = np.random.default_rng(derive_seed(seed, "pem", problem.problem_id, "init"))
    n_v, n_s, d = len(problem.vocab), len(problem.surfaces), config.dim
    dtype = np.dtype(config.dtype)
    return {
        "E_o": (rng.standard_normal((n_v, d)) * config.init_std).astype(dtype),
        "E_s": (rng.standard_normal((n_s, d)) * config.init_std).astype(dtype),
        "K": (rng.standard_normal((n_s, d)) * config.init_std).astype(dtype),
        "b": np.zeros(n_s, dtype=dtype),
        "e_empty": (rng.standard_normal(d) * config.init_std).astype(dtype),
    }

