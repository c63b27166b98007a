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
        The controllers' model (``Jp``, ``d``, ``Omega_ss``).
    allocate:
        The controller's :class:`~quadrig_controllers.allocation.Allocator`.
    """

    def __init__(self, model: LumpedParams, allocate) -> None:
        self.Jp = model.Jp
        self.c = reaction_time(model)
        self.allocate = allocate
        self.reset(1)

    def reset(self, n: int) -> None:
        """Forget the last command of ``n`` runs."""
        self.omega_r_prev: np.ndarray | None = None
        self.t_prev: float | None = None

    def __call__(self, t: float, tau: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Torques (N, 3) [N m]: ``tau`` (N, 3) with its yaw entry replaced (module doc);
        ``omega`` (N, 4) the measured rotor speeds [rad/s] (used on the first step only)."""
        T = 0.0 if self.t_prev is None else max(t - self.t_prev, 0.0)
        prev = net_rotor_speed(omega) if self.omega_r_prev is None else self.omega_r_prev
        first = self.allocate(tau)
        wr0 = net_rotor_speed(first.omega)
        tau_z = (T * tau[:, 2] + self.c * first.torque[:, 2] + self.Jp * (wr0 - prev)) \
            / (self.c + T)
        out = np.array(tau, dtype=float)
        out[:, 2] = tau_z
        return out

    def record(self, t: float, omega_cmd: np.ndarray) -> None:
        """The rotor speeds (N, 4) [rad/s] commanded at ``t``."""
        self.omega_r_prev = net_rotor_speed(omega_cmd)
        self.t_prev = float(t)
