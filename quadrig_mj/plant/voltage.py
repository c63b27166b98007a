r"""A voltage-input rig's parameter record and its linear model, free of MuJoCo.

:mod:`quadrig_mj.plant.rigdesc` fills :class:`VoltageRigParams` from a compiled MJCF (the
one place the numbers live); the controllers design on it without importing ``mujoco``.

The linear model about the rig's keyframe (level, at rest, every motor at 0 V) has the
state ``x = (q, q_dot)`` with the three angles ``q`` in the rig's state order and the input
``u`` = the motor voltages in the rig's actuator order:

.. math::

    \dot x = \begin{pmatrix} 0 & I \\ -J^{-1} K_g & -J^{-1} C \end{pmatrix} x
             + \begin{pmatrix} 0 \\ J^{-1} (K_f L + K_t S) \end{pmatrix} u

with ``J`` the joint inertias, ``L`` [m] the lever of each motor's thrust about each joint
axis, ``S`` the component of each motor's reaction-torque axis along each joint axis (the
spin direction), ``K_g`` the gravity stiffness (centre of mass below the pivot) and ``C``
the joints' viscous damping. A motor lag (:attr:`VoltageRigParams.motor_lag_s`) is left
out: the model is the rig's rigid-body part. With the Hover's stated assumptions at their defaults
(``K_g = C = 0``) this is the courseware model: a double integrator with the B rows
``Kt/Jy [-1, -1, 1, 1]`` (yaw), ``l Kf/Jp [1, -1, 0, 0]`` (pitch), ``l Kf/Jr [0, 0, 1, -1]``
(roll). Joint friction (``frictionloss``) is not linear and is left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = ["VOLTAGE", "VoltageRigParams", "linear_model"]

#: The input kind of these rigs (:mod:`quadrig_mj.plant.rigdesc`).
VOLTAGE = "voltage"


@dataclass(frozen=True)
class VoltageRigParams:
    """Physical parameters of a voltage-input rig at its keyframe (SI units).

    Arrays over the angles are in the rig's state order (:attr:`angles`), arrays over the
    motors in its actuator order (:attr:`actuators`).
    """

    #: What controllers check before building on this model.
    input_kind: ClassVar[str] = VOLTAGE

    name: str
    #: Roles of the three angles in state order, e.g. ``("yaw", "pitch", "roll")``.
    angles: tuple[str, str, str]
    #: The MJCF joint of each angle (state order).
    joints: tuple[str, str, str]
    #: The MJCF actuator of each motor (input order).
    actuators: tuple[str, ...]
    Kf: float  # thrust per volt [N/V]
    Kt: float  # reaction torque per volt [N m/V]
    arm_m: float  # pivot-to-motor distance l [m]
    inertia: tuple[float, float, float]  # joint inertias J [kg m^2]
    lever_m: tuple[tuple[float, ...], ...]  # (3, n) thrust lever about each joint [m]
    spin: tuple[tuple[float, ...], ...]  # (3, n) reaction-torque axis . joint axis [1]
    v_min: float  # motor voltage limits [V]
    v_max: float
    moving_mass_kg: float
    gravity_m_s2: float
    com_below_pivot_m: float  # depth of the moving centre of mass below the pivot [m]
    gravity_stiffness: tuple[float, float, float]  # -d(gravity torque)/d(angle) [N m/rad]
    damping: tuple[float, float, float]  # viscous joint damping [N m s/rad]
    frictionloss: tuple[float, float, float]  # dry joint friction [N m]
    #: Joint range (lo, hi) [rad] of each angle, ``None`` where unlimited.
    ranges: tuple[tuple[float, float] | None, ...]
    counts_per_rev: tuple[int, int, int]  # encoder counts per revolution (decoded)
    encoder_sign: tuple[int, int, int]  # angle = sign 2 pi counts / counts_per_rev
    timestep_s: float
    #: The voltage every motor holds at the controllers' operating point [V]
    #: (``rig.toml`` ``model.collective_v``; 0: none given).
    collective_v: float = 0.0
    #: (3, 3) each angle joint's axis in the world frame at the keyframe (state order).
    axes: tuple[tuple[float, float, float], ...] = ()
    #: First-order motor lag: thrust and torque follow the voltage with this time constant
    #: [s] (actuator ``dyntype="filterexact"``); 0: at once. Not in :func:`linear_model`.
    motor_lag_s: float = 0.0


def linear_model(p: VoltageRigParams) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (6, 6) and ``B`` (6, n): the rig linearized at its keyframe (module doc).

    State ``(q, q_dot)`` [rad, rad/s] in the rig's state order, input the motor voltages
    [V] about 0 V.
    """
    J = np.asarray(p.inertia, dtype=float)
    n = len(p.actuators)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = np.diag(-np.asarray(p.gravity_stiffness) / J)
    A[3:, 3:] = np.diag(-np.asarray(p.damping) / J)
    B = np.zeros((6, n))
    B[3:] = (p.Kf * np.asarray(p.lever_m) + p.Kt * np.asarray(p.spin)) / J[:, None]
    return A, B
