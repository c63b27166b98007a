"""The MJCF rig: compiles, carries the OS4 parameters, steps cleanly, drives its rotors.

Every number a test compares against is either derived here from the model's own parameters
or quoted from DESIGN.md's table of defaults (Bouabdallah's OS4), which the MJCF must carry.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from quadrig_mj.plant.model import DEFAULT_MODEL, SPIN, Perturbation, load_rig
from quadrig_mj.plant.rotor import RotorDrive
from quadrig_mj.recording.render import SCENE_PATH

from conftest import REPO

#: DESIGN.md "Default parameters" (OS4): m [kg], l [m], Ix, Iy, Iz, Jp [kg m^2], b [N s^2],
#: d [N m s^2]. Ix, Iy, Iz are of the whole moving quadrotor assembly (frame + propellers).
OS4 = {"mass_kg": 0.65, "arm_m": 0.23, "Ix": 7.5e-3, "Iy": 7.5e-3, "Iz": 1.3e-2,
       "Jp": 6e-5, "b": 3.13e-5, "d": 7.5e-7}


def test_model_compiles_with_expected_structure(rig):
    m = rig.model
    # 3 gimbal hinges + 4 propeller hinges; 4 speed servos + 4 aero actuators.
    assert (m.njnt, m.nv, m.nu) == (7, 7, 8)
    assert m.na == 0  # no motor lag unless asked for
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_parameters_read_back_equal_os4_defaults(rig):
    p = rig.params
    # The loader derives Ix, Iy, Iz by summing frame and propeller inertias (parallel-axis
    # terms included) in double precision from numbers printed with <= 5 digits, so the
    # read-back equals the table up to a few ulp: rel 1e-12 is far above that rounding.
    for name, want in OS4.items():
        assert getattr(p, name) == pytest.approx(want, rel=1e-12), name


def _key_numbers(attr: str) -> tuple[np.ndarray, np.ndarray]:
    """Values of the hover keyframe's ``attr`` as printed in rig.xml, with their ulp."""
    key = ET.parse(DEFAULT_MODEL).getroot().find("keyframe/key[@name='hover']")
    words = key.get(attr).split()
    ulp = [10.0 ** -(len(w.split(".")[1]) if "." in w else 0) for w in words]
    return np.array([float(w) for w in words]), np.array(ulp)


def test_hover_keyframe_matches_derived_hover(rig):
    p = rig.params
    w_h = math.sqrt(p.mass_kg * p.gravity_m_s2 / (4 * p.b))
    assert p.omega_hover == pytest.approx(w_h, rel=1e-15)
    qvel, qvel_ulp = _key_numbers("qvel")
    ctrl, ctrl_ulp = _key_numbers("ctrl")
    m = rig.model
    want_qvel = np.zeros(m.nv)
    want_qvel[rig.prop_dof] = w_h
    want_ctrl = np.zeros(m.nu)
    # Speed servo: torque kv (ctrl - Omega) must carry the drag d Omega^2 at steady state,
    # so the servo command is Omega + d Omega^2 / kv (the feed-forward); aero ctrl = Omega^2.
    want_ctrl[rig.motor] = w_h + p.d * w_h**2 / p.kv
    want_ctrl[rig.aero] = w_h**2
    # A printed decimal is the exact value rounded (or truncated) to its last digit, so it
    # is within one unit of that digit; a wrong digit anywhere fails.
    assert np.all(np.abs(qvel - want_qvel) < qvel_ulp)
    assert np.all(np.abs(ctrl - want_ctrl) < ctrl_ulp)
    d = rig.make_data("hover")
    assert np.allclose(rig.state(d), 0.0)


# ------------------------------------------------------------------ 10 s stepping
def _stepping_commands(k: int, steps_per_s: int, w_h: float, w_max: float) -> np.ndarray:
    """Deterministic rotor commands at physics step ``k`` of the 10 s run (a pattern a second).

    Differential patterns push phi, theta and psi into their stops; the collective sweep
    visits the whole speed range from 0 to ``w_max`` (held for the sweep's last 5 %).
    """

    def torques(ax: float, ay: float, az: float, delta: float) -> np.ndarray:
        w = np.full(4, w_h)
        w[3] += delta * ax  # tau_x = l b (O4^2 - O2^2)
        w[1] -= delta * ax
        w[2] += delta * ay  # tau_y = l b (O3^2 - O1^2)
        w[0] -= delta * ay
        return w - delta * az * SPIN  # tau_z = -d sum(s_i O_i^2): az > 0 speeds up 1, 3

    seg, tau = divmod(k, steps_per_s)
    tau, t = tau / steps_per_s, k / steps_per_s
    pattern = {1: (1, 0, 0, 8.0), 2: (-1, 0, 0, 8.0), 3: (-1, 1, 0, 8.0), 4: (-1, -1, 0, 8.0),
               5: (1, 1, 0, 8.0), 6: (0, 0, 1, 20.0), 8: (0, 0, -1, 20.0)}
    if seg == 0:  # hover with four incommensurate wiggles
        return w_h + 20 * np.sin(2 * np.pi * np.array([2, 3, 5, 7]) * t
                                 + np.arange(4) * np.pi / 2)
    if seg == 7:
        return np.full(4, min(1.05 * w_max * tau, w_max))
    if seg in pattern:
        return torques(*pattern[seg])
    return np.full(4, w_h)


def test_ten_seconds_of_stepping_no_warning_limits_hold(rig):
    m = rig.model
    d = rig.make_data("hover")
    drive = RotorDrive(rig, d)
    p = rig.params
    steps_per_s = round(1.0 / m.opt.timestep)
    n = 10 * steps_per_s
    X = np.zeros((n, 6))
    a_free = np.zeros((n, 3))  # unconstrained accelerations qacc_smooth (seed order)
    cmd_min, cmd_max = np.inf, -np.inf
    for k in range(n):
        applied = drive.command(_stepping_commands(k, steps_per_s, p.omega_hover, p.omega_max))
        cmd_min, cmd_max = min(cmd_min, applied.min()), max(cmd_max, applied.max())
        drive.step()
        X[k] = rig.state(d)
        a_free[k] = d.qacc_smooth[rig.angle_dof]
    assert cmd_min == p.omega_min and cmd_max == p.omega_max  # the whole range was used
    assert [w.number for w in d.warning] == [0] * len(d.warning), "MuJoCo warned"
    assert np.all(np.isfinite(X))
    for j, name in enumerate(("phi", "theta", "psi")):
        lo, hi = rig.joint_range(name)
        over = np.maximum(X[:, j] - hi, lo - X[:, j])
        inside = over <= 0
        entries = np.flatnonzero(~inside[1:] & inside[:-1]) + 1
        if name != "psi":
            assert len(entries) >= 2, f"{name} never reached its stops"
        if not len(entries):
            continue
        # Overshoot bound from MuJoCo's soft limit. With solref (tc, zeta) and impedance
        # d in [dmin, dmax] (solimp), the violation r obeys r'' = -d b r' - d k r + (1-d) a0
        # with b = 2/(dmax tc), k = d/(dmax^2 tc^2 zeta^2): a damped oscillator with
        # omega_n = (d/dmax)/(tc zeta) >= dmin/(dmax tc) and damping ratio zeta = 1 (the
        # default, asserted). A critically damped oscillator entering with speed v_in peaks
        # at v_in/(e omega_n); a push a0 adds at most its static offset (1-d) a0/(d k) (no
        # overshoot when critically damped); the discrete step can enter up to v_in dt late.
        jid = rig.angle_joint[name]
        tc, zeta = m.jnt_solref[jid]
        dmin, dmax = m.jnt_solimp[jid][:2]
        assert zeta == 1.0
        v_in = np.abs(X[entries, 3 + j]).max()
        push = np.where(X[:, j] > hi, a_free[:, j], -a_free[:, j])[~inside]
        a0 = max(push.max(), 0.0)
        bound = (v_in * (tc * (dmax / dmin) / math.e + m.opt.timestep)
                 + (1 - dmin) * a0 * tc**2 * (dmax / dmin) ** 2)
        assert over.max() <= bound, f"{name} overshoots its stop by {over.max():.4g} rad"
        # The run must stay in the rig's operating envelope for the bound to be the point:
        # a few degrees of soft-limit give, not a pass-through.
        assert bound < math.radians(5)


# ----------------------------------------------------------------- rotor model
def test_rotor_drive_thrust_and_drag_match_coefficients(rig):
    """Aero actuators give thrust b Omega^2 along the frame z and drag torque d Omega^2."""
    m = rig.model
    d = rig.make_data("hover")
    drive = RotorDrive(rig, d)
    p = rig.params
    omega = np.array([150.0, 260.0, 310.0, 90.0])
    rig.set_state(d, np.array([0.3, -0.2, 0.7, 0.0, 0.0, 0.0]), omega)
    drive.apply_aero()
    mujoco.mj_forward(m, d)
    # Actuator force (before the gear) is the ctrl Omega^2 itself.
    np.testing.assert_allclose(d.actuator_force[rig.aero], omega**2, rtol=1e-15)
    # Generalized force of the aero actuators from MuJoCo's transmission...
    moment = np.zeros((m.nu, m.nv))
    mujoco.mju_sparse2dense(moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr,
                            d.moment_colind)
    q_mj = moment[rig.aero].T @ d.actuator_force[rig.aero]
    # ...and by hand from the kinematics only: each rotor pushes b Omega^2 along the
    # frame's z at its site and twists its propeller by -s_i d Omega^2 about z (against
    # its spin s_i z); each joint takes the component of the total moment on its axis.
    frame = rig.body["frame"]
    z = d.xmat[frame].reshape(3, 3)[:, 2]
    moment_about_centre = np.zeros(3)
    q_hand = np.zeros(m.nv)
    for i in range(4):
        r = d.site_xpos[rig.site[i]] - d.xpos[frame]
        drag = -SPIN[i] * p.d * omega[i] ** 2 * z
        moment_about_centre += np.cross(r, p.b * omega[i] ** 2 * z) + drag
        q_hand[rig.prop_dof[i]] = (SPIN[i] * z) @ drag  # = -d Omega_i^2 on its own joint
    for name, j in rig.angle_joint.items():
        q_hand[m.jnt_dofadr[j]] = d.xaxis[j] @ moment_about_centre
    # Both are a handful of products of O(1) numbers: agreement to 1e-12 of the largest
    # entry leaves four orders of magnitude over double rounding.
    assert np.abs(q_mj - q_hand).max() <= 1e-12 * np.abs(q_hand).max()
    np.testing.assert_allclose(q_hand[rig.prop_dof], -p.d * omega**2, rtol=1e-12)
    # The rotor model itself: RotorDrive.step writes ctrl = Omega^2 of the actual speeds.
    drive.command(omega)
    w_before = rig.rotor_speeds(d)
    drive.step()
    np.testing.assert_array_equal(d.ctrl[rig.aero], w_before**2)
    np.testing.assert_allclose(drive.thrusts(), p.b * rig.rotor_speeds(d) ** 2, rtol=1e-15)


def test_speed_servo_holds_commanded_speed(rig):
    """After the servo settles, propeller speed = command and motor torque = drag."""
    d = rig.make_data(None)
    drive = RotorDrive(rig, d)
    p = rig.params
    # Pairs equal (O1 = O3, O2 = O4): no tilt torque, so the frame only yaws and its
    # angles stay zero; the drag imbalance makes psi_ddot = -d sum(s_i O_i^2) / Iz_eff.
    omega = np.array([150.0, 300.0, 150.0, 300.0])
    rig.set_state(d, np.zeros(6), omega)
    drive.command(omega)
    drive.step(20)
    # The servo's time constant Jp/kv is 10 us, so after 20 steps its transient is gone.
    # The motor torque then carries the drag and spins its propeller up with the frame's
    # yaw (absolute spin rate Omega_i + s_i psi_dot): tau_i = d O_i^2 + s_i Jp psi_ddot,
    # which the servo makes with a speed error -s_i Jp psi_ddot / kv. What is left is the
    # drag change over that error, 2 d Omega (Jp psi_ddot / kv) ~ 2e-8 N m: 1e-5 relative
    # on the torque and 1e-7 rad/s on the speed bound it with margin.
    psi_ddot = d.qacc[rig.angle_dof[2]]
    assert psi_ddot == pytest.approx(-p.d * (omega**2 @ SPIN) / p.Iz_eff, rel=1e-5)
    np.testing.assert_allclose(rig.rotor_speeds(d) - omega, -SPIN * p.Jp * psi_ddot / p.kv,
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose(d.actuator_force[rig.motor],
                               p.d * omega**2 + SPIN * p.Jp * psi_ddot, rtol=1e-5)


def test_command_clips_to_rotor_speed_limits(rig):
    d = rig.make_data("hover")
    drive = RotorDrive(rig, d)
    p = rig.params
    w = drive.command(np.array([-50.0, 100.0, 1e4, p.omega_max]))
    np.testing.assert_array_equal(w, [p.omega_min, 100.0, p.omega_max, p.omega_max])


def test_motor_lag_is_first_order_with_model_time_constant():
    lag = load_rig(motor_lag=True)
    m = lag.model
    tau = lag.params.motor_time_constant_s
    assert m.na == 4 and np.all(m.actuator_dynprm[lag.motor, 0] == tau)
    d = lag.make_data("hover")
    drive = RotorDrive(lag, d)
    w0 = lag.params.omega_hover
    step = 40.0  # collective step: no net torque on the frame, so nothing else moves
    drive.command(np.full(4, w0 + step))
    dt = m.opt.timestep
    n = round(6 * tau / dt)
    y = np.zeros(n)
    for k in range(n):
        drive.step()
        y[k] = (lag.rotor_speeds(d)[0] - w0) / step
    t = dt * np.arange(1, n + 1)
    # Fit log(1 - y) = -(t - t_delay)/tau over the part above rounding noise. The filter
    # (filterexact) is integrated exactly; the speed loop follows its output within one
    # step up to a 1 % residual that shrinks 100x per step (gone after 5 steps), and the
    # drag feed-forward d w^2/kv is linear in the step to 2 d step/kv = 1e-5. So the
    # fitted time constant equals the model's to well within 1e-3.
    sel = slice(5, round(4 * tau / dt))
    slope, icpt = np.polyfit(t[sel], np.log(1 - y[sel]), 1)
    assert -1 / slope == pytest.approx(tau, rel=1e-3)
    # MuJoCo applies the actuator force from the activation before this step's update
    # (actearly off): the speed lags the filter by one physics step.
    assert icpt * tau == pytest.approx(dt, rel=0.05)
    assert y[-1] == pytest.approx(1 - math.exp(-(t[-1] - dt) / tau), abs=1e-3)


def test_perturbation_scales_exactly_the_named_parameters(rig):
    nom = rig.params
    k = Perturbation(inertia=(1.2, 0.8, 1.1), jp=1.5, b=0.9, d=1.3)
    per = load_rig(perturbation=k)
    q = per.params
    # Scaled parameters are a product and a few sums of the spec's numbers: rel 1e-12.
    want = {"Ix": 1.2 * nom.Ix, "Iy": 0.8 * nom.Iy, "Iz": 1.1 * nom.Iz, "Jp": 1.5 * nom.Jp,
            "b": 0.9 * nom.b, "d": 1.3 * nom.d}
    for name, v in want.items():
        assert getattr(q, name) == pytest.approx(v, rel=1e-12), name
    for name in ("mass_kg", "arm_m", "kv", "omega_min", "omega_max", "yaw_ring_inertia",
                 "tilt_ring_inertia", "gravity_m_s2", "timestep_s"):
        assert getattr(q, name) == getattr(nom, name), name
    # MuJoCo's own mass matrix at the zero pose sees the scaled assembly plus the rings.
    M = np.zeros((7, 7))
    d = per.make_data("hover")
    mujoco.mj_fullM(per.model, d, M)
    f = per.angle_dof  # phi, theta, psi
    np.testing.assert_allclose(np.diag(M)[f], [q.Ix_eff, q.Iy_eff, q.Iz_eff], rtol=1e-12)
    np.testing.assert_allclose(np.diag(M)[per.prop_dof], q.Jp, rtol=1e-12)


# ------------------------------------------------------------------ scene and viewer
SCENE = SCENE_PATH


def test_scene_adds_nothing_physical(rig):
    scene = load_rig(SCENE)
    assert scene.params == rig.params
    m = scene.model
    assert m.nbody == rig.model.nbody  # floor and stand are static world geoms
    cams = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)}
    assert {"overview", "tracking"} <= cams
    assert m.nlight >= 1


def _load_view_script():
    spec = importlib.util.spec_from_file_location("quadrig_view", REPO / "scripts" / "view.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["quadrig_view"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_view_script_logic_headless():
    """The viewer's key handling and stepping, without a display."""
    view = _load_view_script()
    session = view.Session(view.DEFAULT_SCENE)
    p = session.rig.params
    np.testing.assert_allclose(session.command(), p.omega_hover)
    assert session.key(view.KEYS["phi+"]) and session.key(view.KEYS["phi+"])
    w = session.command()
    assert w[3] > w[1] and w[0] == w[2]  # tau_x = l b (O4^2 - O2^2) > 0
    assert not session.key(-12345)  # unknown keys are left to the viewer
    session.advance(0.2)
    assert session.data.time == pytest.approx(0.2)
    x = session.rig.state(session.data)
    # phi tilts positive; theta only through the second-order coupling of phi_dot with
    # the small yaw rate that the drag imbalance 2 d delta^2 of the phi pattern makes.
    assert x[0] > 0 and abs(x[1]) < 1e-4 * x[0]
    session.key(view.KEYS["hover"])
    np.testing.assert_allclose(session.command(), p.omega_hover)
    session.key(view.KEYS["collective+"])
    assert np.all(session.command() > p.omega_hover)
