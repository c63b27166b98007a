"""Controllers from anywhere: a class in a file outside the repo runs through run, compare
--scenario, sweep and tune, named by module:Class (on PYTHONPATH), by file.py:Class and by
an entry point of an installed distribution (a dist-info directory on sys.path)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError

PLUGIN = '''\
"""A user's PD controller on the three angles (torques through quadrig's allocation)."""
from quadrig_controllers.allocation import TorqueController


class MyPD(TorqueController):
    name = "my-pd"
    defaults = {"kp": 100.0, "kd": 10.0, "kd_psi": 2.0}
    tunable = {"kp": (10.0, 1000.0, "log"), "kd": (1.0, 100.0, "log")}

    def torques(self, t, x, omega):
        c = self.config
        kd = [c["kd"], c["kd"], c["kd_psi"]]
        return -self.inertia * (c["kp"] * x[:, :3] + kd * x[:, 3:]), {"kp": 0 * x[:, 0] + c["kp"]}
'''

SCENARIO = """\
duration_s = 0.3
control_period_s = 0.002
[initial]
angles_rad = [0.1, -0.05, 0.05]
[criteria]
final_error_rad = 0.1
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory outside the repo with the plug-in module, a dist-info that registers it
    as entry point ``my-pd`` and a short scenario."""
    d = tmp_path_factory.mktemp("site")
    (d / "myctl.py").write_text(PLUGIN)
    info = d / "myctl_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myctl-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[quadrig.controllers]\nmy-pd = myctl:MyPD\n")
    (d / "short.toml").write_text(SCENARIO)
    return d


def quadrig(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(site) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "quadrig_mj.cli.main", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("name", ["myctl:MyPD", "my-pd"])
@pytest.mark.slow
def test_outside_controller_runs_through_every_command(site: Path, tmp_path: Path,
                                                       name: str) -> None:
    sc = str(site / "short.toml")
    r = quadrig(site, tmp_path, "run", "--controller", name, "--scenario", sc, "--no-record",
                "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["controller"] == name and obj["status"] == "ok"
    # gains files are keyed by the registered name (the class's name), whatever loaded it
    assert obj["gains_used"] == ("defaults: robust (controllers/gains/robust.toml) has no "
                                 "entry for my-pd")

    r = quadrig(site, tmp_path, "compare", "--scenario", sc, "--controllers", f"lqr,{name}",
                "--no-record", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["scenarios"]["short"]
    assert list(rows) == ["lqr", name] and rows[name]["status"] == "ok"
    assert rows[name]["gains_used"] == obj["gains_used"]

    r = quadrig(site, tmp_path, "sweep", "--controllers", name, "--n", "2", "--workers", "1",
                "--scenario", sc, "--out-dir", "sw", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert name in (tmp_path / "sw" / "summary.csv").read_text()

    r = quadrig(site, tmp_path, "tune", name, "--scenario", sc, "--max-evaluations", "3",
                "--grid-points", "2", "--no-regulation-checks", "--out", "t.toml", "--quiet")
    assert r.returncode == 0, r.stderr
    import tomllib
    tuned = tomllib.loads((tmp_path / "t.toml").read_text())
    assert list(tuned) == ["my-pd"] and "kp" in tuned["my-pd"]["params"]
    # the file runs the controller under either name: by reference and by entry point
    for other in ("myctl:MyPD", f"{site / 'myctl.py'}:MyPD", "my-pd"):
        r = quadrig(site, tmp_path, "run", "--controller", other, "--scenario", sc,
                    "--no-record", "--json", "--gains", "t.toml")
        assert r.returncode == 0, r.stderr
        obj = json.loads(r.stdout)
        assert obj["gains_used"].startswith("file (") and \
            obj["params"]["kp"] == tuned["my-pd"]["params"]["kp"]


def test_entry_points_are_listed_in_help(site: Path, tmp_path: Path) -> None:
    r = quadrig(site, tmp_path, "run", "--help")
    # argparse wraps help lines at hyphens too ("my-" / "pd"): compare without whitespace
    assert r.returncode == 0 and "my-pd" in "".join(r.stdout.split())


def test_file_reference_and_entry_point_in_process(site: Path, monkeypatch) -> None:
    from quadrig_mj import api

    cls = qc.resolve(f"{site / 'myctl.py'}:MyPD")
    assert cls.__name__ == "MyPD" and qc.describe(f"{site / 'myctl.py'}:MyPD") == "by reference"
    out = api.run(api.load_scenario(site / "short.toml"), f"{site / 'myctl.py'}:MyPD")
    assert out.metrics.status == "ok" and np.abs(out.angles[-1]).max() < 0.1
    monkeypatch.syspath_prepend(str(site))
    assert "my-pd" in qc.names() and qc.describe("my-pd") == "entry point myctl:MyPD"


@pytest.mark.parametrize("bad,match", [("nosuchmodule_xyz:C", "cannot import"),
                                       ("json:nothere", "has no"),
                                       ("json:JSONDecoder", "not a controller class"),
                                       ("/no/such/file.py:C", "no file")])
def test_bad_references_are_one_line_errors(bad: str, match: str) -> None:
    with pytest.raises(QuadrigError, match=match) as e:
        qc.resolve(bad)
    assert "\n" not in str(e.value)
