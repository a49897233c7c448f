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

import sys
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

# Every prediction table has these columns: which run (one predictions file or one model's
# answers for one seed), the row number in that run (from 1), and the three ids (an empty one null).
PREDICTIONS = pa.schema([("run", pa.int64()), ("n", pa.int64()), ("sid", pa.string()), ("iid", pa.string()),
                         ("surface", pa.string())])

# The batch exploded once, whatever the number of runs scored against it, every row keyed by
# its scenario's ordinal `o` (an integer: joins on it are far cheaper than on the id): `ag` is
# each actionable object with its goal surface, `gs` the goal's copies per (scenario, surface,
# object), `bp` the prediction rows of the batch's scenarios.
_EXPLODE = """
CREATE OR REPLACE TEMP TABLE scen AS
    SELECT scenario_id AS sid, ord AS o, $split AS split, profile_id,
           complexity_tercile, mode, len(actionable) AS n_act FROM batch;
CREATE OR REPLACE TEMP TABLE act AS
    SELECT ord AS o, generate_subscripts(actionable, 1) AS pos, unnest(actionable, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE goal AS SELECT ord AS o, unnest(goal, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE shown AS SELECT ord AS o, unnest(partial, recursive := true) FROM batch;
CREATE OR REPLACE TEMP TABLE surf AS SELECT DISTINCT ord AS o, unnest(surfaces) AS surface_id FROM batch;
CREATE OR REPLACE TEMP TABLE seen AS
    SELECT DISTINCT o, unnest(objects) AS object_id
    FROM (SELECT ord AS o, [p.object_id FOR p IN flatten(history)] AS objects FROM batch);
CREATE OR REPLACE TEMP TABLE ag AS
    SELECT a.o, a.pos, a.instance_id, a.object_id AS oid, g.surface_id AS target
    FROM act a LEFT JOIN goal g ON g.o = a.o AND g.instance_id = a.instance_id;
CREATE OR REPLACE TEMP TABLE gs AS SELECT o, surface_id, object_id, count(*) AS n FROM goal GROUP BY ALL;
INSERT INTO known SELECT sid FROM scen;
CREATE OR REPLACE TEMP TABLE bp AS
    SELECT p.*, s.o FROM preds p JOIN scen s ON p.sid = s.sid
    UNION ALL SELECT f.*, s.o FROM fresh f JOIN scen s ON f.sid = s.sid;
"""

# Every row of the batch's scenarios with all three ids, classified as the reference does, in
# its order of tests: not actionable (in the partial scene or unknown), surface outside S+,
# then a second row for one object (after the first row that passed every test).
_CHECK = """
CREATE OR REPLACE TEMP TABLE checked AS
WITH tested AS (
    SELECT bp.run, bp.n, bp.o, bp.sid, bp.iid, bp.surface,
           CASE WHEN a.instance_id IS NULL THEN (CASE WHEN g.instance_id IS NULL THEN 'unknown_instance' ELSE 'partial' END)
                WHEN s.surface_id IS NULL THEN 'surface' ELSE 'ok' END AS kind
    FROM bp
    LEFT JOIN (SELECT DISTINCT o, instance_id FROM act) a ON a.o = bp.o AND a.instance_id = bp.iid
    LEFT JOIN (SELECT DISTINCT o, instance_id FROM goal) g ON g.o = bp.o AND g.instance_id = bp.iid
    LEFT JOIN surf s ON s.o = bp.o AND s.surface_id = bp.surface
    WHERE bp.iid IS NOT NULL AND bp.surface IS NOT NULL)
SELECT run, n, o, sid, iid, surface, first,
       CASE WHEN kind = 'ok' AND n > first THEN 'duplicate' ELSE kind END AS kind
FROM (SELECT *, min(n) OVER (PARTITION BY run, o, iid, kind) AS first FROM tested);
CREATE OR REPLACE TEMP TABLE scored AS SELECT DISTINCT run, o FROM bp;
CREATE OR REPLACE TEMP TABLE chosen AS SELECT run, o, iid, surface FROM checked WHERE kind = 'ok';
CREATE OR REPLACE TEMP TABLE missing AS
    SELECT s.run, sc.sid, a.pos, a.instance_id FROM act a JOIN scored s ON s.o = a.o JOIN scen sc ON sc.o = a.o
    ANTI JOIN (SELECT run, o, iid FROM checked WHERE kind IN ('ok', 'duplicate', 'surface')) c
        ON c.run = s.run AND c.o = a.o AND c.iid = a.instance_id;
"""

# Models' own answers (`apor eval`): every run scores every scenario, the last answer for an
# object wins (as a dict keeps it), and an answer without a surface is no answer.
_ANSWERS = """
CREATE OR REPLACE TEMP TABLE scored AS SELECT r.run, s.o FROM runs r CROSS JOIN scen s;
CREATE OR REPLACE TEMP TABLE chosen AS
    SELECT run, o, iid, surface FROM (
        SELECT run, o, iid, surface, row_number() OVER (PARTITION BY run, o, iid ORDER BY n DESC) AS latest FROM bp)
    WHERE latest = 1 AND surface IS NOT NULL;
CREATE OR REPLACE TEMP TABLE missing AS
    SELECT s.run, a.pos FROM act a JOIN scored s ON s.o = a.o
    ANTI JOIN chosen c ON c.run = s.run AND c.o = a.o AND c.iid = a.instance_id;
"""

_SCENES = """
CREATE OR REPLACE TEMP TABLE ap AS
    SELECT s.run, a.o, a.instance_id, a.oid, a.target, c.surface AS guess
    FROM ag a JOIN scored s ON s.o = a.o
    LEFT JOIN chosen c ON c.run = s.run AND c.o = a.o AND c.iid = a.instance_id;
CREATE OR REPLACE TEMP TABLE gsr AS
    SELECT s.run, g.o, g.surface_id, g.object_id, g.n FROM gs g JOIN scored s ON s.o = g.o;
CREATE OR REPLACE TEMP TABLE ps AS
    SELECT run, o, surface_id, object_id, count(*) AS n FROM (
        SELECT s.run, sh.o, sh.surface_id, sh.object_id FROM shown sh JOIN scored s ON s.o = sh.o
        UNION ALL SELECT run, o, guess, oid FROM ap WHERE guess IS NOT NULL) GROUP BY ALL;
CREATE OR REPLACE TEMP TABLE ov AS
    SELECT g.run, g.o, g.surface_id AS gsurf, p.surface_id AS psurf, sum(least(g.n, p.n)) AS w
    FROM gsr g JOIN ps p ON p.run = g.run AND p.o = g.o AND p.object_id = g.object_id
    WHERE g.surface_id <> $unplaced AND p.surface_id <> $unplaced GROUP BY ALL;
"""

_PER_SCENARIO = """
WITH
tc AS (SELECT run, o, oid, target, count(*) AS nt FROM ap GROUP BY ALL),
gc AS (SELECT run, o, oid, guess, count(*) AS ng FROM ap WHERE guess IS NOT NULL GROUP BY ALL),
hits AS (
    SELECT tc.run, tc.o, tc.target, tc.nt, least(tc.nt, coalesce(gc.ng, 0)) AS hit, sn.object_id IS NOT NULL AS is_seen
    FROM tc LEFT JOIN gc ON gc.run = tc.run AND gc.o = tc.o AND gc.oid = tc.oid AND gc.guess = tc.target
    LEFT JOIN seen sn ON sn.o = tc.o AND sn.object_id = tc.oid),
triplet AS (
    SELECT run, o,
           coalesce(sum(nt) FILTER (target <> $unplaced), 0)::BIGINT AS n_place,
           coalesce(sum(nt) FILTER (target = $unplaced), 0)::BIGINT AS n_abs,
           coalesce(sum(hit) FILTER (target <> $unplaced), 0)::BIGINT AS correct_place,
           coalesce(sum(hit) FILTER (target = $unplaced), 0)::BIGINT AS correct_abs,
           coalesce(sum(nt) FILTER (is_seen), 0)::BIGINT AS n_seen,
           coalesce(sum(hit) FILTER (is_seen), 0)::BIGINT AS correct_seen,
           coalesce(sum(nt) FILTER (NOT is_seen), 0)::BIGINT AS n_unseen,
           coalesce(sum(hit) FILTER (NOT is_seen), 0)::BIGINT AS correct_unseen
    FROM hits GROUP BY run, o),
per_object AS (
    SELECT g.run, g.o, sum(g.n) AS goal_n, sum(least(g.n, coalesce(p.n, 0))) AS matched,
           sum(g.n) FILTER (g.surface_id <> $unplaced) AS real_n
    FROM gsr g LEFT JOIN ps p USING (run, o, surface_id, object_id) GROUP BY g.run, g.o, g.object_id),
edits AS (
    SELECT run, o, sum(goal_n - matched) AS sed, count(*) FILTER (goal_n > matched) AS ipc,
           coalesce(sum(real_n), 0) AS real_goal FROM per_object GROUP BY run, o),
overlap AS (
    SELECT run, o, sum(w) AS total, count(*) = count(DISTINCT gsurf) AND count(*) = count(DISTINCT psurf) AS paired
    FROM ov GROUP BY run, o)
SELECT sc.run, sc.o AS ord, s.n_act,
       t.n_place, t.n_abs, t.correct_place, t.correct_abs, t.n_seen, t.correct_seen, t.n_unseen,
       t.correct_unseen, e.sed::BIGINT AS sed, e.ipc::BIGINT AS ipc, e.real_goal::BIGINT AS real_goal,
       coalesce(o.total, 0)::BIGINT AS overlap, coalesce(o.paired, true) AS paired
FROM scored sc JOIN scen s ON s.o = sc.o
JOIN triplet t ON t.run = sc.run AND t.o = sc.o
JOIN edits e ON e.run = sc.run AND e.o = sc.o
LEFT JOIN overlap o ON o.run = sc.run AND o.o = sc.o
ORDER BY sc.run, sc.o
"""

# The overlap matrices of the (run, scenario) pairs whose surfaces do not simply pair off, each
# surface numbered within its scenario.
_MATRICES = """
WITH unpaired AS (
    SELECT run, o FROM ov GROUP BY run, o
    HAVING NOT (count(*) = count(DISTINCT gsurf) AND count(*) = count(DISTINCT psurf)))
SELECT ov.run, ov.o AS ord, dense_rank() OVER (PARTITION BY ov.run, ov.o ORDER BY gsurf) - 1 AS i,
       dense_rank() OVER (PARTITION BY ov.run, ov.o ORDER BY psurf) - 1 AS j, w
FROM ov SEMI JOIN unpaired u ON u.run = ov.run AND u.o = ov.o
ORDER BY ov.run, ov.o
"""


def _run(con: duckdb.DuckDBPyConnection, script: str, params: Mapping[str, object] | None = None) -> None:
    """Each statement of `script` with the parameters it names."""
    for statement in filter(str.strip, script.split(";")):
        con.execute(statement, {k: v for k, v in (params or {}).items() if f"${k}" in statement})


def _best_overlaps(con: duckdb.DuckDBPyConnection) -> dict[tuple[int, int], int]:
    """(run, ord) -> the heaviest assignment's total overlap, for each pair that needs a search."""
    rows = con.execute(_MATRICES).fetchnumpy()
    runs, ords, i, j, w = (np.asarray(rows[c]) for c in ("run", "ord", "i", "j", "w"))
    if not len(ords):
        return {}
    starts = np.flatnonzero(np.r_[True, (ords[1:] != ords[:-1]) | (runs[1:] != runs[:-1])])
    shapes = zip((np.maximum.reduceat(i, starts) + 1).tolist(), (np.maximum.reduceat(j, starts) + 1).tolist())
    out: dict[tuple[int, int], int] = {}
    for run, ord_, start, stop, shape in zip(runs[starts].tolist(), ords[starts].tolist(), starts.tolist(),
                                              [*starts[1:].tolist(), len(ords)], shapes):
        matrix = np.zeros(shape, dtype=np.int64)
        matrix[i[start:stop], j[start:stop]] = w[start:stop]
        rows_, cols = linear_sum_assignment(matrix, maximize=True)
        out[(run, ord_)] = int(matrix[rows_, cols].sum())
    return out


def _refuse_unscorable(con: duckdb.DuckDBPyConnection) -> None:
    """ScoringError for a scored scenario with no actionable object or one outside its goal."""
    empty = con.execute("SELECT sid FROM scen SEMI JOIN scored USING (o) WHERE n_act = 0 ORDER BY o LIMIT 1").fetchone()
    if empty:
        raise ScoringError(f"scenario {empty[0]}: no actionable object: pa_mix is undefined (scenarios always have at least one)")
    outside = con.execute("SELECT s.sid, list(a.instance_id ORDER BY a.pos) FROM ag a JOIN scen s ON s.o = a.o "
                          "SEMI JOIN scored c ON c.o = a.o WHERE a.target IS NULL GROUP BY s.sid ORDER BY s.sid LIMIT 1").fetchone()
    if outside:
        raise ScoringError(f"scenario {outside[0]}: actionable {outside[1][:5]} not in its goal")


def _scores(con: duckdb.DuckDBPyConnection, batch: _Batch) -> list[tuple[int, ScenarioScore]]:
    """(run, score) of every scored (run, scenario) pair of the batch, by run then file order."""
    _run(con, _SCENES, {"unplaced": UNPLACED})
    _refuse_unscorable(con)
    frame = con.execute(_PER_SCENARIO, {"unplaced": UNPLACED}).fetchnumpy()
    searched = _best_overlaps(con) if not frame["paired"].all() else {}
    columns = [frame[c].tolist() for c in ("run", "ord", "n_act", "n_place", "n_abs", "correct_place", "correct_abs",
                                           "n_seen", "correct_seen", "n_unseen", "correct_unseen", "sed", "ipc",
                                           "real_goal", "overlap")]
    out = []
    for (run, ord_, n_act, n_place, n_abs, c_place, c_abs, n_seen, c_seen, n_unseen, c_unseen, sed, ipc, real_goal,
         overlap) in zip(*columns):
        sid, profile, tercile, mode = batch.labels[ord_ - batch.first]
        out.append((run, ScenarioScore(sid, profile, tercile, mode, batch.split, n_place, n_abs, c_place, c_abs,
                                       parsec=ParsecScore(n_act, sed, ipc, real_goal - searched.get((run, ord_), overlap)),
                                       history=HistoryCounts(n_seen, c_seen, n_unseen, c_unseen))))
    return out


@dataclass(frozen=True)
class _Batch:
    """What a batch's scores are labelled with: its split, its first scenario's ordinal, and per
    scenario (id, profile, tercile, mode), each string held once for every run scored."""

    split: str
    first: int
    labels: list[tuple[str, str, str, str]]

    @classmethod
    def of(cls, split: str, first: int, table: pa.Table) -> _Batch:
        columns = [table.column(c).to_pylist() for c in ("scenario_id", "profile_id", "complexity_tercile", "mode")]
        shared: dict[str, str] = {}  # profiles, terciles and modes repeat on every row: one string each
        labels = [(sid, shared.setdefault(p, p), shared.setdefault(t, t), shared.setdefault(m, m))
                  for sid, p, t, m in zip(*columns)]
        return cls(sys.intern(split), first, labels)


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


def prediction_table(sid: pa.Array, iid: pa.Array, surface: pa.Array, run: int = 0) -> pa.Table:
    """One run's prediction rows as the scorer reads them (PREDICTIONS), numbered from 1."""
    return pa.Table.from_arrays([pa.array(np.full(len(sid), run, dtype=np.int64)), pa.array(np.arange(1, len(sid) + 1)),
                                 sid, iid, surface], schema=PREDICTIONS)


class BatchScorer:
    """Scores one or more runs against scenario batches, a batch at a time, on one DuckDB
    connection (a temporary folder for its spill), in a `with` block:

        with BatchScorer(predictions, runs=[0, 1], strict=False) as scorer:
            for split, batch in batches:
                scorer.score(split, batch, fresh)   # fresh: this batch's own rows, or None
            results = scorer.finish()               # run -> ColumnarScores

    `predictions` (PREDICTIONS; may be None) holds rows of any batch (a whole file, or the answers
    of a model that answered every scenario at once); `fresh`, rows of this batch only (a model
    answering batch by batch), so a batch is read, exploded and scored once for every run.

    strict (`apor score`, one run): only the scenarios the rows name are scored, every bad row is
    a Problem (as eval.score.check_predictions finds them), and a missing object is one unless
    `allow_missing`. Otherwise (`apor eval`'s answers): every run scores every scenario, the last
    row for an object wins and rows naming nothing are ignored. A scenario id found twice is an
    InputError naming `where` (raised by `finish`)."""

    def __init__(self, predictions: pa.Table | None, runs: Sequence[int], *, strict: bool,
                 allow_missing: bool = False, where: str = "<scenarios>"):
        if strict and len(runs) != 1:
            raise ValueError("a strict scoring pass scores one predictions file")
        self.predictions = PREDICTIONS.empty_table() if predictions is None else predictions
        self.runs, self.strict, self.allow_missing, self.where = list(runs), strict, allow_missing, where
        self.found = _Found()
        self.scores: dict[int, list[ScenarioScore]] = {run: [] for run in self.runs}
        self.n_missing: dict[int, int] = dict.fromkeys(self.runs, 0)
        self.n_scenarios = 0

    def __enter__(self) -> BatchScorer:
        self._spill = tempfile.TemporaryDirectory(prefix="apor-score-")
        self.con = duckdb.connect(config={"memory_limit": DUCKDB_MEMORY, "temp_directory": self._spill.name})
        self.con.execute("SET enable_progress_bar = false")  # a long query would draw one on the terminal
        self.con.register("preds", self.predictions)
        self.con.register("runs", pa.table({"run": pa.array(self.runs, pa.int64())}))
        self.con.execute("CREATE TEMP TABLE known (sid VARCHAR)")
        return self

    def __exit__(self, *exc_info) -> None:
        self.con.close()
        self._spill.cleanup()

    def score(self, split: str, batch: pa.Table, fresh: pa.Table | None = None) -> None:
        """Score every run on one batch of scenarios (SCENARIO_COLUMNS of one split's file)."""
        con, first = self.con, self.n_scenarios
        con.register("batch", batch.select(list(SCENARIO_COLUMNS)).append_column(
            "ord", pa.array(np.arange(first, first + batch.num_rows))))
        con.register("fresh", PREDICTIONS.empty_table() if fresh is None else fresh)
        _run(con, _EXPLODE, {"split": split})
        self.n_scenarios += batch.num_rows
        _run(con, _CHECK if self.strict else _ANSWERS)
        for run, n in con.execute("SELECT run, count(*) FROM missing GROUP BY run").fetchall():
            self.n_missing[run] += n
        if self.strict:
            _batch_problems(con, self.found, self.allow_missing)
        if not self.found.counts:  # once a file is refused, the rest is only checked
            for run, score in _scores(con, _Batch.of(split, first, batch)):
                self.scores[run].append(score)
        con.unregister("batch")
        con.unregister("fresh")

    def finish(self) -> dict[int, ColumnarScores]:
        """run -> its scores (strict: sorted by id; else in file order) and counts."""
        twice = self.con.execute("SELECT sid FROM known GROUP BY sid HAVING count(*) > 1 ORDER BY sid LIMIT 1").fetchone()
        if twice:
            raise InputError(self.where, "scenario_id", f"scenario {quoted(twice[0])} appears twice")
        if self.strict:
            _file_problems(self.con, self.found)
            for scores in self.scores.values():
                scores.sort(key=lambda s: s.scenario_id)
        problems = self.found.problems()
        return {run: ColumnarScores([] if problems else self.scores[run], self.n_missing[run], self.n_scenarios, problems)
                for run in self.runs}


def score_batches(
    batches: Iterable[tuple[str, pa.Table]],
    predictions: pa.Table,
    *,
    strict: bool,
    allow_missing: bool = False,
    where: str = "<scenarios>",
) -> ColumnarScores:
    """Score one run's `predictions` (PREDICTIONS, run 0) against the scenarios of `batches`
    ((split, SCENARIO_COLUMNS table) pairs), as BatchScorer says."""
    with BatchScorer(predictions, [0], strict=strict, allow_missing=allow_missing, where=where) as scorer:
        for split, batch in batches:
            scorer.score(split, batch)
        return scorer.finish()[0]
