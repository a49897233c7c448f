"""Users, environments and object pools: rules, determinism, independence from other profiles."""

from __future__ import annotations

import shutil
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apor.config import load_config
from apor.inputs import load_catalog
from apor.models import canonical_object_id
from apor.runner import build_world, run_catalogs, run_environments
from apor.seeding import derive_rng
from apor.stages.environments import complexity_score, sample_object_pool, tercile_cuts
from support.project_copy import PAPER_PROFILE_IDS, ROOT, copy_project


@pytest.fixture(scope="module")
def catalog():
    return load_catalog(ROOT / "catalogs")


@pytest.fixture(scope="module")
def paper_world(checkout):
    """The paper's world: its ten profiles by id, in the checkout as shipped and with a profile added."""
    config = load_config(checkout / "configs/apor.yaml")
    return build_world(config.model_copy(update={"profiles": list(PAPER_PROFILE_IDS)}))


def test_paper_scale_counts(paper_world):
    assert len(paper_world.users) == 30
    assert len(paper_world.environments) == 150
    assert Counter(e.room for e in paper_world.environments) == {r: 30 for r in
                                                               ("kitchen", "bathroom", "living_room", "bedroom", "office")}
    assert {u.user_id for u in paper_world.users} >= {"lowreach-1", "lowreach-2", "lowreach-3"}
    assert all(u.persona_name for u in paper_world.users)


def test_environments_follow_room_rules(paper_world, catalog):
    for env in paper_world.environments:
        rule = catalog.rooms[env.room]
        types = [catalog.piece_by_id[f].type for f in env.furniture_ids]
        assert rule.min_pieces <= len(types) <= rule.max_pieces
        assert set(types) <= set(rule.allowed)
        assert len(set(types)) == len(types)
        for group in rule.required:
            assert set(group) & set(types), (env.env_id, group)
        assert env.env_id == f"{env.user_id}-{env.room}"
        assert env.surface_ids == [s for f in env.furniture_ids for s in catalog.piece_by_id[f].surface_ids()]
        assert 0.0 <= env.complexity <= 1.0


def test_terciles_are_balanced(paper_world):
    counts = Counter(e.complexity_tercile for e in paper_world.environments)
    assert set(counts) == {"low", "mid", "high"}
    assert min(counts.values()) >= 25  # roughly 50 each; the cut points come from a reference sample


def test_complexity_grows_with_structure(catalog):
    pieces = sorted(catalog.furniture, key=lambda p: len(p.surfaces))
    assert complexity_score(pieces[:3]) < complexity_score(pieces[-6:])


def test_same_seed_same_bytes(tmp_path):
    outputs = []
    for run in ("one", "two"):
        project = copy_project(tmp_path / run)
        config = load_config(project / "configs/apor.yaml")
        run_catalogs(config)
        run_environments(config)
        outputs.append({p.relative_to(config.dataset_dir): p.read_bytes() for p in config.dataset_dir.rglob("*.parquet")})
    assert len(outputs[0]) == 6
    assert outputs[0] == outputs[1]


def test_other_seed_other_environments(tmp_path):
    config = load_config(ROOT / "configs/apor.yaml")
    other = config.model_copy(update={"seed": config.seed + 1})
    a = build_world(config).environments
    b = build_world(other).environments
    assert [e.furniture_ids for e in a] != [e.furniture_ids for e in b]


def test_an_eleventh_profile_changes_nothing_else(tmp_path):
    project = copy_project(tmp_path)
    config = load_config(project / "configs/apor.yaml")
    before = build_world(config)
    shutil.copy(project / "profiles/room.yaml", project / "profiles/minimalist.yaml")
    text = (project / "profiles/minimalist.yaml").read_text().replace("id: room", "id: minimalist", 1)
    (project / "profiles/minimalist.yaml").write_text(text)
    after = build_world(config)
    assert len(after.users) == len(before.users) + 3
    new = {e.env_id: e for e in after.environments}
    for env in before.environments:
        assert new[env.env_id] == env
    # Pools take no profile input at all (arrangement id, room, catalog, seed), so they cannot move.


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32),
    room=st.sampled_from(["kitchen", "bathroom", "living_room", "bedroom", "office"]),
    max_objects=st.integers(1, 40),
    fraction=st.floats(0.0, 1.0),
    dup=st.floats(0.0, 1.0),
    max_instances=st.integers(1, 2),
)
def test_pool_invariants(catalog, seed, room, max_objects, fraction, dup, max_instances):
    pool = sample_object_pool(derive_rng(seed, "pool"), catalog.objects, room, max_objects, fraction, max_instances, dup)
    assert len(pool) == max_objects  # the catalog is far larger than any pool
    ids = [x.instance_id for x in pool]
    assert len(set(ids)) == len(ids)
    per_object = Counter(canonical_object_id(i) for i in ids)
    assert max(per_object.values()) <= max_instances
    assert all(x.object_id == canonical_object_id(x.instance_id) for x in pool)
    assert all(x.instance_id == x.object_id or x.instance_id == f"{x.object_id}#2" for x in pool)
    hinted = {o.object_id for o in catalog.objects if room in o.rooms}
    # At least the requested share of canonical objects is room-relevant (random draws may add more).
    assert sum(o in hinted for o in per_object) >= min(round(max_objects * fraction), len(per_object)) - 1
    again = sample_object_pool(derive_rng(seed, "pool"), catalog.objects, room, max_objects, fraction, max_instances, dup)
    assert again == pool


def test_pool_is_about_half_room_relevant(catalog):
    shares = []
    for i in range(200):
        pool = sample_object_pool(derive_rng(i, "pool"), catalog.objects, "bathroom", 20, 0.5, 2, 0.1)
        hinted = {o.object_id for o in catalog.objects if "bathroom" in o.rooms}
        objs = {x.object_id for x in pool}
        shares.append(sum(o in hinted for o in objs) / len(objs))
    mean = sum(shares) / len(shares)
    assert 0.5 <= mean <= 0.75  # half by construction, plus hinted objects drawn from the whole catalog


def test_tercile_cuts_depend_on_seed_and_catalog_only(catalog):
    assert tercile_cuts(catalog, 1) == tercile_cuts(catalog, 1)
    low, high = tercile_cuts(catalog, 1)
    assert 0 < low < high < 1
