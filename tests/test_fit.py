"""quadrig fit: logs, the motor lag in the loader, recovery of known parameters from
closed-loop logs of perturbed rigs, prediction on a held-out span, the CLI and its files.

The closed-loop logs are quadrig runs of perturbed Hover folders (tests/fitlogs.py). The
fits on the 12 s encoder log take 10-30 s here (2 shared cores): marked slow; the fast
tier still fits the clean log and, through the CLI, a held-out span.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from fitlogs import Truth, closed_loop_log
from quadrig_mj.cli.main import main
from quadrig_mj.errors import QuadrigError
from quadrig_mj.fit import PARAM_KEYS, core
from quadrig_mj.fit.logs import Log, parse_window, read_log, write_csv
from quadrig_mj.plant.rigdesc import load_rig_folder, read_description

REPO = Path(__file__).resolve().parents[1]
HOVER = read_description("hover")
SEED = read_description("seed")

#: The perturbed Hover the logs come from (the unfitted rig has Kf 0.1188, Kt 0.0036, no
#: lag, no damping, the centre of mass at the pivot).
TRUTH = Truth(kf_factor=1.1, kt_factor=0.9, damping=(0.01, 0.01, 0.01), com_m=0.005,
              lag_s=0.02)


def _true_values(truth: Truth) -> dict[str, list[float]]:
    """The truth rig's parameters, read back by the loader (not by the fit's own code)."""
    p = load_rig_folder("hover", edit=truth.edit).params
    return {"Kf": [p.Kf], "Kt": [p.Kt], "lag": [p.motor_lag_s], "damping": list(p.damping),
            "friction": list(p.frictionloss), "com": [p.com_below_pivot_m]}


def _within(res: core.FitResult, truth: Truth, keys: tuple[str, ...]) -> dict[str, float]:
    """Error of each estimate over its interval half-width, for ``keys``."""
    true = _true_values(truth)
    out = {}
    for key in keys:
        es = [e for e in res.estimates if e.key == key]
        for e, v in zip(es, true[key]):
            out[e.label] = abs(e.value - v) / e.half_width
    return out


@pytest.fixture(scope="module")
def clean_log() -> Log:
    """Closed loop, clipping, no quantization: the fit must be nearly exact."""
    return closed_loop_log(TRUTH, duration_s=6.0, quantize=False)


@pytest.fixture(scope="module")
def encoder_log() -> Log:
    """Closed loop, 8192-count encoders, 0.3 mrad noise, clipping: a real log's kind."""
    return closed_loop_log(TRUTH, duration_s=12.0, noise_rad=3e-4, seed=3)


# ------------------------------------------------------------------------ logs

def test_a_log_round_trips_through_csv_and_is_clipped_at_zero_volts(tmp_path: Path,
                                                                    clean_log: Log) -> None:
    p = tmp_path / "log.csv"
    p.write_text(write_csv(clean_log))
    back = read_log(p, HOVER)
    assert back.input_names == ("v_front", "v_back", "v_right", "v_left")
    np.testing.assert_array_equal(back.angles, clean_log.angles)
    np.testing.assert_array_equal(back.inputs, clean_log.inputs)
    np.testing.assert_array_equal(back.reference, clean_log.reference)
    # the courseware loop clips at 0 V for long spans: the logs exercise clipping
    assert np.mean(clean_log.inputs == 0.0) > 0.05


def test_rotor_speed_logs_read_omega_columns(tmp_path: Path) -> None:
    p = tmp_path / "seed.csv"
    p.write_text("t_s,yaw_rad,pitch_rad,roll_rad,omega1,omega2,omega3,omega4\n"
                 "0,0,0,0,225,225,225,225\n0.002,0,0.001,0,226,225,224,225\n")
    log = read_log(p, SEED)
    assert log.input_names == ("omega1", "omega2", "omega3", "omega4")
    assert log.inputs[1, 0] == 226 and log.reference is None


@pytest.mark.parametrize("text, message", [
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right\n0,0,0,0,1,1,1\n",
     "missing column 'v_left'"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right,v_left,volts\n0,0,0,0,1,1,1,1,1\n",
     "unknown column 'volts'"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right,v_left\n0,0,0,0,1,1,1,1\n"
     "0.002,0,x,0,1,1,1,1\n", "line 3: pitch_rad = 'x' is not a finite number"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right,v_left\n0,0,0,0,1,1,1,1\n"
     "0.002,0,nan,0,1,1,1,1\n", "pitch_rad = 'nan'"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right,v_left\n0,0,0,0,1,1,1,1\n"
     "0,0,0,0,1,1,1,1\n", "line 3: t_s = 0.0 does not increase"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,yaw_ref_rad,v_front,v_back,v_right,v_left\n"
     "0,0,0,0,0,1,1,1,1\n0.002,0,0,0,0,1,1,1,1\n", "missing pitch_ref_rad"),
    ("t_s,yaw_rad,pitch_rad,roll_rad,v_front,v_back,v_right,v_left\n0,0,0,0,1,1,1\n",
     "line 2: 7 values"),
    ("", "empty file"),
])
def test_a_bad_csv_log_is_a_one_line_error_naming_the_value(tmp_path: Path, text: str,
                                                            message: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(QuadrigError, match=message.replace("(", r"\(")) as e:
        read_log(p, HOVER)
    assert "\n" not in str(e.value)


def test_uneven_sampling_and_bad_windows_are_refused(clean_log: Log) -> None:
    rig = load_rig_folder("hover")
    t = clean_log.t.copy()
    t[100:] += 0.0005
    with pytest.raises(QuadrigError, match="not evenly spaced"):
        core.make_segments(dataclasses.replace(clean_log, t=t), rig, 0.3)
    with pytest.raises(QuadrigError, match="not a whole multiple"):
        core.make_segments(dataclasses.replace(clean_log, t=clean_log.t * 1.25), rig, 0.3)
    assert parse_window("1:") == (1.0, math.inf)
    for bad in ("3:1", "1", "a:b"):
        with pytest.raises(QuadrigError, match="--window"):
            parse_window(bad)
    with pytest.raises(QuadrigError, match="has 0 samples"):
        clean_log.window(100.0, 200.0)
    with pytest.raises(QuadrigError, match="unknown parameter 'mass'"):
        core.parse_params("Kf,mass")
    assert tuple(core.CATALOGUE) == PARAM_KEYS


# ------------------------------------------------------------------------ motor lag

def test_the_loader_reads_a_filterexact_motor_lag_and_the_fit_filters_as_mujoco() -> None:
    rig = load_rig_folder("hover", edit=Truth(lag_s=0.03).edit)
    assert rig.params.motor_lag_s == 0.03 and rig.model.na == 4

    def no_actearly(spec: mujoco.MjSpec) -> None:
        Truth(lag_s=0.03).edit(spec)
        for a in spec.actuators:
            a.actearly = False
    with pytest.raises(QuadrigError, match="actearly"):
        load_rig_folder("hover", edit=no_actearly)
    # the filter state the fit starts a segment with = MuJoCo's act after the same commands
    rng = np.random.default_rng(0)
    n = 60
    u = rng.uniform(0, 24, (n, 4))
    log = Log("u", np.arange(n) * 0.002, np.zeros((n, 3)), u, ("a", "b", "c", "d"))
    segs = core.make_segments(log, rig, 0.01)
    act = core.filter_states(segs, 0.03)
    m, d = rig.model, rig.make_data()
    d.act[:] = u[0]
    for i in range(segs.start[-1]):
        d.ctrl[:] = u[i]
        mujoco.mj_step(m, d, nstep=2)
    np.testing.assert_allclose(act[-1], d.act, rtol=1e-12)


# ------------------------------------------------------------------------ recovery

def test_the_fit_recovers_a_clean_closed_loop_log_exactly(clean_log: Log) -> None:
    """Exact angles: nothing but the method's own error is left -- to 1e-6 relative (the
    intervals then measure only that error: 1e-10 to 1e-7 relative, not asserted)."""
    keys = ("Kf", "Kt", "lag", "damping", "com")
    res = core.fit("hover", clean_log, keys)
    true = _true_values(TRUTH)
    for key in keys:
        for e, v in zip([e for e in res.estimates if e.key == key], true[key]):
            assert abs(e.value - v) < 1e-6 * abs(v), (e.label, e.value, v)
    # one round (start states from the cubic only, not re-estimated): 1e-4 relative
    one = core.fit("hover", clean_log, ("Kf",), rounds=1)
    assert abs(one.estimates[0].value - true["Kf"][0]) > 1e-6 * true["Kf"][0]


@pytest.mark.slow
def test_the_fit_recovers_the_parameters_from_encoder_counts_within_its_intervals(
        encoder_log: Log) -> None:
    """95 % intervals: on other seeds and noise levels an estimate falls outside now and
    then (docs/fit.md gives the measured coverage); this seeded log has all inside."""
    keys = ("Kf", "Kt", "lag", "damping", "com")
    res = core.fit("hover", encoder_log, keys)
    ratio = _within(res, TRUTH, keys)
    assert max(ratio.values()) < 1.0, ratio
    # the unfitted rig's values are far outside: the log carries the information
    for e in res.estimates:
        assert abs(e.value - e.nominal) > 2 * e.half_width, e


@pytest.mark.slow
def test_a_fit_on_one_span_predicts_another_better_than_the_unfitted_rig(encoder_log: Log
                                                                         ) -> None:
    fit_span, held_out = encoder_log.window(0.0, 7.0), encoder_log.window(7.0, 12.0)
    res = core.fit("hover", fit_span, ("Kf", "Kt", "lag", "com"), holdout={"held": held_out})
    before, after = res.predictions["held"]
    assert after.rms_all_rad < 0.5 * before.rms_all_rad, (before.line(), after.line())
    # the same number from the rig folder it writes, measured afresh
    again = core.predict(res.rig, held_out)
    assert again.rms_all_rad == pytest.approx(after.rms_all_rad, rel=1e-12)


# ------------------------------------------------------------------------ the command

def test_quadrig_fit_writes_a_rig_folder_that_loads_and_refuses_to_overwrite(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = Truth(kf_factor=1.1, lag_s=0.02)
    csv = tmp_path / "log.csv"
    csv.write_text(write_csv(closed_loop_log(truth, duration_s=5.0, quantize=False)))
    out = tmp_path / "fitted"
    argv = ["fit", str(csv), "--rig", "hover", "-o", str(out), "--params", "Kf,lag",
            "--window", "0:3.5"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "prediction error, held out" in text
    for name in ("rig.toml", "hover.xml", "gains/robust.toml", "fit.md", "fit.json",
                 "fit_angles.png", "fit_residuals.png"):
        assert (out / name).is_file(), name
    fitted = load_rig_folder(out)
    true = _true_values(truth)
    assert fitted.params.Kf == pytest.approx(true["Kf"][0], rel=0.01)
    assert fitted.params.motor_lag_s == pytest.approx(0.02, rel=0.05)
    md = (out / "fit.md").read_text()
    assert "| Kf | N/V | 0.1188 |" in md and "Prediction error before and after" in md
    before = (out / "hover.xml").read_bytes()
    assert main(argv) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert (out / "hover.xml").read_bytes() == before
    # --check on the fitted folder and on the unfitted rig
    assert main(["fit", "--check", str(csv), "--rig", str(out), "--window", "3.5:"]) == 0
    fitted_line = capsys.readouterr().out
    assert main(["fit", "--check", str(csv), "--rig", "hover", "--window", "3.5:"]) == 0
    unfitted_line = capsys.readouterr().out

    def rms(line: str) -> float:
        return float(line.split("): ")[1].split(" deg")[0])
    assert rms(fitted_line) < 0.5 * rms(unfitted_line), (fitted_line, unfitted_line)


def test_quadrig_fit_refuses_bad_options_in_one_line(tmp_path: Path, clean_log: Log,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    csv = tmp_path / "log.csv"
    csv.write_text(write_csv(clean_log))
    for argv, message in (
            (["fit", str(csv), "--rig", "hover"], "-o FOLDER is required"),
            (["fit", str(csv), "--rig", "hover", "-o", str(tmp_path / "x"), "--params", "bb"],
             "unknown parameter 'bb'"),
            (["fit", str(csv), "--rig", "hover", "-o", str(tmp_path / "x"), "--params", "b"],
             "'b' is not a parameter of a voltage rig"),
            (["fit", "--check", str(csv), "--rig", "hover", "-o", str(tmp_path / "x")],
             "takes no -o"),
            (["fit", str(csv), "--rig", "nosuchrig", "-o", str(tmp_path / "x")],
             "unknown rig 'nosuchrig'"),
            (["fit", str(csv), "--rig", "hover", "-o", str(csv)], "-o .* is the input"),
            (["fit", str(tmp_path / "none.csv"), "--rig", "hover", "--check"],
             "no such file")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and __import__("re").search(message, err), (argv, err)


def test_a_fitted_folder_is_refit_from_its_own_values(tmp_path: Path, clean_log: Log) -> None:
    """A fitted rig folder is a rig like any other: copied elsewhere, it loads and fits."""
    res = core.fit("hover", clean_log.window(0, 3), ("Kf",))
    from quadrig_mj.fit.write import write_fit

    write_fit(res, tmp_path / "a", False, rig_text="hover", log_text="log.csv",
              command="test")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    again = core.fit(tmp_path / "b", clean_log.window(0, 3), ("Kf",))
    kf0 = next(e for e in res.estimates if e.key == "Kf")
    kf1 = next(e for e in again.estimates if e.key == "Kf")
    # MjSpec.to_xml writes 6 significant digits: far inside the interval
    assert kf1.nominal == pytest.approx(kf0.value, rel=1e-5)
    assert abs(kf0.value - kf1.nominal) < 0.01 * kf0.half_width
    assert kf1.value == pytest.approx(kf0.value, abs=0.01 * kf0.half_width)


def test_a_seed_recording_is_read_as_a_log_by_role(tmp_path: Path) -> None:
    """MCAP of the seed's rig: its state order is (phi, theta, psi) = (pitch, roll, yaw)
    (models/rig.toml); the log's is (yaw, pitch, roll); the inputs are the commands."""
    from quadrig_mj.recording.reader import load_recording

    out = tmp_path / "run.mcap"
    assert main(["run", "--controller", "lqr", "--duration", "0.2", "-o", str(out)]) in (0, 1)
    rec = load_recording(out)
    log = read_log(out, SEED)
    n = len(rec.t_cmd)
    assert len(log) == n and log.input_names == ("omega1", "omega2", "omega3", "omega4")
    np.testing.assert_array_equal(log.inputs, rec.u_cmd)
    np.testing.assert_array_equal(log.angles, rec.angles[:n][:, [2, 0, 1]])
    np.testing.assert_array_equal(log.t, rec.t_cmd)
    with pytest.raises(QuadrigError, match="rig hover is a voltage rig"):
        read_log(out, HOVER)
    with pytest.raises(QuadrigError, match="'Kf' is not a parameter of rig seed"):
        core.fit("seed", log, ("Kf",))


def test_a_hover_recording_is_fitted(tmp_path: Path) -> None:
    """MCAP of a Hover run (`quadrig run --rig FOLDER ... -o RUN.mcap`): the recorded
    angles are the plant's (exact), the inputs what the motors got; the fit finds Kf."""
    from fitlogs import truth_folder
    from quadrig_mj.sim.scenarios import builtin_path

    truth = Truth(kf_factor=1.1)
    folder = truth_folder(truth, tmp_path / "truth")
    sc = tmp_path / "sq.toml"
    sc.write_text(f'extends = "{builtin_path("hover_square")}"\nrig = "{folder}"\n'
                  "duration_s = 4.0\ncontrol_period_s = 0.002\n")
    out = tmp_path / "run.mcap"
    assert main(["run", "--controller", "courseware-lqr", "--scenario", str(sc), "-o",
                 str(out)]) in (0, 1)
    log = read_log(out, HOVER)
    assert log.input_names == ("v_front", "v_back", "v_right", "v_left")
    res = core.fit("hover", log, ("Kf",), rounds=1)
    kf = res.estimates[0]
    assert abs(kf.value - 1.1 * 0.1188) < max(kf.half_width, 1e-6 * kf.value), kf


@pytest.mark.slow
def test_every_parameter_at_once_on_a_clean_log_with_friction() -> None:
    """All seven of a voltage rig (friction and the inertias with their prior too): 13
    values, ~15 s."""
    truth = dataclasses.replace(TRUTH, friction=(0.002, 0.002, 0.002))
    log = closed_loop_log(truth, duration_s=6.0, quantize=False)
    voltage = tuple(k for k in PARAM_KEYS if "voltage" in core.CATALOGUE[k].kinds)
    assert len(voltage) == 7
    res = core.fit("hover", log, voltage)
    keys = tuple(k for k in voltage if k != "inertia")
    ratio = _within(res, truth, keys)
    assert max(ratio.values()) < 1.0, ratio
    # the inertias: the truth's are the unfitted rig's (armature 0) -> within intervals
    for e in (e for e in res.estimates if e.key == "inertia"):
        assert abs(e.value) < e.half_width, e
    fitted = res.rig
    assert fitted.model.na == 4 and fitted.params.frictionloss == pytest.approx(
        truth.friction, rel=0.02)
