"""A dm_env environment of the rig: :class:`quadrig_mj.rl.RigTask` in dm_env's types.

Everything the environment does -- the normalized actions about hover, the bounded
observations, the reward, the episode's start and end, the checks of its inputs -- is the
task's (:mod:`quadrig_mj.rl`, shared with the gymnasium environment
:mod:`quadrig_mj.gym_env`); see that module's docstring for the units and bounds.

* ``action_spec()``: ``BoundedArray((4,), float64, -1, 1)``; rotor speeds
  ``env.task.omega(a)`` [rad/s], hover at ``a = 0``. On a voltage rig: ``voltage_action``,
  the volts themselves within the rig's limits, and the observation's inputs are
  ``voltages`` [V] (:mod:`quadrig_mj.rl`).
* ``observation_spec()``: ``angles`` [rad], ``rates`` [rad/s], ``rotor_speeds`` [rad/s],
  each a ``BoundedArray`` with the task's bounds.
* Default scenario ``nominal`` (ideal sensors and board); ``realistic`` gives the
  HEDS-5700/DS1104 models with the agent step as the sampling period.
* ``baseline="lqr"`` (any controller name) with ``gains=`` (``"robust"`` by default,
  ``"paper"``, ``"defaults"`` or a gains file): ``env.task.baseline_action`` is that
  controller's action at the last observation (:mod:`quadrig_mj.rl`).
* ``reset(seed=None)``: a new episode; with ``seed`` the environment's generator is
  reseeded first (no new environment needed). A step after the last one starts a new
  episode (dm_env's protocol); the last step has discount 0 when the run ended before the
  time limit (an angle at its stop, a diverged simulation).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Any

import dm_env
import numpy as np
from dm_env import specs

from quadrig_mj.plant.params import ROTOR_SPEED
from quadrig_mj.rl import OBS_PARTS, RigTask, make_task  # noqa: F401 (OBS_PARTS: re-export)
from quadrig_mj.sim.hardware import HardwareConfig
from quadrig_mj.studies.tuning import Gains


class RigEnv(dm_env.Environment):
    """The rig's regulation task as a dm_env environment (see the module docstring).

    Parameters
    ----------
    task:
        The task (:func:`quadrig_mj.rl.make_task`).
    seed:
        Seeds the environment's generator (initial states, each episode's noise seed).
    """

    def __init__(self, task: RigTask, seed: int | None = 0) -> None:
        self.task = task
        self.rig = task.rig
        self.random = np.random.default_rng(seed)
        self._reset_next = True

    @property
    def loop(self):  # noqa: ANN201 - the task's Loop (None before the first reset)
        return self.task.loop

    # ----------------------------------------------------------------- specs
    def action_spec(self) -> specs.BoundedArray:
        t = self.task
        return specs.BoundedArray((4,), np.float64, t.action_low.copy(), t.action_high.copy(),
                                  name="rotor_action" if t.input_kind == ROTOR_SPEED
                                  else f"{t.input_kind.replace('-', '_')}_action")

    def observation_spec(self) -> OrderedDict:
        t = self.task
        return OrderedDict((k, specs.BoundedArray((s.stop - s.start,), np.float64,
                                                  t.obs_low[s], t.obs_high[s], name=k))
                           for k, s in t.obs_parts.items())

    def control_timestep(self) -> float:
        return self.task.control_timestep_s

    # --------------------------------------------------------------- episode
    def reset(self, seed: int | None = None) -> dm_env.TimeStep:
        if seed is not None:
            self.random = np.random.default_rng(seed)
        obs = self.task.reset(self.random)
        self._reset_next = False
        return dm_env.restart(self._split(obs))

    def step(self, action: Any) -> dm_env.TimeStep:
        self.task.check_action(action)  # refused even where dm_env would reset instead
        if self._reset_next or self.task.loop is None:
            return self.reset()
        obs, reward, terminated, truncated = self.task.step(action)
        if not (terminated or truncated):
            return dm_env.transition(reward, self._split(obs))
        self._reset_next = True
        if truncated:
            return dm_env.truncation(reward, self._split(obs))
        return dm_env.termination(reward, self._split(obs))


    def _split(self, obs: np.ndarray) -> OrderedDict:
        return OrderedDict((k, obs[s].copy()) for k, s in self.task.obs_parts.items())


def make_env(scenario: str | os.PathLike[str] = "nominal", *, seed: int | None = 0,
             hardware: HardwareConfig | None = None, control_timestep_s: float = 0.01,
             time_limit_s: float = 5.0, max_initial_angle_rad: float = 0.5,
             baseline: str | None = None, gains: Gains = None,
             rig: str | os.PathLike[str] | None = None) -> RigEnv:
    """The rig as a dm_env environment (see the module docstring).

    Parameters
    ----------
    scenario:
        Scenario (built-in name or TOML path) whose plant (model, perturbation, motor lag,
        physics step), ``[hardware]`` and faults the environment uses; its initial state
        and duration are not used. Default ``nominal`` (ideal sensors and board);
        ``realistic`` adds the rig's encoders, rate estimate, board and motor lag.
    seed:
        Seeds the environment's generator (initial angles, sensor noise).
    hardware:
        Overrides the scenario's sensors and board.
    control_timestep_s:
        Agent step [s] = the sensors' and the board's sampling period; a whole multiple
        of the physics timestep.
    time_limit_s:
        Episode length [s]; a whole multiple of the agent step.
    max_initial_angle_rad:
        Initial angles are uniform in +/- this [rad].
    baseline:
        A controller name whose action at every observation is ``env.task.baseline_action``
        (None: no baseline).
    gains:
        The baseline's gain set: None (``robust``), ``"paper"``, ``"defaults"`` or a gains
        file's path (``env.task.baseline_gains`` says which gains it got).
    rig:
        ``"seed"`` or a rotor-speed rig folder (None: the scenario's; docs/rigs.md).
    """
    task = make_task(scenario, hardware=hardware, control_timestep_s=control_timestep_s,
                     time_limit_s=time_limit_s, max_initial_angle_rad=max_initial_angle_rad,
                     baseline=baseline, gains=gains, rig=rig)
    return RigEnv(task, seed)
