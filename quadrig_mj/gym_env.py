"""A gymnasium environment of the rig, registered as ``quadrig/Rig-v0`` on import.

It is :class:`quadrig_mj.rl.RigTask` in gymnasium's types, the same core as the dm_env
environment (:mod:`quadrig_mj.env`); units, bounds, reward and episode rules are in
:mod:`quadrig_mj.rl`. In short:

* ``action_space``: ``Box(-1, 1, (4,), float64)``, one value per rotor about hover:
  ``Omega = Omega_hover + a (Omega_max - Omega_hover)`` for ``a >= 0``, ``Omega_hover +
  a (Omega_hover - Omega_min)`` for ``a < 0`` (225.68 rad/s at 0, 0 at -1, 400 rad/s at +1).
* ``observation_space``: ``Box((10,), float64)``: phi, theta, psi [rad] within the joint
  ranges, their rates [rad/s] within +/-50, rotor speeds Omega_1..4 [rad/s] within [0, 400].
* ``reset(seed=...)`` is reproducible: the same seed gives the same initial state and
  sensor noise (with the same actions, the same episode).
* Keywords of ``gymnasium.make`` (those of :func:`quadrig_mj.rl.make_task`):
  ``scenario`` (``"nominal"``, default; ``"realistic"``; any scenario name or TOML file),
  ``control_timestep_s`` (0.01), ``time_limit_s`` (5.0), ``max_initial_angle_rad`` (0.5),
  ``hardware``, ``baseline`` (a controller name, None by default) and ``gains`` (its gain
  set: ``"robust"`` by default, ``"paper"``, ``"defaults"`` or a gains file).

Use::

    import gymnasium
    import quadrig_mj.gym_env  # registers quadrig/Rig-v0
    env = gymnasium.make("quadrig/Rig-v0", scenario="realistic")

or, without the import, ``gymnasium.make("quadrig_mj.gym_env:quadrig/Rig-v0")`` (gymnasium
imports the module named before the colon). No ``gymnasium.envs`` entry point: gymnasium
1.x no longer loads plugins from it.

``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point")`` gives
the vector environment of :mod:`quadrig_mj.vec_env`: N of these environments stepped in
one compiled call.

``info`` of the last step holds ``status`` and ``message`` (the run's verdict, as in
``quadrig run``: :mod:`quadrig_mj.sim.verdict`); with a
baseline, ``info["baseline_action"]`` of ``reset`` and of every other step is the
baseline controller's action at the returned observation.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from quadrig_mj.rl import RigTask, make_task

ENV_ID = "quadrig/Rig-v0"


class RigGymEnv(gymnasium.Env):
    """The rig's regulation task as a gymnasium environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, scenario: str = "nominal", *, task: RigTask | None = None,
                 **options: Any) -> None:
        self.task = task if task is not None else make_task(scenario, **options)
        t = self.task
        self.action_space = spaces.Box(t.action_low.copy(), t.action_high.copy(), (4,),
                                       np.float64)
        self.observation_space = spaces.Box(t.obs_low.copy(), t.obs_high.copy(), (10,),
                                            np.float64)
        self.metadata = {"render_modes": [], "render_fps": 1.0 / t.control_timestep_s}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs = self.task.reset(self.np_random)
        return obs, self._baseline_info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated = self.task.step(action)
        info = self._baseline_info()
        if terminated or truncated:
            info = {"status": self.task.status, "message": self.task.message}
        return obs, reward, terminated, truncated, info

    def _baseline_info(self) -> dict[str, Any]:
        a = self.task.baseline_action
        return {} if a is None else {"baseline_action": a.copy()}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="quadrig_mj.gym_env:RigGymEnv",
                       vector_entry_point="quadrig_mj.vec_env:RigVectorEnv")
