"""mazebot installs as one package: the data files it reads at run time are package data,
the CLI reports its version, and CI runs exactly the README's test command (and then the
wheel, installed in a fresh venv: ``.ci/run``)."""

from __future__ import annotations

import fnmatch
import subprocess
import tomllib
from importlib import resources
from pathlib import Path

from mazebot.common.config import deploy_path
from tests.helpers import ROOT, mazebot_cmd, python_env


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = text.split("```sh\n")[1:]
    return [b.split("```", 1)[0].strip() for b in blocks]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    test_cmd = next(c for c in _readme_commands() if "pytest" in c)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci, f"README's test command {test_cmd!r} is not a line of .ci/run"


def test_every_file_read_at_run_time_is_package_data() -> None:
    """The pyproject package-data patterns cover deploy/, the robot's URDF and the mazes, so
    a wheel (not only an editable install) has them."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    data = pyproject["package-data"]
    # Each package folder as its files are found below: mazebot/deploy is deploy/.
    dirs = {pkg: (ROOT / pkg.replace(".", "/")).resolve() for pkg in data}

    def covered(pkg: str, path: Path) -> bool:
        rel = path.relative_to(dirs[pkg]).as_posix()
        return any(fnmatch.fnmatch(rel, pat) for pat in data.get(pkg, []))

    needed = {"mazebot.deploy": [p for p in (ROOT / "deploy").rglob("*")
                                 if p.is_file() and p.suffix != ".py"
                                 and "__pycache__" not in p.parts],
              "mazebot.sim": sorted((ROOT / "sim").glob("*.urdf")),
              "mazebot.common": sorted((ROOT / "common" / "mazes").glob("*"))}
    assert needed["mazebot.sim"] and needed["mazebot.common"]
    missing = [str(p.relative_to(ROOT)) for pkg, paths in needed.items() for p in paths
               if not covered(pkg, p)]
    assert not missing, f"not in [tool.setuptools.package-data]: {missing}"


def test_the_installed_package_finds_its_data_through_importlib_resources() -> None:
    for name in ("stack.toml", "bus.toml", "sim.toml", "planner.toml", "zenoh/router.json5"):
        assert deploy_path(name).is_file(), name
    assert any(p.name.endswith(".urdf") for p in resources.files("mazebot.sim").iterdir())


def test_version() -> None:
    out = subprocess.run(mazebot_cmd("--version"), capture_output=True, text=True,
                         env=python_env(), timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("mazebot "), out


def test_every_folder_of_python_files_is_in_the_package() -> None:
    """The wheel's package list is discovered under mazebot/ (pyproject.toml): a source
    folder is in it when mazebot/ links it and every sub-folder holding Python files has an
    ``__init__.py`` (else discovery skips it, and the wheel silently lacks it)."""
    outside = {"tests", "examples", "docs", "build", "runs", "mazebot"}
    linked = {p.name for p in (ROOT / "mazebot").iterdir() if p.is_symlink()}
    for top in sorted(ROOT.iterdir()):
        if not top.is_dir() or top.name.startswith(".") or top.name in outside:
            continue
        if any(top.rglob("*.py")):
            assert top.name in linked, f"{top.name}/ holds Python files but mazebot/ does " \
                                       "not link it"
    for name in linked:
        for folder in (ROOT / name).rglob("*"):
            if folder.is_dir() and "__pycache__" not in folder.parts and \
                    any(folder.glob("*.py")):
                assert (folder / "__init__.py").is_file(), \
                    f"{folder.relative_to(ROOT)} has Python files but no __init__.py"
