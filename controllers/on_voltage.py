r"""The seed's rotor-speed controllers on a voltage rig, each built from the rig's own model.

A voltage rig's motors give thrust ``F = Kf V`` and reaction torque ``Kt V``; the seed's
OS4 rotors give ``F = b Omega^2`` and drag ``d Omega^2``. With ``Omega^2`` read as the
voltage -- the *equivalent model* :func:`equivalent_model`: ``b = Kf``, ``d = Kt``, ``l``
the rig's arm, ``Ix, Iy, Iz`` the rig's pitch, roll and yaw inertias (the seed's phi, theta,
psi are its middle, inner and outer joints, as the Hover's pitch, roll and yaw), no
propeller spin inertia (``Jp = 0``), and the collective ``m g = n Kf V_c`` so that the
allocation's hover point is every motor at ``V_c`` (``rig.toml`` ``model.collective_v``)
-- a seed controller's allocation (torques -> thrusts, tilt before yaw, the limits) *is*
the linear map ``u -> Kf L u + Kt S u`` with that collective, and its speed limits are the
voltage limits ``Omega in [sqrt(max(v_min, 0)), sqrt(v_max)]``: the seed's law runs
unchanged, compiled kernels and all, and :class:`OnVoltageRig` turns its commands into
volts, ``V = Omega^2``.

What makes the two match is found from the rig, not assumed (:func:`seed_frame`): the
signs of the three angles and the motor behind each of the seed's rotor slots for which
the rig's torque map per newton of thrust, in the seed's frame, equals the OS4
allocation's, in a right-handed frame (the seed's equations' coupling terms have that
handedness). On the Hover: phi = pitch, theta = -roll, psi = yaw, rotors 1..4 = right,
back, left, front. A rig with no such match refuses the seed's controllers (one line).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.plant.voltage import VoltageRigParams

from .allocation import Allocator
from .base import BatchCommand, batch_inputs, batch_ref

__all__ = ["SEED_ROLES", "OnVoltageRig", "equivalent_model", "seed_frame"]

#: The rig roles of the seed's state angles (phi, theta, psi): middle, inner, outer joint.
SEED_ROLES = ("pitch", "roll", "yaw")
#: Relative tolerance of the structural match (far above rounding, far below a real
#: asymmetry), as the rig loader's.
_TOL = 1e-9


def equivalent_model(p: VoltageRigParams) -> LumpedParams:
    """The seed's lumped model of the voltage rig ``p`` (module doc)."""
    if not p.collective_v > 0:
        raise QuadrigError(f"rig {p.name}: the seed's controllers need the motors' "
                           "operating voltage, rig.toml model.collective_v > 0 (docs/rigs.md)")
    J = dict(zip(p.angles, p.inertia))
    n = len(p.actuators)
    return LumpedParams(Ix=J["pitch"], Iy=J["roll"], Iz=J["yaw"], Jp=0.0, l=p.arm_m,
                        b=p.Kf, d=p.Kt, mass_kg=n * p.Kf * p.collective_v / p.gravity_m_s2,
                        gravity_m_s2=p.gravity_m_s2,
                        omega_min=math.sqrt(max(p.v_min, 0.0)), omega_max=math.sqrt(p.v_max))


def seed_frame(p: VoltageRigParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, signs, motors)``: seed angle k is ``signs[k]`` times the rig's state angle
    ``rows[k]``, and the seed's rotor slot j is the rig's motor ``motors[j]`` (module doc):
    the first right-handed frame (by the joint axes at the keyframe) whose torque map per
    newton equals the OS4 allocation's.
    One-line :class:`QuadrigError` when the rig's torque map matches no such frame."""
    if len(p.actuators) != 4:
        raise QuadrigError(f"rig {p.name}: the seed's controllers allocate to four rotors; "
                           f"the rig has {len(p.actuators)} motors")
    rows = np.array([p.angles.index(r) for r in SEED_ROLES])
    per_newton = (np.asarray(p.lever_m) + (p.Kt / p.Kf) * np.asarray(p.spin))[rows]
    target = Allocator(equivalent_model(p)).matrix[:3]
    scale = np.abs(target).max()
    axes = np.asarray(p.axes)[rows]
    for signs in itertools.product((1.0, -1.0), repeat=3):
        # the seed's frame is right-handed (phi x theta = psi at level): its equations'
        # coupling terms have that handedness
        if np.linalg.det(np.asarray(signs)[:, None] * axes) <= 0:
            continue
        for motors in itertools.permutations(range(4)):
            m = np.asarray(signs)[:, None] * per_newton[:, list(motors)]
            if np.abs(m - target).max() <= _TOL * scale:
                return rows, np.asarray(signs), np.asarray(motors)
    raise QuadrigError(f"rig {p.name}: its torque map matches no sign and motor order of "
                       "the seed's OS4 allocation, so the seed's controllers cannot run on it")


class OnVoltageRig:
    """A rotor-speed controller class run on a voltage rig (module doc); the batch
    interface of :class:`~quadrig_controllers.base.Controller`.

    ``update(t, x, omega, ref)`` takes the rig's state and reference (rig state order) and
    the voltages the motors hold (``omega``, (N, 4) [V]), hands the seed controller its
    frame (signed, reordered; speeds ``sqrt(V)``) and returns its command as voltages
    ``Omega^2`` (N, 4) [V] in the rig's motor order. ``info`` is the seed controller's
    (its torques ``tau_x, tau_y, tau_z`` about the seed frame's axes).
    """

    batch = True

    def __init__(self, cls: type, model: VoltageRigParams,
                 config: Mapping[str, Any] | None = None) -> None:
        self.rows, self.signs, self.motors = seed_frame(model)
        self.inner = cls(equivalent_model(model), config)
        self.model = model
        self.name = self.inner.name
        self.config = self.inner.config
        self.defaults = self.inner.defaults
        self._s6 = np.concatenate([self.signs, self.signs])
        self._cols6 = np.concatenate([self.rows, self.rows + 3])
        self._back = np.argsort(self.motors)  # rig motor i is seed slot _back[i]

    @property
    def n(self) -> int:
        return self.inner.n

    def reset(self, n: int = 1) -> None:
        self.inner.reset(n)

    def _to_seed(self, v: np.ndarray) -> np.ndarray:
        return v[:, self._cols6] * self._s6

    def update(self, t: float, x: np.ndarray, omega: np.ndarray,
               ref: np.ndarray | None = None) -> BatchCommand:
        x, volts = batch_inputs(x, omega)
        ref = batch_ref(ref, len(x))
        speeds = np.sqrt(np.maximum(volts[:, self.motors], 0.0))
        cmd = self.inner.update(t, self._to_seed(x), speeds,
                                None if ref is None else self._to_seed(ref))
        w = np.asarray(cmd.omega, dtype=float)
        return BatchCommand(omega=(w * w)[:, self._back], saturated=cmd.saturated,
                            info=cmd.info)
