#!/usr/bin/env python3
"""Benchmark of the one closed loop: every figure is a ratio to a baseline measured in this run.

Keys (goal in brackets; issue 16):

sweep_vs_engine_limit_<controller> [>= 0.85; >= 0.15 for gain_scheduled]
    Closed-loop Monte-Carlo sweep throughput (physics steps/s; ``quadrig sweep``'s engine,
    worker processes on all cores, the `paper` gains) over bare batched stepping of the
    same plants on the same cores (``mujoco.batch`` with one model per plant, controls
    fixed at hover, ``nthread`` = cores, all steps in one call): the engine limit.
single_run_vs_bare [<= 1.5]
    One LQR run through ``simulate()`` (the ``nominal`` scenario, 10 s), cost per physics
    step, over bare ``mj_step`` of the rig.
parallel_efficiency [>= 0.85]
    LQR sweep throughput on all cores over (cores x the throughput of one worker).
speedup_vs_solve_ivp [>= 50]
    Cost per simulated second of the same LQR (sampled every 1 ms, zero-order hold)
    integrated by ``scipy.integrate.solve_ivp`` on the seed's model, at the loosest
    tolerance whose error is no larger than MuJoCo's own, over one closed-loop run.
mc1000_projected_vs_engine_limit [<= 2.5]
    A 1,000-plant x 4 paper controllers x 10 s sweep's wall time, projected from the four
    measured sweep throughputs, over the same physics steps at the engine limit
    (``raw.mc1000_projected_s`` is the projected wall time itself).
env_steps_per_s [>= 10,000]
    Steps per second of one gymnasium environment (``quadrig/Rig-v0``, nominal, 10 ms
    control period, hover actions, reset at each episode's end).
vec_env_vs_engine_limit [>= 0.6]
    The gymnasium vector environment of 64 (``quadrig_mj.vec_env``: nominal, 10 ms control
    period, hover actions, 5 s episodes autoreset, ``nthread`` = cores), physics steps/s,
    over bare batched stepping of 64 copies of the same rig on the same cores (the engine
    limit of the sweeps, for this plant). ``raw.vec_env_one_thread_vs_engine_limit``: both
    on one thread.

Each timing is the best of ``--repeat`` repetitions (the machine may be shared: the
minimum is the least disturbed). ``--json`` prints one JSON object. Sizes: ``--runs``
plants of ``--duration`` seconds per sweep (default 128 x 2 s; the whole bench took 14 and
28 minutes on 2 cores shared with a load of about 11, where bare ``mj_step`` ran 10x slower
than idle, docs/performance.md);
``--quick`` for a smoke test. Compiled kernels are loaded (or compiled, untimed) before
anything is timed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from typing import Any

# One BLAS thread: the loop's linear algebra is small (6x6 to 21x21), and idle BLAS
# threads beside the worker processes slow it (the sweep workers do the same).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import mujoco.batch  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import quadrig_controllers as qc  # noqa: E402
from quadrig_mj.plant.analytic import seed_rhs  # noqa: E402
from quadrig_mj.plant.model import load_rig  # noqa: E402
from quadrig_mj.sim.loop import simulate  # noqa: E402
from quadrig_mj.sim.scenarios import controllers_model, load_scenario  # noqa: E402
from quadrig_mj.studies import engine, sweep  # noqa: E402
from quadrig_mj.studies.tuning import controller_config  # noqa: E402

#: The gains of every benched controller: the `paper` set, as in docs/performance.md
#: (the cost of a control step depends on the gains, e.g. gain scheduling's Newton steps).
GAINS = "paper"

#: The seed's four controllers (the Monte-Carlo projection) and the PID.
PAPER = ("lqr", "gain-scheduled", "feedback-linearization", "sliding-mode")
CONTROLLERS = PAPER + ("pid",)
GOALS = {**{f"sweep_vs_engine_limit_{c.replace('-', '_')}": (">=", 0.15 if c == "gain-scheduled"
                                                                else 0.85)
            for c in CONTROLLERS},
         "single_run_vs_bare": ("<=", 1.5), "parallel_efficiency": (">=", 0.85),
         "speedup_vs_solve_ivp": (">=", 50.0), "mc1000_projected_vs_engine_limit": ("<=", 2.5),
         "env_steps_per_s": (">=", 10_000.0), "vec_env_vs_engine_limit": (">=", 0.6)}


def best(fn, repeat: int) -> float:
    """Smallest wall time [s] of ``repeat`` calls of ``fn``."""
    out = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def machine() -> dict[str, Any]:
    cpu = "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpus": engine.default_workers(), "cpu_model": cpu,
            "python": platform.python_version(), "mujoco": mujoco.__version__,
            "numpy": np.__version__}


# ------------------------------------------------------------------------ measurements

def bare_step_us(rig, steps: int, repeat: int) -> float:
    """Bare ``mj_step`` of the rig on one ``MjData`` [us per step]."""
    d = rig.make_data("hover")
    m, step = rig.model, mujoco.mj_step

    def run() -> None:
        for _ in range(steps):
            step(m, d)

    return best(run, repeat) / steps * 1e6


def batch_of_one_step_us(rig, steps: int, repeat: int) -> float:
    """One ``mujoco.batch`` simulation stepped one call per step [us per step]: why the
    loop steps a single run on its own ``MjData`` instead (docs/performance.md)."""
    b = mujoco.batch.Batch(rig.model, nsim=1, nthread=1)
    key = mujoco.mj_name2id(rig.model, mujoco.mjtObj.mjOBJ_KEY, "hover")
    b.reset(keyframe=key)

    def run() -> None:
        for _ in range(steps):
            b.step()

    return best(run, repeat) / steps * 1e6


def single_run_us(spec, repeat: int) -> float:
    """One LQR run (tuned gains) through ``simulate()`` [us per physics step]."""
    sc = spec.scenario
    rig = sc.build_rig()
    n = sc.control_steps() * sc.substeps(rig.model.opt.timestep)
    cfg = controller_config("lqr", spec, gains=GAINS)
    model = controllers_model(sc)
    return best(lambda: simulate(sc, qc.make("lqr", model, cfg), rig=rig), repeat) / n * 1e6


def env_steps_per_s(steps: int, repeat: int) -> float:
    """One gymnasium environment (nominal, 10 ms control period), hover actions [steps/s]."""
    import quadrig_mj.gym_env as ge

    env = ge.RigGymEnv("nominal", control_timestep_s=0.01)
    env.reset(seed=0)
    a = np.zeros(4)

    def run() -> None:
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    return steps / best(run, repeat)


def vec_env_steps_s(n: int, nthread: int, steps: int, repeat: int) -> float:
    """The vector environment of ``n`` (nominal, 10 ms control period), hover actions
    [physics steps/s, counting only the environments that stepped: an autoreset step does
    no physics]."""
    from quadrig_mj.vec_env import RigVectorEnv

    env = RigVectorEnv(n, nthread=nthread)
    env.reset(seed=0)
    a = np.zeros((n, 4))
    sub = env.tasks[0].scenario.substeps(env.tasks[0].rig.model.opt.timestep)
    done = np.zeros(n, dtype=bool)
    stepped = [0]

    def run() -> None:
        nonlocal done
        for _ in range(steps):
            stepped[0] += n - int(done.sum())
            _, _, term, trunc, _ = env.step(a)
            done = term | trunc

    run()  # warm: every environment through one autoreset
    best_rate = 0.0
    for _ in range(repeat):
        stepped[0] = 0
        t0 = time.perf_counter()
        run()
        best_rate = max(best_rate, stepped[0] * sub / (time.perf_counter() - t0))
    env.close()
    return best_rate


def plants_of(jobs: list[sweep.Job]) -> list[Any]:
    """The compiled plants the workers draw for ``jobs`` (drawn here the same way)."""
    w = engine._worker()
    return [w.plant(j)[1] for j in jobs]


def engine_limit_steps_s(rigs: list[Any], threads: int, nstep: int, repeat: int) -> float:
    """Bare batched stepping of these plants, controls fixed at hover [sim-steps/s]."""
    b = mujoco.batch.Batch(rigs[0].model, nsim=len(rigs), nthread=threads)
    b.set_models([r.model for r in rigs])
    key = mujoco.mj_name2id(rigs[0].model, mujoco.mjtObj.mjOBJ_KEY, "hover")
    b.reset(keyframe=key)
    b.step(nstep=10)
    return len(rigs) * nstep / best(lambda: b.step(nstep=nstep), repeat)


def sweep_steps_s(jobs: list[sweep.Job], workers: int, repeat: int) -> float:
    """Closed-loop sweep throughput [physics steps/s] (warm pool, plants compiled)."""
    sweep.run_sweep(jobs, workers=workers, progress=False)  # compile the plants in the workers
    rate = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        table = sweep.run_sweep(jobs, workers=workers, progress=False)
        dt = time.perf_counter() - t0
        rate = max(rate, sum(r["physics_steps"] for r in table.rows) / dt)
    return rate


def sampled_ivp(rhs, x0: np.ndarray, ctrl, n: int, dt: float, method: str, rtol: float,
                atol: float) -> np.ndarray:
    """The sampled-data loop a user would write: controller every dt, solve_ivp in between."""
    x = np.array(x0, dtype=float)
    om = np.full(4, ctrl.model.omega_hover)
    out = np.empty((n + 1, 6))
    out[0] = x
    ctrl.reset(1)
    for k in range(n):
        om = ctrl.update(k * dt, x[None], om[None]).omega[0]
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, method=method, rtol=rtol, atol=atol,
                        args=(om,))
        x = sol.y[:, -1]
        out[k + 1] = x
    return out


def ivp_comparison(spec, duration: float, repeat: int) -> dict[str, Any]:
    """solve_ivp vs MuJoCo per simulated second, each at its own error level (see module)."""
    sc = dataclasses.replace(spec.scenario, duration_s=duration)
    rig = sc.build_rig()
    model = controllers_model(sc)
    cfg = controller_config("lqr", spec, gains=GAINS)
    dt, n = sc.control_period_s, sc.control_steps()
    x0 = np.concatenate([sc.initial_angles_rad, sc.initial_rates_rad_s])
    # MuJoCo's discretization error: the 1 ms run against the same closed loop at 1/20 step.
    coarse = simulate(sc, qc.make("lqr", model, cfg), rig=rig)
    fine = simulate(dataclasses.replace(sc, timestep_s=rig.model.opt.timestep / 20),
                    qc.make("lqr", model, cfg))
    mj_err = float(np.max(np.abs(coarse.x[:, :3] - fine.x[:, :3])))
    mj_s = best(lambda: simulate(sc, qc.make("lqr", model, cfg), rig=rig), repeat) / duration

    def rhs(t, x, om):
        return seed_rhs(model, x, om)

    ref = sampled_ivp(rhs, x0, qc.make("lqr", model, cfg), n, dt, "DOP853", 1e-12, 1e-14)
    out: dict[str, Any] = {"mujoco_error_rad": mj_err, "mujoco_s_per_sim_s": mj_s,
                           "horizon_s": duration}
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
        xs = sampled_ivp(rhs, x0, qc.make("lqr", model, cfg), n, dt, "RK45", rtol, rtol * 1e-3)
        err = float(np.max(np.abs(xs[:, :3] - ref[:, :3])))
        if err <= mj_err:
            t = best(lambda: sampled_ivp(rhs, x0, qc.make("lqr", model, cfg), n, dt, "RK45",
                                         rtol, rtol * 1e-3), repeat)
            out.update(matched=True, rtol=rtol, error_rad=err, ivp_s_per_sim_s=t / duration,
                       speedup=t / duration / mj_s)
            return out
    out["matched"] = False
    return out


# ------------------------------------------------------------------------ main

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=2, help="repetitions per timing (best kept)")
    ap.add_argument("--runs", type=int, default=128, help="Monte-Carlo plants per sweep")
    ap.add_argument("--duration", type=float, default=2.0, help="sweep run length [s]")
    ap.add_argument("--ivp-duration", type=float, default=1.0,
                    help="horizon of the solve_ivp comparison [s]")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeat, args.runs, args.duration, args.ivp_duration = 1, 8, 0.2, 0.1
    if args.repeat < 1 or args.runs < 1 or not (args.duration > 0 and args.ivp_duration > 0):
        print("bench: --repeat and --runs must be >= 1 and durations > 0", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    cores = engine.default_workers()
    spec = load_scenario("nominal")
    rig = load_rig()
    raw: dict[str, Any] = {"machine": machine(), "cores": cores, "sweep_runs": args.runs,
                           "sweep_run_duration_s": args.duration, "repeat": args.repeat,
                           "load_average_before": os.getloadavg()[0]}
    # load (or compile, untimed) the kernels: the main process's, then every controller's
    warm = dataclasses.replace(spec.scenario, duration_s=0.01)
    for name in CONTROLLERS:
        simulate(warm, qc.make(name, controllers_model(warm),
                               controller_config(name, spec, gains=GAINS)))
    bare = raw["bare_mj_step_us"] = bare_step_us(rig, 20000 if not args.quick else 2000,
                                                 args.repeat)
    raw["batch_of_one_us_per_step"] = batch_of_one_step_us(
        rig, 20000 if not args.quick else 2000, args.repeat)
    raw["single_run_us_per_step"] = single_run_us(spec, args.repeat)

    sc = dataclasses.replace(spec.scenario, name="bench", duration_s=args.duration)
    steps = sc.control_steps()
    # The same plants for every controller (common random numbers) and for the limit.
    plant_jobs = sweep.monte_carlo_jobs(["lqr"], args.runs, 1, sc)
    rigs = plants_of(plant_jobs)
    limit = raw["engine_limit_steps_s"] = engine_limit_steps_s(rigs, cores, min(steps, 1000),
                                                               args.repeat)
    raw["engine_limit_one_thread_steps_s"] = engine_limit_steps_s(rigs, 1, min(steps, 1000),
                                                                  args.repeat)
    ratios: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    rates: dict[str, float] = {}
    for name in CONTROLLERS:
        cfg = controller_config(name, spec, gains=GAINS)
        jobs = sweep.monte_carlo_jobs([name], args.runs, 1, sc, configs={name: cfg})
        rate = rates[name] = sweep_steps_s(jobs, cores, args.repeat)
        raw[f"sweep_{name}_steps_s"] = rate
        ratios[f"sweep_vs_engine_limit_{name.replace('-', '_')}"] = rate / limit
    lqr_jobs = sweep.monte_carlo_jobs(["lqr"], args.runs, 1, sc,
                                      configs={"lqr": controller_config("lqr", spec, gains=GAINS)})
    one = raw["sweep_lqr_one_worker_steps_s"] = sweep_steps_s(lqr_jobs, 1, args.repeat)
    ratios["single_run_vs_bare"] = raw["single_run_us_per_step"] / bare
    mc_steps = 1000 * 10.0 * 1000  # 1,000 plants x 10 s at 1 kHz, per controller
    mc_s = raw["mc1000_projected_s"] = sum(mc_steps / rates[c] for c in PAPER)
    ratios["mc1000_projected_vs_engine_limit"] = mc_s / (len(PAPER) * mc_steps / limit)
    ratios["parallel_efficiency"] = rates["lqr"] / (cores * one)
    ivp = raw["solve_ivp"] = ivp_comparison(spec, args.ivp_duration, args.repeat)
    ratios["speedup_vs_solve_ivp"] = ivp.get("speedup")
    if ivp.get("speedup") is None:
        reasons["speedup_vs_solve_ivp"] = "no solve_ivp tolerance matched MuJoCo's error"
    ratios["env_steps_per_s"] = env_steps_per_s(200 if args.quick else 3000, args.repeat)
    vec_n, vec_steps = (8, 50) if args.quick else (64, 600)
    vec_limit = raw["vec_env_engine_limit_steps_s"] = engine_limit_steps_s(
        [rig] * vec_n, cores, 100 if args.quick else 1000, args.repeat)
    vec = raw["vec_env_steps_s"] = vec_env_steps_s(vec_n, cores, vec_steps, args.repeat)
    ratios["vec_env_vs_engine_limit"] = vec / vec_limit
    raw["vec_env_one_thread_vs_engine_limit"] = (
        vec_env_steps_s(vec_n, 1, vec_steps, args.repeat)
        / engine_limit_steps_s([rig] * vec_n, 1, 100 if args.quick else 1000, args.repeat))
    engine.shutdown_pool()
    goals = {}
    for k, (op, g) in GOALS.items():
        v = ratios[k]
        goals[k] = {"goal": f"{op} {g}", "met": (v is not None and (v <= g if op == "<=" else
                                                                      v >= g))}
    raw["load_average_after"] = os.getloadavg()[0]  # others' work on the machine, if any
    raw["bench_wall_s"] = time.perf_counter() - t_start
    result = {**ratios, "goals": goals, "reasons": reasons, "raw": raw}
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        print(f"machine: {raw['machine']['cpus']} x {raw['machine']['cpu_model']}")
        for k, v in ratios.items():
            g = goals.get(k)
            mark = "" if g is None else f"  (goal {g['goal']}: {'met' if g['met'] else 'MISSED'})"
            why = f"  ({reasons[k]})" if k in reasons else ""
            print(f"{k:45s} {v if v is None else f'{v:.3f}'}{mark}{why}")
        print(json.dumps(raw, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
