r"""Yaw without the kick: a feed-forward of the rotors' spin-up reaction (``docs/controllers.md``).

The seed's model leaves it out, the rig has it: changing the net rotor speed
``Omega_r = O2 + O4 - O1 - O3`` by ``Delta Omega_r`` takes motor torque whose reaction gives
the frame the yaw impulse ``-Jp Delta Omega_r`` [N m s]. Over one control interval of length
``T`` the frame therefore receives

.. math::

    I_z \Delta\dot\psi = -J_p (\Omega_{r,k} - \Omega_{r,k-1}) + T \tau_{z,k},

the reaction of the speed change plus the drag torque of the new command. A torque law
designed on the seed's model wants ``T tau_d`` only. About the command ``F_0`` the allocator
gives for the wish ``tau_d`` (yaw torque ``tau_z0``, net speed ``Omega_r0``), yaw torque moves
the net speed by ``d Omega_r / d tau_z = -1 / (2 d Omega_ss)`` (drag, linearized at hover), so
asking for

.. math::

    \tau_z = \frac{T \tau_{d,z} + c\, \tau_{z0} + J_p (\Omega_{r0} - \Omega_{r,k-1})}{c + T},
    \qquad c = \frac{J_p}{2 d\, \Omega_{ss}} ,

makes the impulse of the interval equal to ``T tau_d,z`` (to first order in the change): the
yaw channel then behaves, sample by sample, like the seed's double integrator under a
zero-order hold. Near level and unsaturated, ``Omega_r0 - Omega_r,k-1`` is
``-(tau_d,z - tau_z,k-1) / (2 d Omega_ss)`` and the law is the first-order filter
``tau_z,k = (T tau_d,z + c tau_z,k-1) / (c + T)``: the realized torque ``tau`` obeys
``tau + c tau_dot = tau_d``, which cancels the reaction's ``(1 + c s)``. Away from level the
``Omega_r0`` term also cancels the net-speed change the *tilt* torques make (thrust is
``b Omega^2``, so moving thrust within a pair changes ``O1 + O3``), which is what kicks yaw
from a tilted start.

``Omega_r,k-1`` is the controller's own previous command, not the measured speeds: with a
motor lag the measured speeds trail the command, and the reaction still to come of the last
command would be counted again every step (the yaw torque would then build up with a time
constant ``c / T`` times the lag). The interval ``T`` is the last one seen (``t - t_prev``);
the first step after ``reset`` uses ``T = 0`` and the measured net speed, i.e. it keeps
``Omega_r`` where it is (no kick, no yaw torque change). State per run: the last net rotor
speed commanded; elementwise over rows.
"""

from __future__ import annotations

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams, net_rotor_speed

from .allocation import Allocator

__all__ = ["SpinUpFeedforward", "reaction_time"]


def reaction_time(model: LumpedParams) -> float:
    """``c = Jp / (2 d Omega_ss)`` [s]: the yaw-rate kick per unit yaw-torque change, times
    ``Iz`` (module doc)."""
    return model.Jp / (2.0 * model.d * model.omega_hover)


class SpinUpFeedforward:
    """The yaw torque to ask for so that the interval's yaw impulse is the wished one.

    Parameters
    ----------
    model:
        The controllers' model (``Jp``, ``d``, ``b``, ``Omega_ss``).
    allocator:
        The controller's :class:`~quadrig_controllers.allocation.Allocator`.
    """

    #: Safeguarded Newton steps on the pair sum (a fixed number: rows stay independent).
    iterations = 8

    def __init__(self, model: LumpedParams, allocator: Allocator) -> None:
        self.Jp, self.b, self.d_over_b = model.Jp, model.b, model.d / model.b
        self.c = reaction_time(model)
        self.allocator = allocator
        self.reset(1)

    def reset(self, n: int) -> None:
        """Forget the last command (of every run)."""
        self.omega_r_prev: np.ndarray | None = None
        self.t_prev: float | None = None

    def _net_speed(self, s13: np.ndarray, d13: np.ndarray, d24: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """``Omega_r`` [rad/s] and ``d Omega_r / d S13`` for the pair sum ``S13`` [N]."""
        s24 = self.allocator.total_thrust - s13
        f = np.stack([0.5 * (s13 - d13), 0.5 * (s24 - d24), 0.5 * (s13 + d13),
                      0.5 * (s24 + d24)], axis=-1)
        w = np.sqrt(np.maximum(f, 0.0) / self.b)
        spin = np.array([-1.0, 1.0, -1.0, 1.0])
        # dOmega_i/dF_i = 1 / (2 b Omega_i); F1, F3 grow with S13 by 1/2, F2, F4 shrink
        dw = 0.25 / (self.b * w)
        return (w * spin).sum(axis=-1), -(dw.sum(axis=-1))

    def __call__(self, t: float, tau: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Torques (N, 3) [N m]: ``tau`` (N, 3) with its yaw entry replaced (module doc);
        ``omega`` (N, 4) the measured rotor speeds [rad/s] (used on the first step only)."""
        T = 0.0 if self.t_prev is None else max(t - self.t_prev, 0.0)
        prev = net_rotor_speed(omega) if self.omega_r_prev is None else self.omega_r_prev
        alloc = self.allocator
        first = alloc(tau)
        lam = first.tilt_scale
        d13, d24 = lam * tau[:, 1] / alloc.l, lam * tau[:, 0] / alloc.l
        lo, hi = alloc.s13_interval(d13, d24)
        total, wish = alloc.total_thrust, tau[:, 2]

        def g(s13):  # the interval's yaw impulse minus the wished one [N m s], and d/dS13
            wr, dwr = self._net_speed(s13, d13, d24)
            tau_z = self.d_over_b * (2.0 * s13 - total)
            return (-self.Jp * (wr - prev) + T * (tau_z - wish),
                    -self.Jp * dwr + 2.0 * T * self.d_over_b)

        g_lo, g_hi = g(lo)[0], g(hi)[0]
        a, b = lo.copy(), hi.copy()
        # start: the first-order solution (module doc) as a pair sum, inside the interval
        tau_z = (T * wish + self.c * first.torque[:, 2]
                 + self.Jp * (net_rotor_speed(first.omega) - prev)) / (self.c + T)
        s13 = np.clip(0.5 * (total + tau_z / self.d_over_b), lo, hi)
        for _ in range(self.iterations):
            gs, dg = g(s13)
            a, b = np.where(gs < 0, s13, a), np.where(gs > 0, s13, b)
            step = s13 - gs / dg
            s13 = np.where((step >= a) & (step <= b), step, 0.5 * (a + b))
        s13 = np.where(g_lo >= 0, lo, np.where(g_hi <= 0, hi, s13))
        out = np.array(tau, dtype=float)
        out[:, 2] = self.d_over_b * (2.0 * s13 - total)
        return out

    def record(self, t: float, omega_cmd: np.ndarray) -> None:
        """The rotor speeds (N, 4) [rad/s] commanded at ``t``."""
        self.omega_r_prev = net_rotor_speed(omega_cmd)
        self.t_prev = float(t)
