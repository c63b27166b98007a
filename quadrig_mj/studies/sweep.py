"""Many closed-loop runs at engine speed: tuning grids, Monte Carlo over plants, initial states.

A sweep is a list of :class:`Job` (controller, configuration, scenario, seed, tags). The
engine cuts it into *tasks* of consecutive jobs, runs the tasks on worker processes (all
cores by default) or on a Dask cluster, and returns one row of metrics per job, ordered by
job id, plus a CSV table and a summary plot.

Inside a task, jobs that share controller, configuration and timing form a *batch* that is
stepped together: every control step the controller sees the states of the whole batch
(vectorized when it implements :class:`BatchController`, else one instance per run), and one
``mujoco.rollout`` call advances every run of the batch by one physics step, each run on its
own (possibly perturbed) ``MjModel``. The rotor model's ``ctrl = Omega^2`` is written between
those one-step calls, exactly as :class:`quadrig_mj.plant.rotor.RotorDrive` does before every
``mj_step``, so a batch run is the same closed loop as :func:`quadrig_mj.sim.loop.simulate`
(tested to be bit-identical for per-run controllers). Each worker compiles a plant once per
distinct perturbation (tasks are plant-major, so the controllers of a Monte-Carlo sweep share
it) and reuses one scratch ``MjData`` for all its rollouts.

Determinism: task and batch composition depend only on the job list, never on the number of
workers or the scheduler, and every random draw comes from a per-job
``numpy.random.SeedSequence`` spawned from one master seed, so any worker count gives the
same table.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import os
import sys
import threading
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import Perturbation, Rig, load_rig
from quadrig_mj.plant.rotor import RotorDrive
from quadrig_mj.sim.scenarios import controllers_model
from quadrig_mj.sim.loop import DIVERGED, LIMIT_HIT, OK, Result, Scenario, simulate

#: State vector layout used for the rollouts (time, qpos, qvel, act, ...).
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: Largest batch stepped together (beyond it the rollout-call overhead is fully amortized).
MAX_BATCH = 64
#: Smallest batch stepped together; fewer runs take the single-run loop one by one.
MIN_BATCH = 3
#: Memory one batch's trajectory arrays may take [bytes].
BATCH_MEMORY_BYTES = 64 * 2**20
#: Tasks per batch key that the planner aims for (load balance up to this many workers).
TASKS_PER_GROUP = 8


# ------------------------------------------------------------------------------ jobs

@dataclass(frozen=True)
class Job:
    """One run of a sweep.

    ``config`` is the controller configuration as sorted ``(key, value)`` pairs (hashable);
    ``seed`` the job's own seed (from :func:`job_seeds`); ``tags`` extra columns for the
    table (e.g. the grid values). With ``plant`` set, the run's plant is drawn from that
    spread with the job's seed (by the worker, see :meth:`PlantSpread.draw`) on top of the
    scenario's own perturbation, and the drawn factors become columns ``k_*``.
    """

    job_id: int
    controller: str
    scenario: Scenario
    config: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    tags: tuple[tuple[str, Any], ...] = ()
    plant: "PlantSpread | None" = None

    @staticmethod
    def freeze(config: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
        return tuple(sorted((config or {}).items()))


def job_seeds(master_seed: int, n: int) -> list[np.random.SeedSequence]:
    """``n`` independent child seed sequences of one master seed (job i gets child i)."""
    if isinstance(master_seed, bool) or not isinstance(master_seed, (int, np.integer)) \
            or master_seed < 0:
        raise QuadrigError(f"seed {master_seed!r} must be a whole number >= 0")
    return np.random.SeedSequence(int(master_seed)).spawn(n)


def _seed_int(ss: np.random.SeedSequence) -> int:
    return int(ss.generate_state(1, np.uint64)[0])


@dataclass(frozen=True)
class PlantSpread:
    """Spread of the Monte-Carlo plant: ``ln(factor) ~ N(0, sigma^2)``, independently.

    Each field is sigma of the natural log of one multiplicative factor: Ix, Iy, Iz (the
    assembly inertias), Jp (propeller spin inertia), b (thrust) and d (drag) coefficients.
    sigma = 0.1 puts 95 % of the factors within exp(+-1.96 * 0.1) = [0.82, 1.22].
    """

    Ix: float = 0.1
    Iy: float = 0.1
    Iz: float = 0.1
    Jp: float = 0.1
    b: float = 0.1
    d: float = 0.1

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0 or v > 1:
                raise QuadrigError(f"spread {f.name} = {v!r} must be a number in [0, 1] "
                                   "(sigma of the log factor)")

    @classmethod
    def uniform(cls, sigma: float) -> "PlantSpread":
        return cls(*(sigma,) * 6)

    def factors(self, rng: np.random.Generator) -> np.ndarray:
        """One draw of the six factors (Ix, Iy, Iz, Jp, b, d)."""
        sig = np.array([getattr(self, f.name) for f in dataclasses.fields(self)])
        return np.exp(sig * rng.standard_normal(6))

    def draw(self, seed: int, base: Perturbation,
             build: Callable[[Perturbation], Rig]) -> tuple[Perturbation, Rig, int]:
        """The plant of one job: factors from ``seed``'s stream times ``base``'s factors.

        Independent factors can make a body's inertia unphysical (MuJoCo requires
        A + B >= C for its principal inertias, and the frame must keep a positive inertia
        once the propellers' share is taken out); such draws are rejected and the next draw
        of the same stream is taken, so the distribution is the log-normal conditioned on a
        physical plant. Returns the perturbation, the compiled rig and the number of draws.
        """
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        for attempt in range(1, MAX_PLANT_DRAWS + 1):
            k = self.factors(rng)
            pert = Perturbation(inertia=(base.inertia[0] * float(k[0]),
                                         base.inertia[1] * float(k[1]),
                                         base.inertia[2] * float(k[2])),
                                jp=base.jp * float(k[3]), b=base.b * float(k[4]),
                                d=base.d * float(k[5]))
            try:
                return pert, build(pert), attempt
            except QuadrigError:
                continue
        raise QuadrigError(f"no physical plant in {MAX_PLANT_DRAWS} draws of spread {self} "
                           f"(seed {seed}): the spread is too wide for this model")


#: Draws of one job's plant before the spread is declared too wide.
MAX_PLANT_DRAWS = 100


def _perturbation_tags(p: Perturbation) -> tuple[tuple[str, float], ...]:
    return (("k_Ix", p.inertia[0]), ("k_Iy", p.inertia[1]), ("k_Iz", p.inertia[2]),
            ("k_Jp", p.jp), ("k_b", p.b), ("k_d", p.d))


def monte_carlo_jobs(controllers: Sequence[str], n: int, seed: int, scenario: Scenario,
                     spread: PlantSpread = PlantSpread(),
                     configs: Mapping[str, Mapping[str, Any]] | None = None) -> list[Job]:
    """Every controller on the same ``n`` random plants (common random numbers).

    Plant ``i`` is drawn from child ``i`` of the master ``seed`` (by the worker, see
    :meth:`PlantSpread.draw`), so the first plants of a larger sweep are the plants of a
    smaller one. Jobs are plant-major: job id ``i * len(controllers) + c``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise QuadrigError(f"number of runs {n!r} must be a whole number >= 1")
    if not controllers:
        raise QuadrigError("no controllers given")
    configs = configs or {}
    jobs = []
    for i, ss in enumerate(job_seeds(seed, n)):
        sc = dataclasses.replace(scenario, name=f"{scenario.name}-mc{i}")
        for c, name in enumerate(controllers):
            jobs.append(Job(job_id=i * len(controllers) + c, controller=name, scenario=sc,
                            config=Job.freeze(configs.get(name)), seed=_seed_int(ss),
                            tags=(("plant", i),), plant=spread))
    return jobs


def grid_jobs(controller: str, grid: Mapping[str, Sequence[Any]], scenario: Scenario,
              base_config: Mapping[str, Any] | None = None, seed: int = 0) -> list[Job]:
    """A tuning grid: the Cartesian product of ``grid``'s values over ``base_config``."""
    keys = list(grid)
    for k in keys:
        if len(grid[k]) == 0:
            raise QuadrigError(f"grid parameter '{k}' has no values")
    combos = list(product(*(grid[k] for k in keys)))
    jobs = []
    for i, (vals, ss) in enumerate(zip(combos, job_seeds(seed, len(combos)))):
        cfg = dict(base_config or {})
        cfg.update(zip(keys, vals))
        jobs.append(Job(job_id=i, controller=controller, scenario=scenario,
                        config=Job.freeze(cfg), seed=_seed_int(ss), tags=tuple(zip(keys, vals))))
    return jobs


def initial_state_jobs(controller: str, angles_rad: Iterable[Sequence[float]],
                       scenario: Scenario, config: Mapping[str, Any] | None = None,
                       seed: int = 0) -> list[Job]:
    """One run per initial attitude (phi, theta, psi) [rad] (rates from ``scenario``)."""
    angles = [tuple(float(a) for a in v) for v in angles_rad]
    jobs = []
    for i, (a, ss) in enumerate(zip(angles, job_seeds(seed, len(angles)))):
        sc = dataclasses.replace(scenario, name=f"{scenario.name}-x0-{i}", initial_angles_rad=a)
        jobs.append(Job(job_id=i, controller=controller, scenario=sc,
                        config=Job.freeze(config), seed=_seed_int(ss),
                        tags=(("phi0", a[0]), ("theta0", a[1]), ("psi0", a[2]))))
    return jobs


# ------------------------------------------------------------------------ controllers

class BatchController(Protocol):
    """Optional vectorized interface a controller may offer to the engine.

    ``reset_batch(n)`` prepares ``n`` independent runs; ``update_batch(t, x, omega)`` takes
    the states ``x`` (n, 6) [rad, rad/s] and rotor speeds ``omega`` (n, 4) [rad/s] of all
    runs at time ``t`` [s] and returns rotor-speed commands (n, 4) [rad/s] and a boolean
    (n,) "saturated" flag; row i must equal what ``update`` would return for run i.
    """

    def reset_batch(self, n: int) -> None: ...

    def update_batch(self, t: float, x: np.ndarray, omega: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]: ...


ControllerFactory = Callable[[str, LumpedParams, Mapping[str, Any]], Any]


def default_factory(name: str, model: LumpedParams, config: Mapping[str, Any]) -> Any:
    """The project's controllers (``quadrig_controllers.make``)."""
    import quadrig_controllers

    return quadrig_controllers.make(name, model, dict(config))


def default_metrics(result: Result, model: LumpedParams) -> dict[str, Any]:
    """Row of :func:`quadrig_mj.sim.metrics.compute` for one run."""
    from quadrig_mj.sim.metrics import compute

    return compute(result, model.omega_hover).as_dict()


MetricsFn = Callable[[Result, LumpedParams], Mapping[str, Any]]


class _PerRun:
    """Adapts one controller instance per run to the batch interface (the fallback)."""

    def __init__(self, make: Callable[[], Any], n: int) -> None:
        self.ctrls = [make() for _ in range(n)]
        self.name = getattr(self.ctrls[0], "name", "?")

    def reset(self) -> None:
        for c in self.ctrls:
            c.reset()

    def update(self, t: float, x: np.ndarray, om: np.ndarray, active: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        w = np.full((len(self.ctrls), 4), np.nan)
        sat = np.zeros(len(self.ctrls), dtype=bool)
        for i in np.flatnonzero(active):
            cmd = self.ctrls[i].update(t, x[i], om[i])
            wi = np.asarray(cmd.omega, dtype=float)
            if wi.shape == (4,):
                w[i] = wi
            sat[i] = bool(cmd.saturated)
        return w, sat


class _Vectorized:
    def __init__(self, ctrl: Any, n: int) -> None:
        self.ctrl, self.n = ctrl, n
        self.name = getattr(ctrl, "name", "?")

    def reset(self) -> None:
        self.ctrl.reset()
        self.ctrl.reset_batch(self.n)

    def update(self, t: float, x: np.ndarray, om: np.ndarray, active: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        w, sat = self.ctrl.update_batch(t, x, om)
        w = np.asarray(w, dtype=float)
        if w.shape != (self.n, 4):
            w = np.full((self.n, 4), np.nan)
        return w, np.asarray(sat, dtype=bool).reshape(self.n)


# ------------------------------------------------------------------------ worker side

class _WorkerState:
    """Per process (per thread under Dask's threaded workers): compiled plants, scratch data."""

    MAX_RIGS = 512

    def __init__(self) -> None:
        self.rigs: OrderedDict[tuple, Rig] = OrderedDict()
        self.scratch: dict[tuple, mujoco.MjData] = {}
        self.hover: dict[tuple, np.ndarray] = {}
        self.draws: dict[tuple, tuple[Perturbation, int]] = {}
        self.controllers: dict[tuple, Any] = {}
        self.roll = mj_rollout.Rollout(nthread=0)  # steps on the calling thread

    def rig(self, sc: Scenario) -> Rig:
        """The compiled plant of ``sc`` (cached per distinct plant, least recently used out)."""
        key = _plant_key(sc)
        rig = self.rigs.get(key)
        if rig is None:
            rig = load_rig(sc.model_path, motor_lag=sc.motor_lag, perturbation=sc.perturbation)
            if sc.timestep_s is not None:
                rig.model.opt.timestep = sc.timestep_s
            self.rigs[key] = rig
            if len(self.rigs) > self.MAX_RIGS:
                self.rigs.popitem(last=False)
        else:
            self.rigs.move_to_end(key)
        return rig

    def plant(self, job: Job) -> tuple[Scenario, Rig, tuple[tuple[str, Any], ...]]:
        """The job's scenario with its plant (drawn for Monte-Carlo jobs) and extra tags."""
        if job.plant is None:
            return job.scenario, self.rig(job.scenario), ()
        key = (job.plant, job.seed, job.scenario.perturbation, _structure_key(job.scenario))
        hit = self.draws.get(key)
        if hit is None:
            def build(p: Perturbation) -> Rig:
                return self.rig(dataclasses.replace(job.scenario, perturbation=p))

            pert, _, n = job.plant.draw(job.seed, job.scenario.perturbation, build)
            hit = self.draws[key] = (pert, n)
            if len(self.draws) > 4 * self.MAX_RIGS:
                self.draws.pop(next(iter(self.draws)))
        pert, n = hit
        sc = dataclasses.replace(job.scenario, perturbation=pert)
        return sc, self.rig(sc), _perturbation_tags(pert) + (("plant_draws", n),)

    def controller_maker(self, factory: ControllerFactory, name: str, model: LumpedParams,
                         config: tuple[tuple[str, Any], ...]) -> Callable[[], Any]:
        """Fresh controllers of one kind: built once per worker (an LQR solves its Riccati
        equation), then deep-copied, which gives the same object as building it again."""
        key = (factory, name, model, config)
        proto = self.controllers.get(key)
        if proto is None:
            proto = self.controllers[key] = factory(name, model, dict(config))
            if len(self.controllers) > self.MAX_RIGS:
                self.controllers.pop(next(iter(self.controllers)))
        return lambda: copy.deepcopy(proto)

    def hover_state(self, sc: Scenario, rig: Rig) -> tuple[np.ndarray, mujoco.MjData]:
        """Full physics state of the hover keyframe and the scratch data of this structure."""
        key = _structure_key(sc)
        if key not in self.hover:
            d = rig.make_data("hover")
            s = np.empty(mujoco.mj_stateSize(rig.model, STATE_SPEC))
            mujoco.mj_getState(rig.model, d, s, STATE_SPEC)
            self.hover[key], self.scratch[key] = s, d
        return self.hover[key], self.scratch[key]


_LOCAL = threading.local()


def _worker() -> _WorkerState:
    w = getattr(_LOCAL, "state", None)
    if w is None:
        w = _LOCAL.state = _WorkerState()
    return w


def _plant_key(sc: Scenario) -> tuple:
    return (sc.model_path, sc.motor_lag, sc.timestep_s, sc.perturbation)


def _structure_key(sc: Scenario) -> tuple:
    return (sc.model_path, sc.motor_lag, sc.timestep_s)


def _batch_key(job: Job) -> tuple:
    sc = job.scenario
    return (job.controller, job.config, sc.duration_s, sc.control_period_s) + _structure_key(sc)


@dataclass(frozen=True)
class Task:
    """Consecutive jobs that one worker runs; split into batches by :func:`_batch_key`."""

    task_id: int
    jobs: tuple[Job, ...]


def run_task(task: Task, factory: ControllerFactory = default_factory,
             metrics: MetricsFn = default_metrics) -> list[dict[str, Any]]:
    """Run one task on this process; rows in job order. Picklable entry point for workers."""
    groups: dict[tuple, list[Job]] = {}
    for job in task.jobs:
        groups.setdefault(_batch_key(job), []).append(job)
    rows: dict[int, dict[str, Any]] = {}
    for jobs in groups.values():
        for job, row in zip(jobs, run_batch(jobs, factory, metrics)):
            rows[job.job_id] = row
    return [rows[j.job_id] for j in task.jobs]


def run_batch(jobs: Sequence[Job], factory: ControllerFactory = default_factory,
              metrics: MetricsFn = default_metrics, results: list[Result] | None = None
              ) -> list[dict[str, Any]]:
    """Run the jobs of one batch (same controller, configuration and timing) together.

    Fewer than :data:`MIN_BATCH` runs take a lean copy of :func:`quadrig_mj.sim.loop.simulate`'s
    loop (:func:`_run_single`) one by one; more are stepped together (see the module
    docstring). Returns one metrics row per job; when
    ``results`` is a list, the full :class:`~quadrig_mj.sim.loop.Result` of every run is
    appended to it as well.
    """
    w = _worker()
    plants = [w.plant(j) for j in jobs]
    sc0 = jobs[0].scenario
    model = controllers_model(sc0)
    make = w.controller_maker(factory, jobs[0].controller, model, jobs[0].config)
    probe = make()
    if not all(j.scenario.is_ideal for j in jobs):
        # Sensor, board and fault models live only in simulate(): never drop them silently.
        runs = [simulate(pl[0], probe if i == 0 else make(), rig=pl[1])
                for i, pl in enumerate(plants)]
    elif len(jobs) < MIN_BATCH:  # too few runs to amortize a batch step (bench.py --batching)
        runs = [_run_single(plants[0][0], plants[0][1], probe, w)]
        runs += [_run_single(pl[0], pl[1], make(), w) for pl in plants[1:]]
    else:
        if hasattr(probe, "update_batch") and hasattr(probe, "reset_batch"):
            ctrl: Any = _Vectorized(probe, len(jobs))
        else:
            ctrl = _PerRun(make, len(jobs))
            ctrl.ctrls[0] = probe
        runs = _step_batch(jobs, plants, ctrl)
    rows = []
    for i, (job, res) in enumerate(zip(jobs, runs)):
        row: dict[str, Any] = {"job_id": job.job_id, "controller": job.controller,
                               "scenario": job.scenario.name, "seed": job.seed}
        row.update(job.tags)
        row.update(plants[i][2])
        row.update(job.config)
        row.update(metrics(res, model))
        row["message"] = res.message
        row["physics_steps"] = res.n * res.scenario.substeps(plants[i][1].model.opt.timestep)
        rows.append(row)
        if results is not None:
            results.append(res)
    return rows


def _run_single(sc: Scenario, rig: Rig, controller: Any, w: _WorkerState) -> Result:
    """One run: :func:`quadrig_mj.sim.loop.simulate`'s closed loop with less per-step overhead.

    The same operations in the same order (controller; the rotor model's clip, motor
    command ``w + (d/kv) w^2`` and ``ctrl = Omega^2`` before every ``mj_step``, as in
    :class:`RotorDrive`, written through views when the actuators are contiguous; the same
    end-of-step checks), into preallocated arrays, on the worker's ``MjData``; controller
    ``info`` is not kept. Bit-identical to ``simulate`` (tested).
    """
    m = rig.model
    hover, d = w.hover_state(sc, rig)
    mujoco.mj_resetData(m, d)
    mujoco.mj_setState(m, d, hover, STATE_SPEC)
    rig.set_state(d, np.concatenate([sc.initial_angles_rad, sc.initial_rates_rad_s]))
    d.time = 0.0
    drive = RotorDrive(rig, d)
    controller.reset()
    substeps = sc.substeps(m.opt.timestep)
    n = sc.control_steps()
    dt = m.opt.timestep
    dt_ctrl = substeps * dt
    i_phi, i_theta = int(rig.angle_qpos[0]), int(rig.angle_qpos[1])
    phi_lo, phi_hi = rig.joint_range("phi")
    theta_lo, theta_hi = rig.joint_range("theta")
    qpos = d.qpos
    # Frame state and rotor speeds gathered from the full state vector in one take.
    buf = np.empty(mujoco.mj_stateSize(m, STATE_SPEC))
    gather = np.concatenate([1 + rig.angle_qpos, 1 + m.nq + rig.angle_dof,
                             1 + m.nq + rig.prop_dof])
    hist = np.full((n + 1, 10), np.nan)  # x (6) and omega (4) per sample
    cmd_hist = np.full((n, 4), np.nan)
    sat_hist = np.zeros(n, dtype=bool)
    get_state, isfinite, update = mujoco.mj_getState, math.isfinite, controller.update
    minimum, maximum, multiply, add, square = np.minimum, np.maximum, np.multiply, np.add, \
        np.square
    step = mujoco.mj_step
    p = rig.params
    lo, hi, ff = p.omega_min, p.omega_max, p.d / p.kv
    lean = all(np.array_equal(a, np.arange(a[0], a[0] + 4))
               for a in (rig.motor, rig.aero, rig.prop_dof))
    if lean:  # contiguous actuators and propeller dofs: write through views
        motor_ctrl = d.ctrl[rig.motor[0]:rig.motor[0] + 4]
        aero_ctrl = d.ctrl[rig.aero[0]:rig.aero[0] + 4]
        omega = d.qvel[rig.prop_dof[0]:rig.prop_dof[0] + 4]
    status, message, n_done = OK, "", n
    get_state(m, d, buf, STATE_SPEC)
    for k in range(n):
        t = k * dt_ctrl
        row = hist[k]
        buf.take(gather, out=row)
        cmd = update(t, row[:6].copy(), row[6:].copy())
        wc = np.asarray(cmd.omega, dtype=float)
        wl = wc.tolist()
        if wc.shape != (4,) or not isfinite(sum(wl)):
            status, message = DIVERGED, f"controller returned {wc!r} at t = {t:.4f} s"
            n_done = k
            break
        if lean:  # RotorDrive.command and .step, minus the wrappers (same arithmetic)
            applied = cmd_hist[k]
            minimum(maximum(wc, lo, out=applied), hi, out=applied)
            multiply(applied, ff, out=motor_ctrl)  # ctrl = w + (ff w) w, as RotorDrive
            multiply(motor_ctrl, applied, out=motor_ctrl)
            add(motor_ctrl, applied, out=motor_ctrl)
            for _ in range(substeps):
                square(omega, out=aero_ctrl)
                step(m, d)
        else:
            applied = cmd_hist[k] = drive.command(wc)
            drive.step(substeps)
        sat_hist[k] = bool(cmd.saturated) or applied.tolist() != wl
        t_next = t + dt_ctrl
        get_state(m, d, buf, STATE_SPEC)
        phi, theta = qpos[i_phi], qpos[i_theta]
        if d.time < t_next - 0.5 * dt:
            status, message = DIVERGED, f"MuJoCo warning at t = {t_next:.4f} s"
        elif not isfinite(buf.sum()):  # time, qpos, qvel (and act): the same test as simulate
            status, message = DIVERGED, f"non-finite state at t = {t_next:.4f} s"
        elif not (phi_lo < phi < phi_hi and theta_lo < theta < theta_hi):
            status, message = LIMIT_HIT, (f"a tilt angle reached its stop at t = {t_next:.4f} "
                                          f"s: phi = {phi:.4f}, theta = {theta:.4f} rad")
        if status != OK:
            n_done = k + 1
            break
    hist[n_done] = buf.take(gather)
    return Result(scenario=sc, controller=getattr(controller, "name", "?"),
                  t=np.arange(n_done + 1) * dt_ctrl, x=hist[:n_done + 1, :6].copy(),
                  omega=hist[:n_done + 1, 6:].copy(), omega_cmd=cmd_hist[:n_done],
                  saturated=sat_hist[:n_done], info={}, status=status, message=message)


def _contiguous4(idx: np.ndarray) -> slice | None:
    """``slice(a, a + 4)`` when ``idx`` is four consecutive indices, else None."""
    a = int(idx[0])
    return slice(a, a + 4) if np.array_equal(idx, np.arange(a, a + 4)) else None


def _step_batch(jobs: Sequence[Job], plants: Sequence[tuple[Scenario, Rig, Any]],
                ctrl: Any) -> list[Result]:
    """The batched closed loop: one ``mujoco.rollout`` call per physics step for all runs.

    Per step: gather the states, one controller call, the rig's limits, the rotor model's
    motor command ``w + (d/kv) w^2`` and ``ctrl = Omega^2`` before every physics step (as
    :class:`RotorDrive`), one rollout step into the other of two state buffers, then the
    checks of :func:`quadrig_mj.sim.loop.simulate` (a cheap all-runs test first, the per-run
    classification only when something ended). A finished run is parked at its initial
    state (clock kept) and its outputs are ignored.
    """
    w = _worker()
    sc0 = jobs[0].scenario
    rigs = [pl[1] for pl in plants]
    rig0 = rigs[0]
    m0 = rig0.model
    models = [r.model for r in rigs]
    nb = len(jobs)
    substeps = sc0.substeps(m0.opt.timestep)
    n = sc0.control_steps()
    dt = m0.opt.timestep
    dt_ctrl = substeps * dt
    hover, scratch = w.hover_state(sc0, rig0)
    # Column indices into the state vector (time, qpos, qvel, act).
    ix = np.concatenate([1 + rig0.angle_qpos, 1 + m0.nq + rig0.angle_dof])
    iom = 1 + m0.nq + rig0.prop_dof
    iang = np.array([1 + int(rig0.angle_qpos[0]), 1 + int(rig0.angle_qpos[1])])  # phi, theta
    phi_lo, phi_hi = rig0.joint_range("phi")
    theta_lo, theta_hi = rig0.joint_range("theta")
    ang_lo, ang_hi = np.array([phi_lo, theta_lo]), np.array([phi_hi, theta_hi])
    p = rig0.params
    # Per plant, as RotorDrive has them: limits and the speed loop's drag feed-forward d/kv.
    omin = np.array([[r.params.omega_min] for r in rigs])
    omax = np.array([[r.params.omega_max] for r in rigs])
    ff = np.array([[r.params.d / r.params.kv] for r in rigs])

    ns = mujoco.mj_stateSize(m0, STATE_SPEC)
    bufs = (np.empty((nb, 1, ns)), np.empty((nb, 1, ns)))  # ping-pong: state in, state out
    views = (bufs[0][:, 0], bufs[1][:, 0])
    cur = 0
    S = views[cur]
    S[:] = hover
    for i, j in enumerate(jobs):
        S[i, ix] = np.concatenate([j.scenario.initial_angles_rad, j.scenario.initial_rates_rad_s])
    S0 = S.copy()
    control = np.tile(scratch.ctrl, (nb, 1, 1))
    sl_motor, sl_aero, sl_om = (_contiguous4(rig0.motor), _contiguous4(rig0.aero),
                                _contiguous4(iom))
    lean = sl_motor is not None and sl_aero is not None and sl_om is not None
    if lean:
        motor_ctrl = control[:, 0, sl_motor]
        aero_ctrl = control[:, 0, sl_aero]
        om_views = (views[0][:, sl_om], views[1][:, sl_om])

    ctrl.reset()
    t_hist = np.arange(n + 1) * dt_ctrl
    x_hist = np.full((n + 1, nb, 6), np.nan)  # sample-major: each step writes one block
    om_hist = np.full((n + 1, nb, 4), np.nan)
    cmd_hist = np.full((n, nb, 4), np.nan)
    sat_hist = np.zeros((n, nb), dtype=bool)
    n_done = np.full(nb, n)
    status = [OK] * nb
    message = [""] * nb
    active = np.ones(nb, dtype=bool)
    all_active = True
    final: dict[int, np.ndarray] = {}
    data = [scratch]
    roll = w.roll.rollout
    take, isfinite, maximum, minimum, multiply, add, square = (
        np.take, np.isfinite, np.maximum, np.minimum, np.multiply, np.add, np.square)
    half = 0.5 * dt

    def park(rows: np.ndarray, S: np.ndarray, clock: float) -> None:
        S[rows] = S0[rows]
        S[rows, 0] = clock

    for k in range(n):
        t = k * dt_ctrl
        x = x_hist[k]
        om = om_hist[k]
        take(S, ix, axis=1, out=x)
        take(S, iom, axis=1, out=om)
        wc, sat = ctrl.update(t, x, om, active)
        if not all_active:
            wc[~active] = p.omega_hover  # parked runs idle at hover
        if not isfinite(wc).all():
            bad = active & ~isfinite(wc).all(axis=1)
            for i in np.flatnonzero(bad):
                status[i], message[i] = DIVERGED, f"controller returned {wc[i]!r} at t = {t:.4f} s"
                n_done[i] = k
                final[i] = S[i].copy()
            active &= ~bad
            all_active = False
            park(bad, S, t)
            wc[~active] = p.omega_hover
            if not active.any():
                break
        applied = cmd_hist[k]
        minimum(maximum(wc, omin, out=applied), omax, out=applied)
        sat_hist[k] = sat | (applied != wc).any(axis=1)
        if lean:
            multiply(applied, ff, out=motor_ctrl)  # w + (ff w) w, as RotorDrive.command
            multiply(motor_ctrl, applied, out=motor_ctrl)
            add(motor_ctrl, applied, out=motor_ctrl)
        else:
            control[:, 0, rig0.motor] = applied + ff * applied * applied
        for _ in range(substeps):
            if lean:
                square(om_views[cur], out=aero_ctrl)
            else:
                control[:, 0, rig0.aero] = np.square(S[:, iom])
            roll(models, data, S, control, nstep=1, state=bufs[1 - cur], skip_checks=True)
            cur = 1 - cur
            S = views[cur]
        t_next = t + dt_ctrl
        # Same checks, in the same order, as quadrig_mj.sim.loop.simulate; first for all runs.
        ang = S[:, iang]
        if (S[:, 0].min() >= t_next - half and isfinite(S).all()
                and ((ang > ang_lo) & (ang < ang_hi)).all()):
            continue
        reset = S[:, 0] < t_next - half  # MuJoCo reset the data after a bad acceleration
        nonfinite = ~isfinite(S).all(axis=1)
        off = ~((ang > ang_lo) & (ang < ang_hi)).all(axis=1)
        flagged = reset | nonfinite | off
        ended = active & flagged
        for i in np.flatnonzero(ended):
            if reset[i]:
                status[i], message[i] = DIVERGED, f"MuJoCo warning at t = {t_next:.4f} s"
            elif nonfinite[i]:
                status[i], message[i] = DIVERGED, f"non-finite state at t = {t_next:.4f} s"
            else:
                status[i] = LIMIT_HIT
                message[i] = (f"a tilt angle reached its stop at t = {t_next:.4f} s: "
                              f"phi = {ang[i, 0]:.4f}, theta = {ang[i, 1]:.4f} rad")
            n_done[i] = k + 1
            final[i] = S[i].copy()
        active &= ~ended
        all_active = bool(active.all())
        park(flagged, S, t_next)  # newly ended runs, and parked runs that wandered off
        if not active.any():
            break
    for i in np.flatnonzero(active):
        final[i] = S[i]
    for i, s_end in final.items():  # the state after the last step each run took
        x_hist[n_done[i], i] = s_end[ix]
        om_hist[n_done[i], i] = s_end[iom]

    return [Result(scenario=plants[i][0], controller=ctrl.name,
                   t=t_hist[:n_done[i] + 1].copy(), x=x_hist[:n_done[i] + 1, i].copy(),
                   omega=om_hist[:n_done[i] + 1, i].copy(),
                   omega_cmd=cmd_hist[:n_done[i], i].copy(),
                   saturated=sat_hist[:n_done[i], i].copy(), info={}, status=status[i],
                   message=message[i]) for i in range(nb)]


# ------------------------------------------------------------------------ planning

def plan_tasks(jobs: Sequence[Job], max_batch: int = MAX_BATCH) -> list[Task]:
    """Cut the job list (in order) into tasks; depends on the jobs only, never on workers.

    The batch size is ``max_batch`` runs, made smaller (down to one run) until each batch
    key spreads over about :data:`TASKS_PER_GROUP` batches and a batch's trajectories stay
    under :data:`BATCH_MEMORY_BYTES`. A task holds one batch of each key (a Monte-Carlo
    task: the same plants under every controller, compiled once), and at most
    ``len(jobs) / TASKS_PER_GROUP`` jobs (many keys, e.g. a tuning grid, still spread).
    """
    if not jobs:
        raise QuadrigError("the sweep has no runs")
    ids = [j.job_id for j in jobs]
    if len(set(ids)) != len(ids):
        raise QuadrigError("job ids must be unique")
    counts: dict[tuple, int] = {}
    for j in jobs:
        counts[_batch_key(j)] = counts.get(_batch_key(j), 0) + 1
    per_key = max(counts.values())
    steps = max(j.scenario.control_steps() for j in jobs)
    mem_cap = max(1, BATCH_MEMORY_BYTES // ((steps + 1) * 15 * 8))
    batch = max(1, min(max_batch, mem_cap, math.ceil(per_key / TASKS_PER_GROUP)))
    size = max(1, min(batch * len(counts), math.ceil(len(jobs) / TASKS_PER_GROUP)))
    return [Task(task_id=i, jobs=tuple(jobs[s:s + size]))
            for i, s in enumerate(range(0, len(jobs), size))]


def validate_jobs(jobs: Sequence[Job]) -> None:
    """Check every job's timing and initial state in this process (one-line errors)."""
    seen: set[tuple] = set()
    for j in jobs:
        sc = j.scenario
        key = _structure_key(sc) + (sc.initial_angles_rad, sc.duration_s, sc.control_period_s)
        if key in seen:
            continue
        seen.add(key)
        rig = dataclasses.replace(sc, perturbation=Perturbation()).build_rig()
        sc.substeps(rig.model.opt.timestep)
        sc.control_steps()


# ------------------------------------------------------------------------ running

@dataclass
class SweepTable:
    """Rows of a sweep (one per job, ordered by job id) with CSV output."""

    rows: list[dict[str, Any]]
    columns: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.columns:
            cols: dict[str, None] = {}
            for r in self.rows:
                cols.update(dict.fromkeys(r))
            self.columns = list(cols)

    def write_csv(self, path: str | os.PathLike[str]) -> Path:
        """Floats are written with ``repr`` (they read back exactly)."""
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            with p.open("w", newline="") as f:
                wr = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
                wr.writeheader()
                for r in self.rows:
                    wr.writerow({k: (repr(v) if isinstance(v, float) else v)
                                 for k, v in r.items()})
        except OSError as e:
            raise QuadrigError(f"cannot write {p}: {e.strerror or e}") from None
        return p


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_sweep(jobs: Sequence[Job], *, workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None, factory: ControllerFactory = default_factory,
              metrics: MetricsFn = default_metrics, max_batch: int = MAX_BATCH) -> SweepTable:
    """Run every job; rows ordered by job id, identical for any ``workers`` or scheduler.

    Parameters
    ----------
    workers:
        Worker processes (default: all cores); 1 runs in this process.
    scheduler:
        Address of a Dask distributed scheduler (``tcp://HOST:PORT``); overrides ``workers``.
    progress:
        Progress bar on stderr; default on when stderr is a terminal.
    factory, metrics:
        Picklable callables building a controller and turning a Result into a row.
    """
    jobs = sorted(jobs, key=lambda j: j.job_id)
    validate_jobs(jobs)
    tasks = plan_tasks(jobs, max_batch)
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise QuadrigError(f"workers {workers!r} must be a whole number >= 1")
    if progress is None:
        progress = sys.stderr.isatty()
    bar = _progress(len(jobs), progress)
    try:
        if scheduler is not None:
            chunks = _run_dask(tasks, scheduler, factory, metrics, bar)
        elif workers == 1 or len(tasks) == 1:
            chunks = []
            for t in tasks:
                chunks.append(run_task(t, factory, metrics))
                bar(len(t.jobs))
        else:
            chunks = _run_processes(tasks, workers, factory, metrics, bar)
    finally:
        bar(None)
    rows = [r for c in chunks for r in c]
    rows.sort(key=lambda r: r["job_id"])
    return SweepTable(rows)


def _progress(total: int, enabled: bool) -> Callable[[int | None], None]:
    """A callable advancing a tqdm bar on stderr by n runs; ``None`` closes it."""
    if not enabled:
        return lambda n: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", file=sys.stderr, smoothing=0.1)

    def advance(n: int | None) -> None:
        if n is None:
            bar.close()
        else:
            bar.update(n)

    return advance


_POOL: dict[int, Any] = {}


def _pool(workers: int) -> Any:
    """A process pool of ``workers`` processes, kept for later sweeps (tuning calls the
    engine once per search step; starting processes each time would cost more than the
    runs). Workers keep their compiled plants between sweeps."""
    import atexit
    import concurrent.futures as cf
    import multiprocessing as mp

    ex = _POOL.get(workers)
    if ex is None:
        for old in _POOL.values():
            old.shutdown(wait=False, cancel_futures=True)
        _POOL.clear()
        # forkserver: children start from a clean server process (no threads inherited
        # from here, e.g. a Dask client), and the server preloads this module once.
        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        # One BLAS thread per worker process: the processes already use every core, and
        # idle BLAS threads spinning beside them slow the small linear algebra of the
        # controllers (an explicit setting by the user wins).
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(["quadrig_mj.studies.sweep"])
        ex = _POOL[workers] = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        if not getattr(_pool, "registered", False):
            atexit.register(shutdown_pool)
            _pool.registered = True  # type: ignore[attr-defined]
    return ex


def shutdown_pool() -> None:
    """Stop the worker processes kept by :func:`run_sweep`."""
    for ex in _POOL.values():
        ex.shutdown(wait=True, cancel_futures=True)
    _POOL.clear()


def _run_processes(tasks: Sequence[Task], workers: int, factory: ControllerFactory,
                   metrics: MetricsFn, bar: Callable[[int | None], None]) -> list[list[dict]]:
    import concurrent.futures as cf
    from concurrent.futures.process import BrokenProcessPool

    ex = _pool(workers)
    out: dict[int, list[dict]] = {}
    futs = {ex.submit(run_task, t, factory, metrics): t for t in tasks}
    try:
        for f in cf.as_completed(futs):
            t = futs[f]
            out[t.task_id] = f.result()
            bar(len(t.jobs))
    except BaseException as e:
        for f in futs:
            f.cancel()
        if isinstance(e, (BrokenProcessPool, KeyboardInterrupt)):
            # Interrupted: stop the workers now rather than after their current tasks.
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
            ex.shutdown(wait=False, cancel_futures=True)
            _POOL.clear()
        raise
    return [out[t.task_id] for t in tasks]


def _run_dask(tasks: Sequence[Task], scheduler: str, factory: ControllerFactory,
              metrics: MetricsFn, bar: Callable[[int | None], None]) -> list[list[dict]]:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - distributed is a dependency
        raise QuadrigError("--scheduler needs the 'distributed' package") from None
    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise QuadrigError(f"scheduler {scheduler!r} must be an address like tcp://HOST:PORT")
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as e:
        raise QuadrigError(f"cannot connect to the Dask scheduler {scheduler}: "
                           f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    out: dict[int, list[dict]] = {}
    try:
        tag = uuid.uuid4().hex
        futs = client.map(run_task, list(tasks), factory=factory, metrics=metrics, pure=False,
                          key=[f"quadrig-task-{tag}-{t.task_id}" for t in tasks])
        by_key = {f.key: t for f, t in zip(futs, tasks)}
        for f in as_completed(futs):
            t = by_key[f.key]
            out[t.task_id] = f.result()
            bar(len(t.jobs))
    finally:
        client.close()
    return [out[t.task_id] for t in tasks]


# ------------------------------------------------------------------------ summaries

FAILURE_TOL_RAD = 0.01


def failed(row: Mapping[str, Any], tol_rad: float = FAILURE_TOL_RAD) -> bool:
    """A run failed if it did not end ok or its final error exceeds ``tol_rad``."""
    e = row.get("max_final_error_rad")
    return row.get("status") != OK or e is None or not (float(e) <= tol_rad)


def summarize(table: SweepTable, by: str = "controller", value: str = "itse",
              tol_rad: float = FAILURE_TOL_RAD) -> list[dict[str, Any]]:
    """Per group: runs, failures, and median / 95th percentile of ``value``.

    The statistics are over the runs that completed their horizon (status ok), since an
    early stop truncates the integral; the failures are counted separately.
    """
    groups: dict[Any, list[dict]] = {}
    for r in table.rows:
        groups.setdefault(r[by], []).append(r)
    out = []
    for g, rows in groups.items():
        vals = np.array([float(r[value]) for r in rows if r.get("status") == OK])
        out.append({by: g, "runs": len(rows), "failures": sum(failed(r, tol_rad) for r in rows),
                    f"{value}_median": float(np.median(vals)) if len(vals) else math.nan,
                    f"{value}_p95": float(np.percentile(vals, 95)) if len(vals) else math.nan,
                    f"{value}_max": float(np.max(vals)) if len(vals) else math.nan})
    return out


def plot_summary(table: SweepTable, path: str | os.PathLike[str], by: str = "controller",
                 value: str = "itse", title: str = "", tol_rad: float = FAILURE_TOL_RAD) -> Path:
    """PNG: distribution of ``value`` per group (box and points) with failure counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = summarize(table, by, value, tol_rad)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(summary) + 2), 4.2))
    labels, data = [], []
    for s in summary:
        rows = [r for r in table.rows if r[by] == s[by] and r.get("status") == OK]
        data.append([float(r[value]) for r in rows] or [math.nan])
        labels.append(f"{s[by]}\n{s['failures']}/{s['runs']} failed")
    ax.boxplot(data, whis=(5, 95), showfliers=False)
    rng = np.random.default_rng(0)  # jitter of the points only
    for i, d in enumerate(data, start=1):
        ax.plot(i + rng.uniform(-0.15, 0.15, len(d)), d, ".", ms=3, alpha=0.4)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    from quadrig_mj.sim.metrics import UNITS

    ax.set_ylabel(f"{value} [{UNITS[value]}]" if value in UNITS else value)
    positive = [v for d in data for v in d if np.isfinite(v) and v > 0]
    if positive and max(positive) / min(positive) > 20:
        ax.set_yscale("log")
    ax.set_title(title or f"{value} per {by} (box: quartiles, whiskers: 5-95 %)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=120)
    except OSError as e:
        raise QuadrigError(f"cannot write {p}: {e.strerror or e}") from None
    finally:
        plt.close(fig)
    return p



# ------------------------------------------------------------------------ tuning

class SweepMapper:
    """``mapper(evaluate, candidates)`` for :func:`quadrig_mj.studies.tuning.tune` on this engine.

    Each candidate becomes a job with the configuration ``api.run`` would give it, so the
    metrics are exactly those of ``tuning.evaluate`` (single runs go through
    :func:`~quadrig_mj.sim.loop.simulate` itself), in candidate order; only the time differs.
    Any other function is mapped with the builtin ``map``.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        self.workers, self.scheduler = workers, scheduler

    def __call__(self, fn: Callable[[Any], Any], candidates: Iterable[Any]) -> list[Any]:
        from quadrig_mj.studies import tuning
        from quadrig_mj.api import controller_config
        from quadrig_mj.sim.metrics import Metrics

        cands = list(candidates)
        if fn is not tuning.evaluate:
            return list(map(fn, cands))
        if not cands:
            return []
        jobs = [Job(job_id=i, controller=c.controller, scenario=c.spec.scenario,
                    config=Job.freeze(controller_config(c.controller, c.spec, dict(c.params),
                                                        gains="defaults")))
                for i, c in enumerate(cands)]
        table = run_sweep(jobs, workers=self.workers, scheduler=self.scheduler, progress=False)
        names = [f.name for f in dataclasses.fields(Metrics)]
        return [Metrics(**{k: r[k] for k in names}) for r in table.rows]
