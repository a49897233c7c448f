"""The paper's evaluation at paper scale against the rule-following simulated users (issue 18).

Measures every registered model (random, majority, pem, cslm, cslm-json, tidybot-random,
apricot-ni, apollo, apollo-live) over seeds 42-46 with `apor eval` as a user runs it, and prints
report.md's Table III (overall and per profile), Table IV, PARSEC's metrics and the seen / unseen
accuracy. All on 127.0.0.1, in a temporary copy of the project (so the response cache starts empty
and nothing in the checkout is written):

1. the dataset: configs/apor.yaml (900 arrangements of up to 20 objects, every scenario) generated
   with `apor run`'s code against tests/support/simulated_users.py's rule-following users (about 15-30 s),
   or an existing one given with --dataset (validated first, never written);
2. the eval endpoint: tests/support/codeform_users.py's rule-following user, which answers the code-form
   prompts of cslm, tidybot-random and apricot-ni (and so apollo, which takes cslm's fixed
   answers). cslm-json and apollo-live send JSON-schema prompts, which that server answers with
   the fault server's random schema-valid answers: their figures measure the pipeline on noise,
   not a model against a user (the printed report says so);
3. `apor eval` with configs/eval.yaml's settings, all nine models, seeds 42-46, into a temporary
   folder (or --out); the code-form models read PARSEC's prompt texts from --parsec PATH (a
   checkout of kartikvrama/parsec at the pinned commit), else as `apor eval` finds them
   (APOR_PARSEC_DIR, the clone in the user's cache, else a one-time clone).

Time: dominated by the LLM models' requests (about 50,000, all to the one local server) and PEM's
five trainings. On a 2-core machine shared with other jobs (load average 3-8): generating the
dataset about 15 s, the eval of all 900 targets (3,672 clean and 1,872 corrupted scenarios of the
reduced variant) 17 minutes, --limit 90 about 2.6 minutes, --limit 9 about 20 s. --limit N
evaluates only the first N target arrangements (profile-interleaved).

    .venv/bin/python bench/eval_simulated.py [--limit N] [--dataset DIR] [--out DIR] [--parsec PATH]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.codeform_users import codeform_server  # noqa: E402
from support.project_copy import copy_project  # noqa: E402
from support.simulated_users import faithful_server  # noqa: E402

from apor.config import load_config  # noqa: E402
from apor.runner import run_all  # noqa: E402
from apor.yamlfile import read_yaml  # noqa: E402

MODELS = ("random", "majority", "pem", "cslm", "cslm-json", "tidybot-random", "apricot-ni", "apollo", "apollo-live")
USER_ANSWERED = ("cslm", "tidybot-random", "apricot-ni", "apollo")  # their prompts reach the rule-following user
NOISE_ANSWERED = ("cslm-json", "apollo-live")  # JSON-schema prompts: random schema-valid answers
SEEDS = "42-46"
# The report's sections printed, by the start of their heading.
SECTIONS = ("Table III", "Table IV", "PARSEC", "Objects seen and unseen")


def apor(*args: str, env: dict[str, str] | None = None) -> None:
    """`apor ARGS` as a user runs it (the venv's interpreter); a failure stops the bench."""
    subprocess.run([sys.executable, "-m", "apor", *args], check=True, env=env)


def generate_dataset(project: Path) -> Path:
    """The paper-scale dataset of configs/apor.yaml, answered by the rule-following users."""
    config_path = project / "configs/apor.yaml"
    with faithful_server() as server:
        # run_all reads the endpoint from the environment; the eval subprocess gets its own.
        os.environ.update(APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        os.environ.pop("APOR_LLM_API_KEY", None)
        started = time.perf_counter()
        dataset = run_all(load_config(config_path), progress=False).path
    print(f"dataset generated against the rule-following users in {time.perf_counter() - started:.1f} s: {dataset}")
    return dataset


def eval_config(project: Path) -> Path:
    """A copy of configs/eval.yaml with every model, seeds 42-46, the temporary project's preset."""
    text = (ROOT / "configs/eval.yaml").read_text()
    text = re.sub(r"^models: .*$", f"models: [{', '.join(MODELS)}]", text, count=1, flags=re.M)
    text = re.sub(r"^seeds: .*$", "seeds: [42, 43, 44, 45, 46]", text, count=1, flags=re.M)
    text = re.sub(r"^generation_config: .*$", f"generation_config: {project / 'configs/apor.yaml'}", text, count=1, flags=re.M)
    path = project / "configs/eval-simulated.yaml"
    path.write_text(text)
    config = read_yaml(path)
    assert list(config["models"]) == list(MODELS) and config["generation_config"] == str(project / "configs/apor.yaml")
    return path


def sections(report: str) -> str:
    """The report's headed sections whose heading starts with one of SECTIONS (after '## ')."""
    parts = re.split(r"(?m)^(?=## )", report)
    return "\n".join(p.rstrip() + "\n" for p in parts if p.startswith("## ") and p[3:].startswith(SECTIONS))


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=int, default=None, help="only the first N target arrangements")
    parser.add_argument("--dataset", type=Path, default=None, help="an existing dataset (validated, not written)")
    parser.add_argument("--out", type=Path, default=None, help="the eval folder (default: a temporary one)")
    parser.add_argument("--parsec", type=Path, default=None, help="a checkout of PARSEC's code (default: apor eval's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="apor-eval-simulated-") as tmp:
        project = copy_project(Path(tmp) / "project")
        preset = project / "configs/apor.yaml"
        preset.write_text(preset.read_text() + "llm:\n  dialect: json_schema\n")  # preset has no llm: section
        if args.dataset is None:
            dataset = generate_dataset(project)
        else:
            dataset = args.dataset.resolve()
            apor("validate", str(dataset))
        out = (args.out or Path(tmp) / "apor.eval").resolve()
        config = eval_config(project)
        flags = ["--limit", str(args.limit)] if args.limit else []
        flags += ["--parsec", str(args.parsec.resolve())] if args.parsec else []
        print(f"load average before the eval: {load_average()} ({os.cpu_count()} cores)")
        with codeform_server() as server:
            env = {**os.environ, "APOR_EVAL_LLM_URL": server.url, "APOR_EVAL_LLM_MODEL": server.model}
            env.pop("APOR_LLM_API_KEY", None)
            started = time.perf_counter()
            apor("eval", "--dataset", str(dataset), "--config", str(config), "--seeds", SEEDS,
                 "--out", str(out), "--no-progress", *flags, env=env)
            wall = time.perf_counter() - started
        print(f"\napor eval: {len(MODELS)} models x seeds {SEEDS}, limit {args.limit or 'none (every target)'}: "
              f"{wall / 60:.1f} min wall; load average after: {load_average()}")
        print(f"answered by the rule-following code-form user: {', '.join(USER_ANSWERED)}; "
              f"by random schema-valid answers (no user): {', '.join(NOISE_ANSWERED)}; no LLM: random, majority, pem\n")
        print(sections((out / "report.md").read_text()))


if __name__ == "__main__":
    main()
