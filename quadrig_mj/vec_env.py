"""A gymnasium vector environment of the rig: N environments, one compiled call per step.

``gymnasium.make_vec("quadrig/Rig-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(after ``import quadrig_mj.gym_env``, which registers the id) gives :class:`RigVectorEnv`:
N copies of the single environment (:mod:`quadrig_mj.gym_env`, the task of
:mod:`quadrig_mj.rl`: the same actions, observations, reward, episode rules and keywords),
whose step advances all N by one control period in one compiled call
(:func:`quadrig_mj.sim.envstep.vec_step`, the kernels of the compiled whole-run loop, each
environment on its own ``MjData``).

* Spaces: ``single_action_space`` ``Box(-1, 1, (4,))`` and ``single_observation_space``
  ``Box((10,))`` of the single environment; ``action_space`` and ``observation_space`` are
  their batches, (N, 4) and (N, 10).
* ``reset(seed=s)`` seeds environment i with ``s + i`` (a list gives one seed per
  environment), as gymnasium's ``SyncVectorEnv`` does: environment i then gives bit for bit
  the numbers of ``gymnasium.make("quadrig/Rig-v0")`` reset with that seed and stepped with
  the same actions (``tests/test_vec_env.py``). ``options={"reset_mask": mask}`` resets
  only the environments of the mask.
* Autoreset: gymnasium 1.x's ``metadata["autoreset_mode"]``, ``AutoresetMode.NEXT_STEP`` by
  default (the step after an episode's last one resets that environment, ignores its
  action and returns its first observation with reward 0); ``autoreset_mode=SAME_STEP``
  resets within the last step (the last observation and info go to ``info["final_obs"]``,
  ``info["final_info"]``). ``DISABLED`` is not offered.
* ``info``: at an episode's end ``status`` and ``message`` (the run's verdict, as in the
  single environment), with gymnasium's ``_status`` / ``_message`` masks.
* Keywords: those of the single environment (``scenario``, ``control_timestep_s``,
  ``time_limit_s``, ``max_initial_angle_rad``, ``hardware``, ``gains``) but not
  ``baseline`` (a Python controller per sample: use the single environment), plus
  ``nthread`` (threads sharing the environments in a step, 1 by default; the compiled
  call releases the GIL), ``autoreset_mode`` and ``compiled`` (None: the compiled kernels
  where they step the scenario -- the MuJoCo and the seed-equations plants, every sensor,
  board and fault model -- else the per-sample loop; False: the per-sample loop).
* Scenarios the compiled kernels do not step run each environment's step through the
  single environment's per-sample loop instead, with the same numbers.

Bad input (``num_envs``, an action batch of another shape or with a non-finite value, a
step before ``reset``) is a one-line :class:`~quadrig_mj.errors.QuadrigError`.
"""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.params import ROTOR_SPEED
from quadrig_mj.rl import RigTask, make_task
from quadrig_mj.sim import kernels, mjc, wholerun
from quadrig_mj.sim.envstep import vec_step
from quadrig_mj.sim.loop import Loop
from quadrig_mj.sim.scenario import SEED_EQUATIONS

#: The autoreset modes offered (gymnasium 1.x's :class:`~gymnasium.vector.AutoresetMode`).
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


def _count(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise QuadrigError(f"{name} = {v!r} must be an integer >= 1")
    return int(v)


class RigVectorEnv(VectorEnv):
    """N environments of the rig stepped in one compiled call (see the module docstring)."""

    def __init__(self, num_envs: int = 1, scenario: str = "nominal", *, nthread: int = 1,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 compiled: bool | None = None, **options: Any) -> None:
        n = self.num_envs = _count("num_envs", num_envs)
        self.nthread = min(_count("nthread", nthread), n)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in AUTORESET_MODES:
            raise QuadrigError(f"autoreset_mode = {autoreset_mode!r} must be one of "
                               f"{', '.join(m.value for m in AUTORESET_MODES)}")
        self.autoreset_mode = mode
        if options.get("baseline") is not None:
            raise QuadrigError(f"baseline = {options['baseline']!r}: the vector environment "
                               "has no baseline controller (use the single environment)")
        task = make_task(scenario, **options)
        #: Each environment's task (its loop is that environment's episode).
        self.tasks: list[RigTask] = [copy.copy(task) for _ in range(n)]
        self.single_action_space = spaces.Box(task.action_low.copy(), task.action_high.copy(),
                                              (4,), np.float64)
        self.single_observation_space = spaces.Box(task.obs_low.copy(), task.obs_high.copy(),
                                                   (10,), np.float64)
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.metadata = {"autoreset_mode": mode, "render_modes": [],
                         "render_fps": 1.0 / task.control_timestep_s}
        #: Whether the compiled kernels step these environments (else the per-sample loop).
        self.compiled = compiled is not False and wholerun.covers_scenario(task.scenario)
        if compiled and not self.compiled:
            raise QuadrigError(f"compiled = True: the compiled kernels do not step scenario "
                               f"{task.scenario.name!r} (see quadrig_mj.sim.wholerun)")
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._obs = np.zeros((n, 10))
        self._reward = np.zeros(n)
        self._term = np.zeros(n, dtype=bool)
        self._trunc = np.zeros(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = np.zeros(n, dtype=bool)
        self._pool: ThreadPoolExecutor | None = None
        if self.compiled:
            self._setup_kernel(task)

    # ------------------------------------------------------------------ compiled state
    def _setup_kernel(self, task: RigTask) -> None:
        """The task's constants for :func:`~quadrig_mj.sim.envstep.vec_step`, from a loop
        of its scenario, and each environment's arrays."""
        n = self.num_envs
        self._t_off = mjc.time_offset()
        loop = Loop([task.scenario], [task.rig], keep="metrics")
        m = task.rig.model
        sens, act = loop.sensors, loop.actuators
        fk, fs, ff, ft, _ = wholerun.fault_table(loop)[0]
        N = int(loop.n_steps[0])
        self._c0 = int((fk == 0).sum())  # faults at sample 0: the reset's observation applies them
        eng = loop.engine
        self._seed = task.scenario.plant_model == SEED_EQUATIONS
        self._const = (
            float(task.omega_hover), float(task.omega_min), float(task.omega_max),
            m._address)
        self._const2 = (
            self._seed, eng._P[0].copy() if self._seed else np.zeros(1),
            eng.iprop_q if self._seed else loop.iprop, float(eng.h) if self._seed else 0.0,
            int(m.nq), int(m.nv), int(m.nu), int(m.nbody), loop.iq,
            loop.iv, loop.iprop, loop.imotor, loop.iaero, int(loop.substeps),
            float(loop.period_s), N, float(loop.eps_t), loop.lo[0].copy(), loop.hi[0].copy(),
            bool(loop.hold[0]), float(loop.sat_limit[0]), float(loop.ff[0, 0]),
            bool(sens.ideal) and loop.faults.frozen is None, loop.faults.frozen is not None,
            float(sens.q[0]), float(sens.alpha[0]), bool(sens.estimated[0]),
            bool(sens.commanded[0]))
        self._an = np.zeros((n, N + 2, 3))
        self._rn = np.zeros((n, N + 1 if sens.rotor_noise is not None else 1, 4))
        self._const3 = (
            sens.angle_noise is not None, sens.rotor_noise is not None,
            float(act.lo[0, 0]), float(act.hi[0, 0]), bool(act.leveled[0]),
            float(act.step[0, 0]), int(act.delay_samples[0]), act.omega_initial[0].copy(),
            fk, fs, ff, ft, int(loop.frame_body),
            loop.ref[:, 0].copy() if loop.ref is not None else np.zeros((1, 6)),
            task.obs_low, task.obs_high)
        self._addrs = np.zeros((n, 6), dtype=np.int64)
        self._ks = np.zeros(n, dtype=np.int64)
        self._cs = np.zeros(n, dtype=np.int64)
        self._nsat = np.zeros(n)
        self._prev, self._rates = np.zeros((n, 3)), np.zeros((n, 3))
        self._sent, self._scale = np.zeros((n, 4)), np.ones((n, 4))
        self._sent_hist = np.zeros((n, N, 4))
        self._frozen = np.zeros((n, 3), dtype=bool)
        self._x, self._om = np.zeros((n, N + 1, 6)), np.zeros((n, N + 1, 4))
        self._cmd, self._sat = np.zeros((n, N, 4)), np.zeros((n, N), dtype=bool)
        self._code = np.zeros(n, dtype=np.int64)
        has_guard, gp, gc, g_lo, g_hi = wholerun.guard_args(sens, 0, 0)[:5]
        self._guard = (has_guard, gp, gc, g_lo, g_hi)
        self._g_w, self._g_coast = np.zeros((n, 4)), np.zeros((n, 6))
        self._g_same = np.zeros((n, 3), dtype=np.int64)
        self._g_flags = np.zeros((n, 3), dtype=bool)

    def _stage(self, i: int) -> None:
        """Environment i's kernel state from its task's freshly reset loop."""
        loop = self.tasks[i].loop
        eng = loop.engine
        if self._seed:  # the seed-equations plant's (1, ...) arrays, its clock
            self._addrs[i] = (0, eng.qpos.ctypes.data, eng.qvel.ctypes.data,
                              eng.ctrl.ctypes.data, eng.xfrc.ctypes.data, eng._time.ctypes.data)
        else:
            d = eng.data
            self._addrs[i] = (d._address, d.qpos.ctypes.data, d.qvel.ctypes.data,
                              d.ctrl.ctypes.data, d.xfrc_applied.ctypes.data,
                              d._address + self._t_off)
        self._ks[i], self._cs[i], self._nsat[i] = loop.k, self._c0, 0.0
        sens, faults = loop.sensors, loop.faults
        self._prev[i], self._rates[i] = sens._angles[0], sens._rates[0]
        if sens.angle_noise is not None:
            self._an[i] = sens.angle_noise[:, 0]
        if sens.rotor_noise is not None:
            self._rn[i] = sens.rotor_noise[:, 0]
        self._sent[i] = loop.omega_sent[0]
        self._scale[i] = faults.thrust_scale[0]
        self._frozen[i] = faults.frozen[0] if faults.frozen is not None else False
        self._x[i, 0], self._om[i, 0] = loop.x[0, 0], loop.omega[0, 0]
        if self._guard[0]:  # after the reset's observation (its first prediction)
            g = wholerun.guard_args(sens, 0, 0)
            self._g_w[i], self._g_coast[i], self._g_same[i], self._g_flags[i] = g[5:9]
        self._code[i] = kernels.RUNNING

    def _finish(self, i: int) -> tuple[bool, bool]:
        """End environment i's episode as the kernel ended it: its task's verdict."""
        task = self.tasks[i]
        loop = task.loop
        n = int(self._ks[i])
        loop.x[:n + 1, 0], loop.omega[:n + 1, 0] = self._x[i, :n + 1], self._om[i, :n + 1]
        loop.omega_cmd[:n, 0], loop.saturated[:n, 0] = self._cmd[i, :n], self._sat[i, :n]
        wholerun.end_run(loop, 0, int(self._code[i]), n, float(self._nsat[i]), np.zeros(4))
        return task.finish()

    def _run_kernel(self, live: np.ndarray, actions: np.ndarray) -> None:
        args = (live, actions, *self._const, self._addrs, *self._const2, self._an,
                self._const3[0], self._rn, *self._const3[1:], self._ks, self._cs,
                self._nsat, self._prev, self._rates, self._sent, self._sent_hist, self._scale,
                self._frozen, self._x, self._om, self._cmd, self._sat, self._obs, self._reward,
                self._code, *self._guard, self._g_w, self._g_coast, self._g_same,
                self._g_flags)
        n, k = self.num_envs, self.nthread
        if k == 1:
            vec_step(0, n, *args)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=k)
        bounds = np.linspace(0, n, k + 1).astype(int)
        futures = [self._pool.submit(vec_step, int(a), int(b), *args)
                   for a, b in zip(bounds[:-1], bounds[1:])]
        for f in futures:
            f.result()

    # ------------------------------------------------------------------ gymnasium API
    def _start(self, i: int) -> None:
        rng = self._rngs[i]
        assert rng is not None
        self._obs[i] = self.tasks[i].reset(rng)
        self._started[i] = True
        if self.compiled:
            self._stage(i)

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)):
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
        elif isinstance(seed, (list, tuple)) and len(seed) == n:
            seeds = list(seed)
        else:
            raise QuadrigError(f"seed = {seed!r} must be None, an integer or a list of "
                               f"{n} seeds")
        mask = np.ones(n, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise QuadrigError(f"options['reset_mask'] = {options['reset_mask']!r} must be "
                                   f"a boolean array of {n} with at least one True")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
            self._start(i)
        self._term[mask] = self._trunc[mask] = self._autoreset[mask] = False
        return self._obs.copy(), {}

    def _check_actions(self, actions: Any) -> np.ndarray:
        n = self.num_envs
        try:
            a = np.ascontiguousarray(actions, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (n, 4):
            got = "" if a is None else f" of shape {a.shape}"
            raise QuadrigError(f"actions {type(actions).__name__}{got} must be {n} x 4 finite "
                               "numbers in " + ("[-1, 1] (a row per environment; 0 = "
                                                "hover)" if self.tasks[0].input_kind ==
                                                ROTOR_SPEED else
                                                f"{self.tasks[0].action_text}, a row per "
                                                "environment"))
        ok = np.isfinite(a).all(axis=1)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise QuadrigError(f"actions[{i}] = {a[i].tolist()} must be 4 finite numbers in "
                               + self.tasks[0].action_text)
        return a

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        a = self._check_actions(actions)
        if not self._started.all():
            raise QuadrigError("the vector environment was not reset: call reset() first")
        n = self.num_envs
        same_step = self.autoreset_mode == AutoresetMode.SAME_STEP
        resetting = np.zeros(n, dtype=bool) if same_step else self._autoreset.copy()
        live = ~resetting
        self._term[live] = self._trunc[live] = False
        if self.compiled:
            self._run_kernel(live, a)
            for i in np.flatnonzero(live & (self._code != kernels.RUNNING)):
                self._term[i], self._trunc[i] = self._finish(i)
        else:
            for i in np.flatnonzero(live):
                self._obs[i], self._reward[i], self._term[i], self._trunc[i] = \
                    self.tasks[i].step(a[i])
        infos: dict[str, Any] = {}
        for i in range(n):
            if resetting[i]:
                self._start(i)
                self._reward[i] = 0.0
                self._term[i] = self._trunc[i] = False
            elif self._term[i] or self._trunc[i]:
                info = {"status": self.tasks[i].status, "message": self.tasks[i].message}
                if same_step:
                    infos = self._add_info(infos, {"final_obs": self._obs[i].copy(),
                                                   "final_info": info}, i)
                    self._start(i)
                else:
                    infos = self._add_info(infos, info, i)
        self._autoreset = self._term | self._trunc
        return (self._obs.copy(), self._reward.copy(), self._term.copy(), self._trunc.copy(),
                infos)

    def close_extras(self, **kwargs: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
