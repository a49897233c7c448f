"""The scorer's figures computed column by column, batch by batch (issue 21): DuckDB over Arrow.

Scoring is a join and a group-by, so it is done as one: the scenarios come in batches of
`BATCH_SCENARIOS` rows (read from the Parquet files by apor.dataset.read_batches, or built from
Scenario records), each batch's `actionable`, `goal`, `partial`, `surfaces` and `history` lists
are exploded into rows by DuckDB, the prediction rows of the batch's scenarios are joined to
them, and each figure is a group-by:

    triplet      per (scenario, object, goal surface) min(#goal, #predicted) (twins interchangeable),
                 summed per scenario over real surfaces (pa_place) and UNPLACED (pa_abs)
    seen/unseen  the same sums split by whether the object occurs in the scenario's history
    SED, IPC     per (scenario, surface, object) min(goal copies, predicted copies), predicted =
                 the partial scene plus every answered actionable object
    IGO          the real surfaces' overlap w[i, j] = sum over objects min(G[i, x], P[j, x]); IGO =
                 goal objects on real surfaces - the heaviest assignment of goal to predicted
                 surfaces (cost = |G_i| - w[i, j], so minimum cost = maximum overlap). A scenario
                 whose overlaps already pair each surface with one other needs no search; the others
                 get scipy's linear_sum_assignment, per scenario, on their small matrix.

Memory is a batch's exploded rows plus the predictions table (three id columns, as read) and
one small score per scenario, never a Python object per placement. The pure-Python metrics
(eval.metrics, eval.parsec_metrics, eval.score.check_predictions) stay as the reference the
tests compare with; this module reaches the same figures and refuses the same rows with the
same messages (`Problem`s, in the order their first row appears, bad rows before missing ones).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import duckdb
import numpy as np
import pyarrow as pa
from scipy.optimize import linear_sum_assignment

from apor.errors import InputError
from apor.eval.echo import quoted
from apor.eval.metrics import HistoryCounts, ScenarioScore, ScoringError
from apor.eval.parsec_metrics import ParsecScore
from apor.models import UNPLACED, Placement, Scenario

#: Scenarios per batch: the exploded rows of 8,192 scenarios take a few tens of MB.
BATCH_SCENARIOS = 8_192
#: DuckDB's own ceiling (it spills beyond it, to a temporary folder); a batch needs far less.
DUCKDB_MEMORY = "512MB"
MAX_EXAMPLES = 5
#: The scenario columns the scorer reads (history: only its object ids are used).
SCENARIO_COLUMNS: tuple[str, ...] = ("scenario_id", "profile_id", "complexity_tercile", "mode", "surfaces",
                                     "history", "partial", "actionable", "goal")

#: The kinds of bad prediction row, as `InvalidPredictionsError` lists them (eval.score's
#: reference check_predictions uses the same words).
EMPTY = "empty scenario_id, instance_id or surface_id"
UNKNOWN_SCENARIO = "unknown scenario_id"
IN_PARTIAL = "instance not actionable in its scenario (it lies in the partial scene)"
UNKNOWN_INSTANCE = "unknown instance_id for its scenario"
OUTSIDE_S_PLUS = "surface_id outside the scenario's surfaces (S+)"
DUPLICATED = "duplicated (scenario_id, instance_id)"
MISSING = "actionable object without a prediction (allow_missing counts them as wrong)"


@dataclass(frozen=True)
class Problem:
    """One kind of bad prediction row: how many rows, and the first few."""

    kind: str
    count: int
    examples: tuple[str, ...]


@dataclass(frozen=True)
class ColumnarScores:
    """What a scoring pass found: the scenarios' scores (sorted by id when strict, else in file
    order), the actionable objects without an answer, the scenarios available, and the problems
    (strict only; when there are any, `scores` is empty)."""

    scores: list[ScenarioScore]
    n_missing: int
    n_available: int
    problems: list[Problem]


# ---------------------------------------------------------------- the scenarios, in batches

_PLACEMENT = pa.struct([("instance_id", pa.string()), ("object_id", pa.string()), ("surface_id", pa.string())])
_ACTIONABLE = pa.struct([("instance_id", pa.string()), ("object_id", pa.string())])
_SEEN = pa.struct([("object_id", pa.string())])


def _lists(values: Sequence[Sequence[object]], inner: pa.Array) -> pa.ListArray:
    offsets = np.zeros(len(values) + 1, dtype=np.int32)
    np.cumsum([len(v) for v in values], out=offsets[1:])
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def _structs(items: Sequence[object], fields: Sequence[str]) -> pa.StructArray:
    return pa.StructArray.from_arrays([pa.array([getattr(i, f) for i in items], pa.string()) for f in fields],
                                      names=list(fields))


def _placement_lists(rows: Sequence[Sequence[Placement]], fields: Sequence[str]) -> pa.ListArray:
    return _lists(rows, _structs([p for row in rows for p in row], fields))


def records_batch(scenarios: Sequence[Scenario]) -> pa.Table:
    """SCENARIO_COLUMNS of Scenario records, built column by column (history: object ids only)."""
    demonstrations = [d for s in scenarios for d in s.history]
    return pa.table({
        "scenario_id": pa.array([s.scenario_id for s in scenarios], pa.string()),
        "profile_id": pa.array([s.profile_id for s in scenarios], pa.string()),
        "complexity_tercile": pa.array([s.complexity_tercile for s in scenarios], pa.string()),
        "mode": pa.array([s.mode for s in scenarios], pa.string()),
        "surfaces": _lists([s.surfaces for s in scenarios], pa.array([x for s in scenarios for x in s.surfaces], pa.string())),
        "history": _lists([s.history for s in scenarios], _placement_lists(demonstrations, ["object_id"])),
        "partial": _placement_lists([s.partial for s in scenarios], _PLACEMENT.names),
        "actionable": _placement_lists([s.actionable for s in scenarios], _ACTIONABLE.names),
        "goal": _placement_lists([s.goal for s in scenarios], _PLACEMENT.names),
    })


def record_batches(scenarios: Mapping[str, Sequence[Scenario]]) -> Iterator[tuple[str, pa.Table]]:
    """(split, batch) of in-memory scenarios, BATCH_SCENARIOS at a time."""
    for split, rows in scenarios.items():
        for start in range(0, len(rows), BATCH_SCENARIOS):
            yield split, records_batch(rows[start:start + BATCH_SCENARIOS])


# ---------------------------------------------------------------- SQL, per batch

_EXPLODE = f"""
CREATE OR REPLACE TEMP TABLE scen AS
    SELECT scenario_id AS sid, $split AS split, ord, profile_id,
           complexity_tercile, mode, len(actionable) AS n_act FROM batch;
CREATE OR REPLACE TEMP TABLE act AS
    SELECT scenario_id AS sid, generate_subscripts(actionable, 1) AS pos, unnest(actionable, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE goal AS SELECT scenario_id AS sid, unnest(goal, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE shown AS SELECT scenario_id AS sid, unnest(partial, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE surf AS SELECT DISTINCT scenario_id AS sid, unnest(surfaces) AS surface_id FROM batch;
CREATE OR REPLACE TEMP TABLE seen AS
    SELECT DISTINCT sid, unnest(objects) AS object_id
    FROM (SELECT scenario_id AS sid, [p.object_id FOR p IN flatten(history)] AS objects FROM batch);
INSERT INTO known SELECT sid FROM scen;
CREATE OR REPLACE TEMP TABLE bp AS SELECT p.* FROM preds p SEMI JOIN scen s ON p.sid = s.sid;
"""

# Every row of the batch's scenarios with all three ids, classified as the reference does, in
# its order of tests: not actionable (in the partial scene or unknown), surface outside S+,
# then a second row for one object (after the first row that passed every test).
_CHECK = """
CREATE OR REPLACE TEMP TABLE checked AS
WITH tested AS (
    SELECT bp.n, bp.sid, bp.iid, bp.surface,
           CASE WHEN a.instance_id IS NULL THEN (CASE WHEN g.instance_id IS NULL THEN 'unknown_instance' ELSE 'partial' END)
                WHEN s.surface_id IS NULL THEN 'surface' ELSE 'ok' END AS kind
    FROM bp
    LEFT JOIN (SELECT DISTINCT sid, instance_id FROM act) a ON a.sid = bp.sid AND a.instance_id = bp.iid
    LEFT JOIN (SELECT DISTINCT sid, instance_id FROM goal) g ON g.sid = bp.sid AND g.instance_id = bp.iid
    LEFT JOIN surf s ON s.sid = bp.sid AND s.surface_id = bp.surface
    WHERE bp.iid IS NOT NULL AND bp.surface IS NOT NULL)
SELECT n, sid, iid, surface, first,
       CASE WHEN kind = 'ok' AND n > first THEN 'duplicate' ELSE kind END AS kind
FROM (SELECT *, min(n) OVER (PARTITION BY sid, iid, kind) AS first FROM tested);
CREATE OR REPLACE TEMP TABLE scored AS SELECT DISTINCT sid FROM bp;
CREATE OR REPLACE TEMP TABLE chosen AS SELECT sid, iid, surface FROM checked WHERE kind = 'ok';
CREATE OR REPLACE TEMP TABLE missing AS
    SELECT a.sid, a.pos, a.instance_id FROM act a SEMI JOIN scored s ON s.sid = a.sid
    ANTI JOIN (SELECT sid, iid FROM checked WHERE kind IN ('ok', 'duplicate', 'surface')) c
        ON c.sid = a.sid AND c.iid = a.instance_id;
"""

# A model's own answers (`apor eval`): every scenario is scored, the last answer for an object
# wins (as a dict keeps it), and an answer without a surface is no answer.
_ANSWERS = """
CREATE OR REPLACE TEMP TABLE scored AS SELECT sid FROM scen;
CREATE OR REPLACE TEMP TABLE chosen AS
    SELECT sid, iid, surface FROM (
        SELECT sid, iid, surface, row_number() OVER (PARTITION BY sid, iid ORDER BY n DESC) AS latest FROM bp)
    WHERE latest = 1 AND surface IS NOT NULL;
CREATE OR REPLACE TEMP TABLE missing AS
    SELECT a.sid, a.pos, a.instance_id FROM act a ANTI JOIN chosen c ON c.sid = a.sid AND c.iid = a.instance_id;
"""

_SCENES = """
CREATE OR REPLACE TEMP TABLE ap AS
    SELECT a.sid, a.instance_id, a.object_id AS oid, g.surface_id AS target, c.surface AS guess
    FROM act a SEMI JOIN scored s ON s.sid = a.sid
    LEFT JOIN goal g ON g.sid = a.sid AND g.instance_id = a.instance_id
    LEFT JOIN chosen c ON c.sid = a.sid AND c.iid = a.instance_id;
CREATE OR REPLACE TEMP TABLE gs AS
    SELECT sid, surface_id, object_id, count(*) AS n FROM goal SEMI JOIN scored USING (sid) GROUP BY ALL;
CREATE OR REPLACE TEMP TABLE ps AS
    SELECT sid, surface_id, object_id, count(*) AS n FROM (
        SELECT sid, surface_id, object_id FROM shown SEMI JOIN scored USING (sid)
        UNION ALL SELECT sid, guess, oid FROM ap WHERE guess IS NOT NULL) GROUP BY ALL;
CREATE OR REPLACE TEMP TABLE ov AS
    SELECT g.sid, g.surface_id AS gsurf, p.surface_id AS psurf, sum(least(g.n, p.n)) AS w
    FROM gs g JOIN ps p ON p.sid = g.sid AND p.object_id = g.object_id
    WHERE g.surface_id <> $unplaced AND p.surface_id <> $unplaced GROUP BY ALL;
"""

_PER_SCENARIO = """
WITH
tc AS (SELECT sid, oid, target, count(*) AS nt FROM ap GROUP BY ALL),
gc AS (SELECT sid, oid, guess, count(*) AS ng FROM ap WHERE guess IS NOT NULL GROUP BY ALL),
hits AS (
    SELECT tc.sid, tc.target, tc.nt, least(tc.nt, coalesce(gc.ng, 0)) AS hit, sn.object_id IS NOT NULL AS is_seen
    FROM tc LEFT JOIN gc ON gc.sid = tc.sid AND gc.oid = tc.oid AND gc.guess = tc.target
    LEFT JOIN seen sn ON sn.sid = tc.sid AND sn.object_id = tc.oid),
triplet AS (
    SELECT sid,
           coalesce(sum(nt) FILTER (target <> $unplaced), 0)::BIGINT AS n_place,
           coalesce(sum(nt) FILTER (target = $unplaced), 0)::BIGINT AS n_abs,
           coalesce(sum(hit) FILTER (target <> $unplaced), 0)::BIGINT AS correct_place,
           coalesce(sum(hit) FILTER (target = $unplaced), 0)::BIGINT AS correct_abs,
           coalesce(sum(nt) FILTER (is_seen), 0)::BIGINT AS n_seen,
           coalesce(sum(hit) FILTER (is_seen), 0)::BIGINT AS correct_seen,
           coalesce(sum(nt) FILTER (NOT is_seen), 0)::BIGINT AS n_unseen,
           coalesce(sum(hit) FILTER (NOT is_seen), 0)::BIGINT AS correct_unseen
    FROM hits GROUP BY sid),
per_object AS (
    SELECT g.sid, sum(g.n) AS goal_n, sum(least(g.n, coalesce(p.n, 0))) AS matched,
           sum(g.n) FILTER (g.surface_id <> $unplaced) AS real_n
    FROM gs g LEFT JOIN ps p USING (sid, surface_id, object_id) GROUP BY g.sid, g.object_id),
edits AS (
    SELECT sid, sum(goal_n - matched) AS sed, count(*) FILTER (goal_n > matched) AS ipc,
           coalesce(sum(real_n), 0) AS real_goal FROM per_object GROUP BY sid),
overlap AS (
    SELECT sid, sum(w) AS total, count(*) = count(DISTINCT gsurf) AND count(*) = count(DISTINCT psurf) AS paired
    FROM ov GROUP BY sid)
SELECT s.sid, s.split, s.ord, s.profile_id, s.complexity_tercile, s.mode, s.n_act,
       t.n_place, t.n_abs, t.correct_place, t.correct_abs, t.n_seen, t.correct_seen, t.n_unseen,
       t.correct_unseen, e.sed::BIGINT AS sed, e.ipc::BIGINT AS ipc, e.real_goal::BIGINT AS real_goal,
       coalesce(o.total, 0)::BIGINT AS overlap, coalesce(o.paired, true) AS paired
FROM scen s SEMI JOIN scored USING (sid)
JOIN triplet t USING (sid) JOIN edits e USING (sid) LEFT JOIN overlap o USING (sid)
ORDER BY s.ord
"""

# The overlap matrices of the scenarios whose surfaces do not simply pair off, each surface
# numbered within its scenario.
_MATRICES = """
SELECT s.ord, dense_rank() OVER (PARTITION BY ov.sid ORDER BY gsurf) - 1 AS i,
       dense_rank() OVER (PARTITION BY ov.sid ORDER BY psurf) - 1 AS j, w
FROM ov JOIN scen s USING (sid) WHERE ov.sid IN (SELECT unnest($sids))
ORDER BY s.ord
"""


def _run(con: duckdb.DuckDBPyConnection, script: str, params: Mapping[str, object] | None = None) -> None:
    """Each statement of `script` with the parameters it names."""
    for statement in filter(str.strip, script.split(";")):
        con.execute(statement, {k: v for k, v in (params or {}).items() if f"${k}" in statement})


def _best_overlaps(con: duckdb.DuckDBPyConnection, sids: list[str]) -> dict[int, int]:
    """ord -> the heaviest assignment's total overlap, for each scenario of `sids`."""
    if not sids:
        return {}
    rows = con.execute(_MATRICES, {"sids": sids}).fetchnumpy()
    ords, i, j, w = (np.asarray(rows[c]) for c in ("ord", "i", "j", "w"))
    starts = np.flatnonzero(np.r_[True, ords[1:] != ords[:-1]])
    out: dict[int, int] = {}
    for start, stop in zip(starts, [*starts[1:], len(ords)]):
        matrix = np.zeros((int(i[start:stop].max()) + 1, int(j[start:stop].max()) + 1), dtype=np.int64)
        matrix[i[start:stop], j[start:stop]] = w[start:stop]
        rows_, cols = linear_sum_assignment(matrix, maximize=True)
        out[int(ords[start])] = int(matrix[rows_, cols].sum())
    return out


def _refuse_unscorable(con: duckdb.DuckDBPyConnection) -> None:
    """ScoringError for a scored scenario with no actionable object or one outside its goal."""
    empty = con.execute("SELECT sid FROM scen SEMI JOIN scored USING (sid) WHERE n_act = 0 ORDER BY ord LIMIT 1").fetchone()
    if empty:
        raise ScoringError(f"scenario {empty[0]}: no actionable object: pa_mix is undefined (scenarios always have at least one)")
    outside = con.execute("SELECT sid, list(instance_id) FROM ap WHERE target IS NULL GROUP BY sid ORDER BY sid LIMIT 1").fetchone()
    if outside:
        raise ScoringError(f"scenario {outside[0]}: actionable {outside[1][:5]} not in its goal")


def _scores(con: duckdb.DuckDBPyConnection) -> list[ScenarioScore]:
    _run(con, _SCENES, {"unplaced": UNPLACED})
    _refuse_unscorable(con)
    frame = con.execute(_PER_SCENARIO, {"unplaced": UNPLACED}).fetchnumpy()
    searched = _best_overlaps(con, [str(s) for s, paired in zip(frame["sid"], frame["paired"]) if not paired])
    columns = [frame[c].tolist() for c in ("sid", "split", "ord", "profile_id", "complexity_tercile", "mode", "n_act",
                                           "n_place", "n_abs", "correct_place", "correct_abs", "n_seen", "correct_seen",
                                           "n_unseen", "correct_unseen", "sed", "ipc", "real_goal", "overlap")]
    return [
        ScenarioScore(sid, profile, tercile, mode, split, n_place, n_abs, c_place, c_abs,
                      parsec=ParsecScore(n_act, sed, ipc, real_goal - searched.get(ord_, overlap)),
                      history=HistoryCounts(n_seen, c_seen, n_unseen, c_unseen))
        for (sid, split, ord_, profile, tercile, mode, n_act, n_place, n_abs, c_place, c_abs, n_seen, c_seen,
             n_unseen, c_unseen, sed, ipc, real_goal, overlap) in zip(*columns)
    ]


# ---------------------------------------------------------------- problems


class _Found:
    """Problems gathered batch by batch: per kind the count, the first row, the first examples."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.first: dict[str, tuple] = {}
        self.examples: dict[str, list[tuple[tuple, str]]] = {}

    def add(self, kind: str, count: int, examples: Iterable[tuple[tuple, str]]) -> None:
        if not count:
            return
        self.counts[kind] = self.counts.get(kind, 0) + count
        kept = sorted([*self.examples.get(kind, []), *examples])[:MAX_EXAMPLES]
        self.examples[kind] = kept
        self.first[kind] = min(self.first.get(kind, kept[0][0]), kept[0][0])

    def problems(self) -> list[Problem]:
        # Bad rows in the order their first row appears, then the missing objects (no row).
        order = sorted((k for k in self.counts if k != MISSING), key=self.first.__getitem__)
        order += [MISSING] if MISSING in self.counts else []
        return [Problem(k, self.counts[k], tuple(text for _, text in self.examples[k])) for k in order]


_ROW_KINDS = {"partial": IN_PARTIAL, "unknown_instance": UNKNOWN_INSTANCE, "surface": OUTSIDE_S_PLUS,
              "duplicate": DUPLICATED}


def _row_example(kind: str, n: int, sid: str, iid: str, surface: str, first: int) -> str:
    if kind == OUTSIDE_S_PLUS:
        return f"row {n} ({quoted(sid)}, {quoted(iid)}, {quoted(surface)})"
    if kind == DUPLICATED:
        return f"row {n} (same as row {first}: {quoted(sid)}, {quoted(iid)})"
    return f"row {n} ({quoted(sid)}, {quoted(iid)})"


def _batch_problems(con: duckdb.DuckDBPyConnection, found: _Found, allow_missing: bool) -> None:
    counts = dict(con.execute("SELECT kind, count(*) FROM checked WHERE kind <> 'ok' GROUP BY kind").fetchall())
    examples = con.execute("SELECT kind, n, sid, iid, surface, first FROM checked WHERE kind <> 'ok' "
                           "QUALIFY row_number() OVER (PARTITION BY kind ORDER BY n) <= $k", {"k": MAX_EXAMPLES}).fetchall()
    for code, kind in _ROW_KINDS.items():
        found.add(kind, counts.get(code, 0), [((row[1],), _row_example(kind, *row[1:])) for row in examples if row[0] == code])
    if not allow_missing:
        n = con.execute("SELECT count(*) FROM missing").fetchone()[0]
        first = con.execute("SELECT sid, pos, instance_id FROM missing ORDER BY sid, pos LIMIT $k", {"k": MAX_EXAMPLES}).fetchall()
        found.add(MISSING, n, [((sid, pos), f"({quoted(sid)}, {quoted(iid)})") for sid, pos, iid in first])


def _file_problems(con: duckdb.DuckDBPyConnection, found: _Found) -> None:
    """Rows with an empty id, and rows naming a scenario of no batch."""
    for kind, where in ((EMPTY, "sid IS NULL OR iid IS NULL OR surface IS NULL"),
                        (UNKNOWN_SCENARIO, "iid IS NOT NULL AND surface IS NOT NULL AND sid NOT IN (SELECT sid FROM known)")):
        n = con.execute(f"SELECT count(*) FROM preds WHERE {where}").fetchone()[0]
        first = con.execute(f"SELECT n, sid FROM preds WHERE {where} ORDER BY n LIMIT $k", {"k": MAX_EXAMPLES}).fetchall()
        found.add(kind, n, [((row,), f"row {row}" if kind == EMPTY else f"row {row} ({quoted(sid)})") for row, sid in first])


# ---------------------------------------------------------------- entry point


def score_batches(
    batches: Iterable[tuple[str, pa.Table]],
    predictions: pa.Table,
    *,
    strict: bool,
    allow_missing: bool = False,
    where: str = "<scenarios>",
) -> ColumnarScores:
    """Score `predictions` (columns n = row number from 1, sid, iid, surface; an empty id is null)
    against the scenarios of `batches` ((split, SCENARIO_COLUMNS table) pairs).

    strict (`apor score`): only the scenarios the rows name are scored, every bad row is a
    Problem (as eval.score.check_predictions finds them), and a missing object is one unless
    `allow_missing`. Otherwise (`apor eval`'s answers): every scenario is scored, the last row
    for an object wins and rows naming nothing are ignored. A scenario id found twice is an
    InputError naming `where`."""
    found = _Found()
    scores: list[ScenarioScore] = []
    n_missing = first = 0
    with tempfile.TemporaryDirectory(prefix="apor-score-") as spill, duckdb.connect(
            config={"memory_limit": DUCKDB_MEMORY, "temp_directory": spill}) as con:
        con.execute("SET enable_progress_bar = false")  # a long query would draw one on the terminal
        con.register("preds", predictions)
        con.execute("CREATE TEMP TABLE known (sid VARCHAR)")
        for split, batch in batches:
            con.register("batch", batch.append_column("ord", pa.array(np.arange(first, first + batch.num_rows))))
            _run(con, _EXPLODE, {"split": split})
            first += batch.num_rows
            _run(con, _CHECK if strict else _ANSWERS)
            n_missing += con.execute("SELECT count(*) FROM missing").fetchone()[0]
            if strict:
                _batch_problems(con, found, allow_missing)
            if not found.counts:  # once a file is refused, the rest is only checked
                scores += _scores(con)
            con.unregister("batch")
        twice = con.execute("SELECT sid FROM known GROUP BY sid HAVING count(*) > 1 ORDER BY sid LIMIT 1").fetchone()
        if twice:
            raise InputError(where, "scenario_id", f"scenario {quoted(twice[0])} appears twice")
        if strict:
            _file_problems(con, found)
    if strict:
        scores.sort(key=lambda s: s.scenario_id)
    problems = found.problems()
    return ColumnarScores([] if problems else scores, n_missing, first, problems)
