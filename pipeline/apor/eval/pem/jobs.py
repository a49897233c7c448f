"""Job scheduling: the batched trainer run over problems and seeds, in worker processes.

Contract: problems are sorted by their number of optimisation steps (then vocabulary, surfaces,
id) and cut into chunks of config.chunk_size; each chunk is one job (build, train, predict,
optionally keep the parameters) run in this process (workers = 1), in `workers` processes
(multiprocessing "spawn": a script that calls this at import time needs the usual
`if __name__ == "__main__":` guard) or on a caller's executor. Results come back in the order of
`problems`, then of each problem's scenarios and actionable objects, and do not depend on
chunk_size or workers beyond float rounding. `predict_seeds_keeping_first` keeps the first
seed's trained parameters from the same training (for timing the reference forward pass).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Container, Iterable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from apor.eval.pem.batched import build_chunk, chunk_params, predict_chunk, train_chunk
from apor.eval.pem.config import PEMConfig
from apor.eval.pem.predictions import PEMPrediction, predictions_frame
from apor.eval.pem.problems import PEMProblem
from apor.eval.pem.reference import TrainedPEM
from apor.eval.pem.training_data import TrainingSet, training_set

@dataclass(frozen=True)
class _ChunkJob:
    problems: tuple[PEMProblem, ...]
    data: tuple[TrainingSet, ...]
    order: tuple[int, ...]
    config: PEMConfig
    seed: int
    keep_params: bool


def _run_job(job: _ChunkJob) -> tuple[tuple[int, ...], list[list[PEMPrediction]], list[dict[str, np.ndarray]] | None]:
    """Build, train and predict one chunk (runs in a worker process when workers > 1)."""
    chunk = build_chunk(job.problems, job.data, job.config, job.seed)
    train_chunk(chunk)
    return job.order, predict_chunk(chunk), chunk_params(chunk) if job.keep_params else None


def _jobs(problems: Sequence[PEMProblem], config: PEMConfig, seed: int, keep_params: bool) -> list[_ChunkJob]:
    """Problems sorted by their number of minibatches (then vocabulary, surfaces), cut into chunks."""
    data = [training_set(p, config, seed) for p in problems]
    steps = [-(-len(t) // config.batch_size) for t in data]
    order = sorted(range(len(problems)), key=lambda i: (-steps[i], len(problems[i].vocab), len(problems[i].surfaces),
                                                        problems[i].problem_id))
    return [
        _ChunkJob(tuple(problems[i] for i in ids), tuple(data[i] for i in ids), tuple(ids), config, seed, keep_params)
        for ids in (order[k : k + config.chunk_size] for k in range(0, len(order), config.chunk_size))
    ]


def process_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes for chunks: numpy's small kernels hold the GIL, so threads would not help.
    `spawn` keeps the workers independent of the parent's threads (OpenBLAS)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def _collect(n_problems: int, results: Iterable[tuple[tuple[int, ...], list, list | None]]
             ) -> tuple[list[list[PEMPrediction]], list[dict[str, np.ndarray]]]:
    preds: list[list[PEMPrediction]] = [[] for _ in range(n_problems)]
    params: list[dict[str, np.ndarray]] = [{} for _ in range(n_problems)]
    for order, chunk_preds, kept in results:
        for j, i in enumerate(order):
            preds[i] = chunk_preds[j]
            if kept is not None:
                params[i] = kept[j]
    return preds, params


def _run_seeds(problems: Sequence[PEMProblem], config: PEMConfig, seeds: Sequence[int], keep_params: Container[int],
               executor: Executor | None) -> dict[int, tuple[list[list[PEMPrediction]], list[dict[str, np.ndarray]]]]:
    """Every seed's chunks, heaviest first; the trained parameters of the seeds in `keep_params`
    come back too. With a pool, all seeds are submitted as they are prepared, so the parent's
    data preparation overlaps the training and no seed waits for the slowest chunk of the
    previous one."""
    own = executor is None and config.workers > 1
    pool = process_pool(config.workers) if own else executor
    try:
        pending: dict[int, list] = {}
        for seed in seeds:
            jobs = _jobs(problems, config, seed, seed in keep_params)
            if pool is None or (own and len(jobs) == 1 and len(seeds) == 1):  # nothing to share out
                pending[seed] = [_run_job(job) for job in jobs]
            else:
                pending[seed] = [pool.submit(_run_job, job) for job in jobs]
        return {seed: _collect(len(problems), (r.result() if isinstance(r, Future) else r for r in results))
                for seed, results in pending.items()}
    finally:
        if own and pool is not None:
            pool.shutdown()


def train_and_predict(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42, executor: Executor | None = None
) -> list[PEMPrediction]:
    """Train every problem's model together (batched) and predict all their scenarios.

    Predictions come in the order of `problems`, then of each problem's scenarios and actionable
    objects. With config.workers > 1 the chunks run in worker processes (or on `executor`).
    """
    preds, _ = _run_seeds(problems, config, [seed], (), executor)[seed]
    return [p for group in preds for p in group]


def train_and_predict_seeds(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seeds: Sequence[int] | None = None,
    executor: Executor | None = None,
) -> dict[int, list[PEMPrediction]]:
    """`train_and_predict` for several seeds (default config.seeds, the paper's 42-46) in one go."""
    seeds = list(config.seeds if seeds is None else seeds)
    runs = _run_seeds(problems, config, seeds, (), executor)
    return {seed: [p for group in runs[seed][0] for p in group] for seed in seeds}


def train_models(
    problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig(), seed: int = 42, executor: Executor | None = None
) -> list[TrainedPEM]:
    """The batched trainer's models (unpadded parameters), in the order of `problems`."""
    _, params = _run_seeds(problems, config, [seed], (seed,), executor)[seed]
    return [TrainedPEM(problem, p, seed) for problem, p in zip(problems, params)]


def predict_seeds(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig()) -> pd.DataFrame:
    """predictions_frame over every seed of config.seeds (column `seed` tells them apart)."""
    runs = train_and_predict_seeds(problems, config)
    return pd.concat([predictions_frame(runs[seed]) for seed in config.seeds], ignore_index=True)


def predict_seeds_keeping_first(problems: Sequence[PEMProblem], config: PEMConfig = PEMConfig()
                                ) -> tuple[pd.DataFrame, list[TrainedPEM]]:
    """`predict_seeds`, plus the first seed's trained models in the order of `problems` (what
    `train_models` would give for that seed), kept from the same training rather than redone."""
    first = config.seeds[0]
    runs = _run_seeds(problems, config, config.seeds, (first,), None)
    frame = pd.concat([predictions_frame([p for group in runs[seed][0] for p in group]) for seed in config.seeds],
                      ignore_index=True)
    return frame, [TrainedPEM(problem, params, first) for problem, params in zip(problems, runs[first][1])]
