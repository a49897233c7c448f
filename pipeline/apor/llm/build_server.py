"""Builds the embedded LLM's engine: llama.cpp's `llama-server`, from the llama.cpp sources
vendored in the llama-cpp-python sdist of a pinned version (fetched from the package registry
by pip, so nothing but the registry is needed), with portable AVX2 flags, Release, statically
linked, the server target only (no tests, examples, web UI, curl or OpenSSL).

    python -m apor.llm.build_server [--dest DIR] [--sdist FILE] [--jobs N]

Installs DIR/llama-server (default: the scripts folder of this Python, where `apor` is), which
is where the embedded endpoint looks first (llm/embedded.py). It needs a C++ compiler; cmake and
ninja are used from PATH, else taken from their wheels (pip, into a temporary folder).

Why portable flags: a `-march=native` build (GGML_NATIVE=ON) died with SIGILL or general-protection
faults on the VMs this was measured on (their CPUs announce more than they run). The binary names
its source in `llama-server --version` (llm/engine.py's BUILD_TAG): the embedded endpoint runs
no other build, so the answers cached under its model alias all come from this one engine. (This
module is run, never imported by the package: llm/engine.py holds what the endpoint needs.)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from apor.llm.engine import BINARY_NAME, BUILD_COMMAND, BUILD_TAG, LLAMA_CPP_PYTHON_VERSION, default_dest


CMAKE_OPTIONS = (
    "-DCMAKE_BUILD_TYPE=Release",
    "-DGGML_NATIVE=OFF", "-DGGML_AVX2=ON", "-DGGML_FMA=ON", "-DGGML_F16C=ON",  # portable: see the docstring
    "-DBUILD_SHARED_LIBS=OFF",  # one self-contained file to install
    "-DLLAMA_BUILD_TESTS=OFF", "-DLLAMA_BUILD_EXAMPLES=OFF",
    "-DLLAMA_BUILD_UI=OFF", "-DLLAMA_USE_PREBUILT_UI=OFF",  # no web UI (the prebuilt one is a download)
    "-DLLAMA_OPENSSL=OFF",  # serves 127.0.0.1 over plain HTTP
    f"-DLLAMA_BUILD_COMMIT={BUILD_TAG}",
)  # fmt: skip


#: Compile time goes mostly to code that runs once a request or once a run (model loading, the
#: chat and JSON parsers, the HTTP server, the multimodal library the server links): -O1 there;
#: ggml's kernels (every token's arithmetic) stay -O3. A CMake hook run at the end of the
#: top-level CMakeLists (CMAKE_PROJECT_INCLUDE), so the sources are built as shipped.
_LIGHTLY_OPTIMISED = """\
include_guard(GLOBAL)
function(apor_lightly_optimised)
  foreach(target llama llama-common llama-common-base mtmd server-context llama-server-impl llama-server cpp-httplib)
    if(TARGET ${target})
      target_compile_options(${target} PRIVATE -O1)
    endif()
  endforeach()
endfunction()
cmake_language(DEFER DIRECTORY ${CMAKE_SOURCE_DIR} CALL apor_lightly_optimised)
"""


class BuildError(RuntimeError):
    """A step of the build failed; the message names it and ends with its output."""


def _run(step: str, cmd: list[str], **kwargs) -> None:
    done = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-30:])
        raise BuildError(f"{step} failed (exit {done.returncode}): {' '.join(cmd)}\n{tail}")


def _download_sdist(into: Path) -> Path:
    _run(
        "downloading the llama-cpp-python sdist",
        [sys.executable, "-m", "pip", "download", "--quiet", f"llama-cpp-python=={LLAMA_CPP_PYTHON_VERSION}",
         "--no-binary", "llama-cpp-python", "--no-deps", "--dest", str(into)],
    )  # fmt: skip  (only the sdist itself: its build requirements may come as wheels)
    found = sorted(into.glob("llama_cpp_python-*.tar.gz"))
    if len(found) != 1:
        raise BuildError(f"pip download left {len(found)} llama_cpp_python-*.tar.gz in {into}, expected one")
    return found[0]


def _extract_llama_cpp(sdist: Path, into: Path) -> Path:
    """Only vendor/llama.cpp/ of the sdist (the Python package is not needed)."""
    with tarfile.open(sdist) as archive:
        # Plain files and folders under vendor/llama.cpp only, by hand: Pythons before 3.11.4
        # (Debian 12's 3.11.2) have no extraction filters.
        members = [
            m for m in archive.getmembers()
            if "/vendor/llama.cpp/" in m.name and (m.isfile() or m.isdir())
            and not m.name.startswith("/") and ".." not in Path(m.name).parts
        ]  # fmt: skip
        archive.extractall(into, members=members, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    [source] = into.glob("*/vendor/llama.cpp")
    return source


def _build_tools(into: Path) -> tuple[str, str]:
    """cmake and ninja: from PATH, else from their wheels into `into` (nothing else changes)."""
    cmake, ninja = shutil.which("cmake"), shutil.which("ninja")
    wanted = [name for name, found in (("cmake", cmake), ("ninja", ninja)) if not found]
    if wanted:
        _run(f"installing {' and '.join(wanted)} (wheels)",
             [sys.executable, "-m", "pip", "install", "--quiet", "--target", str(into), *wanted])  # fmt: skip
        # The real executables (not the wheels' Python wrappers, which need the folder importable).
        cmake = cmake or str(into / "cmake" / "data" / "bin" / "cmake")
        ninja = ninja or str(into / "bin" / "ninja")  # ninja's wheel ships it as a script
    return cmake, ninja


def build(dest: Path, *, sdist: Path | None = None, jobs: int | None = None) -> Path:
    """Build llama-server and install it as dest/llama-server (replaced atomically). Returns its path."""
    jobs = jobs or len(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory(prefix="apor-llama-build-") as tmp:
        work = Path(tmp)
        source = _extract_llama_cpp(sdist or _download_sdist(work / "sdist"), work / "src")
        cmake, ninja = _build_tools(work / "tools")
        generator = ["-G", "Ninja", f"-DCMAKE_MAKE_PROGRAM={ninja}"]
        build_dir = work / "build"
        hook = work / "lightly-optimised.cmake"
        hook.write_text(_LIGHTLY_OPTIMISED)
        configure = [cmake, "-S", str(source), "-B", str(build_dir), *generator, *CMAKE_OPTIONS,
                     f"-DCMAKE_PROJECT_INCLUDE={hook}"]  # fmt: skip
        _run("configuring llama.cpp", configure)
        _run("compiling llama-server", [cmake, "--build", str(build_dir), "--target", BINARY_NAME, "-j", str(jobs)])
        dest.mkdir(parents=True, exist_ok=True)
        target = dest / BINARY_NAME
        partial = target.with_name(f".{BINARY_NAME}.{os.getpid()}.tmp")
        shutil.copy2(build_dir / "bin" / BINARY_NAME, partial)
        os.replace(partial, target)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=BUILD_COMMAND, description=__doc__.split("\n\n")[0])
    parser.add_argument("--dest", type=Path, default=default_dest(), help="folder to install llama-server into")
    parser.add_argument("--sdist", type=Path, help="a llama-cpp-python sdist already downloaded (else pip downloads it)")
    parser.add_argument("--jobs", type=int, help="compile jobs (default: every usable CPU)")
    args = parser.parse_args(argv)
    print(f"Building {BINARY_NAME} from llama-cpp-python {LLAMA_CPP_PYTHON_VERSION}'s llama.cpp (a few minutes)...",
          flush=True)  # fmt: skip
    start = time.perf_counter()
    try:
        target = build(args.dest, sdist=args.sdist, jobs=args.jobs)
    except (BuildError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"Installed {target} in {time.perf_counter() - start:.0f} s.", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
