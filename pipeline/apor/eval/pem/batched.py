"""The batched trainer: many small PEMs trained together in one padded chunk.

Contract: `build_chunk(problems, data, config, seed)` lays a chunk's models out in padded arrays
(vocabulary, surfaces and contexts padded; padded surfaces get probability 0, padded entries
weight 0); `train_chunk` runs every model's Adam steps (torch.optim.Adam semantics, one
vectorised step per iteration, each model on its own minibatch of minibatch_schedule);
`predict_chunk` answers every scenario of every model in one padded forward pass and
`chunk_params` gives each model's parameters without padding. The per-surface context c_s is
never materialised: E_o(x) . c_s and g are rebuilt from dot products and a per-scene weight
vector over the vocabulary, which turns the work into small batched matrix products.

A model's results do not depend on the other models of its chunk beyond float rounding: padding
only adds exact zeros. One process; jobs.py shares chunks out to worker processes.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from apor.eval.pem.config import PARAM_NAMES, PEMConfig
from apor.eval.pem.predictions import PEMPrediction, predictions_of
from apor.eval.pem.problems import PEMProblem
from apor.eval.pem.training_data import Scenes, TrainingSet, encode_scenes, init_params, minibatch_schedule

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
class Chunk:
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


def build_chunk(problems: Sequence[PEMProblem], data: Sequence[TrainingSet], config: PEMConfig, seed: int) -> Chunk:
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
    return Chunk(
        problems=list(problems), config=config, seed=seed, layout=layout, n_steps=n_steps, params=params,
        inv_s=inv_s, s_mask=s_mask, inst_x=cat["x"], inst_y=cat["y"], inst_scene=cat["scene"],
        scene_obj=cat["obj"], scene_objB=cat["obj"] * n_b, scene_surfB=cat["surf"] * n_b,
        scene_w=cat["w"].astype(dtype), scene_Wv=cat["Wv"].astype(dtype), steps=steps, step_w=step_w,
        offsets=_index_offsets(m, n_b, layout.n_v, layout.n_s), model_ids=np.arange(m)[:, None],
    )


def chunk_loss_and_grads(chunk: Chunk, t: int, grads: np.ndarray | None = None, with_loss: bool = True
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


def train_chunk(chunk: Chunk) -> None:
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


def predict_chunk(chunk: Chunk) -> list[list[PEMPrediction]]:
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
            preds += predictions_of(problem, q, p[i, start : start + len(q.objects), : len(problem.surfaces)], chunk.seed)
            start += len(q.objects)
        out.append(preds)
    return out


def chunk_params(chunk: Chunk) -> list[dict[str, np.ndarray]]:
    """Each model's trained parameters without padding."""
    views = chunk.layout.views(chunk.params)
    out = []
    for i, problem in enumerate(chunk.problems):
        n_v, n_s = len(problem.vocab), len(problem.surfaces)
        out.append({"E_o": views.E_o[i, :n_v].copy(), "E_s": views.E_s[i, :n_s].copy(), "K": views.K[i, :n_s].copy(),
                    "b": views.b[i, :n_s].copy(), "e_empty": views.e_empty[i].copy()})
    return out

