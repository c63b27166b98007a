"""The engine of studies: many closed-loop runs on all cores or a Dask cluster.

A study is a list of :class:`~quadrig_mj.studies.jobs.Job`. The engine cuts it into
*tasks* of consecutive jobs, runs the tasks on worker processes (all cores by default) or
on a Dask cluster, and returns one row of metrics per job, ordered by job id.

A task is one closed loop (:func:`quadrig_mj.sim.loop.run_batch`, on ``mujoco.batch``):
every run of the task on its own (possibly perturbed) plant, stepped in lockstep, the runs
of one controller and configuration sharing one batch controller call per sample. This is
the same loop as ``quadrig run``'s, so a job gets the same status, trajectory and metrics
as the same run alone. Each worker compiles a plant once per distinct perturbation
(tasks are plant-major, so the controllers of a Monte-Carlo sweep share it).

Determinism: a run's numbers never depend on the other runs of its loop, so however the
jobs are cut into tasks (the cut follows the number of workers: a few tasks each, as large
as memory allows, since a larger loop spreads the per-sample Python cost over more runs),
any worker count and any scheduler give the same table.
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import copy
import dataclasses
import math
import multiprocessing as mp
import os
import sys
import threading
import uuid
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import quadrig_controllers
from quadrig_mj.errors import QuadrigError
from quadrig_mj.interrupts import uninterrupted
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.plant.model import Perturbation, Rig, load_rig
from quadrig_mj.progress import bar as progress_bar, wanted
from quadrig_mj.sim.loop import Result, run_batch
from quadrig_mj.sim.metrics import compute
from quadrig_mj.sim.scenario import Scenario, operating_input
from quadrig_mj.sim.scenarios import controllers_model
from quadrig_mj.studies.jobs import Job, _perturbation_tags
from quadrig_mj.studies.tables import SweepTable

#: Largest loop a task runs (beyond it the per-sample Python cost is fully amortized).
MAX_BATCH = 256
#: Memory one task's trajectory arrays may take [bytes].
BATCH_MEMORY_BYTES = 256 * 2**20
#: Tasks the planner aims for when the number of workers is not known (Dask).
TASKS_PER_GROUP = 8
#: Tasks per local worker process: a few, for load balance, but no more, since a larger
#: loop spreads the per-sample Python cost over more runs (docs/performance.md).
TASKS_PER_WORKER = 2
#: Bytes a run's histories take per control step with ``keep="metrics"`` (state 10 and
#: command 4 floats, a flag, thrust shares when faults are on).
_BYTES_PER_STEP = 8 * 19

ControllerFactory = Callable[[str, LumpedParams, Mapping[str, Any]], Any]


def default_factory(name: str, model: LumpedParams, config: Mapping[str, Any]) -> Any:
    """The project's controllers (``quadrig_controllers.make``)."""
    return quadrig_controllers.make(name, model, dict(config))


def default_metrics(result: Result, model: LumpedParams) -> dict[str, Any]:
    """Row of :func:`quadrig_mj.sim.metrics.compute` for one run."""
    return compute(result, operating_input(model)).as_dict()


MetricsFn = Callable[[Result, LumpedParams], Mapping[str, Any]]


class _WorkerState:
    """Per process (per thread under Dask's threaded workers): compiled plants, controllers."""

    MAX_RIGS = 512

    def __init__(self) -> None:
        self.rigs: OrderedDict[tuple, Rig] = OrderedDict()
        self.draws: dict[tuple, tuple[Perturbation, int]] = {}
        self.controllers: dict[tuple, Any] = {}

    def rig(self, sc: Scenario) -> Rig:
        """The compiled plant of ``sc`` (cached per distinct plant, least recently used out)."""
        key = sc.plant_key
        rig = self.rigs.get(key)
        if rig is None and sc.rig is not None:
            rig = sc.build_rig()  # a rig folder's plant (docs/rigs.md)
        elif rig is None:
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
        key = (job.plant, job.seed, job.scenario.perturbation, job.scenario.layout_key)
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

    def controller(self, factory: ControllerFactory, name: str, model: LumpedParams,
                   config: tuple[tuple[str, Any], ...]) -> Any:
        """A fresh controller of one kind: built once per worker (an LQR solves its Riccati
        equation), then deep-copied (a copy per task, so concurrent tasks of a threaded
        Dask worker never share one)."""
        key = (factory, name, model, config)
        proto = self.controllers.get(key)
        if proto is None:
            proto = self.controllers[key] = factory(name, model, dict(config))
            if len(self.controllers) > self.MAX_RIGS:
                self.controllers.pop(next(iter(self.controllers)))
        return copy.deepcopy(proto)


_LOCAL = threading.local()


def _worker() -> _WorkerState:
    w = getattr(_LOCAL, "state", None)
    if w is None:
        w = _LOCAL.state = _WorkerState()
    return w


def _loop_key(job: Job) -> tuple:
    """Jobs with equal keys can share one loop (same data layout and timing)."""
    sc = job.scenario
    return sc.layout_key + (sc.timestep_s, sc.control_period_s)


@dataclass(frozen=True)
class Task:
    """Consecutive jobs that one worker runs in one loop (or one per data layout)."""

    task_id: int
    jobs: tuple[Job, ...]


def run_task(task: Task, factory: ControllerFactory = default_factory,
             metrics: MetricsFn = default_metrics) -> list[dict[str, Any]]:
    """Run one task on this process; rows in job order. Picklable entry point for workers."""
    groups: dict[tuple, list[Job]] = {}
    for job in task.jobs:
        groups.setdefault(_loop_key(job), []).append(job)
    rows: dict[int, dict[str, Any]] = {}
    for jobs in groups.values():
        for job, row in zip(jobs, run_jobs(jobs, factory, metrics)):
            rows[job.job_id] = row
    return [rows[j.job_id] for j in task.jobs]


def run_jobs(jobs: Sequence[Job], factory: ControllerFactory = default_factory,
             metrics: MetricsFn = default_metrics, results: list[Result] | None = None,
             keep: str = "metrics") -> list[dict[str, Any]]:
    """Run jobs that share a data layout and timing in one loop (:func:`run_batch`).

    Jobs with the same controller and configuration share one batch controller; each job
    runs on its own plant. Returns one metrics row per job; when ``results`` is a list,
    the full :class:`~quadrig_mj.sim.loop.Result` of every run is appended to it as well.
    """
    w = _worker()
    plants = [w.plant(j) for j in jobs]
    # the controllers' model of each job (it depends on the model file only), and one
    # controller object per kind, configuration and model: runs sharing it form one group
    models = [controllers_model(j.scenario) for j in jobs]
    ctrls: dict[tuple, Any] = {}
    per_run = []
    for j, model in zip(jobs, models):
        key = (j.controller, j.config, model)
        if key not in ctrls:
            ctrls[key] = w.controller(factory, j.controller, model, j.config)
        per_run.append(ctrls[key])
    runs = run_batch([p[0] for p in plants], per_run, rigs=[p[1] for p in plants], keep=keep)
    rows = []
    for i, (job, res, model) in enumerate(zip(jobs, runs, models)):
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


def plan_tasks(jobs: Sequence[Job], max_batch: int = MAX_BATCH,
               tasks: int = TASKS_PER_GROUP) -> list[Task]:
    """Cut the job list (in order) into tasks of consecutive jobs.

    A task is ``max_batch`` jobs at most, fewer so that the jobs spread over about ``tasks``
    tasks (load balance) and a task's histories stay under :data:`BATCH_MEMORY_BYTES`.
    Monte-Carlo job lists are plant-major, so a task holds the same plants under every
    controller (compiled once). The cut changes only the time: a run's numbers never
    depend on the other runs of its loop, so any cut gives the same table.
    """
    if not jobs:
        raise QuadrigError("the sweep has no runs")
    ids = [j.job_id for j in jobs]
    if len(set(ids)) != len(ids):
        raise QuadrigError("job ids must be unique")
    if isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1:
        raise QuadrigError(f"max_batch {max_batch!r} must be a whole number >= 1")
    steps = max(j.scenario.control_steps() for j in jobs)
    mem_cap = max(1, BATCH_MEMORY_BYTES // ((steps + 1) * _BYTES_PER_STEP))
    size = max(1, min(max_batch, mem_cap, math.ceil(len(jobs) / max(1, tasks))))
    return [Task(task_id=i, jobs=tuple(jobs[s:s + size]))
            for i, s in enumerate(range(0, len(jobs), size))]


def validate_jobs(jobs: Sequence[Job]) -> None:
    """Check every job's timing and initial state in this process (one-line errors)."""
    seen: set[tuple] = set()
    for j in jobs:
        sc = j.scenario
        key = sc.layout_key + (sc.timestep_s, sc.initial_angles_rad, sc.duration_s,
                              sc.control_period_s)
        if key in seen:
            continue
        seen.add(key)
        rig = dataclasses.replace(sc, perturbation=Perturbation()).build_rig()
        sc.substeps(rig.model.opt.timestep)
        sc.control_steps()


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
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise QuadrigError(f"workers {workers!r} must be a whole number >= 1")
    tasks = plan_tasks(jobs, max_batch,
                       TASKS_PER_GROUP if scheduler is not None else TASKS_PER_WORKER * workers)
    bar = _progress(len(jobs), wanted(progress))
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
    """A callable advancing a progress bar on stderr by n runs; ``None`` closes it."""
    bar = progress_bar(total, unit="run", enabled=enabled)

    def advance(n: int | None) -> None:
        if n is None:
            bar.close()
        else:
            bar.update(n)

    return advance


_POOL: dict[int, Any] = {}

#: How often a worker process checks that the process that started it is alive [s].
PARENT_POLL_S = 0.2


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, start time in clock ticks) of ``pid`` from ``/proc``; None if gone or
    unknown (not Linux)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return fields[0].decode(), int(fields[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int, start: int | None) -> bool:
    """Process ``pid`` (started at ``start``, to tell a reused pid) runs, not a zombie."""
    if start is not None:
        st = _proc_stat(pid)
        return st is not None and st[1] == start and st[0] not in ("Z", "X")
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _die_with_parent() -> None:
    """Linux: the kernel kills this process when its parent (the forkserver) ends."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        pass


def _watch_parent(main_pid: int, main_start: int | None) -> None:
    """Worker initializer: end this worker as soon as the sweep's process is gone.

    Even a SIGKILL of ``quadrig sweep`` leaves no worker behind: the kernel kills the
    worker when its parent (the forkserver, which itself exits when the sweep's process
    closes its pipe) ends, and a daemon thread polls the sweep's process every
    :data:`PARENT_POLL_S` (pid and start time, so a reused pid does not count) in case.
    """
    ppid = os.getppid()
    _die_with_parent()

    def orphaned() -> bool:
        return os.getppid() != ppid or not _alive(main_pid, main_start)

    if orphaned():
        os._exit(1)

    def watch() -> None:
        import time

        while True:
            time.sleep(PARENT_POLL_S)
            if orphaned():
                os._exit(1)

    threading.Thread(target=watch, name="quadrig-parent-watch", daemon=True).start()


def _pool(workers: int) -> Any:
    """A process pool of ``workers`` processes, kept for later sweeps (tuning calls the
    engine once per search step; starting processes each time would cost more than the
    runs). Workers keep their compiled plants between sweeps."""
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
        # The resource tracker (a process the pool starts, which inherits this
        # environment) unlinks the semaphores of a pool that a signal ended while it
        # started, and warns about each as "leaked" on stderr after quadrig's own last
        # line ("quadrig: interrupted"); that cleanup is by design, so the warning is not
        # shown.
        quiet = "ignore:resource_tracker:UserWarning"
        if quiet not in os.environ.get("PYTHONWARNINGS", ""):
            os.environ["PYTHONWARNINGS"] = ",".join(
                w for w in (os.environ.get("PYTHONWARNINGS", ""), quiet) if w)
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(["quadrig_mj.studies.engine"])
        me = os.getpid()
        st = _proc_stat(me)
        ex = _POOL[workers] = cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_watch_parent,
            initargs=(me, st[1] if st else None))
        if not getattr(_pool, "registered", False):
            atexit.register(shutdown_pool)
            _pool.registered = True  # type: ignore[attr-defined]
    return ex


#: How long stopping the pool may wait for its workers and its manager thread [s].
POOL_STOP_S = 2.0


def shutdown_pool() -> None:
    """Stop the worker processes kept by :func:`run_sweep` (idle workers finish cleanly;
    any that do not within :data:`POOL_STOP_S` are killed, see :func:`_abort_pool`)."""
    for ex in list(_POOL.values()):
        thread = getattr(ex, "_executor_manager_thread", None)
        ex.shutdown(wait=False, cancel_futures=True)
        if thread is not None:
            thread.join(POOL_STOP_S)
            if thread.is_alive():
                _abort_pool(ex, thread)
    _POOL.clear()


def _drain(fd: int) -> None:
    """Read and drop everything from ``fd`` (a duplicate, closed here) until end of file."""
    try:
        while os.read(fd, 1 << 16):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


def _abort_pool(ex: Any, thread: Any = None) -> None:
    """Stop a pool now, whatever its workers were doing, and never block on them.

    The workers are terminated, and killed if they outlive :data:`POOL_STOP_S`. The pool's
    own shutdown then must not wait on pipes that dead workers no longer serve: its queue
    feeder thread may be blocked writing a large task into the full task pipe (this
    process holds the pipe's read end, so the write never fails), and its manager thread
    may be blocked reading a result a killed worker had half written. The task pipe is
    drained (a daemon thread reading a duplicate of its read end until the feeder closes
    it) and this process's copy of the result pipe's write end is closed, so the half
    result reads as end of file and the pool ends as broken, and nothing joins forever
    at interpreter exit.
    """
    thread = thread or getattr(ex, "_executor_manager_thread", None)
    procs = list((getattr(ex, "_processes", None) or {}).values())
    for proc in procs:
        proc.terminate()
    for proc in procs:  # reaped before this process goes on (or exits)
        proc.join(POOL_STOP_S / 2)
        if proc.is_alive():
            proc.kill()
            proc.join(POOL_STOP_S / 2)
    calls = getattr(ex, "_call_queue", None)
    results = getattr(ex, "_result_queue", None)
    try:
        if calls is not None and not calls._reader.closed:
            threading.Thread(target=_drain, args=(os.dup(calls._reader.fileno()),),
                             name="quadrig-pool-drain", daemon=True).start()
        if results is not None and not results._writer.closed:
            results._writer.close()
    except (AttributeError, OSError):  # pragma: no cover - another Python's internals
        pass
    ex.shutdown(wait=False, cancel_futures=True)
    if thread is not None:
        thread.join(POOL_STOP_S)
    for key in [k for k, v in _POOL.items() if v is ex]:
        del _POOL[key]


def _run_processes(tasks: Sequence[Task], workers: int, factory: ControllerFactory,
                   metrics: MetricsFn, bar: Callable[[int | None], None]) -> list[list[dict]]:
    with uninterrupted():
        ex = _pool(workers)
    out: dict[int, list[dict]] = {}
    futs: dict[cf.Future, Task] = {}
    try:
        # submit() starts the worker processes: a signal waits until each start is whole
        # (a worker left half-started prints a traceback of its own)
        with uninterrupted():
            for t in tasks:
                futs[ex.submit(run_task, t, factory, metrics)] = t
        for f in cf.as_completed(futs):
            t = futs[f]
            out[t.task_id] = f.result()
            bar(len(t.jobs))
    except BaseException as e:
        if not isinstance(e, (BrokenProcessPool, KeyboardInterrupt)):
            for f in futs:
                f.cancel()
        else:
            # Interrupted (SIGINT, SIGTERM) or a worker died: stop the workers now rather
            # than after their current tasks. The futures are not cancelled first: the
            # pool's manager thread fails the pending ones itself, and on Python 3.11 it
            # raises InvalidStateError (a traceback on stderr) for a cancelled one.
            _abort_pool(ex)
        raise
    return [out[t.task_id] for t in tasks]


#: Deadline of every exchange with a Dask scheduler [s]: to answer as one, to have a
#: worker, and to have one again after the last worker left or the scheduler dropped.
DASK_TIMEOUT_S = 10.0
#: How often a Dask sweep checks its scheduler and workers while waiting for results [s].
DASK_POLL_S = 0.5
#: Protocols a ``--scheduler`` address may use.
DASK_PROTOCOLS = ("tcp", "tls", "ws", "wss")


class SweepIncomplete(QuadrigError):
    """The cluster failed mid-sweep; ``table`` holds the rows of the tasks that finished
    (ordered by job id), ``total`` the number of runs asked for."""

    def __init__(self, message: str, table: SweepTable, total: int) -> None:
        super().__init__(message)
        self.table, self.total = table, total


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _probe_scheduler(address: str, timeout: float) -> dict:
    """The ``identity`` of the Dask scheduler at ``address`` within ``timeout`` seconds;
    a :class:`QuadrigError` if nothing answers, or something that is not a Dask scheduler
    (an HTTP server, a silent port) does. Runs in a thread of its own with its own event
    loop, so it works under a running loop (Jupyter) too."""
    import asyncio

    from distributed.comm import connect

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["info"] = asyncio.run(asyncio.wait_for(ask(), timeout))
        except BaseException as e:  # noqa: BLE001 - reported below, as one line
            box["error"] = e

    t = threading.Thread(target=target, name="quadrig-dask-probe", daemon=True)
    t.start()
    t.join(timeout + 1.0)
    where = f"the Dask scheduler {address}"
    err = box.get("error")
    if t.is_alive() or isinstance(err, (TimeoutError, asyncio.TimeoutError)):
        raise QuadrigError(f"{where} did not answer within {timeout:g} s (is it a Dask "
                           "scheduler?)")
    if err is not None:
        if isinstance(err, OSError):
            raise QuadrigError(f"cannot connect to {where}: {_first_line(err)}")
        raise QuadrigError(f"{where} is not a Dask scheduler (its reply is not the Dask "
                           f"protocol: {type(err).__name__})")
    info = box.get("info")
    if not isinstance(info, dict) or info.get("type") != "Scheduler":
        raise QuadrigError(f"{where} is not a Dask scheduler (it answered {str(info)[:60]!r})")
    return info


def check_scheduler_address(scheduler: Any) -> str:
    """``scheduler`` as a ``PROTOCOL://HOST:PORT`` of a supported protocol (one line if not)."""
    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise QuadrigError(f"scheduler {scheduler!r} must be an address like tcp://HOST:PORT")
    proto = scheduler.split("://", 1)[0].lower()
    if proto not in DASK_PROTOCOLS:
        raise QuadrigError(f"scheduler {scheduler}: protocol {proto}:// is not supported "
                           f"(use {', '.join(p + '://' for p in DASK_PROTOCOLS)})")
    return scheduler


def quiet_dask_logging() -> None:
    """Silence ``distributed``'s log (its reconnection errors come with tracebacks) for
    the command line, which reports a failing cluster as its one-line error."""
    import logging

    import distributed  # noqa: F401 - configures its loggers on import; then override

    for name in ("distributed", "distributed.client", "distributed.worker",
                 "distributed.scheduler", "distributed.core", "distributed.batched",
                 "distributed.comm", "distributed.nanny", "tornado", "tornado.application"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _run_dask(tasks: Sequence[Task], scheduler: str, factory: ControllerFactory,
              metrics: MetricsFn, bar: Callable[[int | None], None],
              timeout: float | None = None) -> list[list[dict]]:
    """The tasks on a Dask cluster, with deadlines: the address must answer as a Dask
    scheduler with at least one worker within ``timeout`` (:data:`DASK_TIMEOUT_S`), and a
    sweep whose cluster loses its last worker or its scheduler for that long ends with
    :class:`SweepIncomplete` (the finished rows kept) instead of waiting forever."""
    try:
        from distributed import Client, wait
    except ImportError:  # pragma: no cover - distributed is a dependency
        raise QuadrigError("--scheduler needs the 'distributed' package") from None
    import asyncio
    import time

    timeout = DASK_TIMEOUT_S if timeout is None else timeout
    check_scheduler_address(scheduler)
    _probe_scheduler(scheduler, timeout)
    try:
        client = Client(scheduler, timeout=f"{timeout}s")
    except Exception as e:  # noqa: BLE001 - OSError, TimeoutError, ValueError, ...
        raise QuadrigError(f"cannot connect to the Dask scheduler {scheduler}: "
                           f"{_first_line(e)}") from None
    out: dict[int, list[dict]] = {}
    total = sum(len(t.jobs) for t in tasks)

    def incomplete(why: str) -> SweepIncomplete:
        rows = sorted((r for c in out.values() for r in c), key=lambda r: r["job_id"])
        return SweepIncomplete(f"{why}: {len(rows)} of {total} runs finished", SweepTable(rows),
                               total)

    def workers() -> int | None:
        """Workers the scheduler has now; None if it does not answer."""
        try:
            info = client.sync(client.scheduler.identity, n_workers=0,
                               callback_timeout=min(timeout, 5.0))
            return int(info["n_workers"])
        except Exception:  # noqa: BLE001 - any failure means no answer
            return None

    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError):
            raise QuadrigError(f"the Dask scheduler {scheduler} has no workers (waited "
                               f"{timeout:g} s)") from None
        tag = uuid.uuid4().hex
        futs = client.map(run_task, list(tasks), factory=factory, metrics=metrics, pure=False,
                          key=[f"quadrig-task-{tag}-{t.task_id}" for t in tasks])
        by_key = {f.key: t for f, t in zip(futs, tasks)}
        pending = set(futs)
        healthy = time.monotonic()
        while pending:
            try:
                done, pending = wait(list(pending), timeout=DASK_POLL_S,
                                     return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except (cf.CancelledError, asyncio.CancelledError) as e:
                # FuturesCancelledError: the client lost the scheduler
                raise incomplete(f"the Dask scheduler {scheduler} was lost "
                                 f"({_first_line(e).rstrip(':')})") from None
            for f in done:
                if f.status == "cancelled":  # the scheduler forgot it (restarted, lost)
                    raise incomplete(f"the Dask scheduler {scheduler} lost the sweep's tasks")
                t = by_key[f.key]
                out[t.task_id] = f.result()
                bar(len(t.jobs))
            if not pending or done:
                healthy = time.monotonic()
                continue
            n = workers()
            if n:
                healthy = time.monotonic()
            elif time.monotonic() - healthy > timeout:
                why = (f"the Dask scheduler {scheduler} stopped answering" if n is None else
                       f"the Dask scheduler {scheduler} has had no workers")
                raise incomplete(f"{why} for {timeout:g} s")
    finally:
        try:
            client.close(timeout=min(timeout, 5.0))
        except Exception:  # noqa: BLE001 - a dead scheduler: nothing to close
            pass
    return [out[t.task_id] for t in tasks]
