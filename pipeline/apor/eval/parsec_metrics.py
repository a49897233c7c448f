"""PARSEC's scene metrics on APOR: SED, IPC, IGO and placement accuracy (issue 18).

The reference, one scene at a time: the scorer computes them column by column (eval.columnar,
IGO as goal objects minus the heaviest overlap assignment) and is tested against these.

PARSEC (kartikvrama/parsec, `utils/utils_eval.py`, `compare_results.py`) compares a predicted
scene with the goal scene. A scene puts every object of a scenario on one surface of S+, the
unplaced surface included; objects are matched by object id, so twins (`mug`, `mug#2`) are
interchangeable. On APOR the goal scene is the target arrangement (`scenario.goal`) and the
predicted scene is the partial scene as shown plus each actionable object on its predicted
surface. An actionable object without a prediction lies on no surface at all.

    SED  scene edit distance: the objects not on a goal-matching surface (UNPLACED included),
         N - sum over surfaces s and objects x of min(goal_s[x], pred_s[x]), N = the goal's objects
    IPC  the number of distinct object ids among them (two misplaced twins count 1)
    IGO  incorrectly grouped objects: the real surfaces (UNPLACED is not a cluster, as PARSEC drops
         its last, unplaced, surface) of goal and prediction as multisets of object ids;
         cost[i, j] = the objects of goal cluster i missing from predicted cluster j; IGO = the sum of
         the costs of a minimum-cost assignment of goal clusters to predicted clusters
         (scipy.optimize.linear_sum_assignment). Which surface holds a group does not matter.
    placement accuracy   (n_removed - SED) / n_removed, n_removed = the actionable objects

What follows from APOR's scenes: on a clean scenario the partial scene sits on its goal surfaces,
so SED counts only actionable objects and placement accuracy equals pa_mix (both min-match twins
per surface). A goal-UNPLACED object predicted on a real surface costs 1 in SED and 0 in IGO (IGO
only asks whether goal groups are kept together); a goal-placed object left UNPLACED, or without
a prediction, costs 1 in both (it is missing from every predicted cluster). On a corrupted
scenario the objects shown on a wrong surface stay there in the predicted scene, so they count in
SED too (and placement accuracy can fall below 0): the scorer reports PARSEC's metrics on clean
scenarios only.

Surfaces empty in both scenes are left out of the cluster lists: each would add an empty goal
cluster (cost 0 anywhere) and an empty predicted cluster, which never lowers or raises the optimum.

Worked cases (goal | predicted, surfaces a, b and UNPLACED = U; each is a test in
tests/unit/eval/test_parsec_metrics.py):

    goal                    predicted               SED  IPC  IGO
    a: mug mug              a: mug   b: mug         1    1    1    (one twin off its surface)
    a: mug mug              b: mug mug              2    1    0    (the group kept, on another surface)
    U: pen   a: cup         a: pen cup              1    1    0    (a missed abstention: SED only)
    a: cup   b: pen         U: cup pen              2    2    2    (nothing placed: empty clusters)
    a: x     b: v w y z     a: v w x y z  (b empty) 4    4    1    (greedy pairing a-a, b-b would cost 4)

>>> score = scene_metrics(["mug", "mug"], ["a", "a"], ["mug", "mug"], ["a", "b"], n_removed=2)
>>> score.sed, score.ipc, score.igo, score.placement_accuracy
(1, 1, 1, 0.5)
>>> scene_metrics(["cup", "pen"], ["a", "U"], ["cup", "pen"], ["a", None], n_removed=1, unplaced="U").sed
1
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from apor.models import UNPLACED, Scenario

#: The per-scenario figures, in the order `apor score --json` lists them under "parsec".
PARSEC_METRICS: tuple[str, ...] = ("sed", "ipc", "igo", "placement_accuracy")


@dataclass(frozen=True, slots=True)
class ParsecScore:
    """PARSEC's figures for one scenario. `n_removed` >= 1: the scorer refuses a scenario without
    an actionable object before it gets here."""

    n_removed: int  # the actionable objects (those on UNPLACED in the partial scene)
    sed: int
    ipc: int
    igo: int

    @property
    def placement_accuracy(self) -> float:
        return (self.n_removed - self.sed) / self.n_removed


def count_scenes(
    goal: tuple[Sequence[str], Sequence[str]],
    predicted: tuple[Sequence[str], Sequence[str | None]],
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Two scenes, each (object ids, surface ids) one entry per object, as count matrices on shared
    axes: (surfaces, G, P) with G[s, x] = the goal's copies of object x on surfaces[s] (surfaces in
    order of first appearance), P the same for the prediction. A predicted surface None (no
    answer) is on no surface: it adds no count.

    >>> surfaces, g, p = count_scenes((["mug", "mug"], ["a", "a"]), (["mug", "mug"], ["a", None]))
    >>> surfaces, g.tolist(), p.tolist()
    (['a'], [[2]], [[1]])
    """
    goal_objects, goal_surfaces = goal
    answered = [(o, s) for o, s in zip(*predicted) if s is not None]
    object_index: dict[str, int] = {}
    surface_index: dict[str, int] = {}

    def cells(entries: Sequence[tuple[str, str]]) -> tuple[list[int], list[int]]:
        return ([surface_index.setdefault(s, len(surface_index)) for _, s in entries],
                [object_index.setdefault(o, len(object_index)) for o, _ in entries])

    goal_cells, pred_cells = cells(list(zip(goal_objects, goal_surfaces))), cells(answered)
    shape = (len(surface_index), len(object_index))

    def counts(rows: list[int], cols: list[int]) -> np.ndarray:
        flat = np.ravel_multi_index((np.array(rows, dtype=np.intp), np.array(cols, dtype=np.intp)), shape)
        return np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape)

    return list(surface_index), counts(*goal_cells), counts(*pred_cells)


def edit_distance(g: np.ndarray, p: np.ndarray) -> tuple[int, int]:
    """(SED, IPC) of count matrices G, P (surfaces x objects, every surface counted): per object,
    its goal copies minus those on a goal-matching surface; SED sums them, IPC counts the objects
    with any.

    >>> edit_distance(np.array([[2], [0]]), np.array([[0], [2]]))   # both twins on the other surface
    (2, 1)
    """
    unmatched = g.sum(axis=0) - np.minimum(g, p).sum(axis=0)
    return int(unmatched.sum()), int(np.count_nonzero(unmatched))


def grouping_costs(g: np.ndarray, p: np.ndarray) -> np.ndarray:
    """cost[i, j] = |goal cluster i minus predicted cluster j| (multisets: rows of G and P are clusters).

    >>> grouping_costs(np.array([[1, 0], [0, 2]]), np.array([[1, 2], [0, 0]])).tolist()
    [[0, 1], [0, 2]]
    """
    return np.maximum(g[:, None, :] - p[None, :, :], 0).sum(axis=2)


def incorrectly_grouped(g: np.ndarray, p: np.ndarray) -> int:
    """IGO of the real surfaces' count matrices (as many predicted clusters as goal clusters): the
    sum of `grouping_costs` over a minimum-cost assignment of goal clusters to predicted clusters.

    >>> incorrectly_grouped(np.array([[1, 0], [0, 2]]), np.array([[0, 2], [1, 0]]))   # groups swapped
    0
    """
    if g.shape[0] == 0:
        return 0
    costs = grouping_costs(g, p)
    rows, cols = linear_sum_assignment(costs)
    return int(costs[rows, cols].sum())


def scene_metrics(
    goal_objects: Sequence[str],
    goal_surfaces: Sequence[str],
    pred_objects: Sequence[str],
    pred_surfaces: Sequence[str | None],
    *,
    n_removed: int,
    unplaced: str = UNPLACED,
) -> ParsecScore:
    """PARSEC's figures of a predicted scene against its goal scene (entries: one per object; a
    predicted surface None is no answer). `unplaced` names the unplaced surface, which SED counts
    and IGO does not."""
    surfaces, g, p = count_scenes((goal_objects, goal_surfaces), (pred_objects, pred_surfaces))
    sed, ipc = edit_distance(g, p)
    real = np.array([s != unplaced for s in surfaces], dtype=bool)
    return ParsecScore(n_removed=n_removed, sed=sed, ipc=ipc, igo=incorrectly_grouped(g[real], p[real]))


def parsec_scenario(scenario: Scenario, predicted: Mapping[str, str | None]) -> ParsecScore:
    """PARSEC's figures of one scenario given `predicted[instance_id] -> surface_id` for its
    actionable objects (a missing key or None: no answer). The predicted scene is the partial
    scene as shown plus each actionable object on its predicted surface."""
    goal = ([p.object_id for p in scenario.goal], [p.surface_id for p in scenario.goal])
    pred_objects = [p.object_id for p in scenario.partial] + [a.object_id for a in scenario.actionable]
    pred_surfaces = [p.surface_id for p in scenario.partial] + [predicted.get(a.instance_id) for a in scenario.actionable]
    return scene_metrics(*goal, pred_objects, pred_surfaces, n_removed=len(scenario.actionable))
