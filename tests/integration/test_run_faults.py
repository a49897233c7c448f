"""Process-level faults around a real `apor run` against the fault server (issue 8, items 2, 11,
12): a second run of the same config while the first is live, SIGTERM in the middle of a write,
a read-only and a full disk. Real subprocesses, real signals, real file systems."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apor.checks.dataset import validate_dataset
from apor.config import load_config
from support.dataset_fixtures import write_dataset
from support.fault_server import FaultConfig, FaultServer
from support.project_copy import copy_project
from integration.test_pipeline import with_fast_retries

PAUSED = str(Path(__file__).resolve().parents[1] / "support" / "paused_apor.py")


@pytest.fixture
def project(tmp_path: Path) -> Path:
    project = copy_project(tmp_path / "project")
    with_fast_retries(project, dialect="json_schema")  # no probe requests
    return project


@pytest.fixture
def server():
    with FaultServer(FaultConfig()) as server:
        yield server


def _env(server: FaultServer) -> dict[str, str]:
    env = dict(os.environ, APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
    env.pop("APOR_LLM_API_KEY", None)
    return env


def _apor(project: Path, server: FaultServer, *args: str, command: str = "run") -> subprocess.CompletedProcess:
    extra = ("--no-progress",) if command == "run" else ()
    return subprocess.run(
        [sys.executable, "-m", "apor", command, "--config", str(project / "configs/mini.yaml"), *extra, *args],
        env=_env(server), capture_output=True, text=True, timeout=600,
    )


def _paused(project: Path, server: FaultServer, marker: Path, stem: str, command: str = "run") -> subprocess.Popen:
    extra = ["--no-progress"] if command == "run" else []
    return subprocess.Popen(
        [sys.executable, PAUSED, str(marker), stem, command, "--config", str(project / "configs/mini.yaml"), *extra],
        env=_env(server), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_for(marker: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 300
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run never reached its stop"
        time.sleep(0.02)


def _leftovers(datasets: Path) -> list[str]:
    """Temporary files and folders anywhere under datasets/ (the lock file is not one)."""
    return sorted(
        p.relative_to(datasets).as_posix() for p in datasets.rglob("*")
        if p.name.endswith(".tmp") or ".new-" in p.name or ".old-" in p.name
    )


def test_a_second_run_of_a_live_config_refuses_and_the_first_completes(project, server, tmp_path):
    marker = tmp_path / "first-is-exporting"
    first = _paused(project, server, marker, "clean.parquet")
    _wait_for(marker, first)  # the first run is in its export, its .apor-mini.new-* folder live
    datasets = load_config(project / "configs/mini.yaml").dataset_dir.parent
    assert any(".apor-mini.new-" in p.name for p in datasets.iterdir())
    sent = server.stats.completions

    second = _apor(project, server)
    assert second.returncode == 2, second.stderr
    assert "in use by another apor process" in second.stderr and f"pid {first.pid}" in second.stderr
    assert "Traceback" not in second.stderr
    assert server.stats.completions == sent, "the second run must refuse before asking anything"
    reduce = _apor(project, server, command="reduce")  # a standalone stage waits its turn too
    assert reduce.returncode == 2 and "in use" in reduce.stderr, reduce.stderr

    first.send_signal(signal.SIGUSR1)
    out, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-3000:]
    assert validate_dataset(datasets / "apor-mini") == []
    assert _leftovers(datasets) == []
    again = _apor(project, server)  # the lock went with the first run
    assert again.returncode == 0, again.stderr[-3000:]


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "Ctrl-C"])
@pytest.mark.parametrize("command, stem", [("run", "clean.parquet"), ("reduce", "reduced40.parquet")])
def test_a_stop_mid_write_cleans_up_says_what_it_kept_and_exits_with_the_shells_code(project, server, tmp_path, command,
                                                                                      stem, stop):
    config = load_config(project / "configs/mini.yaml")
    if command == "reduce":
        assert _apor(project, server).returncode == 0
    before = sorted(p.relative_to(config.dataset_dir).as_posix() for p in config.dataset_dir.rglob("*")) \
        if config.dataset_dir.exists() else None
    marker = tmp_path / "stopped"
    proc = _paused(project, server, marker, stem, command)
    _wait_for(marker, proc)
    datasets = config.dataset_dir.parent
    assert any(p.name.endswith(".tmp") for p in datasets.rglob("*")), "the stop is not inside a write"

    proc.send_signal(stop)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + stop and "Traceback" not in err, err[-3000:]  # 143, 130
    assert err.splitlines()[-1] == (  # one line says what was kept
        f"stopped: nothing half-written is left; {config.dataset_dir} is as it was or complete (a dataset is "
        f"replaced whole), and the LLM answers received are kept in {config.path('cache')}: the same command "
        "resumes from them")
    assert _leftovers(datasets) == []
    if before is None:
        assert not config.dataset_dir.exists()
    else:  # the previous dataset is untouched
        assert sorted(p.relative_to(config.dataset_dir).as_posix() for p in config.dataset_dir.rglob("*")) == before
        assert validate_dataset(config.dataset_dir) == []


# ---------------------------------------------------------------- disks that refuse writes


def _read_only(folder: Path):
    """Make `folder` refuse new files, for root too (chattr +i), else by its mode."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)]).returncode != 0:
            pytest.skip("running as root without chattr +i: cannot make a folder read-only")
        return lambda: subprocess.run(["chattr", "-i", str(folder)], check=True)
    folder.chmod(0o555)
    return lambda: folder.chmod(0o755)


@pytest.mark.parametrize("where", ["datasets", "cache"])
def test_a_read_only_folder_stops_the_run_before_any_request(project, server, where):
    mini = project / "configs/mini.yaml"
    mini.write_text(mini.read_text() + "paths:\n  cache: cache/responses.sqlite\n")
    folder = project / where
    folder.mkdir()
    undo = _read_only(folder)
    try:
        run = _apor(project, server)
    finally:
        undo()
    assert run.returncode == 2, run.stderr[-3000:]
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert str(folder) in run.stderr
    assert server.stats.completions == 0


def _unshare_available() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-rm", "true"], capture_output=True).returncode == 0


def _in_small_tmpfs(datasets: Path, size_kib: int, commands: str, server: FaultServer) -> subprocess.CompletedProcess:
    """Run shell `commands` with `datasets` on a fresh tmpfs of `size_kib` (a private mount
    namespace, so nothing outside sees it), then list what is left half-written in it."""
    if not _unshare_available():
        pytest.skip("needs `unshare -rm` to mount a small tmpfs")
    script = (
        f"mount -t tmpfs -o size={size_kib}k tmpfs {datasets} || exit 99\n{commands}\ncode=$?\n"
        f"find {datasets} -name '*.tmp' -o -name '.apor-mini.new-*' -o -name '.apor-mini.old-*'\nexit $code\n"
    )
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], env=_env(server), capture_output=True, text=True,
                          timeout=600)


@pytest.fixture
def disk_project(project: Path) -> Path:
    (project / "datasets").mkdir()
    mini = project / "configs/mini.yaml"  # the cache stays off the small disk
    mini.write_text(mini.read_text() + f"paths:\n  cache: {project / 'cache/responses.sqlite'}\n")
    return project


def test_a_disk_too_full_to_start_stops_before_any_request(disk_project, server):
    mini = disk_project / "configs/mini.yaml"
    run = _in_small_tmpfs(disk_project / "datasets", 512, f"{sys.executable} -m apor run --config {mini} --no-progress",
                          server)
    assert run.returncode == 2, run.stderr[-3000:]
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "No space left on device" in run.stderr and str(disk_project / "datasets") in run.stderr
    assert run.stdout.strip() == "", f"left behind: {run.stdout}"
    assert server.stats.completions == 0


def test_a_disk_that_fills_during_the_export_is_one_line_and_leaves_nothing_half_written(disk_project, server, tmp_path):
    """The run stops inside its export; the disk is then filled to the last byte; the run goes on."""
    mini, datasets, marker = disk_project / "configs/mini.yaml", disk_project / "datasets", tmp_path / "stopped"
    commands = (
        f"{sys.executable} {PAUSED} {marker} clean.parquet run --config {mini} --no-progress 2> {tmp_path / 'err'} &\n"
        f"pid=$!\nwhile [ ! -e {marker} ]; do kill -0 $pid || break; sleep 0.05; done\n"
        f"dd if=/dev/zero of={datasets / 'filler'} bs=64k 2>/dev/null\n"
        f"kill -USR1 $pid\nwait $pid"
    )
    run = _in_small_tmpfs(datasets, 4096, commands, server)
    err = (tmp_path / "err").read_text()
    assert marker.exists(), err[-3000:]
    assert run.returncode == 2, err[-3000:]
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "No space left on device" in err and ".apor-mini.new-" in err
    assert run.stdout.strip() == "", f"left behind: {run.stdout}"


def test_a_stopped_eval_says_its_folder_is_as_it_was(tmp_path):
    """Ctrl-C while `apor eval` writes its first file: the new folder holds nothing of the run,
    and the one line says why (the folder is written only once every model has answered)."""
    dataset = write_dataset(tmp_path).path
    out, marker = tmp_path / "out", tmp_path / "stopped"
    proc = subprocess.Popen(
        [sys.executable, PAUSED, str(marker), "metrics", "eval", "--dataset", str(dataset), "--models", "majority",
         "--seeds", "42", "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    _wait_for(marker, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert err.splitlines()[-1] == (f"stopped: apor eval writes {out} only once every model has answered, so a stop "
                                    "before that leaves it as it was")
    assert [p.name for p in out.rglob("*")] == []
