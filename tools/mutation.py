"""`make mutation [MODULE=role]`: how often the unit tier fails when the code that computes the
benchmark's figures, or decides its load, is wrong (mutmut, one module at a time).

The modules are named by role (ROLES, the one place that knows their files), so the target follows
them when the package is reorganised. Per role, a work folder build/mutation/<role>/ gets what
mutmut expects: the package under `src/` (a link to pipeline/), tests/, and pyproject.toml with a
[tool.mutmut] section that mutates the role's file only. mutmut copies them to mutants/ and runs
pytest there; the rest of the repository (docs, catalogs, prompts, ...) is linked into mutants/
so the unit tier passes unmutated. The editable install points at pipeline/, so a sentinel plugin
(tools/mutation_sentinel.py) stops every pytest run whose `apor` is not the mutated copy: a run
that tested the original code would report every mutant as a survivor.

Equivalent mutants (no behaviour can reveal them) are listed in tools/equivalent_mutants.txt,
one a line: `<mutant name>  <reason>`. They are shown, and still count as survived.

Exit status: 0 when every module ran (whatever its share), 1 on a setup problem or a run that
did not finish.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT / "tools"
PACKAGE_PARENT = "pipeline"  # the folder that holds the `apor` package (mutmut wants it as src/)
WORK = ROOT / "build" / "mutation"
EQUIVALENT_MUTANTS = TOOLS / "equivalent_mutants.txt"

#: role -> the module's file under the package (apor/...): the only place that names them.
ROLES: dict[str, str] = {
    "metrics": "apor/eval/metrics.py",  # per-scenario metrics
    "parsec-metrics": "apor/eval/parsec_metrics.py",  # PARSEC's metrics
    "parser": "apor/eval/codeform/parse.py",  # the code-form answers' parser
    "abstention": "apor/stages/abstention.py",  # the abstention reduction
    "scenarios": "apor/stages/scenarios.py",  # the scenario builder
    "pem-training": "apor/eval/pem/training_data.py",  # PEM: which scenes train it, how it starts
    "pem-batched": "apor/eval/pem/batched.py",  # PEM: the batched training equations
    "pem-reference": "apor/eval/pem/reference.py",  # PEM: the reference scoring equations
    "limiter": "apor/llm/limiter.py",  # the concurrency limit
}

#: mutmut's verdicts (mutmut.stats.status_by_exit_code), as this report counts them.
KILLED = {"killed", "timeout", "segfault"}
SURVIVED = {"survived", "suspicious"}
NO_TEST = {"no tests"}
SPINNER = "⠋⠙⠹⠸⠼⠴⠦⠧⠇⠏"  # the frames of mutmut's progress line


class MutationError(Exception):
    """The run could not be set up or did not finish: one line for the user."""


@dataclass(frozen=True)
class Tally:
    role: str
    mutants: int
    killed: int
    survived: int
    no_test: int
    equivalent: list[str]  # surviving mutants listed as equivalent (counted as survived)
    survivors: list[str]  # the others, for the work in between
    seconds: float

    @property
    def killed_share(self) -> float:
        return self.killed / self.mutants if self.mutants else 1.0


def module_name(role: str) -> str:
    return ROLES[role].removesuffix(".py").replace("/", ".")


def equivalent_mutants(path: Path = EQUIVALENT_MUTANTS) -> dict[str, str]:
    """mutant name -> reason; a line without a reason is refused (the reason is the point)."""
    listed: dict[str, str] = {}
    if not path.exists():
        return listed
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        name, _, reason = line.strip().partition(" ")
        if not reason.strip():
            raise MutationError(f"{path.relative_to(ROOT)}:{number}: mutant {name} has no reason")
        listed[name] = reason.strip()
    return listed


def prepare(role: str) -> Path:
    """A fresh work folder for `role`, laid out as mutmut expects; its path."""
    work = WORK / role
    shutil.rmtree(work, ignore_errors=True)
    (work / "mutants").mkdir(parents=True)
    (work / "src").symlink_to(ROOT / PACKAGE_PARENT)
    (work / "tests").symlink_to(ROOT / "tests")
    target = f"src/{ROLES[role]}"
    config = (
        "\n[tool.mutmut]\n"
        'source_paths = ["src/apor"]\n'
        f"only_mutate = [{json.dumps(target)}]\n"
        'pytest_add_cli_args = ["-p", "mutation_sentinel", "-p", "no:cacheprovider", "-q"]\n'
        'pytest_add_cli_args_test_selection = ["tests/unit"]\n'
    )
    (work / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text(encoding="utf-8") + config, encoding="utf-8")
    # mutmut copies src/ file by file and skips linked folders: the package's links to the inputs,
    # and the repository's other top-level entries the unit tier reads, are linked here instead.
    inputs = ROOT / PACKAGE_PARENT / "apor" / "_inputs"
    (work / "mutants" / "src" / "apor" / "_inputs").mkdir(parents=True)
    for link in inputs.iterdir():
        (work / "mutants" / "src" / "apor" / "_inputs" / link.name).symlink_to(link.resolve())
    for entry in ROOT.iterdir():
        if entry.name not in {"tests", "pyproject.toml", "build", ".venv", ".git"}:
            (work / "mutants" / entry.name).symlink_to(entry)
    if not (ROOT / PACKAGE_PARENT / ROLES[role]).is_file():
        raise MutationError(f"tools/mutation.py: ROLES[{role!r}] names {ROLES[role]}, which does not exist")
    return work


def run(role: str) -> Tally:
    work = prepare(role)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TOOLS), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    env["APOR_MUTATION_MODULE"] = module_name(role)
    mutmut = Path(sys.executable).with_name("mutmut")
    started = time.monotonic()
    log = work / "mutmut.log"
    with log.open("w", encoding="utf-8") as out:
        finished = subprocess.run([str(mutmut), "run", "--max-children", "1"], cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT)
    seconds = time.monotonic() - started
    if finished.returncode != 0:
        raise MutationError(f"{role}: mutmut stopped (exit {finished.returncode}): {why_stopped(log)} (full log: {log.relative_to(ROOT)})")
    return tally(role, work, seconds)


def why_stopped(log: Path) -> str:
    """The line of mutmut's output that says why: the sentinel's, or else the last one that is not
    its progress spinner."""
    lines = [line.strip() for line in log.read_text(encoding="utf-8", errors="replace").splitlines()]
    sentinel = [line for line in lines if "mutation_sentinel:" in line]
    said = [line for line in lines if line and not any(frame in line for frame in SPINNER)]
    return (sentinel or said or ["(no output)"])[-1]


def tally(role: str, work: Path, seconds: float) -> Tally:
    from mutmut.stats import status_by_exit_code  # mutmut's own table of its verdicts

    meta = work / "mutants" / "src" / (ROLES[role] + ".meta")
    if not meta.is_file():
        raise MutationError(f"{role}: mutmut wrote no results ({meta.relative_to(ROOT)} is missing)")
    verdicts = {k: status_by_exit_code[v] for k, v in json.loads(meta.read_text(encoding="utf-8"))["exit_code_by_key"].items()}
    unfinished = sorted({v for v in verdicts.values() if v not in KILLED | SURVIVED | NO_TEST})
    if unfinished:
        raise MutationError(f"{role}: some mutants were not judged ({', '.join(unfinished)}); run it again")
    equivalent = equivalent_mutants()
    survivors = sorted(k for k, v in verdicts.items() if v in SURVIVED | NO_TEST)
    return Tally(
        role=role,
        mutants=len(verdicts),
        killed=sum(v in KILLED for v in verdicts.values()),
        survived=sum(v in SURVIVED for v in verdicts.values()),
        no_test=sum(v in NO_TEST for v in verdicts.values()),
        equivalent=[k for k in survivors if k in equivalent],
        survivors=[k for k in survivors if k not in equivalent],
        seconds=seconds,
    )


def report(tallies: list[Tally]) -> str:
    rows = ["| module | file | mutants | killed | survived | no test | killed share | minutes |", "|---|---|---|---|---|---|---|---|"]
    for t in tallies:
        rows.append(
            f"| {t.role} | {ROLES[t.role]} | {t.mutants} | {t.killed} | {t.survived} | {t.no_test} "
            f"| {t.killed_share:.0%} | {t.seconds / 60:.1f} |"
        )
    reasons = equivalent_mutants()
    for t in tallies:
        for name in t.equivalent:
            rows.append(f"{t.role}: equivalent (counted as survived): {name}: {reasons[name]}")
        for name in t.survivors:
            rows.append(f"{t.role}: survived: {name} (see it with: cd build/mutation/{t.role} && mutmut show {name})")
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    roles = argv or list(ROLES)
    unknown = [r for r in roles if r not in ROLES]
    if unknown:
        print(f"make mutation: unknown MODULE {unknown[0]!r}; one of: {', '.join(ROLES)}", file=sys.stderr)
        return 1
    tallies = []
    try:
        equivalent_mutants()  # a bad line is refused before a run of minutes
        for role in roles:
            print(f"mutation: {role} ({ROLES[role]}) ...", flush=True)
            tallies.append(run(role))
    except MutationError as error:
        print(f"make mutation: {error}", file=sys.stderr)
        if tallies:
            print(report(tallies))
        return 1
    print(report(tallies))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
