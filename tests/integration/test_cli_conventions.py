"""The command line's conventions: --version, -v / -q logging, exit codes by error type, the
endpoint variables (APOR_LLM_* first, then OPENAI_*), bundled presets and `apor init`."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support.project_copy import ROOT

from apor.bundled import INPUT_DIRS, preset_names
from apor.cli import EXIT_CODES, exit_code
from apor.config import load_config, load_run_config
from apor.errors import AporError, DataInvalid, InputError
from apor.eval.score import InvalidPredictionsError, Problem
from apor.llm.errors import EmbeddedServerError, EndpointDown, EndpointSettingError, TransportError

LLM_VARIABLES = ("APOR_LLM_URL", "APOR_LLM_API_KEY", "APOR_LLM_MODEL", "OPENAI_BASE_URL", "OPENAI_API_KEY")


def apor(*args: str, cwd: Path | None = None, **env: str) -> subprocess.CompletedProcess:
    clean = {k: v for k, v in os.environ.items() if k not in LLM_VARIABLES}
    return subprocess.run(
        [sys.executable, "-m", "apor", *args], capture_output=True, text=True, cwd=cwd, env=clean | env, timeout=120
    )


@pytest.fixture
def llm_env(monkeypatch):
    for name in LLM_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_version():
    run = apor("--version")
    assert run.returncode == 0
    assert run.stdout.strip() == f"apor {importlib.metadata.version('apor')}"


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (DataInvalid("a dataset with violations"), 1),
        (InvalidPredictionsError("p.csv", [Problem("unknown scenario", 1, ("row 1",))]), 1),
        (InputError("configs/x.yaml", "seed", "not an integer"), 2),
        (AporError("anything else expected"), 2),
        (TransportError("one request failed"), 2),
        (EndpointSettingError("APOR_LLM_URL entry 'gpu-box' is not an http(s) URL"), 2),
        (EndpointDown("the server is down"), 3),
        (EmbeddedServerError("the embedded LLM's engine, xllamacpp, is not installed"), 3),
    ],
)
def test_exit_code_of_each_error_type(error, code):
    assert exit_code(error) == code


def test_every_exit_code_is_documented():
    codes = [code for _, code in EXIT_CODES]
    assert set(codes) == {1, 2, 3}
    page = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    for code in (0, 1, 2, 3):
        assert f"| {code} |" in page, f"exit code {code} is not in the table of docs/cli.md"


def test_usage_errors_exit_2_and_invalid_data_exits_1(tmp_path):
    assert apor("run", "--no-such-option").returncode == 2
    assert apor("validate-inputs", "--config", str(tmp_path / "missing.yaml")).returncode == 2
    (tmp_path / "empty").mkdir()
    invalid = apor("validate", str(tmp_path / "empty"))
    assert invalid.returncode == 1 and "violation" in invalid.stderr


def test_verbose_shows_the_dialect_choice_and_quiet_hides_logs(fault_server):
    server = fault_server()
    env = {"APOR_LLM_URL": server.url, "APOR_LLM_MODEL": server.model}
    config = str(ROOT / "configs/mini.yaml")
    verbose = apor("-v", "llm", "probe", "--config", config, **env)
    assert verbose.returncode == 0, verbose.stderr
    assert "chosen: json_schema" in verbose.stdout  # the report itself
    assert "LLM   chosen: json_schema" in verbose.stderr  # and the log line, shown at -v
    default = apor("llm", "probe", "--config", config, **env)
    assert default.returncode == 0 and "chosen:" not in default.stderr
    quiet = apor("-q", "llm", "probe", "--config", config, **env)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert apor("-q", "-v", "llm", "probe", "--config", config, **env).returncode == 2


def test_unreachable_endpoint_exits_3(closed_port_url):
    run = apor("llm", "probe", "--config", str(ROOT / "configs/mini.yaml"), APOR_LLM_URL=closed_port_url, APOR_LLM_MODEL="m")
    assert run.returncode == 3, run.stderr
    assert "Traceback" not in run.stderr


def test_openai_variables_are_the_fallback(llm_env):
    mini = ROOT / "configs/mini.yaml"
    llm_env.setenv("OPENAI_BASE_URL", "http://openai-compatible:8000/v1/")
    llm_env.setenv("OPENAI_API_KEY", "sk-openai")
    settings = load_config(mini).llm
    assert settings.base_urls == ["http://openai-compatible:8000/v1"] and settings.api_key == "sk-openai"
    llm_env.setenv("APOR_LLM_URL", "http://a:1,http://b:2")
    llm_env.setenv("APOR_LLM_API_KEY", "sk-apor")
    settings = load_config(mini).llm
    assert settings.base_urls == ["http://a:1", "http://b:2"] and settings.api_key == "sk-apor"


def test_openai_api_key_reaches_the_server(fault_server, llm_env):
    server = fault_server(api_key="sk-only-openai")
    llm_env.setenv("OPENAI_API_KEY", "sk-only-openai")
    run = apor("llm", "probe", "--config", str(ROOT / "configs/mini.yaml"), APOR_LLM_URL=server.url,
               APOR_LLM_MODEL=server.model, OPENAI_API_KEY="sk-only-openai")
    assert run.returncode == 0, run.stderr
    assert server.stats.auth_headers["Bearer sk-only-openai"] > 0


def test_system_role_joins_the_config_hash_only_when_not_the_default(tmp_path):
    mini = (ROOT / "configs/mini.yaml").read_text(encoding="utf-8")
    default = load_config(ROOT / "configs/mini.yaml")
    assert "system_role" not in default.canonical_json()  # hashes of datasets made before the setting hold
    keep = tmp_path / "configs" / "keep.yaml"
    keep.parent.mkdir()
    keep.write_text(mini.replace("llm:\n", "llm:\n  system_role: keep\n"), encoding="utf-8")
    kept = load_config(keep)
    assert kept.llm.system_role == "keep" and '"system_role":"keep"' in kept.canonical_json()
    assert kept.config_hash() != default.config_hash()
    bad = tmp_path / "configs" / "bad.yaml"
    bad.write_text(mini.replace("llm:\n", "llm:\n  system_role: drop\n"), encoding="utf-8")
    with pytest.raises(InputError, match="llm.system_role"):
        load_config(bad)


# ------------------------------------------------------------------ bundled presets, apor init


def test_bundled_presets_are_the_clones_own():
    assert preset_names() == sorted(p.stem for p in (ROOT / "configs").glob("*.yaml") if p.stem != "eval")


def test_the_bundled_eval_config_is_not_a_run_preset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert "eval" not in preset_names()
    with pytest.raises(InputError, match=r"eval.yaml is an eval config \(`apor eval --config configs/eval.yaml`\), not a run preset; bundled presets"):
        load_run_config("eval")
    run = apor("run", "--config", "eval.yaml", cwd=tmp_path)
    assert run.returncode == 2 and "not a run preset" in run.stderr and "Traceback" not in run.stderr


def test_default_config_outside_a_clone_is_the_bundled_preset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = load_run_config(None)
    assert config.name == yaml.safe_load((ROOT / "configs/apor.yaml").read_text())["name"]
    assert config.path("profiles").resolve() == (ROOT / "profiles").resolve()  # inputs: the bundled ones
    assert config.dataset_dir == tmp_path / "datasets" / config.name  # outputs: here
    assert config.path("cache").is_relative_to(tmp_path)
    assert load_run_config("mini").name == "apor-mini"
    with pytest.raises(InputError, match=f"bundled presets: {', '.join(preset_names())}"):
        load_run_config("nano")


def test_init_copies_the_inputs_and_never_overwrites(tmp_path):
    work = tmp_path / "work"
    run = apor("init", str(work))
    assert run.returncode == 0, run.stderr
    for name in INPUT_DIRS:
        ours = sorted(p.relative_to(ROOT / name) for p in (ROOT / name).rglob("*") if "__pycache__" not in p.parts)
        assert sorted(p.relative_to(work / name) for p in (work / name).rglob("*")) == ours
        assert not (work / name).is_symlink()
    config = load_run_config(work / "configs/mini.yaml")
    assert config.root == work.resolve() and config.dataset_dir == work.resolve() / "datasets/apor-mini"
    profile = work / "profiles" / "room.yaml"
    profile.write_text(profile.read_text() + "\n# edited\n")
    again = apor("init", str(work))
    assert again.returncode == 2 and "already exists" in again.stderr
    assert profile.read_text().endswith("# edited\n")
