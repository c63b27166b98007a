"""The package's layers (pyproject.toml [tool.importlinter]) hold: no upward imports, no
cycles between layers, controllers without the simulator or MuJoCo."""

from __future__ import annotations

import subprocess
import sys

from importlinter.cli import lint_imports

from conftest import REPO


def test_import_contracts_are_kept(monkeypatch):
    monkeypatch.chdir(REPO)  # lint_imports reads pyproject.toml from the working directory
    assert lint_imports(config_filename=str(REPO / "pyproject.toml"), no_cache=True) == 0


def test_controllers_import_without_mujoco():
    code = ("import sys, quadrig_controllers, quadrig_mj.plant.analytic; "
            "bad = [m for m in ('mujoco', 'dm_control', 'quadrig_mj.sim') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
