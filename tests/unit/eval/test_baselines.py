"""The floor baselines of Table III: `random` (uniform over S+, UNPLACED included) and
`majority` (an object's most frequent surface in the history, else the user's most frequent
outcome in that environment)."""

from __future__ import annotations

import asyncio
import random
from collections import Counter
from pathlib import Path

from support.scenario_fixtures import make_scenario

from apor.eval.config import EvalConfig
from apor.eval.models import REGISTRY, EvalContext
from apor.eval.models.majority import majority_answers
from apor.io import records_table
from apor.models import UNPLACED, Scenario

SURFACES = ["counter_a.top", "shelf_b.shelf_1", "drawer_c.drawer_1"]


def predict(name: str, scenarios, seed: int):
    context = EvalContext(EvalConfig(models=[name]), REGISTRY)
    return asyncio.run(context.model(name).predict(scenarios, seed))


def test_majority_follows_the_history_then_the_users_habit():
    history = [
        {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "teddy_bear": UNPLACED, "fork": "drawer_c.drawer_1"},
        {"coffee_mug": "shelf_b.shelf_1", "spatula": "drawer_c.drawer_1", "teddy_bear": UNPLACED, "cup": UNPLACED},
        {"coffee_mug": "counter_a.top", "teddy_bear": UNPLACED},
    ]
    goal = {"coffee_mug": "shelf_b.shelf_1", "coffee_mug#2": "counter_a.top", "spatula": "counter_a.top",
            "teddy_bear": UNPLACED, "banana": "counter_a.top"}
    scenario = make_scenario("room-1-kitchen-a3-empty", goal, list(goal), surfaces=SURFACES, history=history)
    answers = dict(majority_answers(scenario))
    assert answers["coffee_mug"] == answers["coffee_mug#2"] == "shelf_b.shelf_1"  # 2 of 3: every instance
    assert answers["spatula"] == "counter_a.top"  # a 1-1 tie goes to the first surface of S+
    assert answers["teddy_bear"] == UNPLACED
    assert answers["banana"] == UNPLACED  # never seen: the user's most frequent outcome here (4 UNPLACED)

    empty = make_scenario("room-1-kitchen-a0-empty", {"pen": "counter_a.top"}, ["pen"], surfaces=SURFACES)
    assert majority_answers(empty) == [("pen", UNPLACED)]  # no history at all: abstain

    run = predict("majority", [scenario, empty], 42)
    assert run.predictions[["scenario_id", "instance_id", "surface_id"]].values.tolist() == [
        [scenario.scenario_id, i, s] for i, s in majority_answers(scenario)] + [[empty.scenario_id, "pen", UNPLACED]]
    assert set(run.t_s) == {scenario.scenario_id, empty.scenario_id}


def test_random_is_uniform_over_s_plus_and_reproducible_per_seed():
    objects = [f"thing_{i}" for i in range(400)]
    goal = dict.fromkeys(objects, "counter_a.top")
    scenario = make_scenario("room-1-kitchen-a0-empty", goal, objects, surfaces=SURFACES)
    run = predict("random", [scenario], 42)
    assert len(run.predictions) == len(objects)
    counts = Counter(run.predictions["surface_id"])
    assert set(counts) == {*SURFACES, UNPLACED}  # UNPLACED included
    assert all(60 <= n <= 140 for n in counts.values()), counts  # 100 expected each (p < 1e-5 to fail by chance)
    again = predict("random", [scenario], 42)
    assert again.predictions.equals(run.predictions)
    other = predict("random", [scenario], 43)
    assert not other.predictions["surface_id"].equals(run.predictions["surface_id"])
    alone = predict("random", [scenario], 42)
    two = predict("random", [make_scenario("room-1-kitchen-a1-empty", goal, objects, surfaces=SURFACES), scenario], 42)
    mine = two.predictions[two.predictions["scenario_id"] == scenario.scenario_id].reset_index(drop=True)
    assert mine.equals(alone.predictions), "a scenario's draw does not depend on the others"


def test_the_documented_recipe_adds_a_model(monkeypatch):
    """docs/evaluation.md's "Adding a model" snippet, as written, is a model the registry can run."""
    page = (Path(__file__).resolve().parents[3] / "docs" / "evaluation.md").read_text()
    snippet = page.split("**Adding a model**", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(snippet, "docs/evaluation.md", "exec"), namespace)
    monkeypatch.setitem(REGISTRY, "mine", namespace["MineModel"])
    scenario = make_scenario("room-1-kitchen-a0-empty", {"pen": "counter_a.top"}, ["pen"], surfaces=SURFACES)
    run = predict("mine", [scenario], 42)
    assert run.predictions.values.tolist() == [[scenario.scenario_id, "pen", UNPLACED]]
    assert REGISTRY["mine"].seeded is False and REGISTRY["mine"].label == "Mine"


def _varied_scenarios(n: int) -> list:
    """Scenarios whose histories tie often (three surfaces, a few objects, twins), use surfaces
    outside S+ and leave objects unseen, some with an empty history: every branch of majority."""
    draw = random.Random(7)
    surfaces_out = ["zz_bin.top", "aa_box.top", "floor_z.top"]  # outside S+ (tied, they go by id)
    kinds = ["coffee_mug", "spatula", "fork", "banana", "pen"]
    out = []
    for n_ in range(n):
        history = [{f"{draw.choice(kinds)}#{draw.randint(1, 2)}".replace("#1", ""): draw.choice([*SURFACES[:2], UNPLACED, *surfaces_out])
                    for _ in range(draw.randint(0, 4))} for _ in range(draw.choice([0, 1, 2, 3]))]
        goal = {f"{kind}#{i}".replace("#1", ""): draw.choice([*SURFACES, UNPLACED]) for kind in draw.sample(kinds, 3) for i in (1, 2)}
        out.append(make_scenario(f"s{n_:03d}", goal, draw.sample(list(goal), draw.randint(1, len(goal))),
                                 surfaces=draw.sample(SURFACES, 3), history=history))
    return out


def test_majority_and_random_on_columns_answer_as_on_records():
    """answer_table (what `apor eval` streams) gives `answer`'s rows on a table and on a slice of it
    (offsets not at 0)."""
    scenarios = _varied_scenarios(80)
    table = records_table(scenarios, Scenario)
    context = EvalContext(EvalConfig(models=["majority", "random"]), REGISTRY)
    for name in ("majority", "random"):
        model = context.model(name)
        for start, rows in ((0, scenarios), (17, scenarios[17:60])):
            columns = model.answer_table(table.slice(start, len(rows)), 42)
            want = [(s.scenario_id, i, surface) for s in rows for i, surface in model.answer(s, 42)]
            assert list(zip(*(c.to_pylist() for c in columns))) == want, name
