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

Training instances: synthetic partial scenes of the history (training_data.py). Inference: the
scenario's partial scene (corrupted placements included, as shown) plus every actionable
instance on UNPLACED.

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
part in the loss, so the other parameters train exactly as without them. Initialisation:
E_o, E_s, K and e_empty ~ N(0, 0.1^2), b = 0, from a generator seeded by
derive_seed(seed, "pem", problem_id, "init"); synthetic scenes and shuffles use their own
derived streams, so a model never depends on which other models are trained alongside it.

Modules, by role (each states its contract):
- config.py: PEMConfig (the paper's hyper-parameters, how the batched trainer runs), PEMError.
- problems.py: scenarios -> PEMProblem (one per target), with a PEMQuery per scenario.
- training_data.py: the seeded inputs of a training (synthetic scenes, minibatch order, start).
- predictions.py: PEMPrediction per actionable instance, predictions_frame.
- reference.py: one model, the formulas above written literally (dense c_s per surface, a
  plain loop over minibatches): train_one / predict_one / reference_predict, TrainedPEM. The
  benchmark baseline and the cross-check of the batched trainer.
- batched.py: many small models in padded chunks, one vectorised Adam step per iteration.
- jobs.py: problems sorted and cut into chunks, chunks run in worker processes over seeds:
  train_and_predict, train_and_predict_seeds, train_models, predict_seeds(_keeping_first).
Both trainers have hand-derived gradients, checked against central finite differences in the
tests, and give the same result on the same data and seeds up to float rounding.

This package's namespace is the API the registry adapter (eval/models/pem.py, PEMModel), APOLLO
and the benchmark use; the tests of one role import its module.
"""

from apor.eval.pem.config import PARAM_NAMES, PEMConfig, PEMError
from apor.eval.pem.jobs import (
    predict_seeds,
    predict_seeds_keeping_first,
    process_pool,
    train_and_predict,
    train_and_predict_seeds,
    train_models,
)
from apor.eval.pem.predictions import PEMPrediction, predictions_frame
from apor.eval.pem.problems import PEMProblem, PEMQuery, as_scenarios, build_problems
from apor.eval.pem.reference import TrainedPEM, predict_one, reference_predict, train_one

__all__ = [
    "PARAM_NAMES",
    "PEMConfig",
    "PEMError",
    "PEMPrediction",
    "PEMProblem",
    "PEMQuery",
    "TrainedPEM",
    "as_scenarios",
    "build_problems",
    "predict_one",
    "predict_seeds",
    "predict_seeds_keeping_first",
    "predictions_frame",
    "process_pool",
    "reference_predict",
    "train_and_predict",
    "train_and_predict_seeds",
    "train_models",
    "train_one",
]
