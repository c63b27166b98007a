"""A dm_env environment of the rig: dm_control's ``control.Environment`` and a ``Task``.

* Physics: :class:`RigPhysics`, a ``dm_control.mujoco.Physics`` on the compiled rig model
  whose ``step`` writes the rotor model's aerodynamic ctrl ``Omega^2`` (the propellers'
  actual speeds) before *every* physics step, exactly as :class:`quadrig_mj.plant.rotor.RotorDrive`
  does in the simulation loop; so the control timestep may span many physics steps.
* Actions: rotor-speed commands Omega_1..Omega_4 [rad/s], bounded by the motors'
  ctrlrange; out-of-range actions are clipped, then pass through the board's command
  resolution and delay (:class:`quadrig_mj.sim.hardware.Actuators`) and are held (zero-order
  hold) over the control timestep.
* Observations: what the rig's sensors give (:class:`quadrig_mj.sim.hardware.Sensors`):
  ``angles`` (encoder readings of phi, theta, psi [rad]), ``rates`` (their estimates
  [rad/s]) and ``rotor_speeds`` (what the board knows of them [rad/s]); by default the
  HEDS-5700/DS1104 models of the ``realistic`` scenario (its ``[hardware]`` table), with
  the agent step as the sampling period.
* Reward: the negative attitude error, ``-|(phi, theta, psi)|`` [rad] of the true state.
* An episode starts at hover speed at angles drawn uniformly within
  ``+/-max_initial_angle_rad`` (rates zero) from the task's seeded generator, and ends at
  the time limit or, with discount 0, when an angle reaches its joint stop.
"""

from __future__ import annotations

import collections
import math
import os
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must precede the dm_control import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.mujoco import wrapper  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.suite import base  # noqa: E402
from dm_env import specs  # noqa: E402

from quadrig_mj.errors import QuadrigError  # noqa: E402
from quadrig_mj.sim.hardware import Actuators, HardwareConfig, Sensors  # noqa: E402
from quadrig_mj.plant.model import ANGLE_JOINTS, Rig  # noqa: E402


class RigPhysics(dm_mujoco.Physics):
    """Physics that applies the rotor model (aero ctrl = Omega^2) before each physics step."""

    rig: Rig

    @classmethod
    def from_rig(cls, rig: Rig) -> "RigPhysics":
        physics = cls.from_model(wrapper.MjModel(rig.model))
        physics.rig = rig
        return physics

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics steps, refreshing thrust and drag before each."""
        m, d = self.model.ptr, self.data.ptr
        prop, aero = self.rig.prop_dof, self.rig.aero
        with self.check_invalid_state():
            for _ in range(nstep):
                d.ctrl[aero] = d.qvel[prop] ** 2
                mujoco.mj_step(m, d)


class AttitudeTask(base.Task):
    """Regulate the rig's attitude to zero from the sensors' readings.

    Parameters
    ----------
    rig:
        The plant (its model must be the one the physics was built from).
    hardware:
        Sensor and board models.
    control_timestep_s:
        Sampling period of the sensors and the board [s].
    max_initial_angle_rad:
        Initial angles are uniform in +/- this [rad] (inside the joint ranges).
    random:
        Seed or ``RandomState`` for initial states and sensor noise.
    """

    def __init__(self, rig: Rig, hardware: HardwareConfig, control_timestep_s: float,
                 max_initial_angle_rad: float = 0.5, random: Any = None) -> None:
        super().__init__(random=random)
        self.rig = rig
        self.hardware = hardware
        self.control_timestep_s = control_timestep_s
        lims = np.array([rig.joint_range(n) for n in ANGLE_JOINTS])
        self._limits = lims
        if not (math.isfinite(max_initial_angle_rad) and max_initial_angle_rad >= 0
                and np.all(lims[:, 0] < -max_initial_angle_rad)
                and np.all(max_initial_angle_rad < lims[:, 1])):
            raise QuadrigError(f"max_initial_angle_rad = {max_initial_angle_rad!r} must be >= 0 "
                               "and inside every joint range")
        self.max_initial_angle_rad = max_initial_angle_rad
        p = rig.params
        self._ff = p.d / p.kv
        self._omega_min, self._omega_max = p.omega_min, p.omega_max
        self._obs: collections.OrderedDict[str, np.ndarray] | None = None

    # ----------------------------------------------------------------- specs
    def action_spec(self, physics: RigPhysics) -> specs.BoundedArray:
        m = physics.model.ptr
        lo = m.actuator_ctrlrange[self.rig.motor, 0]
        hi = m.actuator_ctrlrange[self.rig.motor, 1]
        return specs.BoundedArray((4,), np.float64, lo.copy(), hi.copy(),
                                  name="rotor_speed_rad_s")

    def observation_spec(self, physics: RigPhysics) -> collections.OrderedDict:
        return collections.OrderedDict(
            angles=specs.Array((3,), np.float64, name="angles"),
            rates=specs.Array((3,), np.float64, name="rates"),
            rotor_speeds=specs.Array((4,), np.float64, name="rotor_speeds"))

    # --------------------------------------------------------------- episode
    def initialize_episode(self, physics: RigPhysics) -> None:
        m, d, rig = physics.model.ptr, physics.data.ptr, self.rig
        k = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "hover")
        mujoco.mj_resetDataKeyframe(m, d, k)
        if m.na:
            d.act[:] = d.ctrl[rig.motor]
        a = self.max_initial_angle_rad
        angles = self.random.uniform(-a, a, 3)
        x0 = np.concatenate([angles, np.zeros(3)])
        d.qpos[rig.angle_qpos] = angles
        d.qvel[rig.angle_dof] = 0.0
        mujoco.mj_forward(m, d)
        omega0 = d.qvel[rig.prop_dof].copy()
        self._sensors = Sensors(self.hardware, self.control_timestep_s, self.random)
        self._sensors.reset(x0)
        self._actuators = Actuators(self.hardware, self._omega_min, self._omega_max, omega0)
        self._sent = omega0
        self._measure(physics)

    def before_step(self, action: np.ndarray, physics: RigPhysics) -> None:
        w = self._actuators.quantize(np.asarray(action, dtype=float))
        out = self._actuators.delay(w)
        self._sent = out
        physics.data.ptr.ctrl[self.rig.motor] = out + self._ff * out * out

    def after_step(self, physics: RigPhysics) -> None:
        self._measure(physics)

    def _measure(self, physics: RigPhysics) -> None:
        d, rig = physics.data.ptr, self.rig
        x = np.concatenate([d.qpos[rig.angle_qpos], d.qvel[rig.angle_dof]])
        xs, om = self._sensors.measure(x, d.qvel[rig.prop_dof], self._sent)
        self._obs = collections.OrderedDict(angles=xs[:3].copy(), rates=xs[3:].copy(),
                                            rotor_speeds=om.copy())

    def get_observation(self, physics: RigPhysics) -> collections.OrderedDict:
        assert self._obs is not None
        return collections.OrderedDict((k, v.copy()) for k, v in self._obs.items())

    def get_reward(self, physics: RigPhysics) -> float:
        angles = physics.data.ptr.qpos[self.rig.angle_qpos]
        return -float(np.linalg.norm(angles))

    def get_termination(self, physics: RigPhysics) -> float | None:
        d = physics.data.ptr
        angles = d.qpos[self.rig.angle_qpos]
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            return 0.0
        if not np.all((self._limits[:, 0] < angles) & (angles < self._limits[:, 1])):
            return 0.0
        return None


def make_env(scenario: str | os.PathLike[str] = "realistic", *, seed: int | None = 0,
             hardware: HardwareConfig | None = None, control_timestep_s: float = 0.01,
             time_limit_s: float = 5.0, max_initial_angle_rad: float = 0.5
             ) -> control.Environment:
    """The rig as a dm_env environment (see the module docstring).

    Parameters
    ----------
    scenario:
        Scenario file (built-in name or path) whose plant (model, perturbation, motor
        lag, physics step) and ``[hardware]`` the environment uses; its initial state,
        duration and faults are not used. Default ``realistic``; ``nominal`` gives ideal
        sensors and board.
    seed:
        Seeds the task's generator (initial angles, sensor noise).
    hardware:
        Overrides the scenario's sensors and board.
    control_timestep_s:
        Agent step [s] = the sensors' and the board's sampling period; a whole multiple
        of the physics timestep.
    time_limit_s:
        Episode length [s].
    """
    from quadrig_mj.sim.scenarios import load_scenario

    for name, v in (("control_timestep_s", control_timestep_s), ("time_limit_s", time_limit_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise QuadrigError(f"{name} = {v!r} must be a finite number > 0")
    sc = load_scenario(scenario).scenario
    rig = sc.build_rig()
    dt = rig.model.opt.timestep
    n = control_timestep_s / dt
    if round(n) < 1 or abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise QuadrigError(f"control_timestep_s = {control_timestep_s} is not a whole multiple "
                           f"of the physics timestep {dt}")
    physics = RigPhysics.from_rig(rig)
    hw = hardware if hardware is not None else sc.hardware
    task = AttitudeTask(rig, hw, control_timestep_s, max_initial_angle_rad, random=seed)
    return control.Environment(physics, task, time_limit=time_limit_s,
                               n_sub_steps=int(round(n)))
