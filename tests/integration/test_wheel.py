"""`pip install` gives a working product: a wheel built from the clone, installed into a fresh
venv, runs every command from a folder outside the clone (`apor init`, then a mini run against
the test server, validation, scoring, evaluation).

The wheel is built from a copy of the checkout (its .git included) holding files git does not
track, in profiles/, view/static/ and an earlier build's folder: they must not be in the wheel
(setup.py, the build hook).
The fresh venv gets the wheel only (`--no-deps`); its dependencies come from the test's own
venv, added to the fresh venv's path by a .pth file (plain directories: the test venv's
editable `apor` is not activated, so the one imported is the wheel's). Nothing is downloaded
beyond the build backend pip already cached. The wheel is built once per test session.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from support.dataset_fixtures import goal_predictions
from support.fault_server import FaultServer
from support.project_copy import ROOT

from apor.bundled import INPUT_DIRS

pytestmark = pytest.mark.timeout(900)


#: Files a checkout may hold that nobody committed: a draft profile, a stray file among the viewer's,
#: and one an earlier build left in setuptools' build folder (the wheel is made from that folder).
UNTRACKED = ("profiles/zz-draft.yaml", "pipeline/apor/view/static/scratch.js", "build/lib/apor/_inputs/profiles/zz-old.yaml")


def git_tracked(folder: str) -> list[str]:
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--", folder], capture_output=True, check=True)
    return sorted(name for name in listed.stdout.decode().split("\0") if name)


@pytest.fixture(scope="session")
def checkout(tmp_path_factory) -> Path:
    """A copy of this checkout as it is (uncommitted changes and .git included, build products
    not) with the UNTRACKED files added."""
    copy = tmp_path_factory.mktemp("checkout") / "apor"
    shutil.copytree(ROOT, copy, symlinks=True, ignore=shutil.ignore_patterns(
        ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "datasets"))
    for name in UNTRACKED:
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_text("# not committed\n")
    return copy


@pytest.fixture(scope="session")
def wheel(checkout, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "--wheel-dir", str(out), str(checkout)],
        capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    [path] = out.glob("apor-*.whl")
    return path


@pytest.fixture(scope="session")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv holding the wheel; returns its bin/ folder."""
    root = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True, timeout=120)
    python = root / "bin" / "python"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "--quiet", str(wheel)],
        capture_output=True, text=True, timeout=300, env=outside_env(),
    )
    assert install.returncode == 0, install.stderr[-3000:]
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True, env=outside_env(),
    ).stdout.strip()
    Path(site, "_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return root / "bin"


def outside_env(**env: str) -> dict[str, str]:
    """This environment without what could point back into the clone or at a real endpoint."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("APOR_", "OPENAI_", "PYTHON"))} | env


def run(bin_dir: Path, *args: str, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(bin_dir / "apor"), *args], capture_output=True, text=True, cwd=cwd, env=outside_env(**env), timeout=600)


def test_the_wheel_holds_the_inputs_git_tracks_and_the_license(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for name in INPUT_DIRS:
        assert sorted(n.removeprefix("apor/_inputs/") for n in names if n.startswith(f"apor/_inputs/{name}/")) == git_tracked(name)
    static = "pipeline/apor/view/static/"
    assert sorted(n for n in names if n.startswith("apor/view/static/")) == [
        "apor/" + f.removeprefix("pipeline/apor/") for f in git_tracked(static)
    ]
    assert not any(Path(n).name in {Path(u).name for u in UNTRACKED} for n in names)
    assert "setup.py" not in names  # the build hook is not part of the package
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    metadata = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: MIT" in metadata and "Classifier: Programming Language :: Python :: 3.11" in metadata


def test_every_command_works_from_the_installed_wheel(venv, tmp_path):
    imported = subprocess.run([str(venv / "python"), "-c", "import apor; print(apor.__file__)"],
                              capture_output=True, text=True, cwd=tmp_path, env=outside_env(), check=True).stdout.strip()
    assert Path(imported).is_relative_to(venv.parent), "the wheel's apor must be the one imported"
    version = run(venv, "--version", cwd=tmp_path)
    assert version.returncode == 0 and version.stdout.startswith("apor ")

    bare = tmp_path / "bare"  # no init: the bundled presets and inputs
    bare.mkdir()
    checked = run(venv, "validate-inputs", "--config", "mini", cwd=bare)
    assert checked.returncode == 0 and checked.stdout.startswith("ok: "), checked.stderr

    work = tmp_path / "work"
    init = run(venv, "init", str(work), cwd=tmp_path)
    assert init.returncode == 0, init.stderr
    assert run(venv, "schemas", "--check", cwd=work).returncode == 0
    mini = work / "configs" / "mini.yaml"
    mini.write_text(mini.read_text().replace("llm:\n", "llm:\n  backoff_base_s: 0.01\n  backoff_max_s: 0.05\n"))
    with FaultServer() as server:
        env = {"APOR_LLM_URL": server.url, "APOR_LLM_MODEL": server.model}
        done = run(venv, "-v", "run", "--config", "configs/mini.yaml", cwd=work, **env)
        assert done.returncode == 0, done.stderr[-3000:]
        assert "chosen: json_schema" in done.stderr  # -v logs the dialect choice
        probe = run(venv, "llm", "probe", "--config", "configs/mini.yaml", cwd=work, **env)
        assert probe.returncode == 0, probe.stderr
    dataset = work / "datasets" / "apor-mini"
    assert json.loads((dataset / "manifest.json").read_text())["versions"]["apor"] == version.stdout.split()[1]
    valid = run(venv, "validate", "datasets/apor-mini", cwd=work)
    assert valid.returncode == 0, valid.stdout[-3000:]

    goal_predictions(dataset).to_csv(work / "perfect.csv", index=False)
    scored = run(venv, "score", "perfect.csv", "--dataset", "datasets/apor-mini", cwd=work)
    assert scored.returncode == 0 and "1.000" in scored.stdout, scored.stderr
    evaluated = run(venv, "eval", "--dataset", "datasets/apor-mini", "--models", "pem", "--seeds", "42", "--no-progress", cwd=work)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert (work / "datasets" / "apor-mini.eval" / "report.md").is_file()
