"""Rigs as folders through the one loop (issue 18; docs/rigs.md): the Hover under the
courseware LQR on ``hover_square``, the seed's rig as a folder, ``--rig`` on run and sweep,
voltage recordings read back, the rig's encoders, and a toy third rig from a temporary
folder that touches no package file."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import quadrig_controllers as qc
from quadrig_mj import api
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.params import ROTOR_SPEED
from quadrig_mj.plant.rigdesc import (INPUT_KINDS, builtin_rigs, default_rig, load_rig_folder,
                                      read_description)
from quadrig_mj.plant.voltage import VOLTAGE
from quadrig_mj.recording.reader import load_recording
from quadrig_mj.sim.reference import Square

REPO = Path(__file__).resolve().parents[1]
DEG = math.pi / 180.0
#: hover_square's amplitudes (yaw, pitch, roll) [rad]: the courseware's 5, 4, 4 deg.
AMPLITUDE = np.array([5.0, 4.0, 4.0]) * DEG


def quadrig(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadrig_mj.cli.main", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def square() -> api.RunOutput:
    return api.run("hover_square", "courseware-lqr", rig="hover")


# ------------------------------------------------------------------------ the rigs

def test_both_rigs_are_builtin_folders_and_the_seed_is_the_default() -> None:
    assert {"seed", "hover"} <= set(builtin_rigs()) and default_rig() == "seed"
    seed = read_description("seed")
    assert seed.kind == ROTOR_SPEED and seed.mjcf == REPO / "models" / "rig.xml"
    assert read_description("hover").kind == VOLTAGE
    assert INPUT_KINDS == (VOLTAGE, ROTOR_SPEED)
    # the light copies of the kind names (controllers' registry imports no numpy)
    assert (qc.ROTOR_SPEED_KIND, qc.VOLTAGE_KIND) == (ROTOR_SPEED, VOLTAGE)
    rig = load_rig_folder("seed")  # the rotor-speed kind is the seed's loader
    assert rig.input_kind == ROTOR_SPEED and rig.params.b > 0


def test_rig_seed_is_the_default_bit_for_bit() -> None:
    spec = api.load_scenario("nominal", duration_s=0.3)
    a, b = api.run(spec, "lqr"), api.run(spec, "lqr", rig="seed")
    assert b.result.scenario == a.result.scenario  # the same plant fields, so the same run
    assert np.array_equal(a.x, b.x) and np.array_equal(a.omega_cmd, b.omega_cmd)


@pytest.mark.parametrize("rig, message", [
    ("nowhere", "unknown rig 'nowhere'"),
    ("seed", "scenario hover_square is written for rig hover, not --rig seed"),
])
def test_a_bad_rig_is_a_one_line_error_naming_it(tmp_path: Path, rig: str, message: str
                                                 ) -> None:
    r = quadrig(tmp_path, "run", "--rig", rig, "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--no-record")
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_voltage_controller_refuses_a_rotor_speed_rig() -> None:
    with pytest.raises(QuadrigError, match="courseware-lqr is written for voltage rigs"):
        api.run(api.load_scenario("nominal", duration_s=0.1), "courseware-lqr")
    assert "courseware-lqr" not in qc.names() and "courseware-lqr" in qc.all_names()
    assert qc.names_for(VOLTAGE) == qc.NAMES + ("courseware-lqr",)
    assert qc.names_for(ROTOR_SPEED) == qc.names()


def test_a_voltage_rig_refuses_what_it_cannot_model() -> None:
    spec = api.load_scenario("hover_square")
    for bad, msg in ((dict(motor_lag=True), "has no motor lag"),
                     (dict(plant_model="seed-equations"), "has no seed-equations plant")):
        with pytest.raises(QuadrigError, match=msg):
            spec.scenario.__class__(**{**spec.scenario.__dict__, **bad})


# ------------------------------------------------------------------------ the courseware run

def test_square_reference_levels_and_switches() -> None:
    s = Square(amplitude_rad=2.0, frequency_hz=0.5, start_s=1.0)
    v, r = s.values(np.array([0.5, 1.0, 1.5, 1.999, 2.0, 2.5, 3.0]))
    assert v.tolist() == [0.0, 2.0, 2.0, 2.0, -2.0, -2.0, 2.0] and not r.any()


def test_courseware_lqr_tracks_the_square_waves(square: api.RunOutput) -> None:
    r = square.result
    assert square.status == "ok", square.message
    assert r.input_names == ("front", "back", "right", "left") and r.input_unit == "V"
    e = r.x[:, :3] - r.ref[:, :3]
    # Not tracking (angles held at 0) would leave RMS = A sqrt(share of the run with a
    # reference) >= 0.92 A; a tracking loop lags each 2 A switch by about a second (yaw,
    # its voltage clipped at 0 V) or a third of one (pitch, roll), so RMS < 0.5 A.
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    assert (rms < 0.5 * AMPLITUDE).all(), np.degrees(rms)
    # ... and each level is reached before the axis switches again: within 15 % of A
    # (measured: yaw 0.002 deg; pitch 0.46 deg at 6.99 s, one second after the yaw switch,
    # which clips the front and back motors at 0 V and so disturbs pitch; roll 0.003 deg)
    t = r.t
    for i, start in enumerate((1.0, 2.0, 3.0)):
        for k in range(1, 4):
            j = int(np.searchsorted(t, start + 5.0 * k - 0.01))
            assert abs(e[j, i]) < 0.15 * AMPLITUDE[i], (i, k, np.degrees(e[j, i]))
    assert np.abs(e[-1]).max() < 0.01
    # the commands: inside [0, 24] V, and at rest the 2 V bias on every motor
    assert r.omega_cmd.min() >= 0.0 and r.omega_cmd.max() <= 24.0
    assert np.allclose(r.omega_cmd[500], 2.0, atol=1e-12)  # before the first switch
    assert r.saturated.any()  # the 0 V clip shapes the yaw moves


def test_the_reference_is_rate_limited_and_filtered(square: api.RunOutput) -> None:
    info = square.result.info
    f = np.stack([info[f"ref_f_{a}"] for a in ("yaw", "pitch", "roll")], axis=1)
    rate = np.abs(np.diff(f, axis=0)) / 1e-3
    # 60 deg/s into a second-order filter (damping 0.6): its rate overshoots the limit by
    # at most exp(-pi zeta / sqrt(1 - zeta^2)) = 9.5 %
    assert rate.max() <= 60 * DEG * 1.1 and rate.max() > 60 * DEG * 0.95
    # a 10 deg yaw switch takes at least 10/60 s through the limiter: not yet reached 0.1 s on
    j = int(round(6.1 / 1e-3))
    assert abs(f[j, 0] - square.result.ref[j, 0]) > 2 * DEG


def test_runtime_gain_is_the_courseware_design() -> None:
    from quadrig_controllers.courseware_lqr import courseware_lqr

    spec = api.load_scenario("hover_square")
    c = api.make_controller("courseware-lqr", spec)
    assert np.array_equal(c.K, courseware_lqr(api.controllers_model(spec.scenario)).K)
    assert (c.bias, c.lo, c.hi) == (2.0, 0.0, 24.0)  # rig.toml, the Hover's gain set
    assert math.isclose(c.rate_max, 60 * DEG) and math.isclose(c.wn, 2 * math.pi * 20)


def test_cli_run_tracks_and_records_volts(tmp_path: Path) -> None:
    r = quadrig(tmp_path, "run", "--rig", "hover", "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--duration", "4", "-o", "h.mcap", "--json")
    obj = json.loads(r.stdout)
    assert obj["rig"] == "hover" and obj["input_kind"] == VOLTAGE
    assert obj["gains_used"].startswith("robust (") and obj["params"]["rate_limit_deg_s"] == 60
    rec = load_recording(tmp_path / "h.mcap")
    out = api.run(api.load_scenario("hover_square", duration_s=4.0), "courseware-lqr")
    assert rec.input_kind == VOLTAGE and rec.input_unit == "V"
    assert rec.input_names == ("front", "back", "right", "left")
    assert rec.angle_names == ("yaw", "pitch", "roll")
    assert np.array_equal(rec.u_cmd, out.omega_cmd) and rec.u_cmd.shape == (4000, 4)
    assert np.array_equal(rec.angles, out.x[:, :3]) and np.array_equal(rec.t, out.t)
    assert np.array_equal(rec.angles_ref, out.result.ref[:, :3])
    assert np.array_equal(rec.u, out.omega)
    kf = api.controllers_model(out.result.scenario).Kf
    assert np.allclose(rec.thrust_n, kf * rec.u, rtol=1e-15)


def test_rig_encoders_quantize_with_the_rigs_counts_and_sign() -> None:
    import dataclasses

    from quadrig_mj.sim.hardware import HardwareConfig
    from quadrig_mj.sim.loop import simulate

    spec = api.load_scenario("hover_square", duration_s=2.5)
    sc = dataclasses.replace(spec.scenario, hardware=HardwareConfig(rig_encoders=True))
    res = simulate(sc, api.make_controller("courseware-lqr", spec))
    q = 2 * math.pi / 8192
    x, xs = res.x[:-1, :3], res.x_sensed[:, :3]
    # angle = sign * q * floor(sign * angle / q): yaw counts negative (rig.toml), so its
    # reading rounds up, pitch's and roll's round down
    assert np.array_equal(xs[:, 0], -q * np.floor(-x[:, 0] / q))
    assert np.array_equal(xs[:, 1], q * np.floor(x[:, 1] / q))
    moving = np.abs(x[:, 0]) > 10 * q
    assert (xs[moving, 0] >= x[moving, 0]).all() and (xs[moving, 0] != x[moving, 0]).any()


# ------------------------------------------------------------------------ a toy third rig

def _toy(tmp_path: Path) -> Path:
    """The Hover's folder copied and changed: longer arms, lighter sections, a new name."""
    folder = tmp_path / "toy"
    shutil.copytree(REPO / "models" / "hover", folder)
    desc = folder / "rig.toml"
    desc.write_text(desc.read_text().replace('name = "hover"', 'name = "toy"'))
    xml = folder / "hover.xml"
    text = xml.read_text()
    assert text.count("0.19685") >= 4 and text.count('mass="0.7125"') == 4
    xml.write_text(text.replace("0.19685", "0.25").replace('mass="0.7125"', 'mass="0.5"'))
    return folder


def test_a_toy_rig_from_a_folder_runs_and_sweeps(tmp_path: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in (REPO / "models").rglob("*") if p.is_file()}
    folder = _toy(tmp_path)
    rig = load_rig_folder(folder)
    assert rig.params.arm_m == pytest.approx(0.25, rel=1e-12)
    assert rig.params.moving_mass_kg == pytest.approx(2.0, rel=1e-8)
    r = quadrig(tmp_path, "run", "--rig", "toy", "--controller", "courseware-lqr",  # relative
                "--scenario", "nominal", "--duration", "6", "--no-record", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["rig"] == "toy" and obj["status"] == "ok" and obj["max_final_error_rad"] < 1e-3
    # the toy's own gain set (copied with the folder) is the one in force
    assert str(folder / "gains" / "robust.toml") in obj["gains_used"]
    s = quadrig(tmp_path, "sweep", "--rig", str(folder), "--controllers", "lqr,courseware-lqr",
                "--scenario", "nominal", "--n", "2", "--duration", "3", "--workers", "1",
                "--out-dir", "sw")
    assert s.returncode == 0, s.stderr
    rows = (tmp_path / "sw" / "runs.csv").read_text().splitlines()
    assert len(rows) == 5 and sum("courseware-lqr" in row for row in rows[1:]) == 2
    # the API's sweep: Kf and Kt drawn (b, d), no inertia factors on a voltage rig
    table = api.sweep("courseware-lqr", n=2, scenario=api.load_scenario("nominal",
                      duration_s=1.0), rig=folder, workers=1)
    k = [(row["k_b"], row["k_d"], row["k_Ix"], row["k_Jp"]) for row in table.rows]
    assert all(kb != 1.0 and kd != 1.0 and ki == 1.0 and kj == 1.0 for kb, kd, ki, kj in k)
    after = {p: p.stat().st_mtime_ns for p in (REPO / "models").rglob("*") if p.is_file()}
    assert after == before  # no package file touched


def test_a_rigs_own_scenario_runs_on_a_variant_of_that_rig(tmp_path: Path) -> None:
    """hover_square names the rig hover; a folder with the same name, kind and state order
    (what `quadrig fit` writes) takes it through --rig, a rig of another name does not."""
    variant = tmp_path / "fitted"
    shutil.copytree(REPO / "models" / "hover", variant)
    xml = variant / "hover.xml"
    xml.write_text(xml.read_text().replace("0.19685", "0.2"))
    spec = api.load_scenario("hover_square", duration_s=2.5)  # pitch steps at 2 s
    out = api.run(spec, "courseware-lqr", rig=variant)
    assert out.result.scenario.rig == str(variant.resolve())
    assert out.result.scenario.rig_name == "hover"
    base = api.run(spec, "courseware-lqr")
    assert not np.array_equal(out.x, base.x)  # the variant's arm, not the Hover's
    with pytest.raises(QuadrigError, match=r"written for rig hover, not --rig .*toy.*'toy'"):
        spec.with_rig(_toy(tmp_path))


# ------------------------------------------------------------------------ the seed's controllers

#: The seed's controllers that track hover_square on the Hover with their default gains
#: (the Hover's gain set has no entries for them); sliding mode and PID run but leave the
#: yaw 5.5 and 3.0 deg off at the end (docs/rigs.md), so they only must not diverge.
TRACK = ("lqr", "gain-scheduled", "feedback-linearization")


def test_the_seed_frame_of_the_hover_is_found_from_its_model() -> None:
    from quadrig_controllers.on_voltage import seed_frame

    p = api.controllers_model(api.load_scenario("hover_square").scenario)
    rows, signs, motors = seed_frame(p)
    assert [p.angles[r] for r in rows] == ["pitch", "roll", "yaw"]
    assert signs.tolist() == [1.0, -1.0, 1.0]  # right-handed: e_pitch x (-e_roll) = e_yaw
    assert [p.actuators[j] for j in motors] == ["right", "back", "left", "front"]


def test_the_seed_allocation_is_the_rigs_linear_voltage_map() -> None:
    """V = Omega^2 through the equivalent model gives the torques Kf L V + Kt S V."""
    from quadrig_controllers.on_voltage import equivalent_model, seed_frame
    from quadrig_mj.plant.analytic import seed_torques
    from quadrig_mj.plant.voltage import linear_model

    p = api.controllers_model(api.load_scenario("hover_square").scenario)
    rows, signs, motors = seed_frame(p)
    V = np.random.default_rng(0).uniform(0.0, 24.0, (50, 4))
    _, B = linear_model(p)
    tau_rig = (B[3:] * np.asarray(p.inertia)[:, None]) @ V.T  # (3, 50) in state order
    tau_seed = seed_torques(equivalent_model(p), np.sqrt(V[:, motors]))
    assert np.allclose(tau_seed, (signs[:, None] * tau_rig[rows]).T, rtol=1e-12, atol=1e-15)
    m = equivalent_model(p)  # the collective: every motor at 2 V holds the model's hover
    assert math.isclose(m.omega_hover ** 2, 2.0, rel_tol=1e-12) and m.Jp == 0.0
    assert (m.Ix, m.Iy, m.Iz) == (p.inertia[1], p.inertia[2], p.inertia[0])


@pytest.mark.parametrize("name", qc.NAMES)
def test_the_seeds_controllers_run_on_the_hover(name: str) -> None:
    out = api.run("hover_square", name)
    r = out.result
    assert r.input_unit == "V" and np.isfinite(r.x).all()
    assert r.omega_cmd.min() >= 0.0 and r.omega_cmd.max() <= 24.0
    if name in TRACK:
        e = r.x[:, :3] - r.ref[:, :3]
        assert out.status == "ok", out.message
        assert (np.sqrt(np.mean(e ** 2, axis=0)) < 0.8 * AMPLITUDE).all()
    else:
        assert out.status == "not-regulated", out.message


# ------------------------------------------------------------------------ gains below studies

def test_a_run_imports_no_studies_and_returns_its_config(tmp_path: Path) -> None:
    code = ("import sys\n"
            "from quadrig_mj.cli.main import main\n"
            "rc = main(['run', '--controller', 'lqr', '--duration', '0.05', '--no-record',"
            " '--json'])\n"
            "print(sorted(m for m in sys.modules if m.startswith('quadrig_mj.studies')))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout + r.stderr
    from quadrig_mj.studies import tuning
    from quadrig_mj.sim import gains

    assert tuning.gain_set is gains.gain_set and tuning.GainSet is gains.GainSet  # re-exported
    spec = api.load_scenario("nominal", duration_s=0.05)
    out = api.run(spec, "pid", config={"kd_psi": 2.0})
    assert dict(out.config) == api.controller_config("pid", spec, {"kd_psi": 2.0})
    assert out.config["kd_psi"] == 2.0


def test_tune_takes_the_rig(tmp_path: Path) -> None:
    r = quadrig(tmp_path, "tune", "lqr", "--rig", "hover", "--scenario", "hover_square",
                "--max-evaluations", "2", "--grid-points", "1",
                "--no-regulation-checks", "--workers", "1", "--out", "t.toml")
    assert r.returncode == 0, r.stderr
    assert 'scenario = "hover_square"' in (tmp_path / "t.toml").read_text()


def test_export_names_a_voltage_rigs_columns(tmp_path: Path) -> None:
    r = quadrig(tmp_path, "run", "--rig", "hover", "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--duration", "0.5", "-o", "h.mcap")
    assert r.returncode in (0, 1), r.stderr  # 0.5 s does not reach the levels
    e = quadrig(tmp_path, "export", "h.mcap", "--csv", "ex")
    assert e.returncode == 0, e.stderr
    head = (tmp_path / "ex" / "commands.csv").read_text().splitlines()[0].split(",")
    assert head[:6] == ["t_s", "v_front", "v_back", "v_right", "v_left", "saturated"]
    st = (tmp_path / "ex" / "states.csv").read_text().splitlines()
    assert st[0].split(",")[:4] == ["t_s", "yaw_rad", "pitch_rad", "roll_rad"]
    assert float(st[300].split(",")[10]) == 2.0  # v_front: the 2 V bias at rest
    v = quadrig(tmp_path, "render", "h.mcap", "-o", "h.mp4")  # the scene is the seed's
    assert v.returncode == 2 and "a video of a voltage rig (hover) is not rendered" in \
        v.stderr and len(v.stderr.strip().splitlines()) == 1
    w = quadrig(tmp_path, "run", "--rig", "hover", "--controller", "courseware-lqr",
                "--scenario", "hover_square", "--no-record", "--video", "v.mp4")
    assert w.returncode == 2 and w.stderr.startswith("quadrig: --video: a video of a voltage")
    assert not (tmp_path / "v.mp4").exists() and "status" not in w.stdout  # refused first


def test_the_environments_take_the_rig(tmp_path: Path) -> None:
    from quadrig_mj.env import make_env
    from quadrig_mj.gym_env import RigGymEnv

    a, b = make_env(time_limit_s=0.1), make_env(time_limit_s=0.1, rig="seed")
    assert a.task.scenario == b.task.scenario
    assert RigGymEnv(time_limit_s=0.1, rig="seed").task.scenario == a.task.scenario
    hover = make_env(rig="hover", time_limit_s=0.1)  # volts: tests/test_rigs_more.py
    assert hover.action_spec().name == "voltage_action"
