"""The rig's conventions and physical-parameter record, free of MuJoCo.

Everything here is plain Python and numpy so that the controllers (package
``quadrig_controllers``) and the analytic models can use it without importing ``mujoco``.
:mod:`quadrig_mj.plant.model` reads the values of :class:`RigParams` from the compiled MJCF
and re-exports every name of this module.

State convention used throughout quadrig (the seed's order)::

    x = (phi, theta, psi, phi_dot, theta_dot, psi_dot)     [rad, rad/s]
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AEROS", "ANGLE_AXES", "ANGLE_JOINTS", "BODIES", "MOTORS", "PROP_JOINTS",
           "ROTOR_DIRECTIONS", "ROTOR_SITES", "ROTOR_SPEED", "SPIN", "RigParams"]

#: The input kind of this layout (:mod:`quadrig_mj.plant.rigdesc`): rotor-speed commands,
#: thrust b Omega^2 and drag torque d Omega^2 of spinning propellers.
ROTOR_SPEED = "rotor-speed"

ANGLE_JOINTS = ("phi", "theta", "psi")  # seed order
PROP_JOINTS = ("prop1", "prop2", "prop3", "prop4")
ROTOR_SITES = ("rotor1", "rotor2", "rotor3", "rotor4")
MOTORS = ("motor1", "motor2", "motor3", "motor4")
AEROS = ("aero1", "aero2", "aero3", "aero4")
BODIES = ("yaw_ring", "tilt_ring", "frame", "prop1", "prop2", "prop3", "prop4")

#: The seed's words for the three angles (it calls the rotation about x "pitch" and about
#: y "roll", the reverse of the usual aerospace words; docs/model.md "Conventions").
SEED_ANGLE_NAMES = {"phi": "pitch", "theta": "roll", "psi": "yaw"}
#: Axis labels for plots: the symbol, with the seed's word for it.
ANGLE_LABELS = {"phi": "φ (seed: pitch)", "theta": "θ (seed: roll)", "psi": "ψ (yaw)"}
#: Joint axes required by the seed's conventions (in the parent body's frame).
ANGLE_AXES = {"psi": (0.0, 0.0, 1.0), "phi": (1.0, 0.0, 0.0), "theta": (0.0, 1.0, 0.0)}
#: Spin direction of each rotor about the frame's +z (rotors 2, 4 counter-clockwise).
SPIN = np.array([-1.0, 1.0, -1.0, 1.0])
#: Rotor positions in units of the arm length l (DESIGN.md, z up).
ROTOR_DIRECTIONS = np.array([[1.0, 0.0], [0.0, -1.0], [-1.0, 0.0], [0.0, 1.0]])


@dataclass(frozen=True)
class RigParams:
    """Physical parameters of the rig, read from the compiled model (SI units).

    ``Ix, Iy, Iz`` are the inertias of the quadrotor assembly (frame, motors, propellers)
    about the centre; the ``*_eff`` values add the gimbal rings that each joint also moves
    at the zero pose, which is what an identification experiment on the rig would measure
    and what the seed's lumped model should use.
    """

    mass_kg: float
    gravity_m_s2: float
    arm_m: float
    Ix: float
    Iy: float
    Iz: float
    Jp: float
    Jt: float
    prop_mass_kg: float
    b: float  # thrust coefficient [N s^2]
    d: float  # drag torque coefficient [N m s^2] (no lever arm: DESIGN.md misprint 2)
    kv: float  # speed-loop gain of the motor actuators [N m s]
    omega_min: float  # rotor speed limits [rad/s]
    omega_max: float
    motor_time_constant_s: float
    yaw_ring_inertia: tuple[float, float, float]
    tilt_ring_inertia: tuple[float, float, float]
    frame_inertia: tuple[float, float, float]
    timestep_s: float

    @property
    def omega_hover(self) -> float:
        """Hover rotor speed sqrt(m g / (4 b)) [rad/s]."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.b))

    @property
    def Ix_eff(self) -> float:
        return self.Ix + self.tilt_ring_inertia[0]

    @property
    def Iy_eff(self) -> float:
        return self.Iy

    @property
    def Iz_eff(self) -> float:
        return self.Iz + self.tilt_ring_inertia[2] + self.yaw_ring_inertia[2]

    def as_dict(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for f in dataclasses.fields(self):
            out[f.name] = getattr(self, f.name)
        out.update(omega_hover=self.omega_hover, Ix_eff=self.Ix_eff, Iy_eff=self.Iy_eff,
                   Iz_eff=self.Iz_eff)
        return out
