"""APOLLO: PEM's decision where PEM is sure, CSLM's answer where it is not (paper
*LLM-assisted inference*, *Implementation details*).

For every actionable object x with PEM margin m(x) = p1 - p2:

    s_APOLLO(x) = argmax_s p_PEM(s | x)     if m(x) >= tau        (tau = 0.05 on APOR)
                  s_CSLM(x)                  otherwise ("routed")

As the paper ran it (`route_fixed`, the `apollo` model): s_CSLM(x) is CSLM's answer for x from
its fixed full-scene run, so APOLLO makes no LLM request of its own; it is reported over the PEM
seeds with CSLM's predictions fixed ("over five PEM seeds with CSLM predictions fixed"), and its
runtime is the paper's estimate t_APOLLO = t_PEM + rho_obj * t_CSLM, t_CSLM being CSLM's full
reasoning time per case (every step the scenario needs, in full).

Ours, live (`run_apollo`, the `apollo-live` model): the routed objects of a scenario go to the
LLM in one call, CSLM's placement prompt (same summary, surfaces and partial scene) asking for
those objects only (its keyed schema has exactly them as keys). A scenario with no routed object
makes no LLM call; a failed call predicts None (wrong) for its routed objects. CSLM's summaries
are shared with the CSLM baseline (memoised in the CSLM task, cached by the client), so it adds
one placement call per routed scenario; its measured time per scenario is t_PEM (forward) + the
LLM time of the steps the routed scenarios need, a shared step split among the routed scenarios
that use it (cslm.attribute).

Reported per seed: rho_obj (routed / actionable objects) and rho_scen (scenarios with a routed
object / scenarios).

`sweep` picks tau offline, as the paper did ("from an offline sweep over fixed PEM and CSLM
predictions"), with no LLM call: for each tau, `route_fixed`'s answer. At tau = 0 it is exactly
PEM, above every margin exactly CSLM; at the chosen tau it is exactly the `apollo` model.
"""

from __future__ import annotations

import asyncio
import bisect
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from apor.eval.cslm import CSLM, PlacementResult, attribute
from apor.eval.metrics import METRICS, ScenarioScore, aggregate, score_scenario
from apor.models import Scenario

DEFAULT_TAU = 0.05
SWEEP_TAUS: tuple[float, ...] = tuple(round(t, 2) for t in np.arange(0.0, 1.0001, 0.01)) + (1.01,)


@dataclass(frozen=True)
class PEMDecision:
    surface_id: str
    margin: float


def pem_decisions(frame: pd.DataFrame, seed: int | None = None) -> dict[str, dict[str, PEMDecision]]:
    """scenario_id -> instance_id -> PEM's argmax and margin, from a predictions frame (one seed)."""
    if seed is not None and "seed" in frame.columns:
        frame = frame[frame["seed"] == seed]
    out: dict[str, dict[str, PEMDecision]] = {}
    for sid, iid, surface, margin in zip(frame["scenario_id"], frame["instance_id"], frame["surface_id"], frame["margin"]):
        out.setdefault(sid, {})[iid] = PEMDecision(surface, float(margin))
    return out


def routed_objects(scenario: Scenario, pem: Mapping[str, PEMDecision], tau: float) -> list[str]:
    """Actionable objects whose PEM margin is below tau (an object PEM has no row for is routed)."""
    return [a.instance_id for a in scenario.actionable if a.instance_id not in pem or pem[a.instance_id].margin < tau]


def combine(
    scenario: Scenario, pem: Mapping[str, PEMDecision], llm: Mapping[str, str | None], tau: float
) -> dict[str, str | None]:
    """APOLLO's prediction per actionable object: PEM where margin >= tau, else `llm[instance]` (None if absent)."""
    out: dict[str, str | None] = {}
    for a in scenario.actionable:
        d = pem.get(a.instance_id)
        out[a.instance_id] = d.surface_id if d is not None and d.margin >= tau else llm.get(a.instance_id)
    return out


def routing_fractions(routed: Mapping[str, Sequence[str]], n_actionable: Mapping[str, int]) -> tuple[float, float]:
    """(rho_obj, rho_scen): routed / actionable objects, scenarios with a routed object / scenarios.

    >>> routing_fractions({"s1": ["a"], "s2": []}, {"s1": 2, "s2": 2})
    (0.25, 0.5)
    """
    n_objects = sum(n_actionable.values())
    rho_obj = sum(len(r) for r in routed.values()) / n_objects if n_objects else 0.0
    rho_scen = sum(bool(r) for r in routed.values()) / len(routed) if routed else 0.0
    return rho_obj, rho_scen


@dataclass(frozen=True)
class FixedRouting:
    """APOLLO as the paper ran it, with one PEM seed: PEM's fixed answers where sure, CSLM's
    fixed full-scene answers for the routed objects."""

    tau: float
    predictions: dict[str, dict[str, str | None]]  # scenario_id -> instance_id -> surface (None: no answer)
    routed: dict[str, tuple[str, ...]]  # scenario_id -> its routed objects
    n_actionable: dict[str, int]

    @property
    def n_routed(self) -> int:
        return sum(map(len, self.routed.values()))

    @property
    def n_objects(self) -> int:
        return sum(self.n_actionable.values())

    @property
    def rho_obj(self) -> float:
        return routing_fractions(self.routed, self.n_actionable)[0]

    @property
    def rho_scen(self) -> float:
        return routing_fractions(self.routed, self.n_actionable)[1]


def route_fixed(
    scenarios: Sequence[Scenario],
    pem: Mapping[str, Mapping[str, PEMDecision]],
    cslm: Mapping[str, Mapping[str, str | None]],
    tau: float = DEFAULT_TAU,
) -> FixedRouting:
    """APOLLO's answer per actionable object from fixed predictions: PEM's (`pem_decisions` of one
    seed) where margin >= tau, else CSLM's full-scene answer for it (None, wrong, if CSLM gave none)."""
    predictions, routed = {}, {}
    for s in scenarios:
        decisions = pem.get(s.scenario_id, {})
        routed[s.scenario_id] = tuple(routed_objects(s, decisions, tau))
        predictions[s.scenario_id] = combine(s, decisions, cslm.get(s.scenario_id, {}), tau)
    return FixedRouting(tau, predictions, routed, {s.scenario_id: len(s.actionable) for s in scenarios})


@dataclass(frozen=True)
class ApolloScenario:
    scenario_id: str
    predictions: dict[str, str | None]
    routed: tuple[str, ...]
    n_actionable: int
    placement: PlacementResult | None  # None: nothing routed, no call


@dataclass
class ApolloRun:
    """APOLLO-live with one PEM seed (the routed objects asked of the LLM)."""

    seed: int
    tau: float
    scenarios: dict[str, ApolloScenario]
    t_llm: dict[str, float]  # scenario_id -> LLM seconds attributed (0 when nothing routed)
    wall_s: float

    @property
    def n_objects(self) -> int:
        return sum(s.n_actionable for s in self.scenarios.values())

    @property
    def n_routed(self) -> int:
        return sum(len(s.routed) for s in self.scenarios.values())

    @property
    def rho_obj(self) -> float:
        return routing_fractions(*self._routing())[0]

    @property
    def rho_scen(self) -> float:
        return routing_fractions(*self._routing())[1]

    def _routing(self) -> tuple[dict[str, tuple[str, ...]], dict[str, int]]:
        return ({sid: s.routed for sid, s in self.scenarios.items()},
                {sid: s.n_actionable for sid, s in self.scenarios.items()})

    @property
    def failed_objects(self) -> int:
        return sum(len(s.routed) for s in self.scenarios.values() if s.placement is not None and not s.placement.ok)

    def predictions(self) -> dict[str, dict[str, str | None]]:
        return {sid: s.predictions for sid, s in self.scenarios.items()}


async def run_apollo(
    cslm: CSLM,
    scenarios: Sequence[Scenario],
    pem: Mapping[str, Mapping[str, PEMDecision]],
    *,
    seed: int,
    tau: float = DEFAULT_TAU,
    concurrency: int | None = None,
    on_scenario: Callable[[ApolloScenario], None] | None = None,
) -> ApolloRun:
    """APOLLO-live on `scenarios` with PEM's decisions of one seed (`pem_decisions(frame, seed)`):
    the routed objects of each scenario asked of the LLM with CSLM's placement prompt."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    gate = asyncio.Semaphore(concurrency or cslm.scenarios_at_once())
    usage: dict[str, tuple[str, ...]] = {}

    async def one(s: Scenario) -> ApolloScenario:
        decisions = pem.get(s.scenario_id, {})
        routed = routed_objects(s, decisions, tau)
        placement = None
        llm: dict[str, str | None] = {}
        if routed:
            async with gate:
                summary = await cslm.summary(s)
                placement = await cslm.place_objects(s, summary, routed)
            llm = placement.predictions
            keys = cslm.rules_keys(s)
            usage[s.scenario_id] = (*keys, cslm.merge_key(keys), *((placement.record.key,) if placement.record else ()))
        result = ApolloScenario(s.scenario_id, combine(s, decisions, llm, tau), tuple(routed), len(s.actionable), placement)
        if on_scenario is not None:
            on_scenario(result)
        return result

    results = await asyncio.gather(*(one(s) for s in scenarios))
    wall = loop.time() - start
    latency = cslm.latency()
    shares = attribute(usage, {k: latency.get(k, 0.0) for keys in usage.values() for k in keys})
    t_llm = {r.scenario_id: shares.get(r.scenario_id, 0.0) for r in results}
    return ApolloRun(seed, tau, {r.scenario_id: r for r in results}, t_llm, wall)


def estimated_time(t_pem: float, rho_obj: float, t_cslm: float) -> float:
    """The paper's runtime estimate t_APOLLO = t_PEM + rho_obj * t_CSLM.

    >>> estimated_time(0.001, 0.5, 20.0)
    10.001
    """
    return t_pem + rho_obj * t_cslm


# ---------------------------------------------------------------- the offline tau sweep


def sweep(
    scenarios: Mapping[str, Sequence[Scenario]],
    pem_frame: pd.DataFrame,
    cslm_predictions: Mapping[str, Mapping[str, str | None]],
    taus: Iterable[float] = SWEEP_TAUS,
) -> pd.DataFrame:
    """APOLLO's scores for each tau from fixed PEM predictions (every seed of `pem_frame`) and
    CSLM's full-scenario answers, with no LLM call: at each tau, `route_fixed`'s answers.

    One row per (seed, tau): pa_mix, pa_place, pa_abs (clean scenarios, profile-balanced macro,
    as Table III's average), rho_obj and rho_scen (all scenarios). Scenarios without a CSLM
    answer count their routed objects as wrong.
    """
    split_of = {s.scenario_id: split for split, rows in scenarios.items() for s in rows}
    by_id = {s.scenario_id: s for rows in scenarios.values() for s in rows}
    taus = [float(t) for t in taus]
    rows = []
    seeds = sorted(int(s) for s in pem_frame["seed"].unique()) if "seed" in pem_frame.columns else [0]
    for seed in seeds:
        pem = pem_decisions(pem_frame, seed if "seed" in pem_frame.columns else None)
        # A scenario's prediction changes only where tau crosses one of its margins: with its
        # objects sorted by margin, the routed set at tau is the first bisect(margins, tau) of
        # them, and each distinct routed set is scored once.
        order: dict[str, tuple[list[float], list[str]]] = {}
        for sid, s in by_id.items():
            decisions = pem.get(sid, {})
            ranked = sorted((decisions[a.instance_id].margin if a.instance_id in decisions else -math.inf, a.instance_id)
                            for a in s.actionable)
            order[sid] = ([m for m, _ in ranked], [i for _, i in ranked])
        memo: dict[tuple[str, int], ScenarioScore] = {}
        for tau in taus:
            clean: list[ScenarioScore] = []
            n_obj = n_routed = n_scen_routed = 0
            for sid, s in by_id.items():
                margins, ids = order[sid]
                n = bisect.bisect_left(margins, tau)  # margins < tau are routed
                if (sid, n) not in memo:
                    llm = cslm_predictions.get(sid, {})
                    routed = set(ids[:n])
                    decisions = pem.get(sid, {})
                    predicted = {i: (llm.get(i) if i in routed else decisions[i].surface_id) for i in ids}
                    memo[(sid, n)] = score_scenario(s, predicted, split_of[sid])
                if split_of[sid] == "clean":
                    clean.append(memo[(sid, n)])
                n_obj += len(ids)
                n_routed += n
                n_scen_routed += n > 0
            overall = aggregate(clean)
            rows.append({
                "seed": seed, "tau": tau, **{m: getattr(overall, m) for m in METRICS},
                "rho_obj": n_routed / n_obj if n_obj else math.nan,
                "rho_scen": n_scen_routed / len(by_id) if by_id else math.nan,
            })
    return pd.DataFrame(rows, columns=["seed", "tau", *METRICS, "rho_obj", "rho_scen"]).astype(
        {m: float for m in METRICS}
    )


def sweep_summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Mean and std over seeds per tau: tau, <metric>_mean, <metric>_std, ... (std 0 with one seed)."""
    cols = [*METRICS, "rho_obj", "rho_scen"]
    g = frame.groupby("tau")[cols]
    mean = g.mean().add_suffix("_mean")
    std = g.std(ddof=1).fillna(0.0).add_suffix("_std")
    return pd.concat([mean, std], axis=1).reset_index()


def best_tau(frame: pd.DataFrame, metric: str = "pa_mix") -> float:
    """The tau with the highest mean `metric` over seeds (the smallest such tau on ties)."""
    summary = sweep_summary(frame)
    top = summary[f"{metric}_mean"].max()
    return float(summary.loc[summary[f"{metric}_mean"] >= top - 1e-12, "tau"].min())


__all__ = [
    "DEFAULT_TAU",
    "SWEEP_TAUS",
    "ApolloRun",
    "ApolloScenario",
    "FixedRouting",
    "PEMDecision",
    "best_tau",
    "combine",
    "estimated_time",
    "pem_decisions",
    "route_fixed",
    "routed_objects",
    "routing_fractions",
    "run_apollo",
    "sweep",
    "sweep_summary",
]
