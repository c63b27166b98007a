"""The compiled whole-run loop (quadrig_mj.sim.wholerun) against the per-sample loop.

Both call the same kernels in the same order, so inside one process every status,
message, trajectory, command, info column and metric must be bit for bit the same on
both paths, alone and inside batches of different plants (and with threads).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quadrig_controllers import make
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import Perturbation
from quadrig_mj.sim.faults import Recovery, RotorFault, SensorDropout, TorqueDisturbance
from quadrig_mj.sim import wholerun
from quadrig_mj.sim.loop import run_batch, simulate
from quadrig_mj.sim.metrics import compute
from quadrig_mj.sim.reference import Reference, Step
from quadrig_mj.sim.scenario import Scenario
from quadrig_mj.sim.scenarios import controllers_model, load_scenario
from quadrig_mj.sim.verdict import Criteria

from test_loop import _assert_same

#: The runs here are short (they compare the two paths, not settling): any angle error at
#: the end passes (and counts as recovered after a fault), so a run that reaches its horizon
#: is "ok" (the verdict's default bands would make them "not-regulated").
LOOSE = {"criteria": Criteria(final_error_rad=4.0), "recovery": Recovery(tol_rad=4.0)}
REAL = dataclasses.replace(load_scenario("realistic").scenario, **LOOSE)
BOARD = dataclasses.replace(REAL.hardware, freeze_guard=False)
BASE = Scenario(name="base", duration_s=0.4, initial_angles_rad=(0.3, -0.2, 0.4), **LOOSE)
#: name -> (scenario, controller config, expected status)
CASES = {
    "ok": (BASE, {}, "ok"),
    "not-regulated": (dataclasses.replace(BASE, criteria=Criteria()), {}, "not-regulated"),
    "lqi-ok": (dataclasses.replace(BASE, perturbation=Perturbation(b=0.8)),
               {"integral": True}, "ok"),
    # spinning towards the yaw stop faster than the rotors can brake it
    "limit-hit": (dataclasses.replace(BASE, initial_angles_rad=(0.0, 0.0, 3.0),
                                      initial_rates_rad_s=(0.0, 0.0, 6.0)), {}, "limit-hit"),
    # stiff gains: the rotor limits cut the command for longer than allowed
    "saturated": (dataclasses.replace(BASE, max_saturation_s=0.01),
                  {"q_angle": 1e8, "q_yaw": 1e8, "integral": True}, "saturated"),
    # absurd rates against held stops: a bad acceleration, MuJoCo resets the data
    "diverged": (dataclasses.replace(BASE, initial_rates_rad_s=(1e5, 1e5, 1e5), stops="hold"),
                 {}, "diverged"),
    "held": (dataclasses.replace(BASE, stops="hold", initial_angles_rad=(0.6, 0.0, 0.0),
                                 initial_rates_rad_s=(8.0, 0.0, 0.0)), {}, "ok"),
    # the realistic rig's sensors and board (all but the freeze guard), with motor lag
    "board": (dataclasses.replace(REAL, duration_s=0.4, hardware=BOARD), {"integral": True},
              "ok"),
    "board-measured": (dataclasses.replace(BASE, seed=3, hardware=dataclasses.replace(
        BOARD, rotor_speed_feedback="measured", rotor_speed_noise_std_rad_s=0.5, rates="ideal",
        command_delay_samples=3)), {}, "ok"),
    # faults: a rotor loss, an encoder dropout (on the board and on ideal sensors), a torque
    "faults-board": (dataclasses.replace(REAL, duration_s=0.4, hardware=BOARD, faults=(
        RotorFault(2, 0.05, 0.3), SensorDropout("phi", 0.1, 0.05),
        TorqueDisturbance(0.15, (0.0, 0.01, 0.0), 0.05))), {"integral": True}, "ok"),
    "faults-ideal": (dataclasses.replace(BASE, faults=(
        SensorDropout("theta", 0.05, 0.1), TorqueDisturbance(0.2, (0.02, 0.0, 0.0)))),
        {}, "ok"),
    "fault-diverges": (dataclasses.replace(BASE, faults=(
        TorqueDisturbance(0.03, (1e15, 0, 0)), RotorFault(1, 0.2, 0.5))), {}, "diverged"),
}


def _controller(sc: Scenario, cfg: dict):
    return make("lqr", controllers_model(sc), cfg)


@pytest.fixture(scope="module")
def per_sample():
    out = {}
    for name, (sc, cfg, status) in CASES.items():
        r = simulate(sc, _controller(sc, cfg), compiled=False)
        assert r.status == status, (name, r.message)
        out[name] = r
    return out


def test_every_status_same_on_both_paths(per_sample):
    for name, (sc, cfg, status) in CASES.items():
        c = _controller(sc, cfg)
        assert wholerun.covers([sc], [c], False)
        r = simulate(sc, c, compiled=True)
        _assert_same(r, per_sample[name], name)
        ma, mb = compute(r, 1.0), compute(per_sample[name], 1.0)
        np.testing.assert_equal(ma.as_dict(), mb.as_dict(), err_msg=name)  # NaN == NaN
    assert "MuJoCo reset the data" in per_sample["diverged"].message
    assert len(per_sample["faults-board"].events) == 5
    assert [e[1] for e in per_sample["fault-diverges"].events] == [
        "torque [1000000000000000.0, 0, 0] N m on the frame"]  # the run ended before 0.2 s


@pytest.mark.parametrize("nthread", [1, 2])
def test_a_compiled_batch_equals_runs_alone(per_sample, nthread):
    names = list(CASES)[::-1]
    scs = [CASES[n][0] for n in names]
    results = run_batch(scs, [_controller(sc, CASES[n][1]) for n, sc in zip(names, scs)],
                        nthread=nthread)
    for name, r in zip(names, results):
        _assert_same(r, per_sample[name], name)


def test_metrics_only_and_tracking_match():
    sc = dataclasses.replace(BASE, reference=Reference(theta=(Step(0.2, 0.1),)))
    c = _controller(sc, {"integral": True})
    a = simulate(sc, c, keep="metrics", compiled=True)
    b = simulate(sc, c, keep="metrics", compiled=False)
    assert a.info == b.info == {} and a.x_sensed is None
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.ref, b.ref)
    assert np.ptp(a.ref[:, 1]) == pytest.approx(0.2)


def test_the_board_is_modelled(per_sample):
    r, ideal = per_sample["board"], per_sample["ok"]
    q = REAL.hardware.angle_resolution_rad
    assert not np.array_equal(r.x_sensed, r.x[:-1])
    assert np.abs(r.x_sensed[:, :3] - r.x[:-1, :3]).max() < q + 6 * 5e-4  # a count + noise
    np.testing.assert_array_equal(r.omega_out[1:], r.omega_cmd[:-1])  # one-sample delay
    np.testing.assert_array_equal(r.omega_sensed[1:], r.omega_out[:-1])  # commanded speeds
    assert per_sample["board-measured"].omega_out[3:].tolist() == \
        per_sample["board-measured"].omega_cmd[:-3].tolist()
    assert ideal.x_sensed is not None and np.array_equal(ideal.x_sensed, ideal.x[:-1])


@pytest.mark.parametrize("cfg", [{}, {"integral": True}])
def test_gain_scheduling_same_on_both_paths(cfg):
    sc = dataclasses.replace(BASE, duration_s=0.25, initial_angles_rad=(0.5, -0.3, 0.6),
                             perturbation=Perturbation(inertia=(1.3, 0.8, 1.1)))
    a, b = (simulate(sc, make("gain-scheduled", controllers_model(sc), cfg), compiled=c)
            for c in (True, False))
    # gain_norm: ||K||_F summed in another order by numpy (info only, not fed back)
    np.testing.assert_allclose(a.info.pop("gain_norm"), b.info.pop("gain_norm"), rtol=1e-15)
    _assert_same(a, b, f"gain-scheduled {cfg}")
    assert a.status == "ok" and a.info["riccati_iterations"].sum() > 0


def test_what_it_does_not_cover_runs_per_sample():
    c = _controller(BASE, {})
    assert not wholerun.covers([BASE], [c], True)  # observers need every sample
    fl = make("feedback-linearization", controllers_model(BASE))
    assert wholerun.covers([BASE], [fl], False)
    sub = type("SubFL", (type(fl),), {})(controllers_model(BASE))
    assert not wholerun.covers([BASE], [sub], False)  # a subclass may change the law
    with pytest.raises(QuadrigError, match="does not cover"):
        simulate(BASE, sub, compiled=True)
    assert simulate(BASE, sub).status == "ok"  # auto: the per-sample loop


# ------------------------------------------------------------------ the torque controllers
#: name -> (controller, config): every torque law, variant and option, the robust option
#: sets (``robust_options``) and the committed gain sets.
TORQUE = {
    "fl": ("feedback-linearization", {}),
    "fl-robust-options": ("feedback-linearization",
                          {"integral": True, "spinup_feedforward": True, "ki_psi": 1.0}),
    "fl-integral-limit": ("feedback-linearization", {"integral": True, "integral_limit": 0.01}),
    "smc-sign": ("sliding-mode", {}),
    "smc-sign-spinup": ("sliding-mode", {"spinup_feedforward": True}),
    "smc-boundary": ("sliding-mode", {"variant": "boundary", "boundary_layer": 0.05}),
    "smc-super-twisting": ("sliding-mode", {"variant": "super-twisting"}),
    "smc-robust-options": ("sliding-mode", {"variant": "super-twisting",
                                            "spinup_feedforward": True}),
    "smc-integral-surface": ("sliding-mode", {"integral": True, "spinup_feedforward": True}),
    "pid": ("pid", {}),
    # stiff: the allocation cuts commands and the integrals are held (anti-windup)
    "pid-stiff": ("pid", {"kp_phi": 3000.0, "kp_theta": 3000.0, "kd_phi": 60.0,
                          "kd_theta": 60.0}),
    "smc-integral-stiff": ("sliding-mode", {"integral": True, "k_phi": 5.0, "k_theta": 5.0}),
}
TRACK = dataclasses.replace(BASE, duration_s=0.3, reference=Reference(theta=(Step(0.1, 0.1),)))
FAULTY = dataclasses.replace(REAL, duration_s=0.3, hardware=BOARD, faults=(
    RotorFault(2, 0.05, 0.3), SensorDropout("phi", 0.1, 0.05),
    TorqueDisturbance(0.15, (0.0, 0.01, 0.0), 0.05)))
SHORT = [dataclasses.replace(BASE, duration_s=0.3), TRACK, FAULTY]


def _torque_runs(name: str, cfg: dict, compiled: bool) -> list:
    return run_batch(SHORT, [make(name, controllers_model(sc), cfg) for sc in SHORT],
                     compiled=compiled)


def _assert_runs_same(a: list, b: list, where: str) -> None:
    for sc, ra, rb in zip(SHORT, a, b):
        _assert_same(ra, rb, f"{where} {sc.name}")
        np.testing.assert_equal(compute(ra, 1.0).as_dict(), compute(rb, 1.0).as_dict(),
                                err_msg=f"{where} {sc.name}")


@pytest.mark.parametrize("case", list(TORQUE))
def test_torque_controllers_same_on_both_paths(case):
    name, cfg = TORQUE[case]
    c = make(name, controllers_model(BASE), cfg)
    assert wholerun.covers(SHORT, [c] * 3, False)
    a, b = _torque_runs(name, cfg, True), _torque_runs(name, cfg, False)
    _assert_runs_same(a, b, case)
    assert all(np.isfinite(r.omega_cmd).all() for r in a)
    info = a[0].info
    assert ("z_psi" in info) == ("z" in c.integrators)
    assert ("w_psi" in info) == ("w" in c.integrators)
    if case.endswith("stiff"):
        assert a[1].saturated.any() and (a[1].info["integrating"] < 3).any()


@pytest.mark.parametrize("gains", ["paper", "robust"])
def test_torque_gain_sets_same_on_both_paths(gains):
    from quadrig_mj.studies.tuning import controller_config

    for name in ("feedback-linearization", "sliding-mode", "pid"):
        cfg = controller_config(name, gains=gains)
        _assert_runs_same(_torque_runs(name, cfg, True), _torque_runs(name, cfg, False),
                          f"{gains} {name}")


def test_torque_statuses_same_on_both_paths():
    """limit-hit, saturated and diverged end a torque controller's run alike on both paths."""
    cases = [(CASES["limit-hit"][0], "pid", {}, "limit-hit"),
             (CASES["saturated"][0], "feedback-linearization",
              {"kp_phi": 1e5, "kp_theta": 1e5, "integral": True}, "saturated"),
             (CASES["diverged"][0], "sliding-mode", {"variant": "super-twisting"}, "diverged")]
    for sc, name, cfg, status in cases:
        a, b = (simulate(sc, make(name, controllers_model(sc), cfg), compiled=c)
                for c in (True, False))
        assert b.status == status, (name, b.message)
        _assert_same(a, b, f"{name} {status}")


STIFF = TORQUE["pid-stiff"][1]


@pytest.mark.parametrize("name, cfg", [
    TORQUE["smc-robust-options"], TORQUE["smc-integral-stiff"],
    ("feedback-linearization", {**TORQUE["fl-robust-options"][1], **STIFF}),
    ("pid", STIFF)])
def test_the_compiled_step_is_the_python_sequence(name, cfg):
    """The per-sample update of a built-in torque controller (one compiled step) gives the
    bits of the Python sequence -- integrators, torques, spin-up, allocator, anti-windup
    hold -- that a subclass without its own ``law_code`` runs."""
    sc = SHORT[1]
    c = make(name, controllers_model(sc), cfg)
    py = type("Python" + type(c).__name__, (type(c),), {})(controllers_model(sc), cfg)
    assert type(py).__dict__.get("law_code") is None
    a, b = simulate(sc, c, compiled=False), simulate(sc, py, compiled=False)
    _assert_same(a, b, name)
    if "z" in c.integrators:  # the allocation cut some commands: the integrals were held
        assert a.saturated.any() and (a.info["integrating"] < 3).any()


def test_one_torque_controller_for_a_batch():
    """One controller object for several runs: the per-sample path steps them as rows of one
    compiled call, the whole-run path one by one, with the same bits."""
    name, cfg = TORQUE["smc-robust-options"]
    c = make(name, controllers_model(BASE), cfg)
    a, b = (run_batch(SHORT, [c] * 3, compiled=k) for k in (True, False))
    _assert_runs_same(a, b, "shared")


# ------------------------------------------------------------------ the seed-equations plant
SEED = load_scenario("nominal_seed").scenario
#: The seed's plant: regulation, the uncertain plant (its own perturbed parameters), the
#: board with an encoder dropout (the plant models no rotor or torque faults), a stop.
SEED_CASES = {
    "nominal": (dataclasses.replace(SEED, duration_s=0.5, **LOOSE), "ok"),
    "uncertain": (dataclasses.replace(load_scenario("uncertain_seed").scenario, duration_s=0.5,
                                      **LOOSE), "ok"),
    "board-dropout": (dataclasses.replace(SEED, duration_s=0.5, hardware=BOARD, faults=(
        SensorDropout("phi", 0.1, 0.05),), **LOOSE), "ok"),
    "limit-hit": (dataclasses.replace(SEED, duration_s=0.5, initial_angles_rad=(0.0, 0.0, 3.0),
                                      initial_rates_rad_s=(0.0, 0.0, 6.0), **LOOSE),
                  "limit-hit"),
}


@pytest.mark.parametrize("name", ["lqr", "gain-scheduled", "feedback-linearization",
                                  "sliding-mode", "pid"])
def test_seed_equations_plant_same_on_both_paths(name):
    scs = [sc for sc, _ in SEED_CASES.values()]
    cs = [make(name, controllers_model(sc)) for sc in scs]
    assert wholerun.covers(scs, cs, False)
    a, b = run_batch(scs, cs, compiled=True), run_batch(scs, cs, compiled=False)
    for (case, (sc, status)), ra, rb in zip(SEED_CASES.items(), a, b):
        if name == "gain-scheduled":  # info only (numpy sums the norm in another order)
            np.testing.assert_allclose(ra.info.pop("gain_norm"), rb.info.pop("gain_norm"),
                                       rtol=1e-15)
        _assert_same(ra, rb, f"{name} {case}")
        if name == "lqr":
            assert rb.status == status, (case, rb.message)


# ------------------------------------------------------------------ the board's freeze guard
GUARDED = {
    # realistic's board with its freeze guard: a still rig never trips it
    "realistic": dataclasses.replace(REAL, duration_s=0.4),
    # an encoder dropout while phi moves: the guard reports the prediction, then lets go
    # (the guard trips at 0.203 s under LQR and PID, and lets go when phi counts again)
    "dropout": dataclasses.replace(load_scenario("sensor_dropout").scenario, duration_s=0.6,
                                   **LOOSE),
    # a guarded run beside an unguarded one (the batch runs the guard for both)
    "unguarded": dataclasses.replace(REAL, duration_s=0.4, hardware=BOARD),
}


@pytest.mark.parametrize("name", ["lqr", "feedback-linearization", "sliding-mode", "pid"])
def test_freeze_guard_same_on_both_paths(name):
    scs = list(GUARDED.values())
    cs = [make(name, controllers_model(sc)) for sc in scs]
    assert wholerun.covers(scs, cs, False)
    for keep in ("full", "metrics"):
        a = run_batch(scs, cs, compiled=True, keep=keep)
        b = run_batch(scs, cs, compiled=False, keep=keep)
        for case, ra, rb in zip(GUARDED, a, b):
            _assert_same(ra, rb, f"{name} {case} {keep}")
            assert ra.events == rb.events, (name, case)
    full = run_batch(scs, cs, compiled=True)
    assert not full[0].info["board_freeze_guard"].any()
    assert "board_freeze_guard" not in full[2].info
    if name in ("lqr", "pid"):
        texts = [e[1] for e in full[1].events]
        assert texts[:2] == ["phi encoder drops out",
                             "phi freeze guard on: the board reports its prediction"], texts
        assert texts[-2:] == ["phi encoder counts again",  # a sample's fault events first
                              "phi freeze guard off: the board reports the reading"], texts
        assert full[1].info["board_freeze_guard"][:, 0].any()
