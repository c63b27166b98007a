"""PID on the three angles with anti-windup, torques through the tilt-first allocation.

Per axis ``i`` (phi, theta, psi), with the tracking error ``e_i = q_i - q_ref,i`` (``q_i``
for regulation) [rad], its rate ``e_dot_i = q_dot_i - q_dot_ref,i`` [rad/s] and integral
``z_i = int e_i dt`` [rad s], the controller asks for the angular acceleration
``a_i = -(kp_i e_i + ki_i z_i + kd_i e_dot_i)`` and the frame torque
``tau_i = I_i a_i`` [N m] (``I`` = (Ix, Iy, Iz) of the controllers' model), which
:class:`~quadrig_controllers.allocation.TorqueController` turns into rotor speeds. The gains
are thus in plant-independent units: ``kp`` [1/s^2], ``ki`` [1/s^3], ``kd`` [1/s]; on a
double integrator the closed loop is ``s^3 + kd s^2 + kp s + ki`` (a triple pole at ``-p``
is ``kd = 3p``, ``kp = 3p^2``, ``ki = p^3``).

Unlike feedback linearization it cancels nothing: gyroscopic coupling and the rotor
reactions are disturbances that the integral removes.

Anti-windup (conditional integration, also called clamping): the integral over the interval
from one control step to the next grows only where the command issued at the start of that
interval was not cut by the rotor limits -- the tilt integrals where the allocation kept
the tilt torques (``tilt_scale == 1``), the yaw integral where it also kept the yaw torque
-- and each ``|z_i|`` stays within ``integral_limit`` [rad s]. Yaw has about 5x less torque
authority than the tilt axes and the spin-up reaction of the rotors adds derivative action
of its own (``docs/controllers.md``), so its default gains are lower.

State: the integrals ``z`` (N, 3), the last error, time and hold flags; ``reset(n)`` clears
them. Every operation is elementwise over the N rows, so a row's command does not depend on
the others. ``info`` (each (N,)): ``z_phi, z_theta, z_psi`` [rad s] and ``integrating``
(number of axes whose integral grew this step, 0-3), plus the allocation entries.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams

from ._config import checked
from .allocation import TorqueController
from .base import BatchCommand, batch_inputs, batch_ref, tracking_error

AXES = ("phi", "theta", "psi")


class PIDController(TorqueController):
    """PID per angle with conditional-integration anti-windup (module doc for units)."""

    name = "pid"
    defaults: ClassVar[Mapping[str, Any]] = {
        "kp_phi": 108.0, "ki_phi": 216.0, "kd_phi": 18.0,
        "kp_theta": 108.0, "ki_theta": 216.0, "kd_theta": 18.0,
        "kp_psi": 20.0, "ki_psi": 10.0, "kd_psi": 2.5,
        "integral_limit": 0.5,
    }
    tunable: ClassVar[dict[str, tuple[float, float, str]]] = {
        **{f"kp_{a}": (1.0e0, 1.0e4, "log") for a in AXES},
        **{f"ki_{a}": (1.0e-1, 1.0e5, "log") for a in AXES},
        **{f"kd_{a}": (1.0e-1, 1.0e3, "log") for a in AXES},
    }

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(model, config)
        self.config = c = checked(self.name, self.defaults, self.config,
                                  zero_ok=[f"ki_{a}" for a in AXES] + [f"kd_{a}" for a in AXES])
        self.kp = np.array([c[f"kp_{a}"] for a in AXES])
        self.ki = np.array([c[f"ki_{a}"] for a in AXES])
        self.kd = np.array([c[f"kd_{a}"] for a in AXES])
        self.integral_limit = c["integral_limit"]
        self.reset(1)

    def reset(self, n: int = 1) -> None:
        super().reset(n)
        self.z = np.zeros((self.n, 3))
        self.e_prev = np.zeros((self.n, 3))
        self.hold = np.zeros((self.n, 3), dtype=bool)
        self.grew = np.zeros(self.n)
        self.t_prev: float | None = None

    def torques(self, t: float, x: np.ndarray, omega: np.ndarray,
                ref: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """PID torques (N, 3) [N m] on the tracking error ``x - ref`` from the current
        integrals (module doc)."""
        e = tracking_error(x, ref)
        a = -(self.kp * e[:, :3] + self.ki * self.z + self.kd * e[:, 3:])
        return self.inertia * a, {"z_phi": self.z[:, 0].copy(), "z_theta": self.z[:, 1].copy(),
                                  "z_psi": self.z[:, 2].copy(), "integrating": self.grew.copy()}

    def update(self, t: float, x: np.ndarray, omega: np.ndarray,
               ref: np.ndarray | None = None) -> BatchCommand:
        x, omega = batch_inputs(x, omega)
        if len(x) != self.n:
            raise ValueError(f"controller {self.name}: {len(x)} rows but reset({self.n})")
        ref = batch_ref(ref, len(x))
        e = tracking_error(x, ref)[:, :3]
        if self.t_prev is not None and t > self.t_prev:
            grow = ~self.hold
            with np.errstate(invalid="ignore", over="ignore"):
                z = np.clip(self.z + self.e_prev * (t - self.t_prev),
                            -self.integral_limit, self.integral_limit)
            self.z = np.where(grow, z, self.z)
            self.grew = grow.sum(axis=1).astype(float)
        else:
            self.grew = np.zeros(self.n)
        cmd = super().update(t, x, omega, ref)
        tilt_cut = cmd.info["tilt_scale"] < 1.0
        yaw_cut = tilt_cut | (cmd.info["yaw_clipped"] > 0)
        self.hold = np.stack([tilt_cut, tilt_cut, yaw_cut], axis=1)
        self.e_prev = e.copy()
        self.t_prev = float(t)
        return cmd
