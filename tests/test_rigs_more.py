"""A voltage rig through the rest of the tools (issue 18, docs/rigs.md): the units of its
printed metrics, tuned gain files that name their rig, ``quadrig compare --rig``, the
environments in volts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadrig_mj import api
from quadrig_mj.sim.metrics import (UNITS, Metrics, labels_for, limits_name, status_warnings,
                                    units_for)


def quadrig(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadrig_mj.cli.main", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


# ------------------------------------------------------------ 1. units of the metrics

def test_the_seed_rigs_units_labels_and_warning_are_unchanged() -> None:
    assert units_for("rad/s") == UNITS and list(units_for("rad/s")) == list(UNITS)
    assert labels_for("rotor-speed") == {k: k for k in UNITS}
    m = Metrics(1.0, 2.0, 3.0, 4.0, 0.0, 5.0, 6.0, 0.0, 10.0, "ok", 0.5)
    assert status_warnings(m) == m.warnings == [
        "saturated 50% of the run (6 s of 10 s), more than 20%: status ok, but the rotor "
        "limits, not the control law, shaped this run"]


def test_a_voltage_rigs_metrics_are_printed_in_volts(tmp_path: Path) -> None:
    u = units_for("V")
    assert (u["effort"], u["effort_about_hover"], u["peak_rotor_speed_rad_s"]) == \
        ("V s", "V s", "V")
    assert {k: v for k, v in u.items() if v != UNITS[k]}.keys() == {
        "effort", "effort_about_hover", "peak_rotor_speed_rad_s"}
    assert labels_for("voltage")["peak_rotor_speed_rad_s"] == "peak_voltage"
    assert limits_name("voltage") == "voltage limits"
    # 4 s of the courseware LQR: 27 % of its samples on the 0/24 V clip, so it warns
    r = quadrig(tmp_path, "run", "--rig", "hover", "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--duration", "4", "--no-record")
    assert r.returncode == 0, r.stderr
    lines = {ln.split()[0]: ln.split()[1:] for ln in r.stdout.splitlines()
             if ln.startswith("  ")}
    assert lines["effort"][1:] == ["V", "s"] and lines["peak_voltage"] == ["24", "V"]
    assert "peak_rotor_speed_rad_s" not in r.stdout and "rad/s" not in r.stdout
    assert "but the voltage limits, not the control law" in r.stdout
    assert "rotor" not in r.stdout
    j = quadrig(tmp_path, "run", "--rig", "hover", "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--duration", "4", "--no-record", "--json")
    obj = json.loads(j.stdout)
    assert obj["units"] == u and obj["peak_rotor_speed_rad_s"] == 24.0  # keys: one schema
    assert "voltage limits" in obj["warnings"][0]
    out = api.run(api.load_scenario("hover_square", duration_s=4.0), "courseware-lqr")
    assert out.warnings == obj["warnings"]
    assert np.isclose(obj["effort"], out.metrics.effort, rtol=1e-15)
