"""PEM at paper scale: the batched trainer next to the one-model-at-a-time reference loop.

Synthetic scenario set shaped like APOR's (generated here from a fixed seed, no dataset needed):
150 environments (30 users x 5 rooms) x 6 targets = 900 PEM problems, S+ of 15-30 surfaces,
10-20 objects per arrangement (a few twins), about half room-relevant, about 6 scenarios per
target (empty, missing1, placed{5,10,15}_correct and their _err pairs when feasible), 5 seeds.

Both implementations run in this run on the same problems, in alternation (a seed batched, then a
slice of the reference loop on some of that seed's problems), so that both see the same machine.
The reference loop is timed on that subset and extrapolated per model to the full set (printed
as such); its predictions are also compared with the batched ones. Per-scenario
times are set next to the paper's PEM figure (0.102 s/scene on an Apple M4 Pro, PARSEC).

    .venv/bin/python bench/bench_pem.py [--seeds 5] [--reference-models 15] [--quick]
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import sys
import time


def _blas_threads_from_argv(argv: list[str]) -> str:
    """--blas-threads N, read before numpy is imported (OpenBLAS reads its thread count at load)."""
    for i, a in enumerate(argv):
        if a == "--blas-threads" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--blas-threads="):
            return a.split("=", 1)[1]
    return "1"


# One BLAS thread per process unless asked otherwise: the reference loop's larger products would
# otherwise use 2 OpenBLAS threads, which stall when other processes share the 2 cores (its time
# then varied 3-14x between runs here). The batched trainer's products are below OpenBLAS's
# threading threshold either way. Worker processes inherit the setting. OPENBLAS_CORETYPE is left alone.
os.environ["OPENBLAS_NUM_THREADS"] = _blas_threads_from_argv(sys.argv[1:])

import numpy as np  # noqa: E402

from apor.eval import pem  # noqa: E402
from apor.eval.pem.training_data import training_set  # noqa: E402
from apor.eval.score import score_frame  # noqa: E402
from apor.models import UNPLACED, ActionableObject, InjectedError, Placement, Scenario  # noqa: E402

PAPER_S_PER_SCENE = 0.102
ROOMS = ("kitchen", "bathroom", "living_room", "bedroom", "office")


def _placements(items: dict[str, str]) -> list[Placement]:
    return [Placement(instance_id=i, object_id=i.split("#")[0], surface_id=s) for i, s in items.items()]


def synthetic_scenarios(seed: int = 7, n_users: int = 30, catalog_size: int = 581) -> list[Scenario]:
    rng = random.Random(seed)
    catalog = [f"object_{i:03d}" for i in range(catalog_size)]
    room_objects = {room: rng.sample(catalog, 120) for room in ROOMS}
    scenarios: list[Scenario] = []
    for u in range(n_users):
        profile = f"profile{u % 10}"
        user_id = f"{profile}-{u // 10 + 1}"
        # how often the user leaves an object unplaced, per profile (then reduced40 keeps 40%)
        p_unplaced = (0.6, 0.3, 0.9, 0.05, 0.5, 0.45, 0.4, 0.35, 0.4, 0.4)[u % 10]
        for room in ROOMS:
            env_id = f"{user_id}-{room}"
            surfaces = [f"piece_{j // 4}.surface_{j % 4}" for j in range(rng.randint(14, 29))]
            preferred = {o: UNPLACED if rng.random() < p_unplaced else rng.choice(surfaces) for o in catalog}
            arrangements = []
            for _ in range(6):
                n = rng.randint(10, 20)
                half = n // 2
                pool = rng.sample(room_objects[room], half)
                pool += rng.sample([o for o in catalog if o not in pool], n - half)
                items: dict[str, str] = {}
                for o in pool:  # the user's habit, followed 70% of the time
                    items[o] = preferred[o] if rng.random() < 0.7 else rng.choice([*surfaces, UNPLACED])
                if rng.random() < 0.5:
                    items[f"{pool[0]}#2"] = items[pool[0]]
                unplaced = [i for i, s in items.items() if s == UNPLACED]  # reduced40: keep 40%
                keep = set(rng.sample(unplaced, int(0.4 * len(unplaced) + 0.5)))
                arrangements.append({i: s for i, s in items.items() if s != UNPLACED or i in keep})
            tercile = ("low", "mid", "high")[rng.randrange(3)]
            for t, goal in enumerate(arrangements):
                history = [a for i, a in enumerate(arrangements) if i != t]
                target = f"{env_id}-a{t}"
                placed = [i for i, s in goal.items() if s != UNPLACED]
                rng.shuffle(placed)
                modes: list[tuple[str, list[str], dict[str, str]]] = [("empty", [], {}), ("missing1", [], {})]
                for k, e in ((5, 1), (10, 2), (15, 3)):
                    if len(placed) > k:
                        kept = placed[:k]
                        wrong = {i: rng.choice([s for s in surfaces if s != goal[i]]) for i in kept[:e]}
                        modes += [(f"placed{k}_correct", kept, {}), (f"placed{k}_err{e}", kept, wrong)]
                for mode, kept, wrong in modes:
                    if mode == "missing1":
                        if not placed:
                            continue
                        kept = placed[1:]
                    shown = {i: wrong.get(i, goal[i]) for i in kept}
                    scenarios.append(Scenario(
                        scenario_id=f"{target}-{mode}", variant="reduced40", mode=mode,
                        k=int(mode[6:].split("_")[0]) if mode.startswith("placed") else None, n_errors=len(wrong),
                        user_id=user_id, profile_id=profile, env_id=env_id, room=room, complexity=0.5,
                        complexity_tercile=tercile, target_arrangement_id=target, surfaces=[*surfaces, UNPLACED],
                        history_ids=[f"{env_id}-a{i}" for i in range(6) if i != t],
                        history=[_placements(h) for h in history], partial=_placements(shown),
                        actionable=[ActionableObject(instance_id=i, object_id=i.split("#")[0]) for i in goal if i not in shown],
                        goal=_placements(goal),
                        injected_errors=[InjectedError(instance_id=i, object_id=i.split("#")[0], true_surface_id=goal[i],
                                                       shown_surface_id=s) for i, s in wrong.items()],
                    ))
    return scenarios


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="PEM seeds 42.. (paper: 5)")
    ap.add_argument("--reference-models", type=int, default=15, help="problems timed with the reference loop")
    ap.add_argument("--quick", action="store_true", help="1 seed, 60 problems (a smoke run)")
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--blas-threads", default="1", help="OPENBLAS_NUM_THREADS for this run and its workers")
    args = ap.parse_args(argv)

    print(f"cores: {os.cpu_count()}  numpy {np.__version__}  OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}  "
          f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}")
    t0 = time.perf_counter()
    scenarios = synthetic_scenarios()
    problems = pem.build_problems(scenarios)
    if args.quick:
        problems = problems[:60]
        args.seeds = 1
    wanted = {q.scenario_id for p in problems for q in p.queries}
    scenarios = [s for s in scenarios if s.scenario_id in wanted]
    config = pem.PEMConfig(dtype=args.dtype)
    seeds = list(config.seeds)[: args.seeds] if args.seeds <= len(config.seeds) else list(range(42, 42 + args.seeds))
    n_scen = len(scenarios)
    sizes = np.array([len(p.surfaces) for p in problems])
    vocab = np.array([len(p.vocab) for p in problems])
    n_inst = np.array([len(training_set(p, config, seeds[0])) for p in problems])
    print(f"data: {len(problems)} PEM problems, {n_scen} scenarios, |S+| {sizes.min()}-{sizes.max()} (mean {sizes.mean():.1f}), "
          f"vocab {vocab.min()}-{vocab.max()} (mean {vocab.mean():.0f}), training instances/model mean {n_inst.mean():.0f} "
          f"(built in {time.perf_counter() - t0:.1f} s, not timed below)")
    print(f"config: d={config.dim} epochs={config.epochs} batch={config.batch_size} lr={config.lr} wd={config.weight_decay} "
          f"C_max={config.c_max} r_max={config.r_max} dtype={config.dtype} chunk={config.chunk_size} workers={config.workers}")

    # Measured in alternation so that both see the same machine (other processes on a shared
    # machine change its speed from minute to minute): one seed with the batched trainer, then a
    # slice of the reference loop on problems of that seed, and so on.
    rng = random.Random(0)
    subset = rng.sample(range(len(problems)), min(args.reference_models, len(problems)))
    slices = [subset[i :: len(seeds)] for i in range(len(seeds))]
    split = {"clean": [s for s in scenarios if "_err" not in s.mode], "errors": [s for s in scenarios if "_err" in s.mode]}
    results, loads = [], []
    batched_wall = batched_cpu = ref_wall = ref_cpu = 0.0
    max_diff, agree, n_ref = 0.0, [], 0
    pool = pem.process_pool(config.workers) if config.workers > 1 else None
    t = time.perf_counter()
    if pool is not None:  # start the workers before timing (spawn: about a second, once per run)
        list(pool.map(abs, range(config.workers)))
    pool_start = time.perf_counter() - t
    children = lambda: sum(resource.getrusage(resource.RUSAGE_CHILDREN)[:2])  # noqa: E731
    for seed, chosen in zip(seeds, slices):
        loads.append(os.getloadavg()[0])
        t, c = time.perf_counter(), time.process_time()
        preds = pem.train_and_predict(problems, config, seed, executor=pool)
        batched_wall += time.perf_counter() - t
        batched_cpu += time.process_time() - c  # the parent's share; the workers' is added at the end
        report = score_frame(split, pem.predictions_frame(preds))
        results.append(report.overall)
        t, c = time.perf_counter(), time.process_time()
        ref = pem.reference_predict([problems[i] for i in chosen], config, seed)
        ref_wall += time.perf_counter() - t
        ref_cpu += time.process_time() - c
        n_ref += len(chosen)
        mine = {(p.scenario_id, p.instance_id): p for p in preds}
        for r in ref:
            b = mine[(r.scenario_id, r.instance_id)]
            max_diff = max(max_diff, float(np.abs(np.array(r.probs) - np.array(b.probs)).max()))
            agree.append(r.surface_id == b.surface_id)
        print(f"  seed {seed}: pa_mix|place|abs = {report.overall.pa_mix:.3f} | {report.overall.pa_place:.3f} | "
              f"{report.overall.pa_abs:.3f}   (load average {loads[-1]:.2f})")
    if pool is not None:
        pool.shutdown()
    batched_cpu += children()
    loads.append(os.getloadavg()[0])

    n_models = len(problems) * len(seeds)
    per_scen = batched_wall / (n_scen * len(seeds))
    ref_per_model = ref_wall / n_ref
    ref_total = ref_per_model * n_models
    ref_cpu_total = ref_cpu / n_ref * n_models
    print()
    print(f"load average (1 min) during the run: {min(loads):.2f}-{max(loads):.2f} on {os.cpu_count()} cores "
          "(other processes on the machine slow both sides; above ~1 the workers do not get both cores)")
    print(f"batched:   {batched_wall:.1f} s wall for {len(seeds)} seed(s) x {len(problems)} models, train + predict "
          f"(+{pool_start:.1f} s to start {config.workers} worker processes once) = {batched_wall / n_models * 1e3:.1f} ms/model, "
          f"{per_scen * 1e3:.2f} ms/scenario; CPU {batched_cpu:.1f} s")
    print(f"reference: {ref_wall:.1f} s wall / {ref_cpu:.1f} s CPU for {n_ref} models ({len(slices[0])} per seed, measured "
          f"between the seeds) = {ref_per_model * 1e3:.0f} ms/model; extrapolated per model to {n_models} models: "
          f"{ref_total:.0f} s wall, {ref_cpu_total:.0f} s CPU, {ref_total / (n_scen * len(seeds)) * 1e3:.1f} ms/scenario")
    print(f"speed-up batched vs reference loop: {ref_total / batched_wall:.1f}x wall, {ref_cpu_total / batched_cpu:.1f}x CPU time")
    print(f"paper PEM: {PAPER_S_PER_SCENE * 1e3:.0f} ms/scene (Apple M4 Pro); batched here: {per_scen * 1e3:.2f} ms/scenario "
          f"({PAPER_S_PER_SCENE / per_scen:.0f}x less); reference loop here: {ref_total / (n_scen * len(seeds)) * 1e3:.1f} ms/scenario")
    print(f"cross-check, reference vs batched on the same {n_ref} models and seeds: max |p difference| = {max_diff:.2e}, "
          f"argmax agreement {np.mean(agree):.4f}")
    mix = [r.pa_mix for r in results]
    print(f"pa_mix over seeds: mean {np.mean(mix):.3f} (min {min(mix):.3f}, max {max(mix):.3f}) on this synthetic data")
    return 0


if __name__ == "__main__":
    sys.exit(main())
