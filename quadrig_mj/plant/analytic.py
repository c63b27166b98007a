"""Analytic models of the rig: the seed's eqs. 2.1-2.3, an exact gimbal model, linearizations.

Conventions (see docs/model.md):

* Frame state ``x = (phi, theta, psi, phi_dot, theta_dot, psi_dot)`` [rad, rad/s]; ``phi``
  about body X (the seed calls it "pitch"), ``theta`` about Y ("roll"), ``psi`` about Z.
* Rotor speeds ``omega = (Omega_1..Omega_4) >= 0`` [rad/s], each about its own spin axis;
  rotors 2, 4 spin about +z, so the net rotor speed is ``Omega_r = O2 + O4 - O1 - O3``.
* ``d`` is the drag *torque* coefficient [N m s^2]: Q_i = d Omega_i^2 (no lever arm).

The seed's model (:func:`seed_accel`) is parameterised by :class:`SeedConventions` so both the
equations as printed and the corrected ones are available. Its law is written once, as
compiled row kernels (numba): :func:`seed_drift_row` (the coupling and gyroscopic terms,
which the feedback-linearization and sliding-mode controllers cancel), :func:`seed_torques_row`
and :func:`seed_accel_row`, on a parameter vector laid out as :data:`P_I` ... (:func:`seed_params`);
the numpy functions (:func:`net_rotor_speed`, :func:`seed_torques`, :func:`seed_accel`,
:func:`seed_rhs`) call them row by row, and so do the seed-equations engine and the board's
freeze-guard predictor (:mod:`quadrig_mj.sim.seedstep`). The exact model
(:class:`ExactModel`) is a rigid multibody model of rings, frame and spinning propellers,
written independently of MuJoCo from the parameters read off the compiled MJCF; it is
written with generic numpy arithmetic so that complex-step differentiation gives its exact
Jacobians (:meth:`ExactModel.jacobian`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from quadrig_mj import jit  # noqa: F401  (kernel cache directory, compile notice)
from quadrig_mj.plant.params import ROTOR_DIRECTIONS, SPIN, RigParams

# ----------------------------------------------------------------------------- lumped model


@dataclass(frozen=True)
class LumpedParams:
    """The seed's lumped parameters: one rigid body plus rotor coefficients (SI units).

    This is also what the controllers know about the plant ("the controllers' model").
    """

    Ix: float
    Iy: float
    Iz: float
    Jp: float
    l: float
    b: float
    d: float
    mass_kg: float
    gravity_m_s2: float
    omega_min: float
    omega_max: float

    @classmethod
    def from_rig(cls, p: RigParams) -> "LumpedParams":
        """Effective inertias at the zero pose (assembly + the rings each joint moves)."""
        return cls(Ix=p.Ix_eff, Iy=p.Iy_eff, Iz=p.Iz_eff, Jp=p.Jp, l=p.arm_m, b=p.b, d=p.d,
                   mass_kg=p.mass_kg, gravity_m_s2=p.gravity_m_s2,
                   omega_min=p.omega_min, omega_max=p.omega_max)

    @property
    def omega_hover(self) -> float:
        return float(np.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.b)))


@dataclass(frozen=True)
class SeedConventions:
    """The two choices eq. 2.3 leaves open.

    ``yaw_lever``: multiply the drag torque by l (as printed) or not (Bouabdallah; d is a
    torque coefficient). ``yaw_sign``: +1 as printed, -1 as the physics gives for rotors
    2 and 4 spinning about +z (DESIGN.md misprints 2 and 3).
    """

    yaw_lever: bool
    yaw_sign: float


PRINTED = SeedConventions(yaw_lever=True, yaw_sign=+1.0)
CORRECTED = SeedConventions(yaw_lever=False, yaw_sign=-1.0)


#: Layout of a seed-model parameter vector (:func:`seed_params`): the inertias ``Ix, Iy, Iz``
#: [kg m^2] at ``P_I``, ``Jp`` [kg m^2] at ``P_JP``, the spin directions of rotors 1..4 at
#: ``P_SPIN`` -- the drift's part, ``N_DRIFT`` values, with which the controllers' torque laws
#: start their own parameter vectors -- then the arm ``l`` [m], ``b`` [N s^2], ``d``
#: [N m s^2], the yaw torque's sign and lever (:class:`SeedConventions`); ``N_SEED`` in all.
P_I, P_JP, P_SPIN, N_DRIFT = 0, 3, 4, 8
P_L, P_B, P_D, P_YAW_SIGN, P_YAW_LEVER, N_SEED = 8, 9, 10, 11, 12, 13


def drift_params(p: LumpedParams) -> np.ndarray:
    """The drift part (layout ``P_I``, ``P_JP``, ``P_SPIN``) of a seed parameter vector."""
    return np.concatenate([[p.Ix, p.Iy, p.Iz, p.Jp], SPIN]).astype(float)


def seed_params(p: LumpedParams, conv: SeedConventions = CORRECTED) -> np.ndarray:
    """The parameter vector of the seed's model (layout ``P_*``, (..., :data:`N_SEED`)):
    one vector for scalar parameters, one row per run for a :class:`LumpedParams` of
    arrays (:func:`quadrig_mj.sim.seedstep.stack_params`)."""
    vals = [p.Ix, p.Iy, p.Iz, p.Jp, *SPIN, p.l, p.b, p.d, conv.yaw_sign,
            p.l if conv.yaw_lever else 1.0]
    return np.stack(np.broadcast_arrays(*[np.asarray(v, dtype=float) for v in vals]), axis=-1)


@numba.njit(cache=True)
def net_rotor_speed_row(spin: np.ndarray, omega: np.ndarray) -> float:
    """Omega_r = sum of ``spin[i] * omega[i]`` [rad/s] (``spin``: the rotors' spin
    directions; O2 + O4 - O1 - O3 on this rig), summed in rotor order."""
    return spin[0] * omega[0] + spin[1] * omega[1] + spin[2] * omega[2] + spin[3] * omega[3]


@numba.njit(cache=True)
def seed_drift_row(p: np.ndarray, x: np.ndarray, omega: np.ndarray) -> tuple[float, float, float]:
    """The nonlinear part of eqs. 2.1-2.3 (the accelerations without the rotor torques)
    [rad/s^2]: the rigid-body coupling and the gyroscopic terms with the net rotor speed of
    ``omega`` (4,) [rad/s], for the state ``x`` (6,) [rad, rad/s]; ``p`` starts with the
    drift part of the ``P_*`` layout."""
    ix, iy, iz, jp = p[P_I], p[P_I + 1], p[P_I + 2], p[P_JP]
    wr = net_rotor_speed_row(p[P_SPIN:P_SPIN + 4], omega)
    dphi, dtheta, dpsi = x[3], x[4], x[5]
    return (dtheta * dpsi * (iy - iz) / ix - jp / ix * dtheta * wr,
            dphi * dpsi * (iz - ix) / iy + jp / iy * dphi * wr,
            dtheta * dphi * (ix - iy) / iz)


@numba.njit(cache=True)
def seed_torques_row(p: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    """Rotor torques on the frame (tau_x, tau_y, tau_z) [N m] of eqs. 2.1-2.3 into ``out``
    (3,), from the rotor speeds ``omega`` (4,) [rad/s] (``p``: layout ``P_*``)."""
    w0, w1, w2, w3 = omega[0] * omega[0], omega[1] * omega[1], omega[2] * omega[2], \
        omega[3] * omega[3]
    out[0] = p[P_L] * p[P_B] * (w3 - w1)
    out[1] = p[P_L] * p[P_B] * (w2 - w0)
    out[2] = p[P_YAW_SIGN] * p[P_YAW_LEVER] * p[P_D] * (w1 + w3 - w0 - w2)


@numba.njit(cache=True)
def seed_accel_row(p: np.ndarray, x: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    """The angular accelerations (phi_ddot, theta_ddot, psi_ddot) of eqs. 2.1-2.3 [rad/s^2]
    into ``out`` (3,): :func:`seed_drift_row` plus :func:`seed_torques_row` over the inertias."""
    a0, a1, a2 = seed_drift_row(p, x, omega)
    tau = np.empty(3)
    seed_torques_row(p, omega, tau)
    out[0] = a0 + tau[0] / p[P_I]
    out[1] = a1 + tau[1] / p[P_I + 1]
    out[2] = a2 + tau[2] / p[P_I + 2]


@numba.njit(cache=True)
def _torques_rows(P: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    for i in range(omega.shape[0]):
        seed_torques_row(P[i], omega[i], out[i])


@numba.njit(cache=True)
def _accel_rows(P: np.ndarray, x: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        seed_accel_row(P[i], x[i], omega[i], out[i])


@numba.njit(cache=True)
def _net_rows(spin: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    for i in range(omega.shape[0]):
        out[i] = net_rotor_speed_row(spin, omega[i])


def _rows(lead: tuple[int, ...], a: np.ndarray, width: int) -> np.ndarray:
    """``a`` broadcast to ``lead + (width,)`` as contiguous float64 rows (M, width)."""
    b = np.broadcast_to(np.asarray(a, dtype=float), lead + (width,))
    return np.ascontiguousarray(b).reshape(-1, width)


def net_rotor_speed(omega: np.ndarray) -> np.ndarray:
    """Omega_r = O2 + O4 - O1 - O3 [rad/s] over the last axis (``omega`` (..., 4) [rad/s]):
    :func:`net_rotor_speed_row` row by row (a float for one row of 4)."""
    w = np.asarray(omega, dtype=float)
    out = np.empty(w.shape[:-1])
    _net_rows(np.asarray(SPIN, dtype=float), _rows(w.shape[:-1], w, 4), out.reshape(-1))
    return out if out.ndim else out[()]


def seed_torques(p: LumpedParams, omega: np.ndarray,
                 conv: SeedConventions = CORRECTED) -> np.ndarray:
    """Rotor torques on the frame (tau_x, tau_y, tau_z) [N m] per eqs. 2.1-2.3
    (:func:`seed_torques_row`).

    ``omega`` (..., 4) rotor speeds [rad/s]; returns (..., 3), broadcasting over the
    leading axes (a single run is ``omega`` of shape (4,)).
    """
    P = seed_params(p, conv)
    lead = np.broadcast_shapes(np.shape(omega)[:-1], P.shape[:-1])
    out = np.empty(lead + (3,))
    _torques_rows(_rows(lead, P, N_SEED), _rows(lead, omega, 4), out.reshape(-1, 3))
    return out


def seed_accel(p: LumpedParams, x: np.ndarray, omega: np.ndarray,
               conv: SeedConventions = CORRECTED) -> np.ndarray:
    """Angular accelerations (phi_ddot, theta_ddot, psi_ddot) of eqs. 2.1-2.3 [rad/s^2]
    (:func:`seed_accel_row`).

    The seed treats the Euler-angle rates as body rates and ignores the angles. ``x``
    (..., 6) frame states [rad, rad/s], ``omega`` (..., 4) rotor speeds [rad/s]; returns
    (..., 3), broadcasting over the leading axes (and over runs when ``p`` holds arrays).
    Row by row, so a row of a stacked call equals, bit for bit, the same row computed alone.
    """
    P = seed_params(p, conv)
    lead = np.broadcast_shapes(np.shape(x)[:-1], np.shape(omega)[:-1], P.shape[:-1])
    out = np.empty(lead + (3,))
    _accel_rows(_rows(lead, P, N_SEED), _rows(lead, x, 6), _rows(lead, omega, 4),
                out.reshape(-1, 3))
    return out


def seed_rhs(p: LumpedParams, x: np.ndarray, omega: np.ndarray,
             conv: SeedConventions = CORRECTED) -> np.ndarray:
    """x_dot of the seed's model ((..., 6) from ``x`` (..., 6), ``omega`` (..., 4))."""
    x = np.asarray(x, dtype=float)
    a = seed_accel(p, x, omega, conv)
    return np.concatenate([np.broadcast_to(x[..., 3:6], a.shape), a], axis=-1)


def seed_linearization(p: LumpedParams, x: np.ndarray, omega: np.ndarray,
                       conv: SeedConventions = CORRECTED) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians A = df/dx (6x6), B = df/dOmega (6x4) of the seed model at (x, omega).

    This is eqs. 2.5-2.6 (state-dependent linearization for gain scheduling) derived from
    eqs. 2.1-2.3 under ``conv``; at hover it reduces to eq. 2.4.
    """
    _, _, _, dphi, dtheta, dpsi = np.asarray(x, dtype=float)
    w = np.asarray(omega, dtype=float)
    wr = float(net_rotor_speed(w))
    I1, I2, I3 = (p.Iy - p.Iz) / p.Ix, (p.Iz - p.Ix) / p.Iy, (p.Ix - p.Iy) / p.Iz
    I4, I5 = p.Jp / p.Ix, p.Jp / p.Iy
    I6, I7, I8 = p.l / p.Ix, p.l / p.Iy, (p.l if conv.yaw_lever else 1.0) / p.Iz
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    A[3, 4] = I1 * dpsi - I4 * wr
    A[3, 5] = I1 * dtheta
    A[4, 3] = I2 * dpsi + I5 * wr
    A[4, 5] = I2 * dphi
    A[5, 3] = I3 * dtheta
    A[5, 4] = I3 * dphi
    B = np.zeros((6, 4))
    B[3] = -I4 * dtheta * SPIN
    B[3, 1] += -2 * p.b * I6 * w[1]
    B[3, 3] += 2 * p.b * I6 * w[3]
    B[4] = I5 * dphi * SPIN
    B[4, 0] += -2 * p.b * I7 * w[0]
    B[4, 2] += 2 * p.b * I7 * w[2]
    B[5] = conv.yaw_sign * 2 * p.d * I8 * SPIN * w
    return A, B


def hover_linearization(p: LumpedParams,
                        conv: SeedConventions = CORRECTED) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2.4 with its misprints corrected: A = [[0, I3], [0, 0]], B at Omega_ss."""
    return seed_linearization(p, np.zeros(6), np.full(4, p.omega_hover), conv)


def eq24_printed(p: LumpedParams) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2.4 exactly as printed (row 2 of A puts its 1 in column 6)."""
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 5] = A[2, 5] = 1.0
    w = p.omega_hover
    B = np.zeros((6, 4))
    B[3, 1], B[3, 3] = -2 * p.b * p.l / p.Ix * w, 2 * p.b * p.l / p.Ix * w
    B[4, 0], B[4, 2] = -2 * p.b * p.l / p.Iy * w, 2 * p.b * p.l / p.Iy * w
    B[5] = 2 * p.d * p.l / p.Iz * w * np.array([-1.0, 1.0, -1.0, 1.0])
    return A, B


def eq26_printed_yaw_row(p: LumpedParams, omega: np.ndarray) -> np.ndarray:
    """Yaw row of B in eq. 2.6 as printed: (-2dI8 O1, 2dI8 O2, 2dI8 O3, -2dI8 O4)."""
    w = np.asarray(omega, dtype=float)
    return 2 * p.d * p.l / p.Iz * np.array([-w[0], w[1], w[2], -w[3]])


# ------------------------------------------------------------------------------ exact model


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.array([[one, zero, zero], [zero, c, -s], [zero, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.array([[c, zero, s], [zero, one, zero], [-s, zero, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.array([[c, -s, zero], [s, c, zero], [zero, zero, one]])


class ExactModel:
    """Exact rigid-multibody dynamics of the gimbal with four spinning propellers.

    Generalized coordinates in MuJoCo's order ``q = (psi, phi, theta, a1..a4)`` and
    velocities ``v = (psi_dot, phi_dot, theta_dot, Omega_1..Omega_4)``. Bodies: yaw ring
    (rotates with psi about z), tilt ring (z-x Euler), frame (z-x-y Euler, carrying the
    propellers' masses at the rotor positions) and four axisymmetric propeller rotors. For
    each body the Euler equation about the fixed centre, projected on the generalized
    speeds (Kane's method), gives ``M(q) q_ddot + c(q, v) = Q``.

    Applied forces: motor servos ``kv (u_motor - Omega)`` on the propeller joints, thrust
    ``b u_aero`` along the frame's z at each rotor, drag torque ``-s_i d u_aero`` on each
    propeller, gravity. With the rotor model, ``u_aero = Omega^2``.
    """

    def __init__(self, p: RigParams, *, b: np.ndarray | None = None,
                 d: np.ndarray | None = None) -> None:
        self.p = p
        self.I_yaw = np.diag(p.yaw_ring_inertia)
        self.I_tilt = np.diag(p.tilt_ring_inertia)
        self.pos = np.column_stack([p.arm_m * ROTOR_DIRECTIONS, np.zeros(4)])  # rotor COMs
        # Frame with the propellers' masses lumped in (their centres do not move relative
        # to the frame): parallel-axis terms m (|r|^2 I - r r^T).
        I_frame = np.diag(p.frame_inertia)
        for r in self.pos:
            I_frame = I_frame + p.prop_mass_kg * (r @ r * np.eye(3) - np.outer(r, r))
        self.I_frame = I_frame
        self.I_prop = np.diag([p.Jt, p.Jt, p.Jp])  # about each rotor's own centre
        self.b = np.full(4, p.b) if b is None else np.asarray(b, dtype=float)
        self.d = np.full(4, p.d) if d is None else np.asarray(d, dtype=float)
        self.kv = p.kv
        self.mass_prop = p.prop_mass_kg
        self.g = p.gravity_m_s2

    # -- kinematics -----------------------------------------------------------------
    def _kinematics(self, q, v):
        """Body angular velocities, their Jacobians and velocity-product accelerations."""
        dt = np.result_type(q, v, float)
        psi, phi, theta = q[0], q[1], q[2]
        dpsi, dphi, dtheta = v[0], v[1], v[2]
        sphi, cphi = np.sin(phi), np.cos(phi)
        st, ct = np.sin(theta), np.cos(theta)
        # yaw ring
        J_y = np.zeros((3, 7), dtype=dt)
        J_y[2, 0] = 1.0
        k_y = np.zeros(3, dtype=dt)
        # tilt ring: w_T = (phi_dot, s_phi psi_dot, c_phi psi_dot)
        J_t = np.zeros((3, 7), dtype=dt)
        J_t[0, 1] = 1.0
        J_t[1, 0] = sphi
        J_t[2, 0] = cphi
        w_t = J_t @ v
        k_t = np.array([0.0 * dpsi, cphi * dphi * dpsi, -sphi * dphi * dpsi])
        # frame: w_F = Ry^T w_T + (0, theta_dot, 0)
        RyT = np.array([[ct, 0.0 * ct, -st], [0.0 * ct, 1.0 + 0.0 * ct, 0.0 * ct],
                        [st, 0.0 * ct, ct]])
        dRyT = np.array([[-st, 0.0 * ct, -ct], [0.0 * ct, 0.0 * ct, 0.0 * ct],
                         [ct, 0.0 * ct, -st]])
        J_f = RyT @ J_t
        J_f[1, 2] = J_f[1, 2] + 1.0
        w_f = J_f @ v
        k_f = RyT @ k_t + dRyT @ w_t * dtheta
        return (J_y, k_y), (J_t, k_t, w_t), (J_f, k_f, w_f), (psi, phi, theta)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) (7x7)."""
        (J_y, _), (J_t, _, _), (J_f, _, _), _ = self._kinematics(q, np.zeros(7))
        M = J_y.T @ self.I_yaw @ J_y + J_t.T @ self.I_tilt @ J_t + J_f.T @ self.I_frame @ J_f
        for i in range(4):
            J_p = J_f.copy()
            J_p[2, 3 + i] = J_p[2, 3 + i] + SPIN[i]
            M = M + J_p.T @ self.I_prop @ J_p
        return M

    def dynamics(self, q, v, u_motor, u_aero=None):
        """M(q), and the right-hand side Q - c (7) for motor and aero controls.

        ``u_aero`` defaults to the rotor model's ``Omega^2``.
        """
        q = np.asarray(q)
        v = np.asarray(v)
        if u_aero is None:
            u_aero = v[3:7] ** 2
        (J_y, k_y), (J_t, k_t, w_t), (J_f, k_f, w_f), (psi, phi, theta) = self._kinematics(q, v)
        w_y = J_y @ v
        M = J_y.T @ self.I_yaw @ J_y + J_t.T @ self.I_tilt @ J_t + J_f.T @ self.I_frame @ J_f
        # Velocity-product (Coriolis, centrifugal, gyroscopic) terms.
        c = J_y.T @ (self.I_yaw @ k_y + np.cross(w_y, self.I_yaw @ w_y))
        c = c + J_t.T @ (self.I_tilt @ k_t + np.cross(w_t, self.I_tilt @ w_t))
        c = c + J_f.T @ (self.I_frame @ k_f + np.cross(w_f, self.I_frame @ w_f))
        Q = np.zeros(7, dtype=np.result_type(q, v, u_motor, u_aero, float))
        # Gravity on the propellers' centres (lumped in the frame), in frame axes.
        R = _rot_z(psi) @ _rot_x(phi) @ _rot_y(theta)
        g_f = R.T @ np.array([0.0, 0.0, -self.g])
        tau_f = np.zeros(3, dtype=Q.dtype)
        for i in range(4):
            r = self.pos[i]
            tau_f = tau_f + np.cross(r, self.mass_prop * g_f)
            tau_f = tau_f + np.cross(r, np.array([0.0, 0.0, 1.0]) * self.b[i] * u_aero[i])
        Q = Q + J_f.T @ tau_f
        for i in range(4):
            J_p = J_f.copy()
            J_p[2, 3 + i] = J_p[2, 3 + i] + SPIN[i]
            w_p = J_p @ v
            M = M + J_p.T @ self.I_prop @ J_p
            # Rotor inertia is constant in frame axes (axisymmetric): d/dt H = I dw + w_F x H.
            c = c + J_p.T @ (self.I_prop @ k_f + np.cross(w_f, self.I_prop @ w_p))
            drag = np.array([0.0, 0.0, -SPIN[i] * self.d[i] * u_aero[i]])
            Q = Q + J_p.T @ drag
            Q[3 + i] = Q[3 + i] + self.kv * (u_motor[i] - v[3 + i])
        return M, Q - c

    def accel(self, q, v, u_motor, u_aero=None) -> np.ndarray:
        """Generalized accelerations q_ddot (7), MuJoCo's ``qacc`` away from joint limits."""
        M, rhs = self.dynamics(q, v, u_motor, u_aero)
        return np.linalg.solve(M, rhs)

    def locked_accel(self, x: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Frame accelerations (seed order) with ideal speed-controlled rotors.

        The propellers keep ``omega`` relative to the frame (a_ddot = 0); the motors then
        supply whatever torque that takes, which only enters the propeller rows.
        """
        q, v = mj_from_seed(x, omega)
        M, rhs = self.dynamics(q, v, np.zeros(4))
        qdd = np.linalg.solve(M[:3, :3], rhs[:3])
        return qdd[[1, 2, 0]]

    def jacobian(self, q: np.ndarray, v: np.ndarray, u_motor: np.ndarray,
                 h: float = 1e-30) -> tuple[np.ndarray, np.ndarray]:
        """Exact d(q_ddot)/d(q, v) (7x14) and d(q_ddot)/d(u_motor) (7x4) by complex step."""
        x0 = np.concatenate([q, v]).astype(complex)
        A = np.zeros((7, 14))
        for k in range(14):
            x = x0.copy()
            x[k] += 1j * h
            A[:, k] = self.accel(x[:7], x[7:], np.asarray(u_motor, dtype=complex)).imag / h
        B = np.zeros((7, 4))
        for k in range(4):
            u = np.asarray(u_motor, dtype=complex).copy()
            u[k] += 1j * h
            B[:, k] = self.accel(x0[:7].real, x0[7:].real, u).imag / h
        return A, B


def mj_from_seed(x: np.ndarray, omega: np.ndarray,
                 prop_angles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) in MuJoCo order from a seed-order frame state and rotor speeds."""
    x = np.asarray(x)
    a = np.zeros(4) if prop_angles is None else np.asarray(prop_angles)
    q = np.concatenate([[x[2], x[0], x[1]], a])
    v = np.concatenate([[x[5], x[3], x[4]], np.asarray(omega)])
    return q, v


def semi_implicit_discretization(model: ExactModel, q: np.ndarray, v: np.ndarray,
                                 u_motor: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete A, B of MuJoCo's ``implicitfast`` Euler step about an equilibrium.

    The step is ``v+ = v + dt (M + dt K)^-1 f(q, v, u)``, ``q+ = q + dt v+``, where K holds
    the actuator velocity derivatives MuJoCo treats implicitly (the motor servos' kv) and
    f = M q_ddot. At an equilibrium (f = 0) its Jacobian is exact in this form.
    """
    M = model.mass_matrix(q)
    Mt = M.copy()
    Mt[3:, 3:] += dt * model.kv * np.eye(4)
    Ac, Bc = model.jacobian(q, v, u_motor)
    G = np.linalg.solve(Mt, M)  # (M + dt K)^-1 M
    dv_dx = dt * G @ Ac
    dv_dx[:, 7:] += np.eye(7)
    dv_du = dt * G @ Bc
    A = np.zeros((14, 14))
    A[7:] = dv_dx
    A[:7] = dt * dv_dx
    A[:7, :7] += np.eye(7)
    B = np.vstack([dt * dv_du, dv_du])
    return A, B
