"""Feedback linearization (seed eqs. 2.7-2.9): cancel the modelled nonlinearity, impose PD.

With the seed's model (eqs. 2.1-2.3, corrected conventions) each angle obeys
``q_ddot_i = a_i(x, Omega) + tau_i / I_i`` where the drift ``a`` holds the rigid-body
coupling (e.g. ``theta_dot psi_dot (Iy - Iz) / Ix``) and the gyroscopic terms with the
*measured* net rotor speed ``Omega_r``. The controller asks for

.. math::

    \\tau_i = I_i \\left(v_i - a_i(x, \\Omega)\\right), \\qquad
    v_i = -k_{p,i}\\, e_i - k_{d,i}\\, \\dot e_i ,

with the tracking error ``e = q - q_ref`` (``e = q`` for regulation; no reference
acceleration is fed forward), so that, on that model and without saturation, every axis
follows the designed linear error dynamics ``e_ddot + kd e_dot + kp e = 0`` (natural frequency sqrt(kp), damping
kd / (2 sqrt(kp))). ``a`` is the model's own drift kernel,
:func:`quadrig_mj.plant.analytic.seed_drift_row` (what :func:`~quadrig_mj.plant.analytic.seed_accel`
adds the rotor torques to), so the cancelled terms are exactly the model's.

Mapping to the seed's printed equations: ``U1 = tau_x / l`` is eq. 2.7 and
``U2 = tau_y / l`` eq. 2.8 with ``k_1 x = kp_phi phi + kd_phi phi_dot`` (and likewise for
theta). Eq. 2.9 writes ``U3 = (Iz / l)(...)`` because the printed eq. 2.3 puts the yaw
torque at ``+l U3``; with the corrected physics ``tau_z = -U3`` (no lever arm, rotors 2, 4
spinning about +z), so this controller's ``tau_z`` is the same torque the seed intends and
the allocation realizes it with ``U3 = -tau_z``.

Not in the seed's model, but in the rig: the rotors' spin-up reaction. Changing the net
rotor speed by ``Delta Omega_r`` takes motor torque whose reaction changes the frame's yaw
rate by ``-(Jp / Iz) Delta Omega_r`` (DESIGN.md misprint 5). Drag makes yaw torque weakly
(``d tau_z / d Omega_r = -2 d Omega_ss``), so a yaw-torque change needs a large
``Delta Omega_r``, and feeding back the yaw rate with gain ``kd_psi`` makes every control step
kick ``psi_dot`` by ``-c kd_psi`` times its last change, ``c = Jp / (2 d Omega_ss)`` [s]
(0.18 s for the default rig). With rotors that reach their command within a physics step,
as here, that loop oscillates at the control rate once ``c kd_psi > 1`` (``kd_psi`` > 5.6
1/s here; MuJoCo: 5.3 settles, 5.9 oscillates); a motor lag smooths it. The default
``kd_psi`` keeps ``c kd_psi`` near 0.5.

Options (all off by default: the seed's law):

- ``integral = true``: ``v = -kp e - kd e_dot - ki z`` with ``z = int e dt`` [rad s] and
  ``ki_phi, ki_theta, ki_psi`` [1/s^3]; per axis ``e^(3) + kd e'' + kp e' + ki e = 0`` on
  the model (Hurwitz iff ``kd kp > ki``). The integrator and its anti-windup (held per axis
  while the allocation cuts that axis, ``|z_i| <= integral_limit``) are
  :class:`~quadrig_controllers.integral.Integrator`'s.
- ``spinup_feedforward = true``: the yaw torque is replaced by the one whose reaction plus
  drag give the interval the yaw impulse the law wants
  (:mod:`~quadrig_controllers.spinup`); the per-step bound ``c kd_psi < 1`` then becomes the
  sampled double integrator's ``kd_psi < 2 / T``, and the reaction's damping ``c kp_psi`` is
  gone (gains tuned without it must be retuned; ``docs/controllers.md``).

Compiled kernels (numba, ``cache=True``; the implementation the class calls):

- ``drift_row(p, x (6,), omega (4,)) -> (a_phi, a_theta, a_psi)`` [rad/s^2], ``p`` starting
  with :func:`model_params` (``Ix, Iy, Iz, Jp``, the spin directions): the seed model's
  :func:`~quadrig_mj.plant.analytic.seed_drift_row` itself; shared with sliding mode.
- ``feedback_linearization_row(p, x, omega, ref, z, w, tau, u_z, u_w, aux)``: the law for
  one run in the torque-law row signature of
  :func:`~quadrig_controllers.allocation.law_rows` (``p`` = the controller's ``params``,
  layout ``M_*`` then ``FL_*``: kp, kd, ki (3 each), the integral flag); writes ``tau``
  (3,) [N m], ``u_z`` = the angle errors (the integrand of ``z``) and ``aux`` = ``v``.
  ``feedback_linearization_rows`` takes the same arguments as (N, k) arrays.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numba
import numpy as np

from quadrig_mj import jit  # noqa: F401  (kernel cache directory, compile notice)
from quadrig_mj.plant.analytic import (N_DRIFT, P_I, P_JP, P_SPIN, LumpedParams, drift_params,
                                       seed_drift_row)

from ._config import checked
from .allocation import law_rows
from .integral import LAW_FL, IntegratingTorqueController, Integrator
from .spinup import SpinUpFeedforward

AXES = ("phi", "theta", "psi")

#: The outer-loop options shared by feedback linearization and sliding mode, all off by
#: default (the seed's laws): ``integral`` (integral term, gains ``ki_*`` [1/s^3] for
#: feedback linearization, [1/s^2] for sliding mode), ``integral_limit`` [rad s] (bound on
#: each ``|z_i|``) and ``spinup_feedforward`` (the yaw feed-forward of
#: :mod:`~quadrig_controllers.spinup`).
OUTER_OPTIONS: Mapping[str, Any] = {"integral": False, "integral_limit": 2.0,
                                    "spinup_feedforward": False}

#: Layout of the model part of a law's parameter vector (:func:`model_params`): the
#: inertias ``Ix, Iy, Iz`` [kg m^2], ``Jp`` [kg m^2], the spin directions of rotors 1..4 --
#: the drift part of the seed model's own layout (:data:`quadrig_mj.plant.analytic.P_I` ...).
M_I, M_JP, M_SPIN, N_MODEL = P_I, P_JP, P_SPIN, N_DRIFT
#: Feedback linearization's parameters after the model part: ``kp`` (3) [1/s^2], ``kd`` (3)
#: [1/s], ``ki`` (3) [1/s^3], the integral flag (1.0 = on).
FL_KP, FL_KD, FL_KI, FL_INTEGRAL = 8, 11, 14, 17


def model_params(model: LumpedParams) -> np.ndarray:
    """The model part (float64, layout ``M_*``) of a torque law's parameter vector."""
    return drift_params(model)


#: Nonlinear part of eqs. 2.1-2.3 (accelerations without the rotor torques) [rad/s^2]: the
#: seed model's kernel :func:`quadrig_mj.plant.analytic.seed_drift_row` (``p`` starts with
#: :func:`model_params`).
drift_row = seed_drift_row


@numba.njit(cache=True)
def drift_rows(p: np.ndarray, x: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    """:func:`drift_row` for every row of ``x`` (N, 6), ``omega`` (N, 4) into ``out`` (N, 3)."""
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = drift_row(p, x[i], omega[i])


@numba.njit(cache=True)
def feedback_linearization_row(p: np.ndarray, x: np.ndarray, omega: np.ndarray,
                               ref: np.ndarray, z: np.ndarray, w: np.ndarray, tau: np.ndarray,
                               u_z: np.ndarray, u_w: np.ndarray, aux: np.ndarray) -> None:
    """The law of the module doc for one run (the torque-law row signature of
    :func:`~quadrig_controllers.allocation.law_rows`): ``x`` (6,), ``omega`` (4,), ``ref``
    (6,), the integrals ``z`` (3,) [rad s] -> ``tau`` (3,) [N m], the integrand ``u_z`` =
    the angle errors [rad], ``aux`` = ``v`` [rad/s^2]; ``w``, ``u_w`` unused. ``p``: the
    controller's ``params`` (layout ``M_*``, ``FL_*``)."""
    drift = drift_row(p, x, omega)
    integral = p[FL_INTEGRAL] != 0.0
    for i in range(3):
        e, e_dot = x[i] - ref[i], x[i + 3] - ref[i + 3]
        v = -p[FL_KP + i] * e - p[FL_KD + i] * e_dot
        if integral:
            v = v - p[FL_KI + i] * z[i]
        tau[i] = p[M_I + i] * (v - drift[i])
        u_z[i] = e
        aux[i] = v


@numba.njit(cache=True)
def feedback_linearization_rows(p: np.ndarray, x: np.ndarray, omega: np.ndarray,
                                ref: np.ndarray, z: np.ndarray, w: np.ndarray, tau: np.ndarray,
                                u_z: np.ndarray, u_w: np.ndarray, aux: np.ndarray) -> None:
    """:func:`feedback_linearization_row` for every row (arrays (N, k))."""
    for i in range(x.shape[0]):
        feedback_linearization_row(p, x[i], omega[i], ref[i], z[i], w[i], tau[i], u_z[i],
                                   u_w[i], aux[i])


def outer_state(ctrl: IntegratingTorqueController, model: LumpedParams) -> np.ndarray:
    """Set up ``ctrl``'s options of :data:`OUTER_OPTIONS` (its checked ``config``): the
    angle-error integrator ``integrators["z"]`` and the spin-up feed-forward; returns the
    integral gains ``ki`` (3,) (zeros without integral action)."""
    c = ctrl.config
    if c["integral"]:
        ctrl.integrators["z"] = Integrator(3, c["integral_limit"])
    if c["spinup_feedforward"]:
        ctrl.spinup = SpinUpFeedforward(model, ctrl.allocator)
    ctrl.reset(1)
    return np.array([c[f"ki_{a}"] for a in AXES]) if c["integral"] else np.zeros(3)


def run_law(ctrl: IntegratingTorqueController, kernel: Any, x: np.ndarray, omega: np.ndarray,
            ref: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Call ``ctrl``'s torque-law batch kernel with its current integrals (``z``, and ``w``
    where present); records the integrands for the interval that follows. Returns
    ``(tau (N, 3), aux (N, 3), info)`` with the integrators' info entries (``z_phi,
    z_theta, z_psi`` [rad s] and ``integrating`` = axes that grew this step; ``w_phi,
    w_theta, w_psi`` for super-twisting)."""
    z, w = ctrl.integrators.get("z"), ctrl.integrators.get("w")
    tau, u_z, u_w, aux = law_rows(kernel, ctrl.params, x, omega, ref,
                                  None if z is None else z.z, None if w is None else w.z)
    info: dict[str, np.ndarray] = {}
    if z is not None:
        ctrl.integrand["z"] = u_z
        info.update(z.info(), integrating=z.grew.sum(axis=1).astype(float))
    if w is not None:
        ctrl.integrand["w"] = u_w
        info.update(w.info(("w_phi", "w_theta", "w_psi")))
    return tau, aux, info


def drift_accel(model: LumpedParams, x: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """:func:`drift_row` for ``x`` (..., 6) [rad, rad/s], ``omega`` (..., 4) [rad/s] ->
    (..., 3) [rad/s^2], row by row."""
    x, omega = np.asarray(x, dtype=float), np.asarray(omega, dtype=float)
    lead = x.shape[:-1]
    xs = np.ascontiguousarray(x.reshape(-1, 6))
    ws = np.ascontiguousarray(np.broadcast_to(omega, lead + (4,)).reshape(-1, 4))
    out = np.empty((len(xs), 3))
    drift_rows(model_params(model), xs, ws, out)
    return out.reshape(lead + (3,))


class FeedbackLinearizationController(IntegratingTorqueController):
    """Computed-torque control on the seed's model with per-axis PD gains.

    ``info`` (each (N,)): ``v_phi, v_theta, v_psi`` (imposed accelerations) [rad/s^2] plus the
    allocation entries of :class:`~quadrig_controllers.allocation.TorqueController`.
    """

    name = "feedback-linearization"
    law_code = LAW_FL
    defaults: ClassVar[Mapping[str, Any]] = {
        "kp_phi": 16.0, "kd_phi": 8.0, "kp_theta": 16.0, "kd_theta": 8.0,
        "kp_psi": 4.0, "kd_psi": 3.0,
        "ki_phi": 16.0, "ki_theta": 16.0, "ki_psi": 1.0, **OUTER_OPTIONS,
    }
    #: The yaw derivative gain must stay below 1 / c = 2 d Omega_ss / Jp (module doc),
    #: so its range ends a few times above that bound.
    tunable: ClassVar[dict[str, tuple[float, float, str]]] = {
        "kp_phi": (1.0e-1, 1.0e5, "log"), "kd_phi": (1.0e-1, 1.0e3, "log"),
        "kp_theta": (1.0e-1, 1.0e5, "log"), "kd_theta": (1.0e-1, 1.0e3, "log"),
        "kp_psi": (1.0e-2, 1.0e5, "log"), "kd_psi": (1.0e-4, 3.0e1, "log"),
    }
    #: What a robust tuner searches with :attr:`robust_options` on (8 keys; ``ki_psi`` is
    #: fixed there). The feed-forward lifts the kick bound on ``kd_psi`` (the sampled
    #: bound is 2 / T, 2000 1/s at 1 ms); the integral needs ``kd kp > ki`` per axis.
    #: Checked by hand: kp 100, kd 20, ki 100 (tilt), kp_psi 3, kd_psi 3.5 fail no run of
    #: the robust design set; yaw gains kp_psi 0.3 or 10 reach the yaw stop from the
    #: corners (the robust tuner's start, quadrig_mj.studies.robust).
    robust_tunable: ClassVar[dict[str, tuple[float, float, str]]] = {
        "kp_phi": (1.0e0, 1.0e4, "log"), "kd_phi": (3.0e-1, 3.0e2, "log"),
        "ki_phi": (1.0e-1, 1.0e4, "log"),
        "kp_theta": (1.0e0, 1.0e4, "log"), "kd_theta": (3.0e-1, 3.0e2, "log"),
        "ki_theta": (1.0e-1, 1.0e4, "log"),
        "kp_psi": (1.0e0, 1.0e4, "log"), "kd_psi": (3.0e-1, 1.0e3, "log"),
    }
    #: Fixed options of the robust search: integral action (yaw integral gain fixed at
    #: 1 1/s^3, below kp_psi kd_psi for yaw gains from 1) and the spin-up feed-forward.
    robust_options: ClassVar[dict[str, Any]] = {"integral": True, "spinup_feedforward": True,
                                                "ki_psi": 1.0}

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(model, config)
        self.config = c = checked(self.name, self.defaults, self.config)
        self.kp = np.array([c[f"kp_{a}"] for a in AXES])
        self.kd = np.array([c[f"kd_{a}"] for a in AXES])
        self.ki = outer_state(self, model)
        #: The kernel's parameter vector (layout ``M_*``, ``FL_*``).
        self.params = np.concatenate([model_params(model), self.kp, self.kd, self.ki,
                                      [1.0 if c["integral"] else 0.0]])

    def torques(self, t: float, x: np.ndarray, omega: np.ndarray,
                ref: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``tau = I (v - a(x, Omega))`` (N, 3) [N m] for ``x`` (N, 6), ``omega`` (N, 4);
        ``v`` is the PD law on the tracking error ``x - ref`` (None: zero)
        (:func:`feedback_linearization_row`)."""
        tau, v, info = run_law(self, feedback_linearization_rows, x, omega, ref)
        return tau, {"v_phi": v[:, 0].copy(), "v_theta": v[:, 1].copy(),
                     "v_psi": v[:, 2].copy(), **info}
