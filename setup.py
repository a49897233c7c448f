"""Build hook only (the project is configured in pyproject.toml): a wheel or sdist built from a
git checkout holds, of the package data, only the files git tracks, so a draft nobody committed
(a profile being written in profiles/, a stray file in view/static/) never ships.

Outside a checkout (a build from the sdist, which this same hook made), or where git cannot be
run, every file the package-data globs match is kept. A tracked file's working-tree content is
what ships, committed or not. Here rather than in a module of its own because setuptools puts
setup.py in every sdist, so a wheel built from the sdist finds its hook.
"""

from __future__ import annotations

import os
import subprocess
from functools import cached_property

from setuptools import setup
from setuptools.command.build_py import build_py


def git_tracked_files(root: str) -> set[str] | None:
    """The real paths of the files git tracks in the checkout whose top folder is `root`, or None
    when `root` is not the top of a checkout (a folder inside another project's) or git is missing."""
    try:
        top = subprocess.run(
            ["git", "-C", root, "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True
        ).stdout.strip()
        if os.path.realpath(top) != os.path.realpath(root):
            return None
        listed = subprocess.run(["git", "-C", top, "ls-files", "-z"], capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    # real paths: the package's _inputs/ are symbolic links to the tracked top-level folders
    return {os.path.realpath(os.path.join(top, name)) for name in os.fsdecode(listed).split("\0") if name}


class GitTrackedBuildPy(build_py):
    """setuptools' build_py, its package data filtered to what git tracks, and what an earlier
    build left in the build folder that this one would not make (a file since deleted, or built
    before this filter) removed: bdist_wheel ships the build folder whole."""

    @cached_property
    def _tracked(self) -> set[str] | None:
        return git_tracked_files(os.getcwd())  # setuptools builds from the project's folder

    def find_data_files(self, package: str, src_dir: str) -> list[str]:
        files = super().find_data_files(package, src_dir)
        if self._tracked is None:
            return files
        return [f for f in files if os.path.realpath(f) in self._tracked]

    def run(self) -> None:
        super().run()
        if not self.editable_mode:  # an editable install builds into a fresh temporary folder
            self._remove_stale_outputs()

    def _remove_stale_outputs(self) -> None:
        made = {os.path.realpath(path) for path in self.get_outputs(include_bytecode=True)}
        for package in {name.split(".")[0] for name in self.packages or ()}:
            for folder, _, names in os.walk(os.path.join(self.build_lib, package)):
                for name in names:
                    if os.path.realpath(os.path.join(folder, name)) not in made:
                        os.remove(os.path.join(folder, name))


setup(cmdclass={"build_py": GitTrackedBuildPy})
