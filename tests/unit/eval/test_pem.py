"""PEM: training instances, hand-derived gradients, Adam semantics, batched == reference, learning."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from apor.eval import pem
from apor.eval.pem import PEMConfig, PEMError, batched, reference, training_data
from apor.eval.score import score_frame
from apor.models import UNPLACED
from support.scenario_fixtures import make_scenario, preference_world, write_dataset

U = UNPLACED
SURF = ["s0", "s1", "s2"]
F64 = PEMConfig(dtype="float64", workers=1)

H0 = {"a": "s0", "b": "s1", "c": "s1", "d": U}
HISTORY = [
    H0,
    {"a": "s0", "e": "s2", "b": "s1", "b#2": "s1"},
    {"c": "s1", "e": "s2", "f": U, "a": "s2"},
    {"d": U, "f": U, "g": "s0", "e": "s2", "c": "s0"},
    {"a": "s0", "g": "s0", "b": "s1", "d": U, "h": "s2", "i": "s1"},
]
GOAL = {"a": "s0", "b": "s1", "e": "s2", "d": U, "z": "s2"}  # z never occurs in the history


def _scenarios(target="room-1-kitchen-a0", history=HISTORY, goal=GOAL, user="room-1", surfaces=SURF):
    env = f"{user}-kitchen"
    common = dict(surfaces=surfaces, history=history, user_id=user, env_id=env, target_arrangement_id=target)
    return [
        make_scenario(f"{target}-empty", goal, list(goal), mode="empty", **common),
        make_scenario(f"{target}-placed2_correct", goal, ["e", "d", "z"], mode="placed2_correct", **common),
        make_scenario(f"{target}-placed2_err1", goal, ["e", "d", "z"], shown={"a": "s2"}, mode="placed2_err1", **common),
    ]


def _problem(**kw) -> pem.PEMProblem:
    (problem,) = pem.build_problems(_scenarios(**kw))
    return problem


# ---------------------------------------------------------------- problems and training instances


def test_one_problem_per_target_with_its_scenarios_as_queries():
    problem = _problem()
    assert problem.problem_id == "reduced40/room-1-kitchen-a0"
    assert problem.surfaces == ("s0", "s1", "s2", U)
    assert problem.vocab == ("a", "b", "c", "d", "e", "f", "g", "h", "i", "z")
    assert problem.in_history == (True,) * 9 + (False,)
    assert [q.scenario_id for q in problem.queries] == [
        "room-1-kitchen-a0-empty", "room-1-kitchen-a0-placed2_correct", "room-1-kitchen-a0-placed2_err1"]
    v, s = {o: i for i, o in enumerate(problem.vocab)}, {x: i for i, x in enumerate(problem.surfaces)}
    # inference context: the partial scene as shown (the corrupted a on s2) + every actionable on UNPLACED
    err = problem.queries[2]
    assert sorted(err.context) == sorted([(v["a"], s["s2"]), (v["b"], s["s1"]), (v["e"], s[U]), (v["d"], s[U]),
                                          (v["z"], s[U])])
    assert err.instance_ids == ("e", "d", "z")
    # twins are two instances of one canonical object in the history
    assert sum(o == v["b"] for o, _ in problem.history[1]) == 2


def test_problems_from_a_dataframe_equal_problems_from_records(tmp_path):
    scenarios = _scenarios() + _scenarios(target="room-1-kitchen-a1")
    write_dataset(tmp_path, scenarios)
    frame = pd.read_parquet(tmp_path / "scenarios" / "reduced40" / "clean.parquet")
    assert pem.build_problems(frame) == pem.build_problems(scenarios)
    assert len(pem.build_problems(frame)) == 2


def test_inconsistent_history_within_a_target_is_refused():
    a, b, c = _scenarios()
    other = b.model_copy(update={"history": b.history[:4], "history_ids": b.history_ids[:4]})
    with pytest.raises(PEMError, match="share a target"):
        pem.build_problems([a, other, c])


def test_unknown_surface_is_refused():
    with pytest.raises(PEMError, match="'s9'"):
        pem.build_problems(_scenarios(history=[{"a": "s9"}, *HISTORY[1:]]))


def test_training_instances_follow_the_recipe():
    problem = _problem(history=[H0])
    data = training_data.training_set(problem, F64, seed=42)
    v, s = {o: i for i, o in enumerate(problem.vocab)}, {x: i for i, x in enumerate(problem.surfaces)}
    u = s[U]
    # |X| = 3 placed (a, b, c): only 7 distinct removal sets exist (<= C_max = 8): each used once
    assert len(data.scenes.obj) == 7
    # per scene: the r moved objects (target: true surface) + d, left unplaced by the demonstration
    assert len(data) == (3 * 1 + 3 * 2 + 1 * 3) + 7
    assert sorted(int(y) for y in data.y[data.x == v["d"]]) == [u] * 7
    truth = {v[k]: s[x] for k, x in H0.items()}
    for x, y, sc in zip(data.x, data.y, data.scene):
        assert truth[int(x)] == y
        entries = [(int(o), int(su), w) for o, su, w in zip(data.scenes.obj[sc], data.scenes.surf[sc], data.scenes.w[sc]) if w > 0]
        assert (int(x), u) in [(o, su) for o, su, _ in entries]  # the instance lies in the UNPLACED bucket
        on = {k: [o for o, su, _ in entries if su == k] for k in range(4)}
        for o, su, w in entries:
            assert w == pytest.approx(1 / len(on[su]))
        assert data.scenes.n_empty[sc] == sum(not on[k] for k in range(4))
    # the 7 scenes are the 7 non-empty subsets of {a, b, c}
    moved = {frozenset(int(x) for x, sc2 in zip(data.x, data.scene) if sc2 == sc and int(x) != v["d"]) for sc in range(7)}
    assert len(moved) == 7


def test_removal_sets_distinct_and_bounded():
    rng = np.random.default_rng(0)
    sets = training_data._removal_sets(10, PEMConfig(), rng)
    assert len(sets) == 8 and len(set(sets)) == 8
    assert all(1 <= len(x) <= 6 and len(set(x)) == len(x) and max(x) < 10 for x in sets)
    assert training_data._removal_sets(2, PEMConfig(), rng) == [(0,), (1,), (0, 1)]
    assert training_data._removal_sets(0, PEMConfig(), rng) == [()]


def test_demonstration_with_nothing_placed_gives_one_scene_of_abstentions():
    problem = _problem(history=[{"d": U, "f": U}])
    data = training_data.training_set(problem, F64, seed=1)
    assert len(data.scenes.obj) == 1 and len(data) == 2
    assert set(data.y.tolist()) == {problem.unplaced}


def test_minibatch_schedule_covers_every_instance_each_epoch():
    cfg = replace(F64, epochs=3, batch_size=4)
    sched = training_data.minibatch_schedule(10, cfg, 42, "p")
    assert sched.shape == (9, 4)  # 3 batches per epoch, the last one of 2
    for e in range(3):
        epoch = sched[3 * e : 3 * e + 3]
        assert sorted(epoch[epoch >= 0].tolist()) == list(range(10))
        assert (epoch[2, 2:] == -1).all()
    assert not np.array_equal(sched[:3], sched[3:6])  # reshuffled


# ---------------------------------------------------------------- gradients


def _random_params(problem, dim, rng, std=0.7):
    n_v, n_s = len(problem.vocab), len(problem.surfaces)
    return {"E_o": rng.normal(0, std, (n_v, dim)), "E_s": rng.normal(0, std, (n_s, dim)),
            "K": rng.normal(0, std, (n_s, dim)), "b": rng.normal(0, std, n_s), "e_empty": rng.normal(0, std, dim)}


def _reference_batch(problem, cfg, seed=3, size=7):
    data = training_data.training_set(problem, cfg, seed)
    W = data.scenes.surface_weights(len(problem.surfaces), len(problem.vocab))
    idx = np.arange(size) % len(data)
    sc = data.scene[idx]
    return data.x[idx], data.y[idx], W[sc], W[sc].sum(axis=2) == 0


def _fd(loss, params, h=1e-6):
    out = {}
    for k, arr in params.items():
        g = np.zeros_like(arr)
        for j in np.ndindex(arr.shape):
            old = arr[j]
            arr[j] = old + h
            up = loss()
            arr[j] = old - h
            down = loss()
            arr[j] = old
            g[j] = (up - down) / (2 * h)
        out[k] = g
    return out


def test_reference_gradient_matches_central_finite_differences():
    cfg = replace(F64, dim=5)
    problem = _problem()
    params = _random_params(problem, cfg.dim, np.random.default_rng(0))
    x, y, W, empty = _reference_batch(problem, cfg)
    loss, grads = reference.reference_loss_and_grads(params, x, y, W, empty)
    numeric = _fd(lambda: reference.reference_loss_and_grads(params, x, y, W, empty)[0], params)
    for k in pem.PARAM_NAMES:
        np.testing.assert_allclose(grads[k], numeric[k], rtol=1e-6, atol=1e-8, err_msg=k)
    assert abs(grads["K"]).max() > 1e-3 and abs(grads["e_empty"]).max() > 1e-3  # the gate and empty token matter
    assert np.isfinite(loss) and loss > 0


def _two_problem_chunk(cfg):
    small = _problem(history=HISTORY[:3], goal={"a": "s0", "c": "s1"}, target="room-2-kitchen-a0", user="room-2")
    big = _problem(surfaces=["s0", "s1", "s2", "s3"], target="room-1-kitchen-a0")
    problems = [big, small]
    data = [training_data.training_set(p, cfg, 7) for p in problems]
    return problems, batched.build_chunk(problems, data, cfg, 7)


def test_batched_gradient_matches_finite_differences_and_the_reference():
    cfg = replace(F64, dim=4, batch_size=6)
    problems, chunk = _two_problem_chunk(cfg)
    assert chunk.layout.n_v > len(problems[1].vocab) and chunk.layout.n_s > len(problems[1].surfaces)  # padded
    rng = np.random.default_rng(1)
    views = chunk.layout.views(chunk.params)
    for i, problem in enumerate(problems):  # random real parameters, padding left at 0
        for k, value in _random_params(problem, cfg.dim, rng).items():
            getattr(views, k)[(i, *(slice(0, s) for s in value.shape))] = value
    t = 3
    losses, grads = batched.chunk_loss_and_grads(chunk, t)
    flat = chunk.params
    h = 1e-6
    numeric = np.zeros_like(flat)
    for i in range(len(problems)):
        for j in range(flat.shape[1]):
            old = flat[i, j]
            flat[i, j] = old + h
            up = batched.chunk_loss_and_grads(chunk, t)[0][i]
            flat[i, j] = old - h
            down = batched.chunk_loss_and_grads(chunk, t)[0][i]
            flat[i, j] = old
            numeric[i, j] = (up - down) / (2 * h)
    np.testing.assert_allclose(grads, numeric, rtol=1e-6, atol=1e-8)
    # padding gets no gradient; and each model's gradient is its reference gradient on the same minibatch
    gviews = chunk.layout.views(grads)
    n_v, n_s = len(problems[1].vocab), len(problems[1].surfaces)
    assert not gviews.E_o[1, n_v:].any() and not gviews.E_s[1, n_s:].any() and not gviews.b[1, n_s:].any()
    for i, problem in enumerate(problems):
        data = training_data.training_set(problem, cfg, 7)
        batch = training_data.minibatch_schedule(len(data), cfg, 7, problem.problem_id)[t]
        batch = batch[batch >= 0]
        W = data.scenes.surface_weights(len(problem.surfaces), len(problem.vocab))[data.scene[batch]]
        params = {k: getattr(views, k)[(i, *(slice(0, s) for s in v.shape))]
                  for k, v in training_data.init_params(problem, cfg, 7).items()}
        ref_loss, ref = reference.reference_loss_and_grads(params, data.x[batch], data.y[batch], W, W.sum(axis=2) == 0)
        assert losses[i] == pytest.approx(ref_loss, rel=1e-12)
        for k in pem.PARAM_NAMES:
            got = getattr(gviews, k)[(i, *(slice(0, s) for s in ref[k].shape))]
            np.testing.assert_allclose(got, ref[k], rtol=1e-10, atol=1e-12, err_msg=k)


def test_gradient_matches_torch_autograd():
    torch = pytest.importorskip("torch")
    cfg = replace(F64, dim=5)
    problem = _problem()
    params = _random_params(problem, cfg.dim, np.random.default_rng(2))
    x, y, W, empty = _reference_batch(problem, cfg)
    _, grads = reference.reference_loss_and_grads(params, x, y, W, empty)
    T = {k: torch.tensor(v, requires_grad=True) for k, v in params.items()}
    Wt, emp = torch.tensor(W), torch.tensor(empty, dtype=torch.float64)
    c = Wt @ T["E_o"]
    g = (c.sum(1) + emp.sum(1, keepdim=True) * T["e_empty"]) / len(problem.surfaces)
    a = torch.sigmoid(g @ T["K"].T)
    v = T["E_s"][None] + c + a[..., None] * g[:, None, :]
    score = torch.einsum("bsd,bd->bs", v, T["E_o"][torch.tensor(x)]) + T["b"]
    torch.nn.functional.cross_entropy(score, torch.tensor(y)).backward()
    for k in pem.PARAM_NAMES:
        np.testing.assert_allclose(grads[k], T[k].grad.numpy(), rtol=1e-9, atol=1e-12, err_msg=k)


def test_softmax_over_surfaces_survives_scores_far_apart():
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        score = rng.normal(0, 3, (3, 5, 4)).astype(dtype)
        score[1, :, 2] -= 300.0  # one instance far below the rest of its model's batch
        score[2, 4, :] = -1e30  # a padded surface
        expected = np.exp(score.astype(np.float64) - score.astype(np.float64).max(axis=1, keepdims=True))
        expected /= expected.sum(axis=1, keepdims=True)
        got = batched._softmax_surfaces(score.copy())
        np.testing.assert_allclose(got, expected, rtol=1e-5 if dtype == np.float32 else 1e-12, atol=1e-30)
        assert not got[2, 4].any()


# ---------------------------------------------------------------- optimiser


def test_adam_has_torch_semantics_l2_weight_decay_in_the_gradient():
    cfg = replace(F64, lr=0.01, weight_decay=0.001)
    params = {k: np.array(v, dtype=float) for k, v in
              {"E_o": [1.0, -2.0, 3.0], "E_s": [0.0], "K": [0.0], "b": [0.0], "e_empty": [0.0]}.items()}
    grads = {k: np.zeros_like(v) for k, v in params.items()}
    grads["E_o"] = np.array([0.5, 0.0, 0.0])  # rows 1 and 2: no gradient from the loss (unseen objects)
    state = {k: {"m": np.zeros_like(v), "v": np.zeros_like(v)} for k, v in params.items()}
    reference.adam_step_reference(params, grads, state, 1, cfg)
    # step 1 of Adam moves each coordinate by lr * g / (|g| + eps), g = grad + wd * p
    g = np.array([0.5 + 0.001 * 1.0, 0.001 * -2.0, 0.001 * 3.0])
    np.testing.assert_allclose(params["E_o"], [1.0, -2.0, 3.0] - 0.01 * g / (np.abs(g) + 1e-8), rtol=1e-12)
    assert params["E_o"][1] == pytest.approx(-1.99, abs=1e-6)  # decay alone moves it by lr (AdamW would: 2e-5)
    # step 2, written out: m = b1 m + (1 - b1) g, v = b2 v + (1 - b2) g^2, bias-corrected
    p1 = params["E_o"].copy()
    g2 = np.array([0.5, 0.0, 0.0]) + 0.001 * p1
    m = 0.9 * 0.1 * g + 0.1 * g2
    v = 0.999 * 0.001 * g**2 + 0.001 * g2**2
    expected = p1 - (0.01 / (1 - 0.9**2)) * m / (np.sqrt(v) / math.sqrt(1 - 0.999**2) + 1e-8)
    reference.adam_step_reference(params, grads, state, 2, cfg)
    np.testing.assert_allclose(params["E_o"], expected, rtol=1e-12)


# ---------------------------------------------------------------- batched vs reference


def _world_problems(n_users=2, seed=0):
    return pem.build_problems(preference_world(n_users=n_users, seed=seed))


def _probs(preds):
    return np.concatenate([p.probs for p in preds])


def test_batched_training_equals_the_reference_loop():
    problems = _world_problems() + [_problem(surfaces=["s0", "s1", "s2", "s3"], target="other-1-kitchen-a0", user="other-1")]
    problems = problems[::3]  # 4 world problems + the small one of other sizes
    cfg = replace(F64, epochs=6, chunk_size=2)  # several chunks, padding in each
    batched_preds = pem.train_and_predict(problems, cfg, seed=43)
    reference_preds = pem.reference_predict(problems, cfg, seed=43)
    assert [(p.scenario_id, p.instance_id) for p in batched_preds] == [(p.scenario_id, p.instance_id) for p in reference_preds]
    np.testing.assert_allclose(_probs(batched_preds), _probs(reference_preds), atol=1e-10)
    assert [p.surface_id for p in batched_preds] == [p.surface_id for p in reference_preds]
    for model, problem in zip(pem.train_models(problems, cfg, seed=43), problems):
        ref = pem.train_one(problem, cfg, seed=43)
        for k in pem.PARAM_NAMES:
            np.testing.assert_allclose(model.params[k], ref.params[k], atol=1e-10, err_msg=k)


def test_the_first_seeds_models_are_kept_from_the_same_training():
    problems = _world_problems()[:3]
    cfg = replace(F64, epochs=3, seeds=(44, 45))
    frame, models = pem.predict_seeds_keeping_first(problems, cfg)
    pd.testing.assert_frame_equal(frame, pem.predict_seeds(problems, cfg))
    first = frame[frame["seed"] == 44]
    for model, problem, again in zip(models, problems, pem.train_models(problems, cfg, seed=44)):
        assert model.problem == problem and model.seed == 44
        for k in pem.PARAM_NAMES:
            np.testing.assert_array_equal(model.params[k], again.params[k], err_msg=k)
    forward = pem.predictions_frame([p for m in models for p in pem.predict_one(m)])
    np.testing.assert_allclose(np.stack(forward["probs"]), np.stack(first["probs"]), atol=1e-10)


def test_a_model_does_not_depend_on_the_models_trained_with_it():
    problems = _world_problems(n_users=3)
    a = problems[0]
    others = [_problem(surfaces=["s0", "s1", "s2", "s3"], target="other-1-kitchen-a0", user="other-1"),
              problems[7], problems[12]]
    for cfg, tol in ((replace(F64, epochs=15), 1e-10), (PEMConfig(workers=1, epochs=15), 1e-5)):
        alone = pem.train_and_predict([a], cfg, seed=44)
        together = pem.train_and_predict([others[0], a, *others[1:]], replace(cfg, chunk_size=4), seed=44)
        mine = [p for p in together if p.scenario_id.startswith(a.problem_id.split("/")[1] + "-")]
        assert len(mine) == len(alone)
        np.testing.assert_allclose(_probs(alone), _probs(mine), atol=tol)
        assert [p.surface_id for p in alone] == [p.surface_id for p in mine]


def test_worker_processes_give_the_same_predictions():
    problems = _world_problems()[:4]
    cfg = replace(F64, epochs=2, chunk_size=2)
    sequential = {seed: pem.train_and_predict(problems, cfg, seed=seed) for seed in (42, 43)}
    parallel = pem.train_and_predict_seeds(problems, replace(cfg, workers=2), seeds=[42, 43])
    for seed in (42, 43):
        np.testing.assert_array_equal(_probs(sequential[seed]), _probs(parallel[seed]))
        assert {p.seed for p in parallel[seed]} == {seed}
    assert not np.allclose(_probs(parallel[42]), _probs(parallel[43]))


def _scores(model: pem.TrainedPEM, query: pem.PEMQuery) -> np.ndarray:
    """score(x, s) = E_o(x) . v_s + b_s of the query's actionable objects (before the softmax)."""
    n_s, n_v = len(model.problem.surfaces), len(model.problem.vocab)
    W = training_data.encode_scenes([query.context], n_s).surface_weights(n_s, n_v)
    n = len(query.objects)
    f = reference.reference_forward(model.params, np.array(query.objects), np.repeat(W, n, 0), np.repeat(W.sum(2) == 0, n, 0))
    return np.einsum("bsd,bd->bs", f["v"], f["ex"]) + model.params["b"]


def test_unseen_objects_decay_to_zero_and_score_the_surface_bias():
    """The paper's optimiser (torch Adam, weight decay 0.001, a dense embedding table) decays
    every row every step: the rows of objects the history never shows go to about 0, so their
    score is b_s, the learned prior; the objects the history shows are trained as before."""
    problem = _problem()
    z = problem.vocab.index("z")
    init = training_data.init_params(problem, F64, seed=45)
    for trained in (pem.train_one(problem, F64, seed=45), pem.train_models([problem], F64, seed=45)[0]):
        assert np.abs(trained.params["E_o"][z]).max() < 1e-4 < np.abs(init["E_o"][z]).max()
        query = problem.queries[0]  # "empty": every goal object actionable, z among them
        scores = _scores(trained, query)[query.objects.index(z)]
        np.testing.assert_allclose(scores, trained.params["b"], atol=1e-4)
        assert np.ptp(trained.params["b"]) > 0.1, "the prior itself is learned, not flat"
        seen = [i for i, o in enumerate(query.objects) if problem.in_history[o]]
        assert all(np.abs(_scores(trained, query)[i] - trained.params["b"]).max() > 0.1 for i in seen)
    # The unseen row takes no part in the loss: its gradient is 0 and every other gradient is the
    # same whatever its value, so the seen objects (Adam is elementwise) train exactly as before.
    data = training_data.training_set(problem, F64, 45)
    W = data.scenes.surface_weights(len(problem.surfaces), len(problem.vocab))
    moved = {k: v.copy() for k, v in init.items()}
    moved["E_o"][z] += 5.0
    _, g0 = reference.reference_loss_and_grads(init, data.x, data.y, W[data.scene], W[data.scene].sum(axis=2) == 0)
    _, g1 = reference.reference_loss_and_grads(moved, data.x, data.y, W[data.scene], W[data.scene].sum(axis=2) == 0)
    assert not g0["E_o"][z].any()
    for k in pem.PARAM_NAMES:
        np.testing.assert_array_equal(g0[k], g1[k], err_msg=k)


def test_unseen_rows_follow_torch_adam_with_weight_decay():
    """The reference trainer's Adam steps, gradients fed to torch.optim.Adam(weight_decay=0.001):
    the same parameters, the unseen object's row included."""
    torch = pytest.importorskip("torch")
    problem = _problem()
    cfg = replace(F64, epochs=4)
    ours = pem.train_one(problem, cfg, seed=45)
    params = training_data.init_params(problem, cfg, seed=45)
    T = {k: torch.tensor(v.copy(), requires_grad=True) for k, v in params.items()}
    opt = torch.optim.Adam(T.values(), lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), eps=cfg.eps,
                           weight_decay=cfg.weight_decay)
    data = training_data.training_set(problem, cfg, 45)
    W = data.scenes.surface_weights(len(problem.surfaces), len(problem.vocab))
    for row in training_data.minibatch_schedule(len(data), cfg, 45, problem.problem_id):
        batch = row[row >= 0]
        current = {k: t.detach().numpy() for k, t in T.items()}
        sc = data.scene[batch]
        _, grads = reference.reference_loss_and_grads(current, data.x[batch], data.y[batch], W[sc], W[sc].sum(axis=2) == 0)
        for k, t in T.items():
            t.grad = torch.tensor(grads[k])
        opt.step()
    for k in pem.PARAM_NAMES:
        np.testing.assert_allclose(ours.params[k], T[k].detach().numpy(), rtol=1e-9, atol=1e-12, err_msg=k)


def test_seeds_make_runs_reproducible_and_distinct():
    problems = _world_problems()[:2]
    cfg = replace(PEMConfig(workers=1), epochs=3)
    a, b = (_probs(pem.train_and_predict(problems, cfg, seed=42)) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    c = _probs(pem.train_and_predict(problems, cfg, seed=46))
    assert not np.allclose(a, c)


# ---------------------------------------------------------------- outputs and learning


def test_prediction_outputs_are_distributions_with_margins():
    scenarios = preference_world(n_users=1)
    problems = pem.build_problems(scenarios)
    preds = pem.train_and_predict(problems, replace(PEMConfig(workers=1), epochs=2), seed=42)
    actionable = [(s.scenario_id, a.instance_id) for s in scenarios for a in s.actionable]
    assert sorted((p.scenario_id, p.instance_id) for p in preds) == sorted(actionable)
    for p in preds:
        probs = np.array(p.probs)
        assert len(probs) == len(p.surfaces) and probs.sum() == pytest.approx(1.0, abs=1e-5)
        assert p.surface_id == p.surfaces[int(probs.argmax())]
        top = np.sort(probs)[::-1]
        assert p.margin == pytest.approx(top[0] - top[1]) and 0.0 <= p.margin <= 1.0
    frame = pem.predictions_frame(preds)
    assert list(frame.columns) == ["scenario_id", "instance_id", "surface_id", "margin", "probs", "seed"]
    report = score_frame({"clean": scenarios, "errors": []}, frame)
    assert report.n_scenarios == len(scenarios)


def test_pem_learns_fixed_preferences_and_random_does_not():
    scenarios = preference_world(n_users=2, seed=3)
    problems = pem.build_problems(scenarios)
    report = score_frame({"clean": scenarios, "errors": []},
                         pem.predictions_frame(pem.train_and_predict(problems, PEMConfig(workers=1), seed=42)))
    assert report.overall.pa_mix > 0.9
    assert report.overall.pa_place > 0.9 and report.overall.pa_abs > 0.9  # where to place, and when not to
    rng = random.Random(0)
    guesses = pd.DataFrame(
        [(s.scenario_id, a.instance_id, rng.choice(s.surfaces)) for s in scenarios for a in s.actionable],
        columns=["scenario_id", "instance_id", "surface_id"])
    chance = score_frame({"clean": scenarios, "errors": []}, guesses).overall.pa_mix
    assert abs(chance - 1 / len(scenarios[0].surfaces)) < 0.07
