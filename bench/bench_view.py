"""`apor view` page render time at paper scale, against reading the same rows, in one run.

Builds the paper-scale dataset (configs/apor.yaml: 900 arrangements of up to 20 objects and
their scenarios) against the instant test server on 127.0.0.1, writes predictions for every
reduced scenario (so the scenario page also colours and scores), starts the viewer on a free
port and fetches, over real HTTP, the largest arrangement (most objects) and the largest
scenario (most objects in its goal, then the most actionable ones). For each
page it prints the median wall time of a request (aim < 100 ms) next to the median time to
read that page's row straight from its Parquet file into a record (what a script printing the
row would pay), and their ratio. The viewer reads every file once at start, so a page costs
drawing, templating and HTTP only.

    .venv/bin/python bench/bench_view.py [--requests 30]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx2
import pyarrow.compute as pc
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.dataset_fixtures import goal_predictions  # noqa: E402
from support.fault_server import FaultConfig, FaultServer  # noqa: E402
from support.project_copy import copy_project  # noqa: E402

from apor.config import load_config  # noqa: E402
from apor.dataset import RAW, SPLITS, DatasetLayout, row_to_record  # noqa: E402
from apor.models import Arrangement, Scenario  # noqa: E402
from apor.runner import run_all  # noqa: E402
from apor.view.app import bind, create_app, server_for, url_of  # noqa: E402


def paper_dataset(workdir: Path) -> Path:
    project = copy_project(workdir / "project")
    with FaultServer(FaultConfig.instant()) as server:
        config = load_config(project / "configs" / "apor.yaml")
        config = config.model_copy(update={"llm": config.llm.model_copy(
            update={"base_urls": [server.url], "model": server.model, "dialect": "json_schema"})})
        run_all(config, progress=False)
    return config.dataset_dir


def median_ms(n: int, fn) -> float:
    times = []
    for _ in range(n):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def main(requests: int, workdir: Path) -> None:
    t0 = time.perf_counter()
    dataset = paper_dataset(workdir)
    built = time.perf_counter() - t0
    predictions = dataset.parent / "goal_predictions.parquet"
    goal_predictions(dataset, DatasetLayout.discover(dataset).reduced_variant).to_parquet(predictions)

    t0 = time.perf_counter()
    create_app(dataset)
    plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    app = create_app(dataset, predictions)
    scored = time.perf_counter() - t0
    data = app.state.data
    layout = data.layout
    biggest = max(data.arrangements[RAW].values(), key=lambda a: (a.n_objects, a.arrangement_id))
    largest, largest_split = max(
        (max(zip(pc.list_value_length(t["goal"]).to_pylist(), pc.list_value_length(t["actionable"]).to_pylist(),
                 t["scenario_id"].to_pylist())), split)
        for split in SPLITS
        for t in [pq.read_table(layout.scenarios(data.reduced, split), columns=["scenario_id", "goal", "actionable"])]
    )
    n_goal, n_actionable, scenario_id = largest

    def read_arrangement() -> Arrangement:
        table = pq.read_table(layout.arrangements(RAW), filters=[("arrangement_id", "==", biggest.arrangement_id)])
        return row_to_record(table.to_pylist()[0], Arrangement)

    def read_scenario() -> Scenario:
        table = pq.read_table(layout.scenarios(data.reduced, largest_split), filters=[("scenario_id", "==", scenario_id)])
        return row_to_record(table.to_pylist()[0], Scenario)

    sock = bind("127.0.0.1", 0)
    server = server_for(app, sock)  # as `apor view` serves it: its Host check, its connection bounds
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    url = url_of(sock)
    pages = {
        f"arrangement {biggest.arrangement_id} ({biggest.n_objects} objects)": (
            f"arrangement/{biggest.arrangement_id}", read_arrangement),
        f"scenario {scenario_id} ({n_goal} objects, {n_actionable} actionable, scored)": (
            f"scenario/{scenario_id}", read_scenario),
    }
    try:
        print(f"paper-scale dataset: {len(data.arrangements[RAW])} arrangements, "
              f"{sum(len(v) for v in data.scenario_keys.values())} scenarios (built in {built:.1f} s); "
              f"viewer start-up {plain:.1f} s (reads every file), {scored:.1f} s with --predictions (scored as apor score does)")
        with httpx2.Client(base_url=url, timeout=60) as client:
            for name, (path, read) in pages.items():
                assert client.get(path).status_code == 200, path
                render = median_ms(requests, lambda: client.get(path).raise_for_status())
                rows_ms = median_ms(requests, read)
                print(f"  {name}")
                print(f"    page over HTTP {render:7.2f} ms (aim < 100 ms)   reading its row from Parquet "
                      f"{rows_ms:7.2f} ms   ratio page / row {render / rows_ms:5.2f}")
            index = median_ms(requests, lambda: client.get("").raise_for_status())
            print(f"  index page {index:8.2f} ms (profile counts made once at start; the review summary per request)")
    finally:
        server.should_exit = True
        thread.join(timeout=30)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--requests", type=int, default=30, help="requests per page (the median is printed)")
    with tempfile.TemporaryDirectory(prefix="apor-bench-view-") as workdir:
        main(parser.parse_args().requests, Path(workdir))
