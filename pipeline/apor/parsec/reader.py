"""PARSEC's per-user JSON files and its user log, read and checked against the label files.

A user file (PARSEC's `utils_data.load_user_scene_data`) is a JSON object with
`turkId`, `problemSetIndex`, `containerType`, `environmentVariants` (`<Type>Variant` -> instance;
the user's instance is `environmentVariants[containerType + "Variant"]`), `dataArray` (the
arrangements in order, each `{timeElapsed, finalBins: [{binName, objectIdsInBin}]}`) and
`Final_comments_data` (with `totalTimeElapsed`). Every problem raises an InputError naming the
file and the field (`dataArray[2].finalBins[1].binName`): not JSON, a missing key, an unknown
container, instance, bin or object, a bin of another container, bins that differ between the
user's arrangements, objects left in PARSEC's unplaced bin (PARSEC's goals place everything).

An object id is looked up verbatim in the object labels, as PARSEC's loader does (`tea:1` is the
fullId `tea:1`); a duplicate object is its id repeated. Sizes past files.py's bounds are refused:
more arrangements or objects per arrangement than PARSEC's study had, with headroom, and any
string (a turkId, a bin or an object id) longer than MAX_TEXT_CHARS.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from apor.errors import InputError
from apor.io import json_type
from apor.parsec.files import (
    MAX_ARRANGEMENTS_PER_USER,
    MAX_OBJECTS_PER_ARRANGEMENT,
    MAX_PROBLEM_SET_DIGITS,
    bounded_text,
    read_csv,
    read_json,
    read_lines,
)
from apor.parsec.instances import CONTAINERS, INSTANCES, ContainerType, Instance
from apor.parsec.labels import Labels

_TURK_ID = re.compile(r"[A-Za-z0-9]+")  # no `_`: PARSEC's scenario ids split the user off at the first `_`
_PROBLEM_SET = re.compile(f"[0-9]{{1,{MAX_PROBLEM_SET_DIGITS}}}")
ELIGIBLE_USERS = "eligible_users.txt"


@dataclass(frozen=True)
class RawArrangement:
    index: int  # position in dataArray (PARSEC's letter A, B, ... by this index)
    bins: tuple[tuple[str, tuple[str, ...]], ...]  # (bin name, object fullIds in order), real bins only


@dataclass(frozen=True)
class RawUser:
    path: Path
    turk_id: str
    problem_set: int
    instance: Instance
    arrangements: tuple[RawArrangement, ...]

    @property
    def container(self) -> ContainerType:
        return self.instance.container

    @property
    def bin_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.arrangements[0].bins)


def read_users(folder: Path, labels: Labels) -> list[RawUser]:
    """Every `*.json` file of `folder`, in file-name order; InputError for the first bad one, or
    for a folder without any, or for a user whose turkId another file already has."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, None, "not a folder (PARSEC's per-user JSON files)")
    paths = sorted(folder.glob("*.json"))
    if not paths:
        raise InputError(folder, None, "holds no *.json file (PARSEC's per-user files)")
    users, seen = [], {}
    for path in paths:
        user = read_user(path, labels)
        if user.turk_id in seen:
            raise InputError(path, "turkId", f"{user.turk_id} is also the user of {seen[user.turk_id].name}")
        seen[user.turk_id] = path
        users.append(user)
    return users


def read_user(path: Path, labels: Labels) -> RawUser:
    """One user file (see the module docstring)."""
    return _UserFile(path, labels).parse(read_json(path))


class _UserFile:
    """Parses one file's JSON value; `fail` names the file and the field."""

    def __init__(self, path: Path, labels: Labels):
        self.path, self.labels = path, labels

    def fail(self, field: str | None, message: str) -> InputError:
        return InputError(self.path, field, message)

    def need(self, obj: dict, key: str, where: str, kind: type | tuple[type, ...]) -> object:
        field = f"{where}.{key}" if where else key
        if key not in obj:
            raise self.fail(field, "missing")
        value = obj[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            raise self.fail(field, f"is {type(value).__name__}, expected {names}")
        return bounded_text(self.path, field, value) if isinstance(value, str) else value

    def parse(self, data: object) -> RawUser:
        if not isinstance(data, dict):
            raise self.fail(None, "is not a JSON object")
        turk_id = self.need(data, "turkId", "", str)
        if not _TURK_ID.fullmatch(turk_id):
            raise self.fail("turkId", f"{turk_id!r} is not letters and digits (PARSEC's ids never hold '_')")
        problem_set = self.need(data, "problemSetIndex", "", (int, str))
        if not _PROBLEM_SET.fullmatch(str(problem_set)):
            raise self.fail("problemSetIndex", f"is not a number of 1 to {MAX_PROBLEM_SET_DIGITS} digits "
                                               f"({json_type(problem_set)} of {len(str(problem_set)):,} characters; "
                                               "PARSEC's have at most 2 digits)")
        instance = self.instance(data)
        final = self.need(data, "Final_comments_data", "", dict)
        if "totalTimeElapsed" not in final:
            raise self.fail("Final_comments_data.totalTimeElapsed", "missing")
        arrangements = self.need(data, "dataArray", "", list)
        if not arrangements:
            raise self.fail("dataArray", "is empty")
        if len(arrangements) > MAX_ARRANGEMENTS_PER_USER:
            raise self.fail("dataArray", f"holds {len(arrangements):,} arrangements, more than the "
                                         f"{MAX_ARRANGEMENTS_PER_USER} a user may have (PARSEC's users made 6)")
        parsed = tuple(self.arrangement(i, a, instance) for i, a in enumerate(arrangements))
        first = [name for name, _ in parsed[0].bins]
        for a in parsed[1:]:
            if [name for name, _ in a.bins] != first:
                raise self.fail(f"dataArray[{a.index}].finalBins",
                                "lists other bins (or another order) than dataArray[0]: every arrangement lists "
                                "the instance's bins, empty ones included, in one order")
        return RawUser(self.path, turk_id, int(problem_set), instance, parsed)

    def instance(self, data: dict) -> Instance:
        container_name = self.need(data, "containerType", "", str)
        container = CONTAINERS.get(container_name)
        if container is None:
            raise self.fail("containerType", f"{container_name!r} is not one of {', '.join(CONTAINERS)}")
        variants = self.need(data, "environmentVariants", "", dict)
        key = f"{container_name}Variant"
        name = self.need(variants, key, "environmentVariants", str)
        instance = INSTANCES.get(name)
        if instance is None or instance.container != container:
            known = ", ".join(i for i, v in INSTANCES.items() if v.container == container)
            raise self.fail(f"environmentVariants.{key}", f"{name!r} is not a {container_name} instance ({known})")
        # PARSEC's determine_variant maps the whole tuple to one household and refuses any other mix
        for other_key in variants:
            if not bounded_text(self.path, "environmentVariants", other_key).endswith("Variant"):
                continue
            other = self.need(variants, other_key, "environmentVariants", str)
            other_instance = INSTANCES.get(other)
            if other_instance is None or other_instance.household != instance.household:
                raise self.fail(f"environmentVariants.{other_key}",
                                f"{other!r} is not the household-{instance.household} instance that {name} implies")
        return instance

    def arrangement(self, index: int, value: object, instance: Instance) -> RawArrangement:
        where = f"dataArray[{index}]"
        if not isinstance(value, dict):
            raise self.fail(where, "is not an object with timeElapsed and finalBins")
        if "timeElapsed" not in value:
            raise self.fail(f"{where}.timeElapsed", "missing")
        bins = []
        count = 0
        for j, item in enumerate(self.need(value, "finalBins", where, list)):
            at = f"{where}.finalBins[{j}]"
            if not isinstance(item, dict):
                raise self.fail(at, "is not an object with binName and objectIdsInBin")
            bin_name = self.need(item, "binName", at, str)
            ids = self.need(item, "objectIdsInBin", at, list)
            count += len(ids)
            if count > MAX_OBJECTS_PER_ARRANGEMENT:
                raise self.fail(f"{at}.objectIdsInBin", f"takes the arrangement to {count:,} objects, more than the "
                                f"{MAX_OBJECTS_PER_ARRANGEMENT} one may hold (PARSEC's scenes hold 20)")
            label = self.labels.surfaces.get(bin_name)
            if label is None:
                raise self.fail(f"{at}.binName", f"unknown bin {bin_name!r} (not in {self.labels.surfaces_path.name})")
            objects = tuple(self.object(f"{at}.objectIdsInBin[{k}]", raw) for k, raw in enumerate(ids))
            if label.unplaced:
                if objects:
                    raise self.fail(f"{at}.objectIdsInBin",
                                    f"{len(objects)} object(s) in the unplaced bin {bin_name}: PARSEC's goals place every object")
                continue
            if label.environment != instance.container.label_environment:
                raise self.fail(f"{at}.binName", f"bin {bin_name!r} belongs to the {label.environment}, not to {instance.name}")
            if any(bin_name == name for name, _ in bins):
                raise self.fail(f"{at}.binName", f"bin {bin_name!r} is listed twice")
            bins.append((bin_name, objects))
        if not bins:
            raise self.fail(f"{where}.finalBins", "lists no bin of the instance")
        return RawArrangement(index, tuple(bins))

    def object(self, field: str, raw: object) -> str:
        if not isinstance(raw, str):
            raise self.fail(field, f"is {type(raw).__name__}, expected an object id")
        if bounded_text(self.path, field, raw) not in self.labels.objects:
            raise self.fail(field, f"unknown object {raw!r} (not in {self.labels.objects_path.name})")
        return raw


# ------------------------------------------------------------------ the user log


def passing_users(log: Path) -> set[str]:
    """User ids that passed PARSEC's attention check (the log's `ACQ` starts with PASS), intersected
    with `eligible_users.txt` beside the log when there is one (PARSEC's `split_data.py`)."""
    log = Path(log)
    table = read_csv(log)
    for column in ("User ID", "ACQ"):
        if column not in table.columns:
            raise InputError(log, column, "column missing (PARSEC's user log has User ID and ACQ)")
    passed = {row["User ID"] for _, row in table.rows if row["ACQ"].startswith("PASS") and row["User ID"]}
    eligible = log.parent / ELIGIBLE_USERS
    if eligible.exists():
        passed &= {line for line in read_lines(eligible) if line and not line.startswith("#")}
    return passed
