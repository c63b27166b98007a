"""A dm_env environment of the rig, on the project's one closed loop (:mod:`quadrig_mj.sim.loop`).

* Physics, rotor law, sensors, board and faults: a :class:`~quadrig_mj.sim.loop.Loop` of one
  run, the same loop ``quadrig run`` uses; the agent is its controller. The control
  timestep may span many physics steps (the rotor law refreshes thrust and drag before
  every one).
* Actions: rotor-speed commands Omega_1..Omega_4 [rad/s], bounded by the motors'
  ctrlrange; out-of-range actions are clipped, then pass through the board's command
  resolution and delay (:class:`quadrig_mj.sim.hardware.Actuators`) and are held (zero-order
  hold) over the control timestep. A non-finite action or one of another shape is refused
  with :class:`~quadrig_mj.errors.QuadrigError`.
* Observations: what the rig's sensors give (:class:`quadrig_mj.sim.hardware.Sensors`):
  ``angles`` (encoder readings of phi, theta, psi [rad]), ``rates`` (their estimates
  [rad/s]) and ``rotor_speeds`` (what the board knows of them [rad/s]); by default the
  HEDS-5700/DS1104 models of the ``realistic`` scenario (its ``[hardware]`` table), with
  the agent step as the sampling period.
* Reward: the negative attitude error, ``-|(phi, theta, psi)|`` [rad] of the true state.
* An episode starts at hover speed at angles drawn uniformly within
  ``+/-max_initial_angle_rad`` (rates zero) from the environment's seeded generator, and
  ends at the time limit or, with discount 0, when the run ends otherwise (an angle at its
  joint stop, a diverged simulation).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import OrderedDict
from typing import Any

import dm_env
import numpy as np
from dm_env import specs

from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import ANGLE_JOINTS, Rig
from quadrig_mj.sim.hardware import HardwareConfig
from quadrig_mj.sim.loop import Loop
from quadrig_mj.sim.scenario import OK, Scenario
from quadrig_mj.sim.scenarios import load_scenario


class RigEnv(dm_env.Environment):
    """Regulate the rig's attitude to zero from the sensors' readings (see module doc).

    Parameters
    ----------
    scenario:
        The plant, sensors, board and faults; its initial state and duration are replaced
        per episode.
    rig:
        The compiled plant of ``scenario``.
    control_timestep_s:
        Agent step = the sensors' and board's sampling period [s].
    time_limit_s:
        Episode length [s].
    max_initial_angle_rad:
        Initial angles are uniform in +/- this [rad] (inside the joint ranges).
    seed:
        Seeds the environment's generator (initial states, each episode's noise seed).
    """

    def __init__(self, scenario: Scenario, rig: Rig, control_timestep_s: float,
                 time_limit_s: float, max_initial_angle_rad: float = 0.5,
                 seed: int | None = 0) -> None:
        lims = np.array([rig.joint_range(n) for n in ANGLE_JOINTS])
        if not (isinstance(max_initial_angle_rad, (int, float))
                and math.isfinite(max_initial_angle_rad) and max_initial_angle_rad >= 0
                and np.all(lims[:, 0] < -max_initial_angle_rad)
                and np.all(max_initial_angle_rad < lims[:, 1])):
            raise QuadrigError(f"max_initial_angle_rad = {max_initial_angle_rad!r} must be >= 0 "
                               "and inside every joint range")
        self.rig = rig
        self.max_initial_angle_rad = float(max_initial_angle_rad)
        self._scenario = dataclasses.replace(scenario, control_period_s=control_timestep_s,
                                             duration_s=time_limit_s, stops="end")
        self._scenario.substeps(rig.model.opt.timestep)  # one-line error if not a multiple
        self._scenario.control_steps()
        self.random = np.random.default_rng(seed)
        p = rig.params
        self._lo = np.full(4, p.omega_min)
        self._hi = np.full(4, p.omega_max)
        self.loop: Loop | None = None
        self._reset_next = True

    # ----------------------------------------------------------------- specs
    def action_spec(self) -> specs.BoundedArray:
        return specs.BoundedArray((4,), np.float64, self._lo.copy(), self._hi.copy(),
                                  name="rotor_speed_rad_s")

    def observation_spec(self) -> OrderedDict:
        return OrderedDict(
            angles=specs.Array((3,), np.float64, name="angles"),
            rates=specs.Array((3,), np.float64, name="rates"),
            rotor_speeds=specs.Array((4,), np.float64, name="rotor_speeds"))

    def control_timestep(self) -> float:
        return self._scenario.control_period_s

    # --------------------------------------------------------------- episode
    def reset(self) -> dm_env.TimeStep:
        a = self.max_initial_angle_rad
        angles = tuple(float(v) for v in self.random.uniform(-a, a, 3))
        sc = dataclasses.replace(self._scenario, initial_angles_rad=angles,
                                 initial_rates_rad_s=(0.0, 0.0, 0.0),
                                 seed=int(self.random.integers(2**63)))
        self.loop = Loop([sc], [self.rig], keep="metrics")
        self._reset_next = False
        return dm_env.restart(self._observe())

    def step(self, action: Any) -> dm_env.TimeStep:
        if self._reset_next or self.loop is None:
            return self.reset()
        w = np.asarray(action, dtype=float)
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            raise QuadrigError(f"action {np.asarray(action)!r} must be 4 finite rotor speeds "
                               "[rad/s]")
        loop = self.loop
        loop.act(w[None, :], np.zeros(1, dtype=bool))
        obs = self._observe()
        reward = -float(np.linalg.norm(loop.qpos[0, self.rig.angle_qpos]))
        if not loop.done:
            return dm_env.transition(reward, obs)
        self._reset_next = True
        if loop.status[0] == OK:
            return dm_env.truncation(reward, obs)
        return dm_env.termination(reward, obs)

    def _observe(self) -> OrderedDict:
        assert self.loop is not None
        _, xs, om = self.loop.observe(fresh=True)
        return OrderedDict(angles=xs[0, :3].copy(), rates=xs[0, 3:].copy(),
                           rotor_speeds=np.array(om[0], dtype=float))


def make_env(scenario: str | os.PathLike[str] = "realistic", *, seed: int | None = 0,
             hardware: HardwareConfig | None = None, control_timestep_s: float = 0.01,
             time_limit_s: float = 5.0, max_initial_angle_rad: float = 0.5) -> RigEnv:
    """The rig as a dm_env environment (see the module docstring).

    Parameters
    ----------
    scenario:
        Scenario file (built-in name or path) whose plant (model, perturbation, motor
        lag, physics step), ``[hardware]`` and faults the environment uses; its initial
        state and duration are not used. Default ``realistic``; ``nominal`` gives ideal
        sensors and board.
    seed:
        Seeds the environment's generator (initial angles, sensor noise).
    hardware:
        Overrides the scenario's sensors and board.
    control_timestep_s:
        Agent step [s] = the sensors' and the board's sampling period; a whole multiple
        of the physics timestep.
    time_limit_s:
        Episode length [s]; a whole multiple of the agent step.
    """
    for name, v in (("control_timestep_s", control_timestep_s), ("time_limit_s", time_limit_s)):
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                       and v > 0):
            raise QuadrigError(f"{name} = {v!r} must be a finite number > 0")
    sc = load_scenario(scenario).scenario
    if hardware is not None:
        sc = dataclasses.replace(sc, hardware=hardware)
    rig = sc.build_rig()
    dt = rig.model.opt.timestep
    n = control_timestep_s / dt
    if round(n) < 1 or abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise QuadrigError(f"control_timestep_s = {control_timestep_s} is not a whole multiple "
                           f"of the physics timestep {dt}")
    return RigEnv(sc, rig, control_timestep_s, time_limit_s, max_initial_angle_rad, seed)
