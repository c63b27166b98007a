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


# ------------------------------------------------- 2. tuned gain files name their rig

def test_a_tuned_file_records_its_rig_and_refuses_another(tmp_path: Path) -> None:
    from quadrig_mj.errors import QuadrigError
    from quadrig_mj.sim.gains import PAPER_PATH, read_rigs, read_tuned_raw

    r = quadrig(tmp_path, "tune", "lqr", "--rig", "hover", "--scenario", "hover_square",
                "--max-evaluations", "2", "--grid-points", "1", "--quiet",
                "--no-regulation-checks", "--workers", "1", "--out", "t.toml")
    assert r.returncode == 0, r.stderr
    f = tmp_path / "t.toml"
    assert read_tuned_raw(f)["lqr"]["rig"] == "hover" and read_rigs(f) == {"lqr": "hover"}
    assert read_rigs(PAPER_PATH) == {}  # the seed's entries are as they were: no rig key
    hover = api.load_scenario("hover_square", duration_s=0.05)
    tuned = read_tuned_raw(f)["lqr"]["params"]
    assert api.run(hover, "lqr", gains=f).config == tuned  # its own rig: taken
    with pytest.raises(QuadrigError, match=r"\[lqr\] was tuned on rig hover, not on rig "
                       r"seed \(this run's\)"):
        api.run(api.load_scenario("nominal", duration_s=0.05), "lqr", gains=f)
    with pytest.raises(QuadrigError, match=r"\[lqr\] was tuned on rig seed, not on rig hover"):
        api.run(hover, "lqr", gains=PAPER_PATH)  # a seed file on the Hover
    assert api.run(hover, "pid", gains=f).config == {}  # no entry for it: the defaults
    c = quadrig(tmp_path, "run", "--controller", "lqr", "--gains", "t.toml", "--no-record",
                "--duration", "0.05")
    assert c.returncode == 2 and len(c.stderr.strip().splitlines()) == 1
    assert "was tuned on rig hover, not on rig seed" in c.stderr
    rb = quadrig(tmp_path, "tune", "lqr", "--objective", "robust", "--rig", "hover",
                 "--out", "r.toml")  # its design set is the seed's: refused, not ignored
    assert rb.returncode == 2 and "--objective robust tunes on the default rig" in rb.stderr
    assert not (tmp_path / "r.toml").exists()


# ---------------------------------------------------------- 3. quadrig compare --rig

def test_compare_on_the_hover_is_a_scoreboard_without_paper_tables(tmp_path: Path) -> None:
    from quadrig_mj.cli.compare_rig import rig_scenarios

    specs, refused = rig_scenarios("hover")
    assert [s.name for s in specs] == ["hover_square", "nominal"]  # own first, then seed's
    assert any(r.startswith("realistic: ") and "motor lag" in r for r in refused)
    r = quadrig(tmp_path, "compare", "--rig", "hover", "--mc", "2",
                "--controllers", "courseware-lqr,sliding-mode")
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "compare" / "rig_hover.md").read_text()
    assert not (tmp_path / "compare" / "reproduction.md").exists()  # no paper tables
    assert "No paper tables" in md and "effort about hover [V s]" in md
    board = [ln for ln in md.splitlines() if ln.startswith("| courseware-lqr")
             or ln.startswith("| sliding-mode")]
    assert len(board) == 2
    cw, sm = (ln.split(" | ") for ln in board)
    out = api.run("hover_square", "courseware-lqr")
    assert cw[0] == "| courseware-lqr (hover robust)" and cw[1] == f"{out.metrics.itse:.3g}"
    assert cw[6].startswith("0/2") and cw[9].rstrip(" |") == "1/1"  # MC; seed nominal passed
    # sliding mode does not regulate hover_square (docs/rigs.md): the board says so
    assert sm[0] == "| sliding-mode (no rig entry: defaults)" and "FAIL" in sm[1]
    assert "**Best all-round: courseware-lqr (hover robust)**" in md
