"""The shipped files are package data found through importlib.resources, not the source tree.

The full check (a wheel installed into a fresh venv, run from another directory) is too slow
for the suite; see README "Install". Here: every lookup goes through the mapped packages,
the packages declare their data, and the code has no path into the checkout left.
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from quadrig_mj import resources as qres
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import DEFAULT_MODEL, load_rig
from quadrig_mj.recording.render import SCENE_PATH
from quadrig_mj.report.reproduction import PAPER_REFERENCE, load_paper_reference
from quadrig_mj.sim.scenarios import BUILTINS, SCENARIO_DIR, load_scenario
from quadrig_mj.studies.tuning import GAIN_SETS, PAPER_PATH, gain_set_path

from conftest import REPO

PKG = REPO / "quadrig_mj"


@pytest.mark.parametrize("path, package, name", [
    (DEFAULT_MODEL, "quadrig_models", "rig.xml"),
    (SCENE_PATH, "quadrig_models", "scene.xml"),
    *[(gain_set_path(n), "quadrig_controllers", f"gains/{n}.toml") for n in GAIN_SETS],
    (PAPER_REFERENCE, "quadrig_docs", "paper_reference.toml"),
])
def test_each_file_is_the_package_resource(path: Path, package: str, name: str) -> None:
    assert path == resources.files(package) / name
    assert path.is_file()


def test_builtin_scenarios_come_from_the_scenarios_package() -> None:
    assert SCENARIO_DIR == resources.files("quadrig_scenarios")
    for name in BUILTINS:
        assert load_scenario(name).name == name
        assert resources.files("quadrig_scenarios").joinpath(f"{name}.toml").is_file()


def test_the_resources_load_from_any_directory() -> None:
    # conftest puts the current directory in tmp_path: nothing resolves against it.
    assert not Path("models").exists()
    assert load_rig().model.nq > 0
    assert load_paper_reference()
    assert tomllib.loads(PAPER_PATH.read_text())


def test_pyproject_ships_every_resource_as_package_data() -> None:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = {"quadrig_models": "models", "quadrig_scenarios": "scenarios",
            "quadrig_controllers": "controllers", "quadrig_docs": "docs"}
    for package, folder in dirs.items():
        assert package in cfg["packages"]
        assert cfg["package-dir"][package] == folder
        assert (REPO / folder / "__init__.py").is_file()
    data = cfg["package-data"]
    assert {"rig.xml", "scene.xml"} <= set(data["quadrig_models"])
    assert "*.toml" in data["quadrig_scenarios"]
    assert "gains/*.toml" in data["quadrig_controllers"]
    assert "paper_reference.toml" in data["quadrig_docs"]
    # every subpackage of quadrig_mj is listed (else a wheel silently lacks it)
    subs = {"quadrig_mj." + p.parent.relative_to(PKG).as_posix().replace("/", ".")
            for p in PKG.rglob("__init__.py") if p.parent != PKG}
    assert subs <= set(cfg["packages"])


def test_no_path_into_the_source_tree_is_left() -> None:
    # A path built from __file__ works from a checkout and breaks in a wheel.
    bad = re.compile(r"__file__|\bROOT\b|parents?\[\d\]|\.parent\.parent")
    for p in list(PKG.rglob("*.py")) + list((REPO / "controllers").glob("*.py")):
        for i, line in enumerate(p.read_text().splitlines(), 1):
            assert not bad.search(line), f"{p.relative_to(REPO)}:{i}: {line.strip()}"


def test_docs_flag_finds_a_checkout_or_refuses(tmp_path: Path) -> None:
    # Editable install (the suite's): the checkout of the package itself.
    assert qres.checkout_docs_dir(cwd=tmp_path) == REPO / "docs"


def test_docs_flag_refuses_outside_a_checkout(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    # As from a wheel: the package directory is not in a checkout, nor is the cwd.
    site = tmp_path / "site-packages" / "quadrig_docs"
    site.mkdir(parents=True)
    monkeypatch.setattr(qres, "package_dir", lambda package: site)
    with pytest.raises(QuadrigError, match="--docs"):
        qres.checkout_docs_dir(cwd=tmp_path)
    assert qres.checkout_docs_dir(cwd=REPO) == REPO / "docs"  # run from inside the repo
