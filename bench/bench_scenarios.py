"""Scenario building and export at the paper's shape, 1x / 2x / 4x.

1x = 150 environments (10 profiles x 3 users x 5 rooms) x 6 arrangements of up to 20 objects
(synthetic arrangements made here with a fixed seed). 2x and 4x double and quadruple the users, so
the number of arrangements grows while each scenario keeps its 5-arrangement history: the work
should grow linearly (ratios ~2 and ~4). Each scale runs in its own process so its peak RSS is
its own. Prints wall times (best of --repeat) per phase and the ratios against 1x.

    .venv/bin/python bench/bench_scenarios.py [--repeat 2] [--scales 1,2,4]
"""

from __future__ import annotations

import argparse
import json
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa

from apor.checks.dataset import validate_dataset
from apor.config import RunConfig
from apor.models import UNPLACED, Arrangement, Environment, Placement, Profile, Provenance, User
from apor.stages.abstention import reduce_all
from apor.stages.export import export_dataset
from apor.stages.scenarios import build_scenarios

PROFILES = ["room", "frequency", "exclusionist", "cluttercore", "taxonomic",
            "efficient", "thematic", "ladybug", "lowreach", "highreach"]
ROOMS = ["kitchen", "bathroom", "living_room", "bedroom", "office"]
UNPLACED_SHARE = dict(zip(PROFILES, [0.5, 0.3, 0.8, 0.05, 0.4, 0.35, 0.3, 0.3, 0.35, 0.35]))
N_FURNITURE, N_OBJECTS, SEED = 60, 581, 12345


def world(users_per_profile: int):
    rng = random.Random(SEED)
    furniture = {f"piece{i}_{'abc'[i % 3]}": [f"s{j}" for j in range(rng.randint(1, 6))] for i in range(N_FURNITURE)}
    objects = [f"object_{i}" for i in range(N_OBJECTS)]
    prov = Provenance(model="bench", dialect="json_schema", request_hash="0" * 64, attempts=1)
    profiles = [Profile(id=p, name=p.title(), summary="A bench profile.", description="A profile for the benchmark run.",
                        traits=["t"], principles=["p"], abstention="Leaves some things unplaced.") for p in PROFILES]
    users = [User(user_id=f"{p}-{n}", profile_id=p, index=n) for p in PROFILES for n in range(1, users_per_profile + 1)]
    envs, arrangements = [], []
    for u in users:
        for room in ROOMS:
            pieces = rng.sample(sorted(furniture), rng.randint(3, 6))
            score = round(rng.random(), 6)
            env = Environment(env_id=f"{u.user_id}-{room}", user_id=u.user_id, profile_id=u.profile_id, room=room,
                              furniture_ids=pieces, surface_ids=[f"{f}.{s}" for f in pieces for s in furniture[f]],
                              complexity=score, complexity_tercile=("low", "mid", "high")[min(int(score * 3), 2)])
            envs.append(env)
            for i in range(6):
                chosen = rng.sample(objects, rng.randint(12, 19))
                instances = [(o, o) for o in chosen] + [(f"{chosen[0]}#2", chosen[0])]
                placements = [Placement(instance_id=iid, object_id=oid,
                                        surface_id=UNPLACED if rng.random() < UNPLACED_SHARE[u.profile_id]
                                        else rng.choice(env.surface_ids)) for iid, oid in instances]
                arrangements.append(Arrangement(arrangement_id=f"{env.env_id}-a{i}", env_id=env.env_id, user_id=u.user_id,
                                                profile_id=u.profile_id, room=room, index=i, placements=placements,
                                                provenance=prov))
    surface_ids = [f"{f}.{s}" for f in sorted(furniture) for s in furniture[f]]
    catalog = {  # the columns the fidelity report reads (category, room hints, level, enclosed)
        "objects": pa.table({"object_id": objects, "category": [f"category_{i % 36}" for i in range(N_OBJECTS)],
                             "rooms": [[ROOMS[i % 5]] for i in range(N_OBJECTS)]}),
        "furniture": pa.table({"furniture_id": sorted(furniture)}),
        "surfaces": pa.table({"surface_id": surface_ids, "level": [("low", "mid", "high")[i % 3] for i in range(len(surface_ids))],
                              "enclosed": [i % 2 == 0 for i in range(len(surface_ids))]}),
    }
    return catalog, profiles, users, envs, arrangements


def best(repeat: int, fn):
    """(best wall time, best CPU time of this process, result) over `repeat` runs. CPU time is
    printed too because it is far less disturbed by other processes on a shared machine."""
    walls, cpus, result = [], [], None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return (min(walls), min(cpus)), result


def run_scale(scale: int, repeat: int) -> dict:
    catalog, profiles, users, envs, arrangements = world(3 * scale)
    config = RunConfig(name="bench", seed=SEED, users_per_profile=3 * scale)
    reduced = reduce_all(arrangements, config.abstention_ratio, config.seed)

    def scenarios():
        raw = build_scenarios(arrangements, envs, "raw", config.seed)
        red = build_scenarios(reduced, envs, "reduced40", config.seed)
        return len(raw.clean) + len(raw.errors) + len(red.clean) + len(red.errors)

    t_scen, n_scenarios = best(repeat, scenarios)
    with tempfile.TemporaryDirectory() as tmp:
        dest = Path(tmp) / "bench"

        def export(validate: bool):
            return export_dataset(dest, config=config, catalog=catalog, profiles=profiles, users=users,
                                  environments=envs, arrangements=arrangements, failures=[],
                                  llm={"model": "bench", "dialect": "json_schema"},
                                  complexity_doc="synthetic", validate=validate)

        t_export, result = best(repeat, lambda: export(False))
        t_validate, violations = best(repeat, lambda: validate_dataset(dest))
        t_full, _ = best(1, lambda: export(True))
        size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())
    if violations:
        raise SystemExit(f"bench dataset invalid: {violations[:3]}")
    return {
        "scale": scale,
        "environments": len(envs),
        "arrangements": len(arrangements),
        "scenarios_both_variants": n_scenarios,
        "reduced40_scenarios": result.stats["by_variant"]["reduced40"]["scenarios"]["total"],
        "t_build_scenarios_s": t_scen[0],
        "t_export_s": t_export[0],
        "t_validate_s": t_validate[0],
        "t_export_validated_s": t_full[0],
        "cpu_build_scenarios_s": t_scen[1],
        "cpu_export_s": t_export[1],
        "cpu_validate_s": t_validate[1],
        "cpu_export_validated_s": t_full[1],
        "dataset_mb": size / 1e6,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--scales", default="1,2,4")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # internal: run one scale, print JSON
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_scale(args.one, args.repeat)))
        return
    results = []
    for scale in (int(s) for s in args.scales.split(",")):
        out = subprocess.run([sys.executable, __file__, "--one", str(scale), "--repeat", str(args.repeat)],
                             check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
    print(f"{'scale':>5} {'envs':>5} {'arr':>5} {'scen(2 var)':>11} {'scenarios s':>11} {'export s':>9} "
          f"{'validate s':>10} {'export+val s':>12} {'MB':>6} {'peak RSS MB':>11}")
    for r in results:
        print(f"{r['scale']:>4}x {r['environments']:>5} {r['arrangements']:>5} {r['scenarios_both_variants']:>11} "
              f"{r['t_build_scenarios_s']:>11.2f} {r['t_export_s']:>9.2f} {r['t_validate_s']:>10.2f} "
              f"{r['t_export_validated_s']:>12.2f} {r['dataset_mb']:>6.1f} {r['peak_rss_mb']:>11.0f}")
    print("CPU seconds: " + "; ".join(
        f"{r['scale']}x scenarios {r['cpu_build_scenarios_s']:.2f}, export {r['cpu_export_s']:.2f}, "
        f"validate {r['cpu_validate_s']:.2f}, export+validate {r['cpu_export_validated_s']:.2f}" for r in results))
    base = results[0]
    for kind, prefix in (("wall", "t_"), ("cpu", "cpu_")):
        for r in results[1:]:
            ratio = {k: r[prefix + k] / base[prefix + k] for k in ("build_scenarios_s", "export_s", "validate_s", "export_validated_s")}
            print(f"{kind} time({r['scale']}x)/time({base['scale']}x): scenarios {ratio['build_scenarios_s']:.2f}, "
                  f"export {ratio['export_s']:.2f}, validate {ratio['validate_s']:.2f}, "
                  f"export+validate {ratio['export_validated_s']:.2f}  (linear = {r['scale'] / base['scale']:.0f})")
    print(f"1x absolute wall: scenarios {base['t_build_scenarios_s']:.2f} s, export {base['t_export_s']:.2f} s, "
          f"export with validation {base['t_export_validated_s']:.2f} s (aim: under 10 s)")


if __name__ == "__main__":
    main()
