"""Every flag naming an output goes through one check (issue 26, item 1): `apor fidelity --json`,
`apor score --json`, `apor reviews export --out`, `apor eval --out`, `apor init`, `apor schemas
--root` and `apor import parsec --name` never write into a dataset, onto the review store or the
response cache (nor their -wal and -shm files, at the cache path the command's preset names), nor
onto an input the same command reads. Each refusal is one line naming the flag, exit 2, nothing
written, and the store and the cache still work afterwards. Real `apor` subprocesses in a project
folder of their own (the bundled preset: the cache under it)."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import pytest
from support.dataset_fixtures import goal_predictions, write_dataset
from support.parsec_fixtures import write_parsec_folder

from apor.dataset import DatasetLayout
from apor.llm.cache import ResponseCache, StoredAnswer
from apor.models import Review
from apor.reviews import ReviewStore, arrangement_hashes

REVIEWS = 40
ANSWER = StoredAnswer(content='{"placements": []}', finish_reason="stop", prompt_tokens=10, completion_tokens=5,
                      model="m", dialect="json_schema", latency_s=0.1)
T0 = datetime(2026, 12, 15, 9, 0, tzinfo=timezone.utc)


def apor(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def refusal(run: subprocess.CompletedProcess) -> str:
    """The one line of a refusal: exit 2, nothing on stdout, no traceback."""
    assert run.returncode == 2, run.stdout[-2000:] + run.stderr[-3000:]
    lines = run.stderr.strip().splitlines()
    assert run.stdout == "" and "Traceback" not in run.stderr and len(lines) == 1, run.stderr[-3000:]
    return lines[0]


def snapshot(folder: Path) -> dict[str, str]:
    """Every file under `folder` (relative path -> sha256), the review store and the cache included."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A project folder: datasets/fixture with 40 reviews, and the response cache of the bundled
    preset (datasets/.cache/responses.sqlite) holding one answer. Tests leave both as they were."""
    root = tmp_path_factory.mktemp("outputs")
    layout = DatasetLayout.discover(write_dataset(root).path)
    hashes = arrangement_hashes(layout)
    store = ReviewStore.of(layout)
    for arrangement_id in sorted(hashes)[:REVIEWS]:
        store.add(Review(arrangement_id=arrangement_id, profile_id=arrangement_id.split("-")[0],
                         request_hash=hashes[arrangement_id], reviewer="ann", verdict="plausible", note="",
                         created_at=T0))
    with ResponseCache(root / "datasets" / ".cache" / "responses.sqlite") as cache:
        cache.put("k", ANSWER)
    return root


@pytest.fixture
def unchanged(project: Path):
    """Asserts, after the test, that no file of the project changed or appeared."""
    before = snapshot(project)
    yield
    assert snapshot(project) == before


def dataset_of(project: Path) -> Path:
    return project / "datasets" / "fixture"


def cache_of(project: Path) -> Path:
    return project / "datasets" / ".cache" / "responses.sqlite"


def test_fidelity_json_onto_the_review_store_or_the_metadata_is_refused(project, unchanged, tmp_path):
    dataset = dataset_of(project)
    for target in ("reviews/reviews.sqlite", "reviews/reviews.sqlite-wal", "stats.json", "manifest.json"):
        line = refusal(apor("fidelity", str(dataset), "--json", str(dataset / target), cwd=project))
        assert line.startswith(f"error: --json {dataset / target} is inside the dataset {dataset.resolve()}"), line
    out = tmp_path / "reviews.parquet"  # the store and the dataset still work
    exported = apor("reviews", "export", str(dataset), "--out", str(out), cwd=project)
    assert exported.returncode == 0 and exported.stdout.startswith(f"{REVIEWS} review(s)  ->  {out}"), exported.stderr
    assert apor("validate", str(dataset), cwd=project).returncode == 0


def test_score_json_into_the_dataset_is_refused(project, unchanged, tmp_path):
    dataset = dataset_of(project)
    predictions = tmp_path / "perfect.csv"
    goal_predictions(dataset).to_csv(predictions, index=False)
    for target in ("stats.json", "manifest.json", "score.json"):
        line = refusal(apor("score", str(predictions), "--dataset", str(dataset), "--json", str(dataset / target), cwd=project))
        assert line.startswith(f"error: --json {dataset / target} is inside the dataset"), line


def test_score_json_onto_its_own_predictions_is_refused(project, unchanged, tmp_path):
    predictions = tmp_path / "perfect.csv"
    goal_predictions(dataset_of(project)).to_csv(predictions, index=False)
    before = predictions.read_bytes()
    line = refusal(apor("score", str(predictions), "--dataset", str(dataset_of(project)), "--json", str(predictions), cwd=project))
    assert line.startswith(f"error: --json {predictions} is PREDICTIONS {predictions}, which this command reads"), line
    assert predictions.read_bytes() == before


@pytest.mark.parametrize("suffix", ["", "-shm", "-wal"])
def test_reviews_export_onto_the_response_cache_is_refused(project, unchanged, suffix):
    target = cache_of(project).with_name(f"responses.sqlite{suffix}")
    line = refusal(apor("reviews", "export", str(dataset_of(project)), "--out", str(target), cwd=project))
    assert line.startswith(f"error: --out {target} would replace the ") and f"response cache ({cache_of(project)})" in line, line
    with ResponseCache(cache_of(project)) as cache:  # the next run finds its answer
        assert cache.get("k") == ANSWER


def test_the_cache_a_preset_names_elsewhere_is_refused_before_it_exists(project, unchanged, tmp_path):
    """The cache is where the command's preset says: the default preset of the folder for
    `apor fidelity`, `--generation-config` for `apor eval`."""
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "apor.yaml").write_text("name: mine\npaths:\n  cache: answers/cache.sqlite\n")
    target = tmp_path / "answers" / "cache.sqlite"
    line = refusal(apor("fidelity", str(dataset_of(project)), "--json", str(target), cwd=tmp_path))
    assert line.startswith(f"error: --json {target} would replace the run preset's response cache ({target})"), line
    wal = tmp_path / "answers" / "cache.sqlite-wal"
    line = refusal(apor("eval", "--dataset", str(dataset_of(project)), "--models", "majority", "--seeds", "42",
                        "--generation-config", str(tmp_path / "configs" / "apor.yaml"), "--out", str(wal),
                        "--no-progress", cwd=project))
    assert line.startswith(f"error: --out {wal} would replace the -wal file of the run preset's response cache"), line
    assert not (tmp_path / "answers").exists()


def test_init_and_schemas_never_write_into_a_dataset(project, unchanged):
    dataset = dataset_of(project)
    line = refusal(apor("init", str(dataset), cwd=project))
    assert line.startswith(f"error: FOLDER {dataset} is inside the dataset"), line
    line = refusal(apor("schemas", "--root", str(dataset), cwd=project))
    assert line.startswith(f"error: --root {dataset}/") and "is inside the dataset" in line, line


def test_import_parsec_never_replaces_the_folder_holding_its_input(tmp_path):
    source = write_parsec_folder(tmp_path / "source")
    first = apor("import", "parsec", str(source.users), "--labels", str(source.labels), cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    users = tmp_path / "datasets" / "parsec" / "raw-users"
    source.users.rename(users)
    before = snapshot(tmp_path / "datasets")
    line = refusal(apor("import", "parsec", str(users), "--labels", str(source.labels), cwd=tmp_path))
    assert line.startswith(f"error: --name datasets/parsec holds USERS_DIR {users}, which this command reads"), line
    assert snapshot(tmp_path / "datasets") == before
