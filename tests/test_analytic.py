"""MuJoCo against the analytic models: the exact gimbal, the seed's eqs. 2.1-2.6, and
one test for each suspected misprint listed in DESIGN.md (which version the physics backs).

"Speed-locked" accelerations: the seed takes the four rotor speeds as inputs held by ideal
speed control, so the propellers never accelerate relative to the frame and their spin-up
reaction never enters. The same assumption applied to MuJoCo's own equations is
``M_ff q_ddot_f = (Q - c)_f`` on the frame rows with the propeller accelerations set to
zero (``MujocoEval.locked_accel`` in conftest.py, from ``mj_fullM`` and ``qfrc_smooth``);
``ExactModel.locked_accel`` is its analytic twin. Comparing the seed with MuJoCo's *full*
``qacc`` instead would mix in the servo's transient, which the seed does not model.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.stats import qmc

from quadrig_mj.plant import analytic as an
from quadrig_mj.plant.model import SPIN
from quadrig_mj.plant.rotor import RotorDrive

SEED_ORDER = [1, 2, 0]  # ExactModel / MuJoCo order (psi, phi, theta) -> (phi, theta, psi)


@pytest.fixture(scope="module")
def lumped(rig) -> an.LumpedParams:
    return an.LumpedParams.from_rig(rig.params)


@pytest.fixture(scope="module")
def exact(rig) -> an.ExactModel:
    return an.ExactModel(rig.params)


def _hover(rig) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(6), np.full(4, rig.params.omega_hover)


# -------------------------------------------------------------- exact model vs MuJoCo
def test_exact_model_matches_mujoco_qacc(rig, mj, exact):
    assert list(rig.angle_dof) == SEED_ORDER  # MuJoCo's dofs are (psi, phi, theta, props)
    # 128 scrambled-Sobol states (seeded): angles over 95 % of each joint range (inside the
    # stops, so no limit constraint), rates in +-5 rad/s, rotor speeds over 0..400 rad/s,
    # servo commands within +-5 rad/s of the speeds.
    pts = qmc.Sobol(14, scramble=True, seed=7).random(128)
    hi = np.array([rig.joint_range(n)[1] for n in ("phi", "theta", "psi")])
    p = rig.params
    worst = {"frame": 0.0, "props": 0.0}
    for s in pts:
        x = np.concatenate([0.95 * hi * (2 * s[:3] - 1), 5.0 * (2 * s[3:6] - 1)])
        omega = p.omega_max * s[6:10]
        u = np.clip(omega + 5.0 * (2 * s[10:14] - 1), p.omega_min, p.omega_max)
        d = mj.forward(x, omega, motor_ctrl=u)
        assert d.nefc == 0  # no constraint active
        a = exact.accel(*an.mj_from_seed(x, omega), u)
        for block, idx in (("frame", rig.angle_dof), ("props", rig.prop_dof)):
            err = np.linalg.norm(a[idx] - d.qacc[idx]) / np.linalg.norm(d.qacc[idx])
            worst[block] = max(worst[block], err)
    # Both sides are double-precision evaluations of the same rigid-body equations (Kane's
    # projection here, MuJoCo's recursive Newton-Euler there), solved with well-conditioned
    # 7x7 inertia matrices (cond ~ 1e3): agreement is rounding-limited (observed ~3e-14);
    # 1e-6 leaves eight orders of margin and still fails on any missing physical term,
    # which would be at least ~Jp/Ix ~ 1e-2 relative.
    assert worst["frame"] <= 1e-6 and worst["props"] <= 1e-6, worst


def test_exact_locked_accel_matches_mujoco_locked(rig, mj, exact):
    pts = qmc.Sobol(10, scramble=True, seed=11).random(32)
    hi = np.array([rig.joint_range(n)[1] for n in ("phi", "theta", "psi")])
    for s in pts:
        x = np.concatenate([0.95 * hi * (2 * s[:3] - 1), 5.0 * (2 * s[3:6] - 1)])
        omega = rig.params.omega_max * s[6:10]
        a_mj = mj.locked_accel(x, omega)
        a_ex = exact.locked_accel(x, omega)
        # Same argument as for qacc: two double-precision evaluations of one equation.
        assert np.linalg.norm(a_mj - a_ex) <= 1e-9 * np.linalg.norm(a_ex)


# --------------------------------------------------------------- seed model vs MuJoCo
def test_seed_equals_mujoco_at_hover(rig, mj, lumped):
    """Hover is an equilibrium of both at every attitude: zero rates, all rotors at O_ss."""
    _, w = _hover(rig)
    for angles in [(0.0, 0.0, 0.0), (0.6, -0.4, 2.0), (-0.65, 0.65, -3.0)]:
        x = np.concatenate([angles, np.zeros(3)])
        a_mj = mj.locked_accel(x, w)
        a_seed = an.seed_accel(lumped, x, w)
        # Torques of O(l b O_ss^2 ~ 0.4 N m) cancel: rounding leaves ~1e-16 of that per
        # term, divided by I ~ 1e-2: 1e-12 rad/s^2 is far above it and far below any
        # physical imbalance (one rotor off by 1e-6 rad/s gives ~1e-5 rad/s^2).
        np.testing.assert_allclose(a_mj, 0.0, atol=1e-12)
        np.testing.assert_allclose(a_seed, 0.0, atol=1e-12)


def test_seed_linear_terms_equal_mujoco_at_hover(rig, mj, lumped):
    x0, w0 = _hover(rig)
    J_mj = mj.locked_jacobian(x0, w0, h=1e-4)
    A, B = an.seed_linearization(lumped, x0, w0, an.CORRECTED)
    J_seed = np.hstack([A[3:], B[3:]])
    # Central differences with h = 1e-4: truncation h^2/6 |f'''| with |f'''| ~ |f'|/1
    # rad (angles) or ~|f'|/O_ss (speeds) gives < 1e-9 of the largest entry; rounding
    # eps |f| / h ~ 1e-12. Bound: 1e-7 of the largest entry (0.43 rad/s^2 per rad/s);
    # a missing ring inertia alone would be 3e-2 of it (see test_misprint6).
    scale = np.abs(J_seed).max()
    assert np.abs(J_mj - J_seed).max() <= 1e-7 * scale
    # The kinematic rows of the seed's A are the identity (misprint 1 corrected).
    np.testing.assert_array_equal(A[:3], np.hstack([np.zeros((3, 3)), np.eye(3)]))


def test_seed_error_shrinks_quadratically_near_hover(rig, mj, lumped):
    x0, w0 = _hover(rig)
    # One fixed deviation touching every term: angles (rad), rates (rad/s), rotor speeds.
    dev = np.array([0.6, -0.5, 0.4, 3.0, -4.0, 2.5, 20.0, -15.0, 10.0, -25.0])
    eps = np.logspace(-3, -1.5, 7)

    def error(conv: an.SeedConventions) -> np.ndarray:
        out = []
        for e in eps:
            z = np.concatenate([x0, w0]) + e * dev
            out.append(np.linalg.norm(mj.locked_accel(z[:6], z[6:])
                                      - an.seed_accel(lumped, z[:6], z[6:], conv)))
        return np.array(out)

    slope = np.polyfit(np.log(eps), np.log(error(an.CORRECTED)), 1)[0]
    # Equal values and Jacobians at hover leave an error C2 eps^2 + C3 eps^3 + ...; the
    # seed lacks some second-order terms (Euler-rate products, angle-dependent inertia),
    # so C2 != 0 and the log-log slope is 2 + O(C3/C2 eps): measured local slopes stay
    # within 2.00-2.03 up to eps = 0.03. +-0.1 tells 2 apart from 1 (a first-order
    # mismatch) and 3 (a model right to second order).
    assert slope == pytest.approx(2.0, abs=0.1)
    # The equations as printed get a linear term wrong (the yaw sign): slope 1.
    slope_printed = np.polyfit(np.log(eps), np.log(error(an.PRINTED)), 1)[0]
    assert slope_printed == pytest.approx(1.0, abs=0.15)


# ----------------------------------------------------------- discretized linearization
def _hover_data(rig):
    """Data at the exact hover equilibrium (the keyframe's numbers are rounded)."""
    d = rig.make_data(None)
    drive = RotorDrive(rig, d)
    w = rig.params.omega_hover
    drive.command(np.full(4, w))
    d.qvel[rig.prop_dof] = w
    drive.apply_aero()
    mujoco.mj_forward(rig.model, d)
    return d


def _transition_fd(rig, d, eps=1e-4):
    """mjd_transitionFD with the rotor model chained: aero ctrl = Omega^2 of the state."""
    m = rig.model
    nx = 2 * m.nv + m.na
    A = np.zeros((nx, nx))
    B = np.zeros((nx, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, A, B, None, None)
    dw2_dx = np.zeros((4, nx))
    dw2_dx[np.arange(4), m.nv + rig.prop_dof] = 2 * d.qvel[rig.prop_dof]
    return A + B[:, rig.aero] @ dw2_dx, B[:, rig.motor]


def test_transition_fd_matches_semi_implicit_discretization(rig, exact):
    d = _hover_data(rig)
    assert np.abs(d.qacc).max() < 1e-8  # a true equilibrium
    A_mj, B_mj = _transition_fd(rig, d)
    A_an, B_an = an.semi_implicit_discretization(exact, d.qpos.copy(), d.qvel.copy(),
                                                 d.ctrl[rig.motor].copy(), rig.model.opt.timestep)
    # Centred differences with eps = 1e-4: truncation ~eps^2 |f'''| and rounding
    # ~1e-16 |v| / eps with propeller speeds |v| ~ 226 rad/s (measured: 4e-6 at eps =
    # 1e-6, 5e-7 at 1e-5, 8e-9 at 1e-4, falling as 1/eps, i.e. rounding-limited). The
    # analytic side is exact (complex step). 1e-5 of the largest entry bounds both.
    assert np.abs(A_mj - A_an).max() <= 1e-5 * np.abs(A_an).max()
    assert np.abs(B_mj - B_an).max() <= 1e-5 * np.abs(B_an).max()


def test_speed_locked_exact_model_is_eq24_corrected(rig, exact, lumped):
    x0, w0 = _hover(rig)
    h = 1e-30  # complex step: exact derivatives, no subtraction error
    J = np.zeros((3, 10))
    for k in range(10):
        z = np.concatenate([x0, w0]).astype(complex)
        z[k] += 1j * h
        J[:, k] = exact.locked_accel(z[:6], z[6:]).imag / h
    A, B = an.hover_linearization(lumped)
    # Both sides are closed-form expressions of the same parameters: rounding only.
    np.testing.assert_allclose(J[:, :6], A[3:], atol=1e-12)
    np.testing.assert_allclose(J[:, 6:], B[3:], rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------- misprints (DESIGN.md)
def test_misprint1_eq24_kinematic_rows(rig):
    """Eq. 2.4 puts the 1 of row 2 (theta) in column 6 (psi_dot); MuJoCo: column 5."""
    d = _hover_data(rig)
    A_mj, _ = _transition_fd(rig, d)
    nv = rig.model.nv
    idx = list(rig.angle_qpos) + list(nv + rig.angle_dof)  # seed order in the 14-state
    dt = rig.model.opt.timestep
    # Semi-implicit Euler: q+ = q + dt v+, v+ = v + dt a(q, v). At hover the frame's a does
    # not depend on the frame state (lower half of A_c is zero), so (A_d - I)/dt equals
    # A_c exactly up to the differencing error (~1e-8 above).
    A_c = (A_mj[np.ix_(idx, idx)] - np.eye(6)) / dt
    lumped = an.LumpedParams.from_rig(rig.params)
    A_corr, _ = an.hover_linearization(lumped)
    A_print, _ = an.eq24_printed(lumped)
    np.testing.assert_allclose(A_c, A_corr, atol=1e-5)
    assert abs(A_c[1, 4] - A_print[1, 4]) > 0.99 and abs(A_c[1, 5] - A_print[1, 5]) > 0.99


def _yaw_steady(rig, delta: float):
    """Step rotors 2, 4 up and 1, 3 down by ``delta``; return data after 50 ms."""
    d = rig.make_data(None)
    drive = RotorDrive(rig, d)
    w = rig.params.omega_hover + delta * SPIN
    rig.set_state(d, np.zeros(6), w)
    drive.command(w)
    drive.step(50)
    return d, w


def test_misprint2_yaw_drag_has_no_lever_arm(rig):
    """d is a torque coefficient: yaw accel = d * dOmega^2 / Iz, not l * d * dOmega^2 / Iz."""
    p = rig.params
    d, w = _yaw_steady(rig, 20.0)
    om = rig.rotor_speeds(d)
    # Each motor's torque is its propeller's drag d O^2 (plus Jp psi_ddot for the spin-up
    # with the yawing frame): d is a torque per Omega^2, in N m s^2, no length in it.
    psi_ddot = d.qacc[rig.angle_dof[2]]
    np.testing.assert_allclose(d.actuator_force[rig.motor],
                               p.d * om**2 + SPIN * p.Jp * psi_ddot, rtol=1e-5)
    # Pairs equal: no tilt torque, angles stay zero, so Iz_eff psi_ddot = net drag torque
    # (the props are at steady relative speed; their residual acceleration ~1e-10).
    net_drag = -p.d * (om**2 @ SPIN)
    assert psi_ddot == pytest.approx(net_drag / p.Iz_eff, rel=1e-6)
    # Eq. 2.3 as printed (lever l = 0.23 m) would make the yaw 4.3x too weak.
    printed = p.arm_m * p.d * (om**2 @ SPIN) / p.Iz_eff
    assert abs(abs(printed) - abs(psi_ddot)) > 0.5 * abs(psi_ddot)


def test_misprint3_yaw_sign(rig, lumped):
    """Rotors 2, 4 (spinning about +z) faster: the frame yaws negative, against eq. 2.3."""
    d, w = _yaw_steady(rig, 20.0)
    psi_ddot = d.qacc[rig.angle_dof[2]]
    assert psi_ddot < 0  # drag on a +z spinner is -z; its motor passes it to the frame
    x, om = np.zeros(6), rig.rotor_speeds(d)
    assert np.sign(an.seed_accel(lumped, x, om, an.PRINTED)[2]) == 1.0
    # Corrected: the same value as MuJoCo, up to the propellers' residual acceleration
    # (~1e-10 of the spin-up term after 50 ms) and the 1e-16 rounding: 1e-6 relative.
    assert an.seed_accel(lumped, x, om, an.CORRECTED)[2] == pytest.approx(psi_ddot, rel=1e-6)


def test_misprint4_eq26_yaw_row(rig, mj, lumped):
    """Eq. 2.6's yaw row has signs (-, +, +, -); the physics gives (+, -, +, -) * 2 d O_i."""
    # Gain scheduling linearizes at states with rates and unequal rotor speeds. Zero angles
    # keep the yaw axis along the frame's z (at a tilt, MuJoCo's psi row also picks up the
    # thrust moments projected on the world z, which no seed row describes).
    x = np.array([0.0, 0.0, 0.0, 0.4, -0.3, 0.2])
    w = np.array([200.0, 230.0, 250.0, 210.0])
    row_mj = mj.locked_jacobian(x, w, h=1e-4)[2, 6:]
    _, B = an.seed_linearization(lumped, x, w, an.CORRECTED)
    printed = an.eq26_printed_yaw_row(lumped, w)
    # Corrected row -2 d s_i O_i / Iz: differencing error as in the hover Jacobian test.
    np.testing.assert_allclose(row_mj, B[5], rtol=1e-7)
    np.testing.assert_array_equal(np.sign(row_mj), -SPIN)
    # Printed: the global sign and the lever aside (misprints 2, 3), Omega_3 and Omega_4
    # are flipped: no single factor maps the printed row onto the physical one...
    ratio = row_mj / printed
    assert np.sign(ratio[0]) == np.sign(ratio[1]) == -np.sign(ratio[2]) == -np.sign(ratio[3])
    # ...and the printed row is not even the derivative of eq. 2.3 as printed.
    _, B_printed_23 = an.seed_linearization(lumped, x, w, an.PRINTED)
    assert np.sign(B_printed_23[5] / printed).tolist() == [1.0, 1.0, -1.0, -1.0]


def test_misprint5_euler_rates_are_not_body_rates(rig, mj, lumped):
    """At zero angles the exact phi_ddot has an extra psi_dot*theta_dot term, etc.

    Frame rate in frame axes for the z-x-y nesting: w = Ry(theta)^T (phi_dot,
    sin(phi) psi_dot, cos(phi) psi_dot) + (0, theta_dot, 0). At zero angles w equals the
    Euler rates but w_dot = (phi_ddot - theta_dot psi_dot, theta_ddot + phi_dot psi_dot,
    psi_ddot + theta_dot phi_dot). Euler's equations of the assembly (Ix, Iy, Iz; rings
    contribute no rate products at zero angles) then give, with hover thrusts (no torque,
    Omega_r = 0):
        phi_ddot   =  (Ix + Iy - Iz) theta_dot psi_dot / Ix_eff
        theta_ddot = -(Ix + Iy - Iz) phi_dot psi_dot / Iy_eff
        psi_ddot   = -(Iy + Iz - Ix) phi_dot theta_dot / Iz_eff
    where the seed has (Iy - Iz)/Ix, (Iz - Ix)/Iy, (Ix - Iy)/Iz.
    """
    p = rig.params
    _, w = _hover(rig)
    rates = np.array([0.9, 1.3, -2.1])
    exact = np.array([(p.Ix + p.Iy - p.Iz) * rates[1] * rates[2] / p.Ix_eff,
                      -(p.Ix + p.Iy - p.Iz) * rates[0] * rates[2] / p.Iy_eff,
                      -(p.Iy + p.Iz - p.Ix) * rates[0] * rates[1] / p.Iz_eff])
    for k in range(3):  # one rate product at a time (the other rate zero)
        r = rates.copy()
        r[k] = 0.0
        x = np.concatenate([np.zeros(3), r])
        a_mj = mj.locked_accel(x, w)
        a_seed = an.seed_accel(lumped, x, w)
        # Closed form vs MuJoCo: rounding only (products of O(1) rates and O(1e-2) inertias).
        assert a_mj[k] == pytest.approx(exact[k], rel=1e-9)
        # The seed misses it by more than the term itself (even the sign, for phi, theta).
        assert abs(a_seed[k] - a_mj[k]) > 0.5 * abs(a_mj[k])


def test_misprint5_spin_up_reaction_in_yaw(rig):
    """A rotor-speed step jerks the frame's yaw rate by -Jp dOmega_r / Iz_eff at once.

    The motors' torques are internal: about the yaw axis (zero angles) the angular
    momentum H = Iz_eff psi_dot + Jp Omega_r changes only by the drag's impulse. The
    10 us speed loop completes the step within a few physics steps, far faster than the
    drag can act, so psi_dot jumps by -Jp dOmega_r / Iz_eff; the seed has no such term.
    """
    p = rig.params
    m = rig.model
    d = rig.make_data(None)
    drive = RotorDrive(rig, d)
    w0 = np.full(4, p.omega_hover)
    rig.set_state(d, np.zeros(6), w0)
    drive.command(w0)
    delta = 20.0
    w1 = w0 + delta * SPIN  # Omega_r steps by 4 delta, thrusts stay balanced
    drive.command(w1)
    H0 = p.Iz_eff * d.qvel[rig.angle_dof[2]] + p.Jp * (rig.rotor_speeds(d) @ SPIN)
    impulse = 0.0
    for _ in range(3):
        om = rig.rotor_speeds(d)  # the aero ctrl of this step is computed from these
        drive.step()
        impulse += m.opt.timestep * (-p.d * (om**2 @ SPIN))
    psi_dot = d.qvel[rig.angle_dof[2]]
    H1 = p.Iz_eff * psi_dot + p.Jp * (rig.rotor_speeds(d) @ SPIN)
    jump = -p.Jp * (w1 - w0) @ SPIN / p.Iz_eff
    # Momentum balance: semi-implicit Euler conserves H exactly for internal torques in
    # this axis; rounding of O(1e-2) terms: 1e-12 absolute.
    assert H1 - H0 == pytest.approx(impulse, abs=1e-12)
    # The jump dominates: drag over 3 ms adds only 2 d O dOmega_r dt/Jp ~ 1.7 % of it, and
    # the servo has closed all but 1e-4 of the speed step.
    assert psi_dot == pytest.approx(jump + impulse / p.Iz_eff, rel=1e-3)
    assert abs(impulse / p.Iz_eff) < 0.02 * abs(jump)


def test_gyroscopic_signs_of_eqs_21_22(rig, mj, lumped):
    """With rotors 2, 4 about +z, Omega_r = O2 + O4 - O1 - O3 and eq. 2.1-2.2's signs hold."""
    w = np.array([200.0, 250.0, 210.0, 240.0])  # Omega_r = 80 rad/s
    J = mj.locked_jacobian(np.zeros(6), w, h=1e-4)
    A, _ = an.seed_linearization(lumped, np.zeros(6), w)
    wr = an.net_rotor_speed(w)
    assert wr == 80.0
    # d(phi_ddot)/d(theta_dot) = -Jp Omega_r / Ix, d(theta_ddot)/d(phi_dot) = +Jp Omega_r/Iy;
    # differencing error as in the hover Jacobian test (1e-7 relative).
    assert J[0, 4] == pytest.approx(-rig.params.Jp * wr / lumped.Ix, rel=1e-6)
    assert J[1, 3] == pytest.approx(rig.params.Jp * wr / lumped.Iy, rel=1e-6)
    assert J[0, 4] == pytest.approx(A[3, 4], rel=1e-6)
    assert J[1, 3] == pytest.approx(A[4, 3], rel=1e-6)


def test_misprint6_gimbal_rings_enter_the_effective_inertias(rig, mj):
    """MuJoCo's inertia at the zero pose is the assembly's plus the rings each joint moves."""
    p = rig.params
    x0, w0 = _hover(rig)
    mj.forward(x0, w0)
    M = mj.mass_matrix()
    f = rig.angle_dof  # phi, theta, psi
    Ieff = np.array([p.Ix + p.tilt_ring_inertia[0], p.Iy,
                     p.Iz + p.tilt_ring_inertia[2] + p.yaw_ring_inertia[2]])
    np.testing.assert_allclose(np.diag(M)[f], Ieff, rtol=1e-12)
    np.testing.assert_allclose([p.Ix_eff, p.Iy_eff, p.Iz_eff], Ieff, rtol=1e-15)
    # The rings are not negligible: the hover control gains (B of eq. 2.4) built from the
    # assembly alone are off by the ring fraction in phi and psi.
    ring_fraction = Ieff / np.array([p.Ix, p.Iy, p.Iz]) - 1
    assert ring_fraction[0] > 0.01 and ring_fraction[2] > 0.01
    J = mj.locked_jacobian(x0, w0, h=1e-4)
    bare = an.LumpedParams(Ix=p.Ix, Iy=p.Iy, Iz=p.Iz, Jp=p.Jp, l=p.arm_m, b=p.b, d=p.d,
                           mass_kg=p.mass_kg, gravity_m_s2=p.gravity_m_s2,
                           omega_min=p.omega_min, omega_max=p.omega_max)
    _, B_bare = an.hover_linearization(bare)
    _, B_eff = an.hover_linearization(an.LumpedParams.from_rig(p))
    np.testing.assert_allclose(J[:, 6:], B_eff[3:], rtol=1e-7, atol=1e-12)
    assert np.abs(J[0, 6:] - B_bare[3]).max() > 0.5 * ring_fraction[0] * np.abs(B_bare[3]).max()
    # And the inertia the yaw axis sees changes with the tilt (the seed keeps it constant).
    hi = math.radians(40)
    mj.forward(np.array([hi, hi, 0, 0, 0, 0]), w0)
    M40 = mj.mass_matrix()
    assert abs(M40[f[2], f[2]] / M[f[2], f[2]] - 1) > 0.1


def test_seed_model_broadcasts_over_rows_bit_for_bit(lumped):
    """seed_torques, seed_accel, seed_rhs and net_rotor_speed on (N, ...) arrays: each row
    equals the scalar call on that row exactly (elementwise arithmetic, no BLAS across rows),
    also for a stack with two leading axes."""
    rng = np.random.default_rng(21)
    x = rng.uniform(-2.0, 2.0, (4, 5, 6))
    w = rng.uniform(100.0, 350.0, (4, 5, 4))
    for conv in (an.CORRECTED, an.PRINTED):
        tau = an.seed_torques(lumped, w, conv)
        acc = an.seed_accel(lumped, x, w, conv)
        rhs = an.seed_rhs(lumped, x, w, conv)
        assert tau.shape == acc.shape == (4, 5, 3) and rhs.shape == (4, 5, 6)
        for i in range(4):
            for j in range(5):
                assert np.array_equal(tau[i, j], an.seed_torques(lumped, w[i, j], conv))
                assert np.array_equal(acc[i, j], an.seed_accel(lumped, x[i, j], w[i, j], conv))
                assert np.array_equal(rhs[i, j], an.seed_rhs(lumped, x[i, j], w[i, j], conv))
    wr = an.net_rotor_speed(w)
    assert wr.shape == (4, 5)
    np.testing.assert_allclose(wr, w @ SPIN, rtol=1e-15, atol=1e-12)
    # Scalar calls keep their shapes.
    assert an.seed_accel(lumped, x[0, 0], w[0, 0]).shape == (3,)
    assert np.ndim(an.net_rotor_speed(w[0, 0])) == 0
