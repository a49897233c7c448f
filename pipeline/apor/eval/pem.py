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
minibatch of an epoch may be smaller; the loss is the minibatch mean). Rows of E_o for objects
that never occur in the history are not optimised at all (no decay either): they keep their
initial embedding, as DESIGN.md says. Initialisation: E_o, E_s, K and e_empty ~ N(0, 0.1^2),
b = 0, from a generator seeded by derive_seed(seed, "pem", problem_id, "init"); synthetic
scenes and shuffles use their own derived streams, so a model never depends on which other
models are trained alongside it.

Two implementations of the same training:
- `train_and_predict`: the many small models together. Problems are sorted by their number of
  optimisation steps and cut into chunks; a chunk's models live in padded arrays (vocabulary,
  surfaces and contexts padded, with masks) and take one vectorised Adam step each per
  iteration, each on its own minibatch. The per-surface context c_s is never materialised:
  E_o(x) . c_s and g are rebuilt from dot products and a per-scene weight vector over the
  vocabulary, which turns the work into small batched matrix products.
- `train_one` / `predict_one`: the straightforward reference for one model, the formulas above
  written literally (dense c_s per surface), a plain loop over minibatches. Used as the
  benchmark baseline and to cross-check the batched trainer.
Both have hand-derived gradients, checked against central finite differences in the tests.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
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
    chunk_size: int = 48  # models per padded chunk of the batched trainer
    workers: int = 2  # chunks trained concurrently (numpy releases the GIL in its kernels)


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
    in_history: tuple[bool, ...]  # per vocab entry: seen in the history (trainable)
    history: tuple[tuple[tuple[int, int], ...], ...]  # per demonstration: (vocab index, surface index)
    queries: tuple[PEMQuery, ...]

    @property
    def unplaced(self) -> int:
        return self.surfaces.index(UNPLACED)


def _python(value: object) -> object:
    """numpy arrays (as pandas gives nested Parquet lists) -> lists, recursively."""
    if isinstance(value, np.ndarray):
        return [_python(v) for v in value.tolist()] if value.dtype == object else value.tolist()
    if isinstance(value, list):
        return [_python(v) for v in value]
    if isinstance(value, dict):
        return {k: _python(v) for k, v in value.items()}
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
        """(n_scenes, n_vocab): sum of an object's entry weights (g = this @ E_o / |S+| + ...)."""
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


def encode_scenes(scenes: Sequence[Sequence[tuple[int, int]]], n_surfaces: int) -> Scenes:
    """Padded context arrays from scenes given as (vocab index, surface index) per instance."""
    width = max((len(s) for s in scenes), default=0) or 1
    obj = np.zeros((len(scenes), width), dtype=np.intp)
    surf = np.zeros((len(scenes), width), dtype=np.intp)
    w = np.zeros((len(scenes), width))
    n_empty = np.zeros(len(scenes))
    for i, scene in enumerate(scenes):
        sizes = np.bincount(np.array([s for _, s in scene], dtype=np.intp), minlength=n_surfaces)
        n_empty[i] = np.count_nonzero(sizes == 0)
        for j, (o, s) in enumerate(scene):
            obj[i, j], surf[i, j], w[i, j] = o, s, 1.0 / sizes[s]
    return Scenes(obj, surf, w, n_empty)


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
    if n_placed == 0:
        return [()]
    r_top = min(config.r_max, n_placed)
    n_distinct = sum(math.comb(n_placed, r) for r in range(1, r_top + 1))
    if n_distinct <= config.c_max:
        return [c for r in range(1, r_top + 1) for c in combinations(range(n_placed), r)]
    chosen: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    while len(chosen) < config.c_max:
        r = int(rng.integers(1, r_top + 1))
        subset = tuple(sorted(int(i) for i in rng.choice(n_placed, size=r, replace=False)))
        if subset not in seen:
            seen.add(subset)
            chosen.append(subset)
    return chosen


def training_set(problem: PEMProblem, config: PEMConfig, seed: int) -> TrainingSet:
    """The synthetic partial scenes of the history and their instances (see the module docstring)."""
    rng = np.random.default_rng(derive_seed(seed, "pem", problem.problem_id, "scenes"))
    u = problem.unplaced
    scenes: list[list[tuple[int, int]]] = []
    xs: list[int] = []
    ys: list[int] = []
    idx: list[int] = []
    for demo in problem.history:
        placed = [j for j, (_, s) in enumerate(demo) if s != u]
        for removal in _removal_sets(len(placed), config, rng):
            moved = {placed[i] for i in removal}
            scene = [(o, u if j in moved else s) for j, (o, s) in enumerate(demo)]
            for j, (o, s) in enumerate(demo):
                if j in moved or s == u:
                    xs.append(o)
                    ys.append(s)
                    idx.append(len(scenes))
            scenes.append(scene)
    as_int = lambda a: np.array(a, dtype=np.intp)  # noqa: E731
    return TrainingSet(encode_scenes(scenes, len(problem.surfaces)), as_int(xs), as_int(ys), as_int(idx))


def minibatch_schedule(n_instances: int, config: PEMConfig, seed: int, problem_id: str) -> list[np.ndarray]:
    """The model's minibatches in order: each epoch a fresh permutation cut into batch_size pieces."""
    rng = np.random.default_rng(derive_seed(seed, "pem", problem_id, "shuffle"))
    steps = []
    for _ in range(config.epochs):
        order = rng.permutation(n_instances)
        steps += [order[i : i + config.batch_size] for i in range(0, n_instances, config.batch_size)]
    return steps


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
    score = np.einsum("bsd,bd->bs", v, ex) + b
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
    d_ex = np.einsum("bs,bsd->bd", G, f["v"])
    a, g = f["a"], f["g"]
    d_a = np.einsum("bsd,bd->bs", dv, g)
    d_z = d_a * a * (1.0 - a)
    d_g = np.einsum("bs,bsd->bd", a, dv) + d_z @ K
    d_c = dv + d_g[:, None, :] / n_s
    grads = {
        "E_o": np.einsum("bsv,bsd->vd", W, d_c),
        "E_s": dv.sum(axis=0),
        "K": d_z.T @ g,
        "b": G.sum(axis=0),
        "e_empty": (f["n_empty"][:, None] * d_g).sum(axis=0) / n_s,
    }
    np.add.at(grads["E_o"], x, d_ex)
    return loss, {k: grads[k].astype(params[k].dtype, copy=False) for k in PARAM_NAMES}


def trainable_masks(problem: PEMProblem, config: PEMConfig) -> dict[str, np.ndarray]:
    """Which entries the optimiser updates: all but the E_o rows of objects unseen in the history."""
    n_s, d = len(problem.surfaces), config.dim
    return {
        "E_o": np.repeat(np.array(problem.in_history, dtype=bool)[:, None], d, axis=1),
        "E_s": np.ones((n_s, d), dtype=bool),
        "K": np.ones((n_s, d), dtype=bool),
        "b": np.ones(n_s, dtype=bool),
        "e_empty": np.ones(d, dtype=bool),
    }


def adam_step_reference(
    params: dict[str, np.ndarray],
    grads: Mapping[str, np.ndarray],
    state: dict[str, dict[str, np.ndarray]],
    step: int,
    config: PEMConfig,
    trainable: Mapping[str, np.ndarray],
) -> None:
    """torch.optim.Adam, written as its documentation does (step counts from 1), in place, on the
    trainable entries only (the others are not given to the optimiser)."""
    bc1 = 1.0 - config.beta1**step
    bc2 = 1.0 - config.beta2**step
    for k in PARAM_NAMES:
        g = np.where(trainable[k], grads[k] + config.weight_decay * params[k], 0.0)
        m, v = state[k]["m"], state[k]["v"]
        m[...] = config.beta1 * m + (1.0 - config.beta1) * g
        v[...] = config.beta2 * v + (1.0 - config.beta2) * g * g
        denom = np.sqrt(v) / math.sqrt(bc2) + config.eps
        update = (config.lr / bc1) * m / denom
        params[k] -= np.where(trainable[k], update, 0.0).astype(params[k].dtype)


@dataclass
class PEMModel:
    """A trained PEM for one problem."""

    problem: PEMProblem
    params: dict[str, np.ndarray]
    seed: int
    losses: list[float] = field(default_factory=list)  # per minibatch, reference trainer only


def train_one(problem: PEMProblem, config: PEMConfig = PEMConfig(), seed: int = 42, record_loss: bool = False) -> PEMModel:
    """The straightforward reference: one model, a plain loop over its minibatches."""
    data = training_set(problem, config, seed)
    params = init_params(problem, config, seed)
    n_s, n_v = len(problem.surfaces), len(problem.vocab)
    W_scene = data.scenes.surface_weights(n_s, n_v).astype(config.dtype)
    empty_scene = W_scene.sum(axis=2) == 0
    trainable = trainable_masks(problem, config)
    state = {k: {"m": np.zeros_like(params[k]), "v": np.zeros_like(params[k])} for k in PARAM_NAMES}
    losses = []
    for step, batch in enumerate(minibatch_schedule(len(data), config, seed, problem.problem_id), start=1):
        sc = data.scene[batch]
        loss, grads = reference_loss_and_grads(params, data.x[batch], data.y[batch], W_scene[sc], empty_scene[sc])
        if record_loss:
            losses.append(loss)
        adam_step_reference(params, grads, state, step, config, trainable)
    return PEMModel(problem, params, seed, losses)


def predict_one(model: PEMModel) -> list[PEMPrediction]:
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
class _Batch:
    """Per-model inputs of one iteration, padded: models (n), instances (B), context entries (L)."""

    x: np.ndarray  # (n, B) vocab index of the instance
    Wv: np.ndarray  # (n, B, V) weight of each vocab entry in the scene (sum over surfaces)
    obj: np.ndarray  # (n, B, L) context entries
    surf: np.ndarray  # (n, B, L)
    w: np.ndarray  # (n, B, L)
    n_empty: np.ndarray  # (n, B)


@dataclass
class _ParamViews:
    """Views of a flat (models, P) array as the model's parameter tensors."""

    E_o: np.ndarray  # (M, V, d)
    E_s: np.ndarray  # (M, S, d)
    K: np.ndarray  # (M, S, d)
    b: np.ndarray  # (M, S)
    e_empty: np.ndarray  # (M, d)


def _layout(n_v: int, n_s: int, d: int) -> dict[str, tuple[int, int, tuple[int, ...]]]:
    shapes = {"E_o": (n_v, d), "E_s": (n_s, d), "K": (n_s, d), "b": (n_s,), "e_empty": (d,)}
    out, start = {}, 0
    for k in PARAM_NAMES:
        size = int(np.prod(shapes[k]))
        out[k] = (start, start + size, shapes[k])
        start += size
    return out


def _views(flat: np.ndarray, layout: Mapping[str, tuple[int, int, tuple[int, ...]]]) -> _ParamViews:
    m = flat.shape[0]
    return _ParamViews(**{k: flat[:, a:b].reshape(m, *shape) for k, (a, b, shape) in layout.items()})


def batched_forward(P: _ParamViews, n: int, inv_s: np.ndarray, s_mask: np.ndarray, batch: _Batch) -> dict[str, np.ndarray]:
    """Scores of the first n models of a chunk on their minibatches (see the module docstring).

    E_o(x) . c_s = sum over context entries on s of w * E_o(x) . E_o(entry), and
    sum_s c_s = Wv @ E_o, so c_s itself is never built.
    """
    E_o, E_s, K = P.E_o[:n], P.E_s[:n], P.K[:n]
    n_b, n_v, n_s = batch.x.shape[1], E_o.shape[1], E_s.shape[1]
    ex = np.take_along_axis(E_o, batch.x[..., None], axis=1)  # (n, B, d)
    g = (batch.Wv @ E_o + batch.n_empty[..., None] * P.e_empty[:n, None, :]) * inv_s[:n, None, None]
    a = _sigmoid(g @ K.transpose(0, 2, 1))  # (n, B, S)
    u = ex @ E_o.transpose(0, 2, 1)  # (n, B, V): E_o(x) . E_o(v)
    q = np.take_along_axis(u, batch.obj, axis=2) * batch.w  # (n, B, L)
    rows = np.arange(n * n_b)[:, None]
    cx = np.bincount((rows * n_s + batch.surf.reshape(n * n_b, -1)).ravel(), weights=q.ravel(),
                     minlength=n * n_b * n_s).reshape(n, n_b, n_s).astype(E_o.dtype, copy=False)  # E_o(x) . c_s
    h = np.einsum("nbd,nbd->nb", ex, g)  # E_o(x) . g
    score = ex @ E_s.transpose(0, 2, 1) + cx + a * h[..., None] + P.b[:n, None, :] + s_mask[:n, None, :]
    return {"ex": ex, "g": g, "a": a, "h": h, "p": _softmax(score).astype(E_o.dtype, copy=False)}


def batched_backward(
    P: _ParamViews, n: int, inv_s: np.ndarray, batch: _Batch, f: Mapping[str, np.ndarray], G: np.ndarray, out: _ParamViews
) -> None:
    """Gradients for the first n models given G = d loss / d score (n, B, S), written into `out`."""
    E_o, E_s, K = P.E_o[:n], P.E_s[:n], P.K[:n]
    ex, g, a, h = f["ex"], f["g"], f["a"], f["h"]
    n_b, n_v = batch.x.shape[1], E_o.shape[1]
    out.b[:n] = G.sum(axis=1)
    out.E_s[:n] = G.transpose(0, 2, 1) @ ex
    Z = G * h[..., None] * a * (1.0 - a)  # d loss / d (K(s) . g)
    out.K[:n] = Z.transpose(0, 2, 1) @ g
    dh = (G * a).sum(axis=2)
    d_g = Z @ K + dh[..., None] * ex
    dq = np.take_along_axis(G, batch.surf, axis=2) * batch.w  # (n, B, L)
    rows = np.arange(n * n_b)[:, None]
    du = np.bincount((rows * n_v + batch.obj.reshape(n * n_b, -1)).ravel(), weights=dq.ravel(),
                     minlength=n * n_b * n_v).reshape(n, n_b, n_v).astype(E_o.dtype, copy=False)
    d_ex = G @ E_s + dh[..., None] * g + du @ E_o
    d_gsum = d_g * inv_s[:n, None, None]
    out.e_empty[:n] = np.einsum("nb,nbd->nd", batch.n_empty, d_gsum)
    X = np.zeros_like(du)
    np.put_along_axis(X, batch.x[..., None], 1.0, axis=2)
    A = np.concatenate([batch.Wv, du, X], axis=1)  # (n, 3B, V)
    R = np.concatenate([d_gsum, ex, d_ex], axis=1)  # (n, 3B, d)
    out.E_o[:n] = A.transpose(0, 2, 1) @ R


@dataclass
class _Chunk:
    """Models trained together: padded data, parameters and Adam state."""

    problems: list[PEMProblem]
    config: PEMConfig
    seed: int
    layout: dict[str, tuple[int, int, tuple[int, ...]]]
    n_steps: np.ndarray  # (M,) descending
    params: np.ndarray  # (M, P)
    decay: np.ndarray  # (M, P): weight_decay where optimised, else 0 (padding, unseen objects)
    inv_s: np.ndarray  # (M,)
    s_mask: np.ndarray  # (M, S): 0 on real surfaces, a large negative number on padding
    # all instances and scenes of the chunk, concatenated (indices are global within the chunk)
    inst_x: np.ndarray
    inst_y: np.ndarray
    inst_scene: np.ndarray
    scenes: Scenes
    scene_Wv: np.ndarray  # (n_scenes, V)
    steps: np.ndarray  # (T, M, B) global instance index (0 where padded)
    step_w: np.ndarray  # (T, M, B) 1 / minibatch size, 0 where padded
    order: list[int] = field(default_factory=list)  # index of each model in the caller's problem list


def _pad(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    out = np.zeros(shape, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


def _build_chunk(problems: list[PEMProblem], data: list[TrainingSet], schedules: list[list[np.ndarray]],
                 config: PEMConfig, seed: int) -> _Chunk:
    dtype = np.dtype(config.dtype)
    d, n_b, m = config.dim, config.batch_size, len(problems)
    n_v = max(len(p.vocab) for p in problems)
    n_s = max(len(p.surfaces) for p in problems)
    width = max(t.scenes.obj.shape[1] for t in data)
    layout = _layout(n_v, n_s, d)
    n_p = layout["e_empty"][1]
    params = np.zeros((m, n_p), dtype=dtype)
    decay = np.zeros((m, n_p), dtype=dtype)
    pv, dv = _views(params, layout), _views(decay, layout)
    s_mask = np.full((m, n_s), -1e30, dtype=dtype)  # exp(-1e30 - max) == 0: padded surfaces get p = 0
    inv_s = np.zeros(m, dtype=dtype)
    xs, ys, scs, objs, surfs, ws, empties, wvs = [], [], [], [], [], [], [], []
    inst_offset = scene_offset = 0
    inst_offsets = []
    for i, (problem, t) in enumerate(zip(problems, data)):
        init = init_params(problem, config, seed)
        masks = trainable_masks(problem, config)
        for k in PARAM_NAMES:
            region = tuple(slice(0, s) for s in init[k].shape)
            getattr(pv, k)[i][region] = init[k]
            getattr(dv, k)[i][region] = masks[k] * config.weight_decay
        s_mask[i, : len(problem.surfaces)] = 0.0
        inv_s[i] = 1.0 / len(problem.surfaces)
        xs.append(t.x)
        ys.append(t.y)
        scs.append(t.scene + scene_offset)
        objs.append(_pad(t.scenes.obj, (len(t.scenes.obj), width)))
        surfs.append(_pad(t.scenes.surf, (len(t.scenes.obj), width)))
        ws.append(_pad(t.scenes.w, (len(t.scenes.obj), width)))
        empties.append(t.scenes.n_empty)
        wvs.append(_pad(t.scenes.vocab_weights(len(problem.vocab)), (len(t.scenes.obj), n_v)))
        inst_offsets.append(inst_offset)
        inst_offset += len(t)
        scene_offset += len(t.scenes.obj)
    n_steps = np.array([len(s) for s in schedules])
    steps = np.zeros((int(n_steps.max(initial=0)), m, n_b), dtype=np.intp)
    step_w = np.zeros((int(n_steps.max(initial=0)), m, n_b), dtype=dtype)
    for i, schedule in enumerate(schedules):
        for t, batch in enumerate(schedule):
            steps[t, i, : len(batch)] = batch + inst_offsets[i]
            step_w[t, i, : len(batch)] = 1.0 / len(batch)
    cat = lambda parts, dt=np.intp: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt)  # noqa: E731
    return _Chunk(
        problems=problems, config=config, seed=seed, layout=layout, n_steps=n_steps, params=params, decay=decay,
        inv_s=inv_s, s_mask=s_mask, inst_x=cat(xs), inst_y=cat(ys), inst_scene=cat(scs),
        scenes=Scenes(np.concatenate(objs), np.concatenate(surfs), np.concatenate(ws).astype(dtype),
                      np.concatenate(empties).astype(dtype)),
        scene_Wv=np.concatenate(wvs).astype(dtype), steps=steps, step_w=step_w,
    )


def _train_chunk(chunk: _Chunk) -> None:
    """All Adam steps of a chunk's models; model i is active for its first n_steps[i] iterations.

    Models are sorted by n_steps (descending), so the active ones are always a prefix [:n] and
    share their Adam step count: bias corrections are scalars per iteration.
    """
    cfg = chunk.config
    m, n_p = chunk.params.shape
    grads = np.zeros_like(chunk.params)
    m1 = np.zeros_like(chunk.params)
    m2 = np.zeros_like(chunk.params)
    tmp = np.zeros_like(chunk.params)
    P, dP = _views(chunk.params, chunk.layout), _views(grads, chunk.layout)
    b1, b2 = cfg.beta1, cfg.beta2
    for t in range(chunk.steps.shape[0]):
        n = int(np.count_nonzero(chunk.n_steps > t))
        gid = chunk.steps[t, :n]
        wrow = chunk.step_w[t, :n]
        sc = chunk.inst_scene[gid]
        batch = _Batch(x=chunk.inst_x[gid], Wv=chunk.scene_Wv[sc], obj=chunk.scenes.obj[sc],
                       surf=chunk.scenes.surf[sc], w=chunk.scenes.w[sc], n_empty=chunk.scenes.n_empty[sc])
        f = batched_forward(P, n, chunk.inv_s, chunk.s_mask, batch)
        G = f["p"] * wrow[..., None]
        np.put_along_axis(G, chunk.inst_y[gid][..., None],
                          np.take_along_axis(G, chunk.inst_y[gid][..., None], axis=2) - wrow[..., None], axis=2)
        batched_backward(P, n, chunk.inv_s, batch, f, G, dP)
        # torch.optim.Adam with L2 weight decay: g += wd * p; moments; bias-corrected step
        step = t + 1
        lr_t = cfg.lr * math.sqrt(1.0 - b2**step) / (1.0 - b1**step)
        eps_t = cfg.eps * math.sqrt(1.0 - b2**step)
        p, g, mm, vv, tt = chunk.params[:n], grads[:n], m1[:n], m2[:n], tmp[:n]
        np.multiply(p, chunk.decay[:n], out=tt)
        g += tt
        mm *= b1
        np.multiply(g, 1.0 - b1, out=tt)
        mm += tt
        vv *= b2
        np.multiply(g, g, out=tt)
        tt *= 1.0 - b2
        vv += tt
        np.sqrt(vv, out=tt)
        tt += eps_t
        np.divide(mm, tt, out=tt)
        tt *= lr_t
        p -= tt


def _predict_chunk(chunk: _Chunk) -> list[list[PEMPrediction]]:
    """Every query of every model of the chunk in one padded forward pass."""
    dtype = chunk.params.dtype
    P = _views(chunk.params, chunk.layout)
    n_v = P.E_o.shape[1]
    per_model = []
    for problem in chunk.problems:
        n_s = len(problem.surfaces)
        rows = [(qi, o) for qi, q in enumerate(problem.queries) for o in q.objects]
        scenes = encode_scenes([q.context for q in problem.queries], n_s)
        per_model.append((rows, scenes))
    n_rows = max((len(r) for r, _ in per_model), default=0)
    width = max(s.obj.shape[1] for _, s in per_model)
    m = len(chunk.problems)
    x = np.zeros((m, n_rows), dtype=np.intp)
    Wv = np.zeros((m, n_rows, n_v), dtype=dtype)
    obj = np.zeros((m, n_rows, width), dtype=np.intp)
    surf = np.zeros((m, n_rows, width), dtype=np.intp)
    w = np.zeros((m, n_rows, width), dtype=dtype)
    n_empty = np.zeros((m, n_rows), dtype=dtype)
    for i, (problem, (rows, scenes)) in enumerate(zip(chunk.problems, per_model)):
        q_idx = np.array([qi for qi, _ in rows], dtype=np.intp)
        x[i, : len(rows)] = [o for _, o in rows]
        Wv[i, : len(rows), : len(problem.vocab)] = scenes.vocab_weights(len(problem.vocab))[q_idx]
        obj[i, : len(rows), : scenes.obj.shape[1]] = scenes.obj[q_idx]
        surf[i, : len(rows), : scenes.obj.shape[1]] = scenes.surf[q_idx]
        w[i, : len(rows), : scenes.obj.shape[1]] = scenes.w[q_idx]
        n_empty[i, : len(rows)] = scenes.n_empty[q_idx]
    f = batched_forward(P, m, chunk.inv_s, chunk.s_mask, _Batch(x, Wv, obj, surf, w, n_empty))
    out = []
    for i, (problem, (rows, _)) in enumerate(zip(chunk.problems, per_model)):
        preds: list[PEMPrediction] = []
        start = 0
        for q in problem.queries:
            probs = f["p"][i, start : start + len(q.objects), : len(problem.surfaces)]
            preds += _predictions(problem, q, probs, chunk.seed)
            start += len(q.objects)
        out.append(preds)
    return out


def trained_params(chunk: _Chunk, i: int) -> dict[str, np.ndarray]:
    """Model i's parameters without padding."""
    problem = chunk.problems[i]
    views = _views(chunk.params, chunk.layout)
    n_v, n_s = len(problem.vocab), len(problem.surfaces)
    return {"E_o": views.E_o[i, :n_v].copy(), "E_s": views.E_s[i, :n_s].copy(), "K": views.K[i, :n_s].copy(),
            "b": views.b[i, :n_s].copy(), "e_empty": views.e_empty[i].copy()}


def _chunks(problems: Sequence[PEMProblem], config: PEMConfig, seed: int) -> list[_Chunk]:
    data = [training_set(p, config, seed) for p in problems]
    schedules = [minibatch_schedule(len(t), config, seed, p.problem_id) for p, t in zip(problems, data)]
    order = sorted(range(len(problems)), key=lambda i: (-len(schedules[i]), len(problems[i].vocab),
                                                        len(problems[i].surfaces), problems[i].problem_id))
    chunks = []
    for start in range(0, len(order), config.chunk_size):
        ids = order[start : start + config.chunk_size]
        chunk = _build_chunk([problems[i] for i in ids], [data[i] for i in ids], [schedules[i] for i in ids], config, seed)
        chunk.order = ids
        chunks.append(chunk)
    return chunks


def train_chunks(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42) -> list[_Chunk]:
    """Train every problem (batched); the chunks hold the trained parameters."""
    chunks = _chunks(problems, config, seed)
    if config.workers > 1 and len(chunks) > 1:
        with ThreadPoolExecutor(max_workers=config.workers) as pool:
            list(pool.map(_train_chunk, chunks))
    else:
        for chunk in chunks:
            _train_chunk(chunk)
    return chunks


def train_and_predict(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42) -> list[PEMPrediction]:
    """Train all problems' models together and predict their scenarios; problems' order kept."""
    chunks = train_chunks(problems, config, seed)
    by_problem: dict[int, list[PEMPrediction]] = {}
    for chunk in chunks:
        for i, preds in zip(chunk.order, _predict_chunk(chunk)):
            by_problem[i] = preds
    return [p for i in range(len(problems)) for p in by_problem[i]]


def predict_seeds(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig()) -> pd.DataFrame:
    """predictions_frame over every seed of config.seeds (column `seed` tells them apart)."""
    frames = [predictions_frame(train_and_predict(problems, config, seed)) for seed in config.seeds]
    return pd.concat(frames, ignore_index=True)
