"""Placement accuracy on APOR (paper *Metrics*; DESIGN.md "Reference scorer").

These functions define the figures one scenario at a time; the scorer computes the same figures
column by column (eval.columnar) and tests/unit/eval/test_columnar.py holds it to them to 1e-12. The
aggregation below (profile macro, tercile, mode) runs on the per-scenario scores of either.

A scenario is scored over its actionable objects only (objects shown in the partial scene,
corrupted ones included, are context, never scored). Three numbers per scenario:

    pa_mix    all actionable objects                      ("place or abstain, right?")
    pa_place  actionable objects whose target is a real surface   ("where to place")
    pa_abs    actionable objects whose target is UNPLACED          ("when not to place")

pa_place / pa_abs are undefined (None) when the scenario has no object of that kind, and are
then skipped when averaging. Instances of one canonical object are interchangeable: for each
object_id and each target surface t,

    correct(t) = min(#its actionable instances whose target is t, #its actionable instances predicted t)

pa_mix = sum over every t / #actionable, pa_place = sum over t != UNPLACED / #(target != UNPLACED),
pa_abs = sum over t == UNPLACED / #(target == UNPLACED).

Worked cases (each is also a pytest case in tests/unit/eval/test_metrics.py):

    actionable (instance: target)            predicted                      mix   place  abs
    mug: shelf, mug#2: drawer                mug: drawer, mug#2: shelf      1     1      None  (swapped twins)
    mug: shelf, mug#2: shelf                 mug: shelf,  mug#2: drawer     1/2   1/2    None
    mug: shelf, mug#2: UNPLACED              mug: UNPLACED, mug#2: UNPLACED 1/2   0      1
    pen: UNPLACED, cup: UNPLACED             pen: UNPLACED, cup: top        1/2   None   1/2
    pen: top, cup: UNPLACED, key: top        pen: top, cup: top, key: top   2/3   1      0

>>> s = score_objects([("coffee_mug", "coffee_mug", "shelf"), ("coffee_mug#2", "coffee_mug", "drawer")],
...                   {"coffee_mug": "drawer", "coffee_mug#2": "shelf"})
>>> s.pa_mix, s.pa_place, s.pa_abs
(1.0, 1.0, None)
>>> s = score_objects([("pen", "pen", "UNPLACED"), ("cup", "cup", "UNPLACED")], {"pen": "UNPLACED", "cup": "desk.top"})
>>> s.pa_mix, s.pa_place, s.pa_abs
(0.5, None, 0.5)

Aggregation (paper: "computed per scene and averaged uniformly (macro) ... the unweighted mean
of profile scores so that each profile contributes equally"): per metric, the mean over the
scenarios of each profile where the metric is defined, then the unweighted mean over the
profiles where it is defined. Breakdowns (complexity tercile, mode) apply the same two-level
mean inside each group, so a group's number is also balanced across profiles.

>>> scores = [
...     ScenarioScore("a", "room", "low", "empty", "clean", n_place=2, n_abs=0, correct_place=2, correct_abs=0),
...     ScenarioScore("b", "room", "low", "missing1", "clean", n_place=0, n_abs=2, correct_place=0, correct_abs=0),
...     ScenarioScore("c", "exclusionist", "mid", "empty", "clean", n_place=0, n_abs=4, correct_place=0, correct_abs=4),
... ]
>>> profile_means(scores)["room"]      # mix (1 + 0) / 2; place: only "a" defines it; abs: only "b"
Triplet(pa_mix=0.5, pa_place=1.0, pa_abs=0.0)
>>> aggregate(scores)                  # exclusionist is (1.0, None, 1.0); each profile counts once
Triplet(pa_mix=0.75, pa_place=1.0, pa_abs=0.5)
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from operator import attrgetter

from apor.errors import AporError
from apor.eval.parsec_metrics import ParsecScore
from apor.models import UNPLACED, Scenario
from apor.schema import TERCILES

METRICS: tuple[str, ...] = ("pa_mix", "pa_place", "pa_abs")


class ScoringError(AporError):
    """A scenario that cannot be scored (for example one with no actionable object)."""


@dataclass(frozen=True)
class Triplet:
    """pa_mix | pa_place | pa_abs; None where undefined (nothing to average)."""

    pa_mix: float | None
    pa_place: float | None
    pa_abs: float | None

    def to_dict(self) -> dict[str, float | None]:
        return asdict(self)


class _Counts:
    """pa_mix / pa_place / pa_abs from the four counts (shared by ObjectScore and ScenarioScore)."""

    __slots__ = ()  # the scores are slotted: `apor eval` holds one per (run, scenario)

    n_place: int  # actionable instances whose target is a real surface
    n_abs: int  # actionable instances whose target is UNPLACED
    correct_place: int
    correct_abs: int

    @property
    def n_actionable(self) -> int:
        return self.n_place + self.n_abs

    @property
    def pa_mix(self) -> float:
        return (self.correct_place + self.correct_abs) / self.n_actionable

    @property
    def pa_place(self) -> float | None:
        return self.correct_place / self.n_place if self.n_place else None

    @property
    def pa_abs(self) -> float | None:
        return self.correct_abs / self.n_abs if self.n_abs else None

    @property
    def triplet(self) -> Triplet:
        return Triplet(self.pa_mix, self.pa_place, self.pa_abs)


@dataclass(frozen=True, slots=True)
class ObjectScore(_Counts):
    """Counts behind one scenario's triplet."""

    n_place: int
    n_abs: int
    correct_place: int
    correct_abs: int


@dataclass(frozen=True, slots=True)
class HistoryCounts:
    """One scenario's actionable objects split by whether their object occurs in the scenario's
    history (in any demonstration, UNPLACED included: the objects PEM learns an embedding for),
    and how many of each are right (the min-matching of `matched_instances`)."""

    n_seen: int
    correct_seen: int
    n_unseen: int
    correct_unseen: int


@dataclass(frozen=True, slots=True)
class ScenarioScore(_Counts):
    """One scored scenario, with what the breakdowns group by (split: "clean" or "errors",
    the scenario file it came from). `parsec` and `history` are filled by the scorer
    (eval.score), None where not computed (the tau sweep needs only the triplet)."""

    scenario_id: str
    profile_id: str
    complexity_tercile: str
    mode: str
    split: str
    n_place: int
    n_abs: int
    correct_place: int
    correct_abs: int
    parsec: ParsecScore | None = None
    history: HistoryCounts | None = None

    def to_dict(self) -> dict[str, object]:
        """Flat: the counts, the triplet, PARSEC's figures and the seen/unseen counts (None where not computed)."""
        parsec, history = self.parsec, self.history
        return {
            **{k: v for k, v in asdict(self).items() if k not in ("parsec", "history")},
            "n_actionable": self.n_actionable,
            "pa_mix": self.pa_mix,
            "pa_place": self.pa_place,
            "pa_abs": self.pa_abs,
            "sed": parsec.sed if parsec else None,
            "ipc": parsec.ipc if parsec else None,
            "igo": parsec.igo if parsec else None,
            "placement_accuracy": parsec.placement_accuracy if parsec else None,
            **{k: (getattr(history, k) if history else None) for k in HISTORY_COUNTS},
        }


HISTORY_COUNTS: tuple[str, ...] = ("n_seen", "correct_seen", "n_unseen", "correct_unseen")


def matched_instances(
    actionable: Sequence[tuple[str, str, str]], predicted: Mapping[str, str | None]
) -> set[str]:
    """The actionable instances `(instance_id, object_id, target_surface_id)` whose prediction
    counts as correct: for each object and surface t, min(#instances whose target is t,
    #instances predicted t) of the instances predicted t (those whose own target is t first), so
    swapped twins are both right. What the viewer colours; `score_objects` counts it."""
    targets: Counter[tuple[str, str]] = Counter((object_id, target) for _, object_id, target in actionable)
    own_target = {instance_id: target for instance_id, _, target in actionable}
    guessed: dict[tuple[str, str], list[str]] = defaultdict(list)
    for instance_id, object_id, _ in actionable:
        guess = predicted.get(instance_id)
        if guess is not None:
            guessed[(object_id, guess)].append(instance_id)
    right: set[str] = set()
    for key, instances in guessed.items():
        ordered = sorted(instances, key=lambda i: own_target[i] != key[1])  # stable: own target first
        right.update(ordered[: min(targets[key], len(instances))])
    return right


def score_objects(
    actionable: Sequence[tuple[str, str, str]], predicted: Mapping[str, str | None]
) -> ObjectScore:
    """Score actionable instances `(instance_id, object_id, target_surface_id)` against
    `predicted[instance_id]` (a surface id; a missing key or None counts as wrong).

    Raises ScoringError when there is no actionable instance (no scenario is built that way).
    """
    if not actionable:
        raise ScoringError("no actionable object: pa_mix is undefined (scenarios always have at least one)")
    right = matched_instances(actionable, predicted)
    correct_abs = sum(predicted[i] == UNPLACED for i in right)  # a right guess equals some twin's target
    n_abs = sum(target == UNPLACED for _, _, target in actionable)
    return ObjectScore(len(actionable) - n_abs, n_abs, len(right) - correct_abs, correct_abs)


def actionable_targets(scenario: Scenario) -> list[tuple[str, str, str]]:
    """`(instance_id, object_id, target_surface_id)` of each actionable object, from the goal."""
    goal = {p.instance_id: p.surface_id for p in scenario.goal}
    missing = [a.instance_id for a in scenario.actionable if a.instance_id not in goal]
    if missing:
        raise ScoringError(f"scenario {scenario.scenario_id}: actionable {missing[:5]} not in its goal")
    return [(a.instance_id, a.object_id, goal[a.instance_id]) for a in scenario.actionable]


def score_scenario(scenario: Scenario, predicted: Mapping[str, str | None], split: str = "clean") -> ScenarioScore:
    """Score one scenario given `predicted[instance_id] -> surface_id` for its actionable objects."""
    try:
        counts = score_objects(actionable_targets(scenario), predicted)
    except ScoringError as exc:
        raise ScoringError(f"scenario {scenario.scenario_id}: {exc}") from None
    return ScenarioScore(
        scenario.scenario_id,
        scenario.profile_id,
        scenario.complexity_tercile,
        scenario.mode,
        split,
        counts.n_place,
        counts.n_abs,
        counts.correct_place,
        counts.correct_abs,
    )


def history_counts(scenario: Scenario, predicted: Mapping[str, str | None]) -> HistoryCounts:
    """Seen / unseen split of one scenario's actionable objects, each counted right as pa_mix
    counts it (per object, the sum over goal surfaces of min(goal count, predicted count)).

    >>> from apor.models import ActionableObject, Placement
    >>> s = Scenario.model_construct(
    ...     history=[[Placement(instance_id="mug", object_id="mug", surface_id="UNPLACED")]],
    ...     actionable=[ActionableObject(instance_id=i, object_id=o) for i, o in (("mug", "mug"), ("mug#2", "mug"), ("pen", "pen"))],
    ...     goal=[Placement(instance_id=i, object_id=o, surface_id=t) for i, o, t in
    ...           (("mug", "mug", "a"), ("mug#2", "mug", "b"), ("pen", "pen", "a"))])
    >>> history_counts(s, {"mug": "b", "mug#2": "b", "pen": "a"})   # mug seen (even on UNPLACED); pen not
    HistoryCounts(n_seen=2, correct_seen=1, n_unseen=1, correct_unseen=1)
    """
    seen = {p.object_id for demonstration in scenario.history for p in demonstration}
    right = matched_instances(actionable_targets(scenario), predicted)
    is_seen = [a.object_id in seen for a in scenario.actionable]
    correct = [a.instance_id in right for a in scenario.actionable]
    n_seen = sum(is_seen)
    correct_seen = sum(c for c, s in zip(correct, is_seen) if s)
    return HistoryCounts(n_seen, correct_seen, len(is_seen) - n_seen, sum(correct) - correct_seen)


def pooled_history(scores: Iterable[ScenarioScore]) -> dict[str, dict[str, float | int | None]]:
    """{"seen": {"accuracy", "objects"}, "unseen": {...}}: right / objects pooled over the scores'
    actionable objects (not a mean of scenario means); accuracy None where there is no object.
    Scores without history counts are skipped."""
    counted = [s.history for s in scores if s.history is not None]
    out: dict[str, dict[str, float | int | None]] = {}
    for kind in ("seen", "unseen"):
        objects = sum(getattr(h, f"n_{kind}") for h in counted)
        right = sum(getattr(h, f"correct_{kind}") for h in counted)
        out[kind] = {"accuracy": right / objects if objects else None, "objects": objects}
    return out


def _mean(values: Iterable[float | None]) -> float | None:
    kept = [v for v in values if v is not None and not math.isnan(v)]
    return sum(kept) / len(kept) if kept else None


Value = Callable[[ScenarioScore], float | None]


def profile_table(scores: Iterable[ScenarioScore], values: Mapping[str, Value]) -> dict[str, dict[str, float | None]]:
    """{profile: {name: the mean over the profile's scenarios of values[name](score)}}, undefined
    values (None, NaN) skipped; profiles sorted."""
    by_profile: dict[str, list[ScenarioScore]] = defaultdict(list)
    for s in scores:
        by_profile[s.profile_id].append(s)
    return {
        profile: {name: _mean(value(s) for s in group) for name, value in values.items()}
        for profile, group in sorted(by_profile.items())
    }


def over_profiles(table: Mapping[str, Mapping[str, float | None]], names: Sequence[str]) -> dict[str, float | None]:
    """Per name, the unweighted mean over the profiles of `profile_table` where it is defined."""
    return {name: _mean(row[name] for row in table.values()) for name in names}


TRIPLET_VALUES: dict[str, Value] = {m: attrgetter(m) for m in METRICS}


def profile_means(scores: Iterable[ScenarioScore]) -> dict[str, Triplet]:
    """Per profile, the macro mean over its scenarios of each metric (undefined ones skipped)."""
    return {profile: Triplet(**row) for profile, row in profile_table(scores, TRIPLET_VALUES).items()}


def aggregate(scores: Iterable[ScenarioScore]) -> Triplet:
    """Macro over scenarios within each profile, then the unweighted mean over profiles."""
    return Triplet(**over_profiles(profile_table(scores, TRIPLET_VALUES), METRICS))


def breakdown(scores: Iterable[ScenarioScore], key: Callable[[ScenarioScore], str]) -> dict[str, Triplet]:
    """`aggregate` inside each group of `key(score)` (for example lambda s: s.complexity_tercile)."""
    groups: dict[str, list[ScenarioScore]] = defaultdict(list)
    for s in scores:
        groups[key(s)].append(s)
    return {name: aggregate(group) for name, group in sorted(groups.items())}


def by_tercile(scores: Iterable[ScenarioScore]) -> dict[str, Triplet]:
    """Paper Table V: low / mid / high complexity terciles (in that order)."""
    groups = breakdown(scores, lambda s: s.complexity_tercile)
    return {t: groups[t] for t in (*TERCILES, *sorted(set(groups) - set(TERCILES))) if t in groups}


def by_mode(scores: Iterable[ScenarioScore]) -> dict[str, Triplet]:
    """Every mode present (Table VI reads placed5_correct/placed5_err1, placed10_correct/placed10_err2)."""
    return breakdown(scores, lambda s: s.mode)
