"""Compile quadrig's kernels into the cache before the test workers start (conftest.py).

``python tests/warm_kernels.py loop`` compiles the whole-run kernel (every controller kind
is in its one signature); ``... rows`` the per-sample path's kernels (each built-in
controller's ``update``, the sensors, the seed's equations, the environments). The two run
at the same time, one per core, so that the xdist workers load the kernels instead of
each compiling all of them; a warm-up that fails only costs the workers the compilation.
"""

from __future__ import annotations

import dataclasses
import sys


def loop() -> None:
    import quadrig_controllers as qc
    from quadrig_mj.sim.loop import simulate
    from quadrig_mj.sim.scenarios import controllers_model, load_scenario
    from quadrig_mj.studies.tuning import controller_config

    spec = load_scenario("nominal")
    sc = dataclasses.replace(spec.scenario, duration_s=0.01)
    simulate(sc, qc.make("lqr", controllers_model(sc), controller_config("lqr", spec)),
             compiled=True, keep="metrics")


def rows() -> None:
    import numpy as np

    import quadrig_controllers as qc
    from quadrig_mj.sim.loop import simulate
    from quadrig_mj.sim.scenarios import controllers_model, load_scenario
    from quadrig_mj.studies.tuning import controller_config

    for name in ("nominal", "realistic", "nominal_seed"):
        spec = load_scenario(name)
        sc = dataclasses.replace(spec.scenario, duration_s=0.02)
        for c in ("lqr", "gain-scheduled", "feedback-linearization", "sliding-mode", "pid"):
            ctl = qc.make(c, controllers_model(sc), controller_config(c, spec))
            simulate(sc, ctl, compiled=False, keep="metrics")
    import gymnasium as gym

    import quadrig_mj.gym_env  # noqa: F401  (registers the environments)

    env = gym.make("quadrig/Rig-v0")
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    vec = gym.make_vec("quadrig/Rig-v0", num_envs=2, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    vec.step(np.zeros(vec.action_space.shape))


if __name__ == "__main__":
    {"loop": loop, "rows": rows}[sys.argv[1]]()
