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
kd / (2 sqrt(kp))). ``a`` is taken from :func:`quadrig_mj.plant.analytic.seed_accel` minus the
rotor torques, so the cancelled terms are exactly the model's.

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
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams, seed_accel, seed_torques

from ._config import checked
from .base import tracking_error
from .integral import IntegratingTorqueController, Integrator
from .spinup import SpinUpFeedforward

AXES = ("phi", "theta", "psi")

#: The outer-loop options shared by feedback linearization and sliding mode, all off by
#: default (the seed's laws): ``integral`` (integral term, gains ``ki_*`` [1/s^3] for
#: feedback linearization, [1/s^2] for sliding mode), ``integral_limit`` [rad s] (bound on
#: each ``|z_i|``) and ``spinup_feedforward`` (the yaw feed-forward of
#: :mod:`~quadrig_controllers.spinup`).
OUTER_OPTIONS: Mapping[str, Any] = {"integral": False, "integral_limit": 2.0,
                                    "spinup_feedforward": False}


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


def integral_term(ctrl: IntegratingTorqueController, ki: np.ndarray, e: np.ndarray
                  ) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """``ki z`` (N, 3) (None without integral action) and its info entries
    (``z_phi, z_theta, z_psi`` [rad s], ``integrating`` = axes that grew this step); records
    the angle errors of ``e`` (N, 6) as the integrand of the next interval."""
    z = ctrl.integrators.get("z")
    if z is None:
        return None, {}
    ctrl.integrand["z"] = e[:, :3]
    return ki * z.z, {**z.info(), "integrating": z.grew.sum(axis=1).astype(float)}


def drift_accel(model: LumpedParams, x: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Nonlinear part of eqs. 2.1-2.3 (accelerations without the rotor torques) [rad/s^2].

    ``x`` (..., 6) frame states [rad, rad/s], ``omega`` (..., 4) measured rotor speeds
    [rad/s]; returns (..., 3), elementwise over the leading axes.
    """
    inertia = np.array([model.Ix, model.Iy, model.Iz])
    return seed_accel(model, x, omega) - seed_torques(model, omega) / inertia


class FeedbackLinearizationController(IntegratingTorqueController):
    """Computed-torque control on the seed's model with per-axis PD gains.

    ``info`` (each (N,)): ``v_phi, v_theta, v_psi`` (imposed accelerations) [rad/s^2] plus the
    allocation entries of :class:`~quadrig_controllers.allocation.TorqueController`.
    """

    name = "feedback-linearization"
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

    def torques(self, t: float, x: np.ndarray, omega: np.ndarray,
                ref: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``tau = I (v - a(x, Omega))`` (N, 3) [N m] for ``x`` (N, 6), ``omega`` (N, 4);
        ``v`` is the PD law on the tracking error ``x - ref`` (None: zero)."""
        e = tracking_error(x, ref)
        v = -self.kp * e[:, :3] - self.kd * e[:, 3:]
        ki_z, info = integral_term(self, self.ki, e)
        if ki_z is not None:
            v = v - ki_z
        tau = self.inertia * (v - drift_accel(self.model, x, omega))
        return tau, {"v_phi": v[:, 0].copy(), "v_theta": v[:, 1].copy(),
                     "v_psi": v[:, 2].copy(), **info}
