"""PEM, the Personalized Embedding Model (paper *PEM*; DESIGN.md "Reference scorer"), numpy only.

One model per (user, environment, target arrangement), trained from scratch on the target's
5-arrangement history only; every scenario of that target (its modes) is then predicted by the
same model from its own partial scene.

Model (d = 32). Parameters theta = {E_o, E_s, K, b, e_empty}: E_o one row per canonical
object_id of the problem's vocabulary (the history's objects and the scenarios' objects), and
E_s, K, b one row per surface of S+ (UNPLACED is a surface like the others, with its own
embedding, key, bias and context bucket). For a partial scene with C_s the instances on surface s:

    c_s     = mean of E_o over C_s                      (0 when C_s is empty)
    g       = (1/|S+|) sum_s (c_s + 1[|C_s| = 0] e_empty)
    alpha_s = sigmoid(K(s) . g)
    v_s     = E_s(s) + c_s + alpha_s g
    score(x, s) = E_o(x) . v_s + b_s,   p(s | x) = softmax over S+,   loss = cross-entropy

Training instances (from the history only). For each demonstration, X = its placed instances.
Up to C_max = 8 distinct synthetic partial scenes, each moving r ~ U{1..min(r_max = 6, |X|)}
instances of X (chosen uniformly) to UNPLACED. "Up to": when the demonstration allows no more
than C_max distinct removal sets, each of them is used once; otherwise C_max distinct sets are
drawn. A demonstration with no placed instance gives one scene with nothing removed. In each
scene every instance lying on UNPLACED is one training instance: a moved one with its true
surface as target, one the demonstration itself left unplaced with target UNPLACED; its context
is that scene's ctx-by-surface, UNPLACED bucket included (so the instance itself is part of the
UNPLACED context, as at inference). Inference: the scenario's partial scene (corrupted
placements included, as shown) plus every actionable instance on UNPLACED.

Optimisation: Adam with torch.optim.Adam semantics (betas 0.9/0.999, eps 1e-8, weight decay as
L2 added to the gradient, g += 0.001 * theta, not AdamW's decoupled decay), lr 0.01, 60 epochs,
minibatches of 16 of the model's own instances in a fresh shuffled order each epoch (the last
minibatch of an epoch may be smaller; the loss is the minibatch mean). Every parameter is
given to the optimiser, as the paper's dense embedding table is, the rows of E_o of objects the
history never shows included (most of a scenario's actionable objects: the paper's pools are
"other pools of objects"). Those rows get no gradient from the loss, but the weight decay
reaches them every step, and Adam's normalisation turns g = 0.001 * theta into a step of about
lr: they decay to about 0 within a few dozen of the hundreds of steps a model takes, so such an
object's score is b_s + E_o(x) . v_s ~ b_s, the learned prior (checked against torch.optim.Adam
in the tests). Starting those rows at 0 would give exactly b_s (Adam leaves an all-zero row at
0); decaying them as the optimiser does gives the same answers up to that residue. They take no
part in the loss, so the other parameters train exactly as without them. Initialisation: E_o, E_s, K and e_empty ~ N(0, 0.1^2),
b = 0, from a generator seeded by derive_seed(seed, "pem", problem_id, "init"); synthetic
scenes and shuffles use their own derived streams, so a model never depends on which other
models are trained alongside it.

Two implementations of the same training:
- `train_and_predict` (`train_and_predict_seeds`, `train_models`): the many small models
  together. Problems are sorted by their number of optimisation steps and cut into chunks of
  `chunk_size`; a chunk's models live in padded arrays (vocabulary, surfaces and contexts
  padded; padded surfaces get probability 0, padded entries weight 0) and take one vectorised
  Adam step each per iteration, each on its own minibatch. The per-surface context c_s is never
  materialised: E_o(x) . c_s and g are rebuilt from dot products and a per-scene weight vector
  over the vocabulary, which turns the work into small batched matrix products. Chunks run in
  `workers` processes (multiprocessing "spawn": a script that calls this at import time needs
  the usual `if __name__ == "__main__":` guard).
- `train_one` / `predict_one` / `reference_predict`: the straightforward reference for one
  model, the formulas above written literally (dense c_s per surface, numpy products within a
  minibatch), a plain loop over minibatches. Used as the benchmark baseline and to cross-check
  the batched trainer (same data, same seeds, same result up to float rounding).
Both have hand-derived gradients, checked against central finite differences in the tests.

Results of one model do not depend on the others of its chunk (nor on chunk_size or workers)
beyond float rounding: padding only adds exact zeros.
"""

from __future__ import annotations

import math
import multiprocessing
from collections import defaultdict
from collections.abc import Container, Iterable, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import pandas as pd

from apor.errors import AporError
from apor.models import UNPLACED, Scenario
from apor.seeding import derive_seed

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


# ---------------------------------------------------------------- problems


@dataclass(frozen=True)
class PEMQuery:
    """One scenario to predict: its scene as (vocab index, surface index) per instance (the
    actionable ones on UNPLACED) and the actionable instances."""

    scenario_id: str
    context: tuple[tuple[int, int], ...]
    instance_ids: tuple[str, ...]
    objects: tuple[int, ...]  # vocab index of each actionable instance


@dataclass(frozen=True)
class PEMProblem:
    """One (user, environment, target arrangement): its history and the scenarios to predict."""

    problem_id: str  # "<variant>/<target_arrangement_id>"
    surfaces: tuple[str, ...]  # S+, UNPLACED included, in the scenario's order
    vocab: tuple[str, ...]  # canonical object_ids, sorted
    in_history: tuple[bool, ...]  # per vocab entry: seen in the history (else its row only decays)
    history: tuple[tuple[tuple[int, int], ...], ...]  # per demonstration: (vocab index, surface index)
    queries: tuple[PEMQuery, ...]

    @property
    def unplaced(self) -> int:
        return self.surfaces.index(UNPLACED)


def _python(value: object) -> object:
    """numpy arrays (as pandas gives nested Parquet lists) -> lists, NaN -> None, recursively."""
    if isinstance(value, np.ndarray):
        return [_python(v) for v in value.tolist()] if value.dtype == object else value.tolist()
    if isinstance(value, list):
        return [_python(v) for v in value]
    if isinstance(value, dict):
        return {k: _python(v) for k, v in value.items()}
    if isinstance(value, float) and math.isnan(value):
        return None  # pandas' missing value of a nullable column (k)
    return value


def as_scenarios(rows: Iterable[Scenario] | pd.DataFrame) -> list[Scenario]:
    """Scenario records from records or a DataFrame of scenario rows (pd.read_parquet of the files)."""
    if isinstance(rows, pd.DataFrame):
        fields = list(Scenario.model_fields)
        return [Scenario.model_validate({k: _python(r[k]) for k in fields}) for r in rows.to_dict("records")]
    return list(rows)


def build_problems(scenarios: Iterable[Scenario] | pd.DataFrame) -> list[PEMProblem]:
    """One problem per (variant, target arrangement), in order of first appearance."""
    groups: dict[str, list[Scenario]] = defaultdict(list)
    for s in as_scenarios(scenarios):
        groups[f"{s.variant}/{s.target_arrangement_id}"].append(s)
    return [_problem(pid, group) for pid, group in groups.items()]


def _problem(problem_id: str, group: Sequence[Scenario]) -> PEMProblem:
    first = group[0]
    for s in group[1:]:
        if s.history_ids != first.history_ids or s.surfaces != first.surfaces or s.history != first.history:
            raise PEMError(f"{problem_id}: scenarios {first.scenario_id} and {s.scenario_id} share a target "
                           "but not their history or surfaces")
    surfaces = tuple(first.surfaces)
    if UNPLACED not in surfaces:
        raise PEMError(f"{problem_id}: surfaces (S+) lack {UNPLACED}")
    s_index = {s: i for i, s in enumerate(surfaces)}
    history_objects = {p.object_id for demo in first.history for p in demo}
    scenario_objects = {p.object_id for s in group for p in (*s.goal, *s.partial)}
    scenario_objects |= {a.object_id for s in group for a in s.actionable}
    vocab = tuple(sorted(history_objects | scenario_objects))
    v_index = {o: i for i, o in enumerate(vocab)}

    def surface(sid: str, where: str) -> int:
        if sid not in s_index:
            raise PEMError(f"{problem_id}: {where} uses surface {sid!r}, not in the scenario's surfaces")
        return s_index[sid]

    history = tuple(
        tuple((v_index[p.object_id], surface(p.surface_id, f"history {first.history_ids[i]}")) for p in demo)
        for i, demo in enumerate(first.history)
    )
    queries = []
    for s in group:
        if not s.actionable:
            raise PEMError(f"scenario {s.scenario_id}: no actionable object")
        context = [(v_index[p.object_id], surface(p.surface_id, f"scenario {s.scenario_id}")) for p in s.partial]
        context += [(v_index[a.object_id], s_index[UNPLACED]) for a in s.actionable]
        queries.append(PEMQuery(
            scenario_id=s.scenario_id,
            context=tuple(context),
            instance_ids=tuple(a.instance_id for a in s.actionable),
            objects=tuple(v_index[a.object_id] for a in s.actionable),
        ))
    return PEMProblem(
        problem_id=problem_id,
        surfaces=surfaces,
        vocab=vocab,
        in_history=tuple(o in history_objects for o in vocab),
        history=history,
        queries=tuple(queries),
    )


# ---------------------------------------------------------------- training instances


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


# ---------------------------------------------------------------- predictions


@dataclass(frozen=True)
class PEMPrediction:
    """PEM's output for one actionable instance: probabilities over S+, argmax, margin p1 - p2."""

    scenario_id: str
    instance_id: str
    surface_id: str
    margin: float
    probs: tuple[float, ...]  # aligned with surfaces
    surfaces: tuple[str, ...] = field(repr=False)
    seed: int = 0


def _predictions(problem: PEMProblem, query: PEMQuery, probs: np.ndarray, seed: int) -> list[PEMPrediction]:
    out = []
    for iid, p in zip(query.instance_ids, probs):
        p = np.asarray(p, dtype=np.float64)
        top = np.sort(p)[::-1]
        margin = float(top[0] - top[1]) if len(top) > 1 else float(top[0])
        out.append(PEMPrediction(
            scenario_id=query.scenario_id,
            instance_id=iid,
            surface_id=problem.surfaces[int(np.argmax(p))],
            margin=margin,
            probs=tuple(float(v) for v in p),
            surfaces=problem.surfaces,
            seed=seed,
        ))
    return out


def predictions_frame(predictions: Iterable[PEMPrediction]) -> pd.DataFrame:
    """scenario_id, instance_id, surface_id, margin, probs (list aligned with the scenario's
    `surfaces`), seed: the columns `score_predictions` reads, plus PEM's uncertainty."""
    rows = [
        {"scenario_id": p.scenario_id, "instance_id": p.instance_id, "surface_id": p.surface_id,
         "margin": p.margin, "probs": list(p.probs), "seed": p.seed}
        for p in predictions
    ]
    return pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id", "margin", "probs", "seed"])


# ---------------------------------------------------------------- reference: one model, literal formulas


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


def _softmax(score: np.ndarray) -> np.ndarray:
    e = np.exp(score - score.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def reference_forward(params: Mapping[str, np.ndarray], x: np.ndarray, W: np.ndarray, empty: np.ndarray) -> dict[str, np.ndarray]:
    """One model, a minibatch: x (B,) vocab indices, W (B, S, V) with c = W @ E_o, empty (B, S)."""
    E_o, E_s, K, b, e_empty = (params[k] for k in PARAM_NAMES)
    n_s = E_s.shape[0]
    c = W @ E_o  # (B, S, d): c_s, 0 on empty surfaces
    n_empty = empty.sum(axis=1)
    g = (c.sum(axis=1) + n_empty[:, None] * e_empty) / n_s  # (B, d)
    a = _sigmoid(g @ K.T)  # (B, S)
    v = E_s[None] + c + a[..., None] * g[:, None, :]  # (B, S, d)
    ex = E_o[x]  # (B, d)
    score = (v @ ex[:, :, None])[..., 0] + b
    return {"c": c, "g": g, "a": a, "v": v, "ex": ex, "n_empty": n_empty, "p": _softmax(score)}


def reference_loss_and_grads(
    params: Mapping[str, np.ndarray], x: np.ndarray, y: np.ndarray, W: np.ndarray, empty: np.ndarray
) -> tuple[float, dict[str, np.ndarray]]:
    """Mean cross-entropy of a minibatch and its hand-derived gradient (no weight decay)."""
    E_o, E_s, K, b, e_empty = (params[k] for k in PARAM_NAMES)
    f = reference_forward(params, x, W, empty)
    n_b, n_s = len(x), E_s.shape[0]
    p = f["p"]
    loss = float(-np.log(p[np.arange(n_b), y]).mean())
    G = p.copy()
    G[np.arange(n_b), y] -= 1.0
    G /= n_b  # d loss / d score
    dv = G[..., None] * f["ex"][:, None, :]  # (B, S, d)
    d_ex = (G[:, None, :] @ f["v"])[:, 0]
    a, g = f["a"], f["g"]
    d_a = (dv @ g[:, :, None])[..., 0]
    d_z = d_a * a * (1.0 - a)
    d_g = (a[:, None, :] @ dv)[:, 0] + d_z @ K
    d_c = dv + d_g[:, None, :] / n_s
    n_v, d = E_o.shape
    grads = {
        "E_o": W.reshape(-1, n_v).T @ d_c.reshape(-1, d),
        "E_s": dv.sum(axis=0),
        "K": d_z.T @ g,
        "b": G.sum(axis=0),
        "e_empty": (f["n_empty"][:, None] * d_g).sum(axis=0) / n_s,
    }
    np.add.at(grads["E_o"], x, d_ex)
    return loss, {k: grads[k].astype(params[k].dtype, copy=False) for k in PARAM_NAMES}


def adam_step_reference(
    params: dict[str, np.ndarray],
    grads: Mapping[str, np.ndarray],
    state: dict[str, dict[str, np.ndarray]],
    step: int,
    config: PEMConfig,
) -> None:
    """torch.optim.Adam, written as its documentation does (step counts from 1), in place, on
    every parameter (a row without gradient from the loss still decays)."""
    bc1 = 1.0 - config.beta1**step
    bc2 = 1.0 - config.beta2**step
    for k in PARAM_NAMES:
        g = grads[k] + config.weight_decay * params[k]
        m, v = state[k]["m"], state[k]["v"]
        m[...] = config.beta1 * m + (1.0 - config.beta1) * g
        v[...] = config.beta2 * v + (1.0 - config.beta2) * g * g
        denom = np.sqrt(v) / math.sqrt(bc2) + config.eps
        update = (config.lr / bc1) * m / denom
        params[k] -= update.astype(params[k].dtype)


@dataclass
class TrainedPEM:
    """A trained PEM for one problem."""

    problem: PEMProblem
    params: dict[str, np.ndarray]
    seed: int
    losses: list[float] = field(default_factory=list)  # per minibatch, reference trainer only


def train_one(problem: PEMProblem, config: PEMConfig = PEMConfig(), seed: int = 42, record_loss: bool = False) -> TrainedPEM:
    """The straightforward reference: one model, a plain loop over its minibatches."""
    data = training_set(problem, config, seed)
    params = init_params(problem, config, seed)
    n_s, n_v = len(problem.surfaces), len(problem.vocab)
    W_scene = data.scenes.surface_weights(n_s, n_v).astype(config.dtype)
    empty_scene = W_scene.sum(axis=2) == 0
    state = {k: {"m": np.zeros_like(params[k]), "v": np.zeros_like(params[k])} for k in PARAM_NAMES}
    losses = []
    for step, row in enumerate(minibatch_schedule(len(data), config, seed, problem.problem_id), start=1):
        batch = row[row >= 0]
        sc = data.scene[batch]
        loss, grads = reference_loss_and_grads(params, data.x[batch], data.y[batch], W_scene[sc], empty_scene[sc])
        if record_loss:
            losses.append(loss)
        adam_step_reference(params, grads, state, step, config)
    return TrainedPEM(problem, params, seed, losses)


def predict_one(model: TrainedPEM) -> list[PEMPrediction]:
    """Probabilities over S+ for every actionable instance of every scenario of the problem."""
    problem = model.problem
    n_s, n_v = len(problem.surfaces), len(problem.vocab)
    out: list[PEMPrediction] = []
    for q in problem.queries:
        W = encode_scenes([q.context], n_s).surface_weights(n_s, n_v).astype(model.params["E_o"].dtype)
        empty = W.sum(axis=2) == 0
        n = len(q.objects)
        f = reference_forward(model.params, np.array(q.objects), np.repeat(W, n, axis=0), np.repeat(empty, n, axis=0))
        out += _predictions(problem, q, f["p"], model.seed)
    return out


def reference_predict(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42) -> list[PEMPrediction]:
    """train_one + predict_one per problem, one after the other."""
    return [p for problem in problems for p in predict_one(train_one(problem, config, seed))]


# ---------------------------------------------------------------- batched: many models at once


@dataclass
class _Layout:
    """A model's parameters as rows of d floats in one flat vector (so E_o(x) is a row gather):
    rows [0, V) E_o, row V e_empty, [V+1, V+1+S) E_s, [V+1+S, V+1+2S) K, then b (S floats).

    e_empty sits right after E_o: with the number of empty surfaces as its weight, it is one more
    "object" of the scene sum g, and its gradient comes out of the same product as E_o's."""

    n_v: int
    n_s: int
    d: int

    @property
    def n_rows(self) -> int:
        return self.n_v + 1 + 2 * self.n_s + -(-self.n_s // self.d)

    @property
    def size(self) -> int:
        return self.n_rows * self.d

    def views(self, flat: np.ndarray) -> _ParamViews:
        m, v, s, d = flat.shape[0], self.n_v, self.n_s, self.d
        rows = flat.reshape(m, self.n_rows, d)
        start_b = (v + 1 + 2 * s) * d
        return _ParamViews(rows=rows, E_o=rows[:, :v], E_oe=rows[:, : v + 1], E_oes=rows[:, : v + 1 + s], e_empty=rows[:, v],
                           E_s=rows[:, v + 1 : v + 1 + s], K=rows[:, v + 1 + s : v + 1 + 2 * s],
                           b=flat[:, start_b : start_b + s])


@dataclass
class _ParamViews:
    """Views of a flat (models, P) array as the parameter tensors of each model."""

    rows: np.ndarray  # (M, R, d)
    E_o: np.ndarray  # (M, V, d)
    E_oe: np.ndarray  # (M, V + 1, d): E_o and e_empty
    E_oes: np.ndarray  # (M, V + 1 + S, d): E_o, e_empty and E_s
    e_empty: np.ndarray  # (M, d)
    E_s: np.ndarray  # (M, S, d)
    K: np.ndarray  # (M, S, d)
    b: np.ndarray  # (M, S)


@dataclass
class _Batch:
    """Inputs of one iteration for the first n models of a chunk: B instances, L context entries each."""

    x: np.ndarray  # (n, B) vocab index of each instance
    Wv: np.ndarray  # (n, B, V + 1): summed entry weight of each object in the scene; last: #empty surfaces
    w: np.ndarray  # (n, B, L) weight 1/|C_s| of each context entry (0 = padding)
    u_index: np.ndarray  # (n, B, L) flat index of (model, entry object, instance) in (n, V + 1 + S, B)
    s_index: np.ndarray  # (n, B, L) flat index of (model, entry surface, instance) in (n, S, B)
    v_index: np.ndarray  # (n, B, L) flat index of (model, instance, entry object) in (n, B, V + 1)
    model: np.ndarray  # (n, 1)


def _index_offsets(n: int, n_b: int, n_v: int, n_s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per (model, instance) offsets of the three flat indices (see _Batch)."""
    model = np.arange(n)[:, None, None]
    inst = np.arange(n_b)[None, :, None]
    return model * (n_v + 1 + n_s) * n_b + inst, model * n_s * n_b + inst, (model * n_b + inst) * (n_v + 1)


def _make_batch(x: np.ndarray, Wv: np.ndarray, obj: np.ndarray, surf: np.ndarray, w: np.ndarray, n_v: int, n_s: int) -> _Batch:
    n, n_b = x.shape
    u_off, s_off, v_off = _index_offsets(n, n_b, n_v, n_s)
    return _Batch(x=x, Wv=Wv, w=w, u_index=obj * n_b + u_off, s_index=surf * n_b + s_off, v_index=obj + v_off,
                  model=np.arange(n)[:, None])


def _softmax_surfaces(score: np.ndarray) -> np.ndarray:
    """Softmax over axis 1 of (n, S, B). Shifted by each model's maximum (one cheap reduction)
    rather than each instance's; when an instance's scores all lie so far below that shift that
    their sum would underflow, everything is redone with per-instance maxima. Same value."""
    n, n_s, _ = score.shape
    ones = np.ones((1, n_s), dtype=score.dtype)
    p = score - score.reshape(n, -1).max(axis=1)[:, None, None]
    np.exp(p, out=p)
    total = ones @ p  # (n, 1, B): the sums over S as a small matrix product
    if not total.min() > 1e-30:
        p = score - score.max(axis=1, keepdims=True)
        np.exp(p, out=p)
        total = ones @ p
    p /= total
    return p


def batched_forward(P: _ParamViews, n: int, inv_s: np.ndarray, s_mask: np.ndarray, batch: _Batch) -> dict[str, np.ndarray]:
    """p(s | x) for the first n models of a chunk on their minibatches, laid out (n, S, B).

    c_s is never built: E_o(x) . c_s = sum over context entries on s of w * E_o(x) . E_o(entry),
    read from the products [E_o; e_empty; E_s] E_o(x), and sum_s c_s + #empty e_empty =
    Wv @ [E_o; e_empty]. Surfaces come before instances in the layout; sums over an axis are
    small products with ones.
    """
    n_b, n_v, n_s, d = batch.x.shape[1], P.E_o.shape[1], P.E_s.shape[1], P.E_s.shape[2]
    ex = P.rows[batch.model, batch.x]  # (n, B, d) = E_o(x)
    ex_t = np.ascontiguousarray(ex.transpose(0, 2, 1))  # (n, d, B)
    g = batch.Wv @ P.E_oe[:n]
    g *= inv_s[:n, None, None]  # (n, B, d)
    g_t = np.ascontiguousarray(g.transpose(0, 2, 1))
    a = P.K[:n] @ g_t  # (n, S, B) -> alpha_s = sigmoid(K(s) . g), in place
    np.negative(a, out=a)
    np.exp(a, out=a)
    a += 1.0
    np.reciprocal(a, out=a)
    dots = P.E_oes[:n] @ ex_t  # (n, V + 1 + S, B): E_o(v), e_empty and E_s(s) dotted with E_o(x)
    q = dots.reshape(-1)[batch.u_index]
    q *= batch.w  # (n, B, L)
    cx = np.bincount(batch.s_index.ravel(), weights=q.ravel(), minlength=n * n_s * n_b)  # E_o(x) . c_s
    h = (np.ones((1, d), dtype=ex.dtype) @ (ex_t * g_t))[:, 0]  # (n, B): E_o(x) . g
    score = dots[:, n_v + 1 :]  # (n, S, B): E_s(s) . E_o(x), completed in place
    score += cx.reshape(n, n_s, n_b).astype(ex.dtype, copy=False)
    score += a * h[:, None, :]
    score += (P.b[:n] + s_mask[:n])[..., None]
    return {"ex": ex, "g": g, "a": a, "h": h, "p": _softmax_surfaces(score)}


def batched_backward(
    P: _ParamViews, n: int, inv_s: np.ndarray, batch: _Batch, f: Mapping[str, np.ndarray], G: np.ndarray, out: _ParamViews
) -> None:
    """Gradients of the first n models given G = d loss / d score (n, S, B), written into `out`."""
    E_s, K = P.E_s[:n], P.K[:n]
    ex, g, a, h = f["ex"], f["g"], f["a"], f["h"]
    n_b, n_s = batch.x.shape[1], E_s.shape[1]
    n_ve = P.E_oe.shape[1]
    out.b[:n] = (G @ np.ones((n_b, 1), dtype=G.dtype))[..., 0]
    np.matmul(G, ex, out=out.E_s[:n])
    Z = G * a
    dh = (np.ones((1, n_s), dtype=G.dtype) @ Z)[:, 0]  # (n, B): d loss / d h
    Z -= Z * a  # G a (1 - a)
    Z *= h[:, None, :]  # d loss / d (K(s) . g)
    np.matmul(Z, g, out=out.K[:n])
    dq = G.reshape(-1)[batch.s_index]
    dq *= batch.w  # (n, B, L): d loss / d (E_o(x) . E_o(entry))
    du = np.bincount(batch.v_index.ravel(), weights=dq.ravel(), minlength=n * n_b * n_ve)
    du = du.reshape(n, n_b, n_ve).astype(G.dtype, copy=False)
    d_ex = G.transpose(0, 2, 1) @ E_s
    d_ex += dh[..., None] * g
    d_ex += du @ P.E_oe[:n]
    d_gsum = Z.transpose(0, 2, 1) @ K
    d_gsum += dh[..., None] * ex
    d_gsum *= inv_s[:n, None, None]
    onehot = np.zeros_like(du)
    onehot.reshape(n * n_b, n_ve)[np.arange(n * n_b), batch.x.ravel()] = 1.0
    A = np.concatenate([batch.Wv, du, onehot], axis=1)  # (n, 3B, V + 1)
    R = np.concatenate([d_gsum, ex, d_ex], axis=1)  # (n, 3B, d)
    np.matmul(A.transpose(0, 2, 1), R, out=out.E_oe[:n])  # E_o and, in row V, e_empty


@dataclass
class _Chunk:
    """Models trained together: padded data, parameters and the index tables of their instances."""

    problems: list[PEMProblem]
    config: PEMConfig
    seed: int
    layout: _Layout
    n_steps: np.ndarray  # (M,) descending
    params: np.ndarray  # (M, P)
    inv_s: np.ndarray  # (M,)
    s_mask: np.ndarray  # (M, S): 0 on real surfaces, -1e30 on padding (p = 0 there)
    # instances and scenes of all the chunk's models, concatenated (indices global in the chunk)
    inst_x: np.ndarray
    inst_y: np.ndarray
    inst_scene: np.ndarray
    scene_obj: np.ndarray  # (n_scenes, L) context entries
    scene_objB: np.ndarray  # scene_obj * B
    scene_surfB: np.ndarray  # surface * B
    scene_w: np.ndarray
    scene_Wv: np.ndarray  # (n_scenes, V + 1), last column: number of empty surfaces
    steps: np.ndarray  # (T, M, B) global instance index (0 where padded)
    step_w: np.ndarray  # (T, M, B) 1 / minibatch size, 0 where padded
    offsets: tuple[np.ndarray, np.ndarray, np.ndarray]  # _index_offsets of the chunk
    model_ids: np.ndarray  # (M, 1)
    order: list[int] = field(default_factory=list)  # each model's index in the caller's problem list

    def batch(self, t: int) -> tuple[int, _Batch, np.ndarray, np.ndarray]:
        """Active models n at iteration t, their minibatches, targets y and instance weights."""
        n = int(np.count_nonzero(self.n_steps > t))
        gid = self.steps[t, :n]
        sc = self.inst_scene[gid]
        u_off, s_off, v_off = self.offsets
        batch = _Batch(x=self.inst_x[gid], Wv=self.scene_Wv[sc], w=self.scene_w[sc],
                       u_index=self.scene_objB[sc] + u_off[:n], s_index=self.scene_surfB[sc] + s_off[:n],
                       v_index=self.scene_obj[sc] + v_off[:n], model=self.model_ids[:n])
        return n, batch, self.inst_y[gid], self.step_w[t, :n]


def _pad(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    out = np.zeros(shape, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


def _scene_weights(scenes: Scenes, n_vocab: int, n_v_padded: int) -> np.ndarray:
    """(n_scenes, V + 1): vocab weights padded to the chunk's V, then the number of empty surfaces."""
    out = np.zeros((len(scenes.obj), n_v_padded + 1))
    out[:, :n_vocab] = scenes.vocab_weights(n_vocab)
    out[:, n_v_padded] = scenes.n_empty
    return out


def _build_chunk(problems: Sequence[PEMProblem], data: Sequence[TrainingSet], config: PEMConfig, seed: int) -> _Chunk:
    dtype = np.dtype(config.dtype)
    n_b, m = config.batch_size, len(problems)
    layout = _Layout(max(len(p.vocab) for p in problems), max(len(p.surfaces) for p in problems), config.dim)
    width = max(t.scenes.obj.shape[1] for t in data)
    params = np.zeros((m, layout.size), dtype=dtype)
    pv = layout.views(params)
    s_mask = np.full((m, layout.n_s), -1e30, dtype=dtype)
    inv_s = np.zeros(m, dtype=dtype)
    schedules = [minibatch_schedule(len(t), config, seed, p.problem_id) for p, t in zip(problems, data)]
    n_steps = np.array([len(s) for s in schedules], dtype=np.intp)
    steps = np.zeros((int(n_steps.max(initial=0)), m, n_b), dtype=np.intp)
    step_w = np.zeros((int(n_steps.max(initial=0)), m, n_b), dtype=dtype)
    parts: dict[str, list[np.ndarray]] = defaultdict(list)
    inst_offset = scene_offset = 0
    for i, (problem, t, schedule) in enumerate(zip(problems, data, schedules)):
        init = init_params(problem, config, seed)
        for k in PARAM_NAMES:
            getattr(pv, k)[(i, *(slice(0, s) for s in init[k].shape))] = init[k]
        s_mask[i, : len(problem.surfaces)] = 0.0
        inv_s[i] = 1.0 / len(problem.surfaces)
        real = schedule >= 0
        steps[: len(schedule), i] = np.where(real, schedule + inst_offset, 0)
        step_w[: len(schedule), i] = real / np.maximum(real.sum(axis=1, keepdims=True), 1)
        n_sc = len(t.scenes.obj)
        parts["x"].append(t.x)
        parts["y"].append(t.y)
        parts["scene"].append(t.scene + scene_offset)
        parts["obj"].append(_pad(t.scenes.obj, (n_sc, width)))
        parts["surf"].append(_pad(t.scenes.surf, (n_sc, width)))
        parts["w"].append(_pad(t.scenes.w, (n_sc, width)))
        parts["Wv"].append(_scene_weights(t.scenes, len(problem.vocab), layout.n_v))
        inst_offset += len(t)
        scene_offset += n_sc
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return _Chunk(
        problems=list(problems), config=config, seed=seed, layout=layout, n_steps=n_steps, params=params,
        inv_s=inv_s, s_mask=s_mask, inst_x=cat["x"], inst_y=cat["y"], inst_scene=cat["scene"],
        scene_obj=cat["obj"], scene_objB=cat["obj"] * n_b, scene_surfB=cat["surf"] * n_b,
        scene_w=cat["w"].astype(dtype), scene_Wv=cat["Wv"].astype(dtype), steps=steps, step_w=step_w,
        offsets=_index_offsets(m, n_b, layout.n_v, layout.n_s), model_ids=np.arange(m)[:, None],
    )


def chunk_loss_and_grads(chunk: _Chunk, t: int, grads: np.ndarray | None = None, with_loss: bool = True
                         ) -> tuple[np.ndarray | None, np.ndarray]:
    """Minibatch losses (n,) of the models active at iteration t (None unless with_loss) and the
    gradient of each model's own loss (no weight decay) in the flat layout (M, P)."""
    n, batch, y, wrow = chunk.batch(t)
    grads = np.zeros_like(chunk.params) if grads is None else grads
    P, dP = chunk.layout.views(chunk.params), chunk.layout.views(grads)
    f = batched_forward(P, n, chunk.inv_s, chunk.s_mask, batch)
    p = f["p"]  # (n, S, B)
    flat = ((batch.model * p.shape[1] + y) * p.shape[2] + np.arange(p.shape[2])).ravel()
    losses = None
    if with_loss:
        p_y = p.reshape(-1)[flat].reshape(y.shape)
        losses = -(wrow * np.log(np.where(wrow > 0, p_y, 1.0))).sum(axis=1)
    G = p  # d loss / d score = w (p - onehot(y)), in place of p
    G *= wrow[:, None, :]
    G.reshape(-1)[flat] -= wrow.ravel()
    batched_backward(P, n, chunk.inv_s, batch, f, G, dP)
    return losses, grads


ADAM_BLOCK = 16  # models per Adam update: p, g, m, v and a buffer of 16 models stay in a core's L2


def _train_chunk(chunk: _Chunk) -> None:
    """All Adam steps of a chunk's models; model i is active for its first n_steps[i] iterations.

    Models are sorted by n_steps (descending), so the active ones are always a prefix [:n] and
    share their Adam step count: the bias corrections are scalars per iteration.
    """
    cfg = chunk.config
    grads = np.zeros_like(chunk.params)
    m1, m2, tmp = np.zeros_like(grads), np.zeros_like(grads), np.zeros_like(grads)
    b1, b2, wd = cfg.beta1, cfg.beta2, cfg.weight_decay
    for t in range(chunk.steps.shape[0]):
        n = int(np.count_nonzero(chunk.n_steps > t))
        chunk_loss_and_grads(chunk, t, grads, with_loss=False)
        # torch.optim.Adam with L2 weight decay: g += wd * p, m = b1 m + (1 - b1) g,
        # v = b2 v + (1 - b2) g^2, p -= lr / (1 - b1^t) * m / (sqrt(v / (1 - b2^t)) + eps).
        # Kept here as m' = m / (1 - b1) and v' = v / (1 - b2) (m' = b1 m' + g, v' = b2 v' + g^2,
        # two array passes fewer), with the constants folded into the step: the same value.
        # Padding is 0 with 0 gradient: it stays 0. Unseen objects' rows only decay.
        step = t + 1
        bc2 = math.sqrt(1.0 - b2**step)
        lr_t = cfg.lr * (1.0 - b1) * bc2 / ((1.0 - b1**step) * math.sqrt(1.0 - b2))
        eps_t = cfg.eps * bc2 / math.sqrt(1.0 - b2)
        for lo in range(0, n, ADAM_BLOCK):
            hi = min(n, lo + ADAM_BLOCK)
            p, g, mm, vv, tt = chunk.params[lo:hi], grads[lo:hi], m1[lo:hi], m2[lo:hi], tmp[lo:hi]
            np.multiply(p, wd, out=tt)
            g += tt
            mm *= b1
            mm += g
            vv *= b2
            np.multiply(g, g, out=tt)
            vv += tt
            np.sqrt(vv, out=tt)
            tt += eps_t
            np.divide(mm, tt, out=tt)
            tt *= lr_t
            p -= tt


def _predict_chunk(chunk: _Chunk) -> list[list[PEMPrediction]]:
    """Every scenario of every model of the chunk in one padded forward pass."""
    dtype = chunk.params.dtype
    P = chunk.layout.views(chunk.params)
    n_v = chunk.layout.n_v
    encoded = []
    for problem in chunk.problems:
        scenes = encode_scenes([q.context for q in problem.queries], len(problem.surfaces))
        rows = np.repeat(np.arange(len(problem.queries)), [len(q.objects) for q in problem.queries])
        encoded.append((scenes, rows, np.array([o for q in problem.queries for o in q.objects], dtype=np.intp)))
    m = len(chunk.problems)
    n_rows = max(len(r) for _, r, _ in encoded)
    width = max(s.obj.shape[1] for s, _, _ in encoded)
    x = np.zeros((m, n_rows), dtype=np.intp)
    Wv = np.zeros((m, n_rows, n_v + 1), dtype=dtype)
    obj, surf = np.zeros((m, n_rows, width), dtype=np.intp), np.zeros((m, n_rows, width), dtype=np.intp)
    w = np.zeros((m, n_rows, width), dtype=dtype)
    for i, (problem, (scenes, rows, objects)) in enumerate(zip(chunk.problems, encoded)):
        k, wd = len(rows), scenes.obj.shape[1]
        x[i, :k] = objects
        Wv[i, :k] = _scene_weights(scenes, len(problem.vocab), n_v)[rows]
        obj[i, :k, :wd], surf[i, :k, :wd], w[i, :k, :wd] = scenes.obj[rows], scenes.surf[rows], scenes.w[rows]
    batch = _make_batch(x, Wv, obj, surf, w, n_v, chunk.layout.n_s)
    p = batched_forward(P, m, chunk.inv_s, chunk.s_mask, batch)["p"]
    p = p.transpose(0, 2, 1)  # (m, rows, S)
    out = []
    for i, problem in enumerate(chunk.problems):
        preds: list[PEMPrediction] = []
        start = 0
        for q in problem.queries:
            preds += _predictions(problem, q, p[i, start : start + len(q.objects), : len(problem.surfaces)], chunk.seed)
            start += len(q.objects)
        out.append(preds)
    return out


def _chunk_params(chunk: _Chunk) -> list[dict[str, np.ndarray]]:
    """Each model's trained parameters without padding."""
    views = chunk.layout.views(chunk.params)
    out = []
    for i, problem in enumerate(chunk.problems):
        n_v, n_s = len(problem.vocab), len(problem.surfaces)
        out.append({"E_o": views.E_o[i, :n_v].copy(), "E_s": views.E_s[i, :n_s].copy(), "K": views.K[i, :n_s].copy(),
                    "b": views.b[i, :n_s].copy(), "e_empty": views.e_empty[i].copy()})
    return out


@dataclass(frozen=True)
class _ChunkJob:
    problems: tuple[PEMProblem, ...]
    data: tuple[TrainingSet, ...]
    order: tuple[int, ...]
    config: PEMConfig
    seed: int
    keep_params: bool


def _run_job(job: _ChunkJob) -> tuple[tuple[int, ...], list[list[PEMPrediction]], list[dict[str, np.ndarray]] | None]:
    """Build, train and predict one chunk (runs in a worker process when workers > 1)."""
    chunk = _build_chunk(job.problems, job.data, job.config, job.seed)
    _train_chunk(chunk)
    return job.order, _predict_chunk(chunk), _chunk_params(chunk) if job.keep_params else None


def _jobs(problems: Sequence[PEMProblem], config: PEMConfig, seed: int, keep_params: bool) -> list[_ChunkJob]:
    """Problems sorted by their number of minibatches (then vocabulary, surfaces), cut into chunks."""
    data = [training_set(p, config, seed) for p in problems]
    steps = [-(-len(t) // config.batch_size) for t in data]
    order = sorted(range(len(problems)), key=lambda i: (-steps[i], len(problems[i].vocab), len(problems[i].surfaces),
                                                        problems[i].problem_id))
    return [
        _ChunkJob(tuple(problems[i] for i in ids), tuple(data[i] for i in ids), tuple(ids), config, seed, keep_params)
        for ids in (order[k : k + config.chunk_size] for k in range(0, len(order), config.chunk_size))
    ]


def process_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes for chunks: numpy's small kernels hold the GIL, so threads would not help.
    `spawn` keeps the workers independent of the parent's threads (OpenBLAS)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def _collect(n_problems: int, results: Iterable[tuple[tuple[int, ...], list, list | None]]
             ) -> tuple[list[list[PEMPrediction]], list[dict[str, np.ndarray]]]:
    preds: list[list[PEMPrediction]] = [[] for _ in range(n_problems)]
    params: list[dict[str, np.ndarray]] = [{} for _ in range(n_problems)]
    for order, chunk_preds, chunk_params in results:
        for j, i in enumerate(order):
            preds[i] = chunk_preds[j]
            if chunk_params is not None:
                params[i] = chunk_params[j]
    return preds, params


def _run_seeds(problems: Sequence[PEMProblem], config: PEMConfig, seeds: Sequence[int], keep_params: Container[int],
               executor: Executor | None) -> dict[int, tuple[list[list[PEMPrediction]], list[dict[str, np.ndarray]]]]:
    """Every seed's chunks, heaviest first; the trained parameters of the seeds in `keep_params`
    come back too. With a pool, all seeds are submitted as they are prepared, so the parent's
    data preparation overlaps the training and no seed waits for the slowest chunk of the
    previous one."""
    own = executor is None and config.workers > 1
    pool = process_pool(config.workers) if own else executor
    try:
        pending: dict[int, list] = {}
        for seed in seeds:
            jobs = _jobs(problems, config, seed, seed in keep_params)
            if pool is None or (own and len(jobs) == 1 and len(seeds) == 1):  # nothing to share out
                pending[seed] = [_run_job(job) for job in jobs]
            else:
                pending[seed] = [pool.submit(_run_job, job) for job in jobs]
        return {seed: _collect(len(problems), (r.result() if isinstance(r, Future) else r for r in results))
                for seed, results in pending.items()}
    finally:
        if own and pool is not None:
            pool.shutdown()


def train_and_predict(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42, executor: Executor | None = None
) -> list[PEMPrediction]:
    """Train every problem's model together (batched) and predict all their scenarios.

    Predictions come in the order of `problems`, then of each problem's scenarios and actionable
    objects. With config.workers > 1 the chunks run in worker processes (or on `executor`).
    """
    preds, _ = _run_seeds(problems, config, [seed], (), executor)[seed]
    return [p for group in preds for p in group]


def train_and_predict_seeds(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seeds: Sequence[int] | None = None,
    executor: Executor | None = None,
) -> dict[int, list[PEMPrediction]]:
    """`train_and_predict` for several seeds (default config.seeds, the paper's 42-46) in one go."""
    seeds = list(config.seeds if seeds is None else seeds)
    runs = _run_seeds(problems, config, seeds, (), executor)
    return {seed: [p for group in runs[seed][0] for p in group] for seed in seeds}


def train_models(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42, executor: Executor | None = None
) -> list[TrainedPEM]:
    """The batched trainer's models (unpadded parameters), in the order of `problems`."""
    _, params = _run_seeds(problems, config, [seed], (seed,), executor)[seed]
    return [TrainedPEM(problem, p, seed) for problem, p in zip(problems, params)]


def predict_seeds(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig()) -> pd.DataFrame:
    """predictions_frame over every seed of config.seeds (column `seed` tells them apart)."""
    runs = train_and_predict_seeds(problems, config)
    return pd.concat([predictions_frame(runs[seed]) for seed in config.seeds], ignore_index=True)


def predict_seeds_keeping_first(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig()
                                ) -> tuple[pd.DataFrame, list[TrainedPEM]]:
    """`predict_seeds`, plus the first seed's trained models in the order of `problems` (what
    `train_models` would give for that seed), kept from the same training rather than redone."""
    first = config.seeds[0]
    runs = _run_seeds(problems, config, config.seeds, (first,), None)
    frame = pd.concat([predictions_frame([p for group in runs[seed][0] for p in group]) for seed in config.seeds],
                      ignore_index=True)
    return frame, [TrainedPEM(problem, params, first) for problem, params in zip(problems, runs[first][1])]
