"""croissant.json as its readers see it: mlcroissant (offline) validates it and streams every
record set back, equal to what pandas reads from the Parquet files; the distribution's sha256
are the files'; the validator catches a stale description."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import mlcroissant as mlc
import numpy as np
import pandas as pd
import pytest

from apor.checks.dataset import validate_dataset



@pytest.fixture(scope="module")
def folder(synthetic_dataset: Path) -> Path:
    return synthetic_dataset


def plain(value: object) -> object:
    """A record value as pandas would give it: text, not bytes; lists, not arrays; member names
    without the record set's prefix."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, (list, np.ndarray)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k.rsplit("/", 1)[-1]: plain(v) for k, v in value.items()}
    if isinstance(value, float) and np.isnan(value):
        return None
    return value.item() if isinstance(value, np.generic) else value


def test_mlcroissant_validates_it_and_streams_every_record_set_like_pandas(folder):
    doc = json.loads((folder / "croissant.json").read_text())
    dataset = mlc.Dataset(jsonld=str(folder / "croissant.json"))  # raises on any validation error
    files = {d["@id"]: d for d in doc["distribution"]}
    assert [rs["@id"] for rs in doc["recordSet"]] == [
        "reduced40_clean", "reduced40_errors", "raw_clean", "raw_errors", "arrangements_raw", "arrangements_reduced40"
    ]
    for record_set in doc["recordSet"]:
        [source] = {f["source"]["fileObject"]["@id"] for f in record_set["field"] if "source" in f}
        frame = pd.read_parquet(folder / source)
        names = [f["name"] for f in record_set["field"]]
        want = [{n: plain(row[n]) for n in names} for row in frame.to_dict("records")]
        have = [plain(r) for r in dataset.records(record_set["@id"])]
        assert len(have) == len(frame) and have == want, record_set["@id"]
        assert source in files
    nested = next(f for f in doc["recordSet"][0]["field"] if f["name"] == "goal")
    assert nested["repeated"] and [s["name"] for s in nested["subField"]] == ["instance_id", "object_id", "surface_id"]
    for rel, entry in files.items():
        assert entry["sha256"] == hashlib.sha256((folder / rel).read_bytes()).hexdigest()
    assert "history" not in [f["name"] for f in doc["recordSet"][0]["field"]]  # lists of lists: by reference


def test_a_stale_croissant_is_a_violation(folder, tmp_path):
    import shutil

    copy = Path(shutil.copytree(folder, tmp_path / "copy"))
    doc = json.loads((copy / "croissant.json").read_text())
    doc["distribution"][0]["sha256"] = "0" * 64
    (copy / "croissant.json").write_text(json.dumps(doc))
    messages = [(v.file, v.row) for v in validate_dataset(copy)]
    assert ("croissant.json", "distribution") in messages and ("manifest.json", "croissant.json") in messages
