"""Packaging: the built wheel holds every package; version, licence; runs from the root."""

from __future__ import annotations

import configparser
import importlib
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import escort_robot
from escort_robot._source_tree import MAPPED_FOLDERS
from escort_robot.cli import main

ROOT = Path(__file__).resolve().parents[1]
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "runs", "data", "out", "*.egg-info", "__pycache__",
    ".typecheck", ".mypy_cache", ".ruff_cache", ".pytest_cache", "tests", "docs",
)  # fmt: skip


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_packages() -> set[str]:
    """Every folder below a mapped one that holds a .py file, by its installed name."""
    found = set()
    for package, folder in _setuptools()["package-dir"].items():
        for source in (ROOT / folder).rglob("*.py"):
            parts = source.parent.relative_to(ROOT / folder).parts
            if "__pycache__" not in parts:
                found.add(".".join([package, *parts]))
    return found


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    # Built from a clean copy: a build/ folder left in the checkout would keep old files.
    src = tmp_path_factory.mktemp("src") / "escort-robot"
    shutil.copytree(ROOT, src, ignore=_NOT_SOURCE, symlinks=True)
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
    done = subprocess.run([*cmd, "-w", str(out), str(src)], capture_output=True, text=True)
    # Without build isolation the environment's setuptools builds: it needs >= 77.
    assert done.returncode == 0, done.stderr[-3000:]
    (built,) = out.glob("escort_robot-*.whl")
    return zipfile.ZipFile(built)


def test_every_folder_with_python_files_is_in_the_wheel(wheel: zipfile.ZipFile) -> None:
    in_wheel = {
        str(Path(name).parent).replace("/", ".")
        for name in wheel.namelist()
        if name.endswith(".py")
    }
    missing = _source_packages() - in_wheel
    assert not missing, f"not in the wheel: {sorted(missing)}"
    assert "escort_robot.training" in in_wheel  # the one a hand-written list once missed


def test_every_package_folder_has_an_init() -> None:
    # Without one a folder is a namespace package: it imports, but type checkers and
    # some tools skip it, and a data folder beside it could shadow it.
    missing = []
    for folder in _setuptools()["package-dir"].values():
        for source in (ROOT / folder).rglob("*.py"):
            if "__pycache__" not in source.parts and not (source.parent / "__init__.py").exists():
                missing.append(str(source.parent.relative_to(ROOT)))
    assert not missing, f"add an __init__.py to: {sorted(set(missing))}"


def _driver_of(value: str) -> object | None:
    """The callable a 'module:function' entry point names; None if an extra is missing."""
    module_name, _, attr = value.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if (exc.name or "").startswith("escort_robot"):
            raise
        return None  # an optional extra (ros2) not installed here
    return getattr(module, attr)


def test_every_driver_entry_point_of_the_wheel_resolves(wheel: zipfile.ZipFile) -> None:
    """A driver that moves takes its entry point and the registry's built-in name along."""
    from escort_robot.hardware import registry

    (meta,) = (n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt"))
    parser = configparser.ConfigParser(delimiters=("=",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keep the case
    parser.read_string(wheel.read(meta).decode())
    built_in = {registry.BASE_GROUP: registry._BASES, registry.CAMERA_GROUP: registry._CAMERAS}
    for group, names in built_in.items():
        declared = dict(parser[group])
        assert set(names) <= set(declared), f"{group}: {set(names) - set(declared)} not declared"
        for name, value in declared.items():
            driver = _driver_of(value)
            assert driver is None or callable(driver), f"{group} {name} = {value}"
            if isinstance(names.get(name), str):
                assert names[name] == value, f"registry's {name}: {names[name]} != {value}"


def test_the_wheel_carries_one_version_and_the_licence(wheel: zipfile.ZipFile) -> None:
    (metadata,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    fields = dict(
        line.split(": ", 1) for line in wheel.read(metadata).decode().splitlines() if ": " in line
    )
    assert fields["Version"] == escort_robot.__version__
    assert fields["License-Expression"] == "Apache-2.0"
    licence = [n for n in wheel.namelist() if n.endswith(".dist-info/licenses/LICENSE")]
    assert licence and b"Apache License" in wheel.read(licence[0])


def test_version_on_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"escort-robot {escort_robot.__version__}"


def test_the_source_tree_finder_matches_pyproject() -> None:
    mapping = dict(_setuptools()["package-dir"])
    assert mapping.pop("escort_robot") == "escort_robot"
    assert mapping == MAPPED_FOLDERS


# A checkout's root first on sys.path, and no editable install's finder: what a user
# with the wheel installed gets from `python -m escort_robot` in the repository root.
_WITHOUT_EDITABLE = (
    "import runpy, sys; "
    "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]; "
    "sys.path.insert(0, ''); sys.argv[0] = 'escort_robot'; "
    "runpy.run_module('escort_robot', run_name='__main__', alter_sys=True)"
)


def test_python_m_escort_robot_runs_from_the_repository_root() -> None:
    env = {k: v for k, v in os.environ.items() if k != "ESCORT_ROBOT_CONFIG_DIR"}
    done = subprocess.run(
        [sys.executable, "-c", _WITHOUT_EDITABLE, "config", "check", "--venue", "airport"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "name: airport" in done.stdout


def test_mapped_folders_import_under_our_namespace() -> None:
    behaviours = importlib.import_module("escort_robot.behaviours")
    hardware = importlib.import_module("escort_robot.hardware")
    assert Path(behaviours.__file__).parent == ROOT / "behaviours"
    assert Path(hardware.__file__).parent == ROOT / "hardware"


def test_shipped_configuration_is_package_data() -> None:
    configs = importlib.import_module("escort_robot.configs")
    assert (Path(configs.__file__).parent / "defaults.yaml").exists()
