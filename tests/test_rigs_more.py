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


# ------------------------------------------------ 4. the environments on a voltage rig

def test_the_environments_take_volts_on_the_hover() -> None:
    from quadrig_mj.env import make_env
    from quadrig_mj.gym_env import RigGymEnv
    from quadrig_mj.plant.rigdesc import load_rig_folder
    from quadrig_mj.vec_env import RigVectorEnv

    p = load_rig_folder("hover").params
    e = make_env(rig="hover", time_limit_s=0.5, max_initial_angle_rad=0.0)
    spec = e.action_spec()
    assert spec.name == "voltage_action" and np.all(spec.minimum == p.v_min) \
        and np.all(spec.maximum == p.v_max) and (p.v_min, p.v_max) == (-24.0, 24.0)
    assert list(e.observation_spec()) == ["angles", "rates", "voltages"]
    e.reset()
    v = 10.0  # right and left at 10 V: yaw torque Kt (Vr + Vl) (docs/rigs.md), no tilt
    for _ in range(10):
        ts = e.step(np.array([0.0, 0.0, v, v]))
    assert np.array_equal(ts.observation["voltages"], [0.0, 0.0, v, v])
    yaw_acc = p.Kt * 2 * v / p.inertia[0]  # state order yaw, pitch, roll
    # constant acceleration: the semi-implicit Euler steps give the exact rate (1e-9:
    # the stand-in inertias are 1.8e-11 above Quanser's)
    assert np.isclose(ts.observation["rates"][0], yaw_acc * 0.1, rtol=1e-9, atol=0)
    assert np.allclose(ts.observation["rates"][1:], 0.0, atol=1e-15)
    ts = e.step(np.array([100.0, -100.0, 0.0, 0.0]))  # clipped into the ctrlrange
    assert np.array_equal(ts.observation["voltages"], [24.0, -24.0, 0.0, 0.0])
    g = RigGymEnv(rig="hover", time_limit_s=0.3)
    assert g.action_space.low.tolist() == [-24.0] * 4 and g.observation_space.shape == (10,)
    vec = RigVectorEnv(2, rig="hover", time_limit_s=0.3)
    assert not vec.compiled  # the per-sample path: the compiled kernel is rotor-speed only
    obs, _ = vec.reset(seed=1)
    obs2, reward, *_ = vec.step(np.full((2, 4), 2.0))
    assert obs2.shape == (2, 10) and np.all(obs2[:, 6:] == 2.0) and np.all(reward < 0)


def test_a_seeded_hover_episode_is_deterministic() -> None:
    from quadrig_mj.gym_env import RigGymEnv

    def episode(seed: int) -> np.ndarray:
        g = RigGymEnv("hover_square", rig="hover", time_limit_s=0.2)
        obs, _ = g.reset(seed=seed)
        rows, rng = [obs], np.random.default_rng(7)
        done = False
        while not done:
            obs, r, term, trunc, _ = g.step(rng.uniform(0.0, 24.0, 4))
            rows.append(np.append(obs, r))
            done = term or trunc
        return np.concatenate(rows)

    a, b, c = episode(3), episode(3), episode(4)
    assert len(a) == 10 + 20 * 11 and np.array_equal(a, b) and not np.array_equal(a, c)


def test_compare_rig_seed_is_todays_compare(tmp_path: Path) -> None:
    args = ("compare", "--scenario", "nominal", "--controllers", "lqr", "--no-record",
            "--json")
    a, b = quadrig(tmp_path, *args), quadrig(tmp_path, *args, "--rig", "seed")
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    assert a.stdout == b.stdout and json.loads(a.stdout)["scenarios"]["nominal"]["lqr"]
    bad = quadrig(tmp_path, "compare", "--rig", "hover", "--controllers", "nope")
    assert bad.returncode == 2 and "unknown controller 'nope'" in bad.stderr
