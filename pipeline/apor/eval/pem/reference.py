"""The reference model: one PEM, the formulas of the package docstring written literally.

Contract: `reference_forward` / `reference_loss_and_grads` are the model's forward pass and its
hand-derived gradient for one model and a minibatch (dense c_s per surface, numpy products
within the minibatch); `adam_step_reference` is torch.optim.Adam as its documentation writes it;
`train_one` trains one problem's model with a plain loop over its minibatches and `predict_one`
answers its scenarios; `reference_predict` does both for problems one after the other.
TrainedPEM is a trained model (the problem, its unpadded parameters, the seed), whichever
trainer made it. This is the benchmark baseline and the cross-check of the batched trainer:
same data, same seeds, same result up to float rounding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from apor.eval.pem.config import PARAM_NAMES, PEMConfig
from apor.eval.pem.predictions import PEMPrediction, predictions_of
from apor.eval.pem.problems import PEMProblem
from apor.eval.pem.training_data import encode_scenes, init_params, minibatch_schedule, training_set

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
        out += predictions_of(problem, q, f["p"], model.seed)
    return out


def reference_predict(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42) -> list[PEMPrediction]:
    """train_one + predict_one per problem, one after the other."""
    return [p for problem in problems for p in predict_one(train_one(problem, config, seed))]

