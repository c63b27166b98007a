#!/usr/bin/env python3
"""Benchmark of the sweep engine: every figure is a ratio to a baseline measured in this run.

Ratios (goal in brackets):

closed_loop_vs_bare [<= 1.5]
    One closed-loop LQR run (the package's ``lqr`` on the ``nominal`` scenario, one control
    step per 1 ms physics step), cost per physics step, over bare ``mj_step`` of the rig.
sweep_vs_engine_limit [>= 0.6]
    Throughput of a Monte-Carlo LQR sweep on all cores, physics steps/s, over the engine's
    limit here: open-loop ``mujoco.rollout`` of the rig on all threads.
parallel_efficiency [>= 0.8]
    Sweep throughput on all cores over (cores x throughput on one worker).
speedup_vs_solve_ivp [>= 10]
    Cost per simulated second of the same LQR (sampled every 1 ms, zero-order hold)
    integrated by ``scipy.integrate.solve_ivp`` on the analytic model, at the loosest
    tolerance whose error is no larger than MuJoCo's own, over the closed loop of one run.

Every timing is the best of ``--repeat`` repetitions (the machine is shared; the minimum is
the least disturbed). ``--json`` prints one JSON object with the ratios and the raw numbers.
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

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.integrate import solve_ivp

import quadrig_controllers as qc
from quadrig_controllers.lqr import LQRController
from quadrig_mj.studies import sweep
from quadrig_mj.plant.analytic import ExactModel, seed_rhs
from quadrig_mj.plant.model import load_rig
from quadrig_mj.sim.loop import Scenario, simulate

GOALS = {"closed_loop_vs_bare": ("<=", 1.5), "sweep_vs_engine_limit": (">=", 0.6),
         "parallel_efficiency": (">=", 0.8), "speedup_vs_solve_ivp": (">=", 10.0)}


class VectorizedLQR(LQRController):
    """The package's LQR with the engine's batch interface: the same law, one matrix product.

    Defined here, not in the package, to show what a vectorized controller buys; the
    benchmark checks that its sweep gives the same ITSE as the unmodified controller.
    """

    def reset_batch(self, n: int) -> None:
        self.n = n

    def update_batch(self, t: float, x: np.ndarray, omega: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        wish = self.omega_ss - x @ self.gain.T
        m = self.model
        out = np.clip(wish, m.omega_min, m.omega_max)
        return out, np.any(out != wish, axis=1)


def vectorized_factory(name: str, model: Any, config: Any) -> Any:
    """Factory for worker processes: the vectorized LQR, else the package's controllers."""
    if name == "lqr":
        return VectorizedLQR(model, dict(config))
    return qc.make(name, model, dict(config))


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
    return {"cpus": sweep.default_workers(), "cpu_model": cpu, "python": platform.python_version(),
            "mujoco": mujoco.__version__, "numpy": np.__version__}


# ------------------------------------------------------------------------ measurements

def bare_step_us(rig, steps: int, repeat: int) -> float:
    d = rig.make_data("hover")
    m, step = rig.model, mujoco.mj_step

    def run() -> None:
        for _ in range(steps):
            step(m, d)

    return best(run, repeat) / steps * 1e6


def closed_loop_us(sc: Scenario, repeat: int) -> dict[str, float]:
    """Per physics step: the engine's single-run path and simulate(), with the real LQR."""
    model = sweep.controllers_model(sc)
    n = sc.control_steps() * sc.substeps(load_rig(sc.model_path).model.opt.timestep)
    job = sweep.Job(0, "lqr", sc)
    sweep.run_batch([job])  # compile and cache the plant outside the timing
    engine = best(lambda: sweep.run_batch([job]), repeat) / n * 1e6
    rig = sc.build_rig()
    sim = best(lambda: simulate(sc, qc.make("lqr", model, {}), rig=rig), repeat) / n * 1e6
    ctrl = qc.make("lqr", model, {})
    x, om = np.array([[0.5, 0.3, -0.2, 0.0, 0.0, 0.0]]), np.full((1, 4), model.omega_hover)
    k = 5000

    def updates() -> None:
        for i in range(k):
            ctrl.update(i * 1e-3, x, om)

    upd = best(updates, repeat) / k * 1e6
    return {"engine_single_run_us_per_step": engine, "simulate_us_per_step": sim,
            "lqr_update_us": upd}


def engine_limit_steps_s(rig, threads: int, batch: int, steps: int, repeat: int) -> float:
    """Open-loop rollout of the rig at hover commands on ``threads`` threads [steps/s]."""
    m = rig.model
    d0 = rig.make_data("hover")
    s0 = np.empty(mujoco.mj_stateSize(m, sweep.STATE_SPEC))
    mujoco.mj_getState(m, d0, s0, sweep.STATE_SPEC)
    init = np.tile(s0, (batch, 1))
    ctrl = np.tile(d0.ctrl, (batch, steps, 1))
    state = np.empty((batch, steps, len(s0)))
    with mj_rollout.Rollout(nthread=threads) as r:
        datas = [mujoco.MjData(m) for _ in range(max(1, threads))]
        r.rollout(m, datas, init, ctrl, state=state)
        t = best(lambda: r.rollout(m, datas, init, ctrl, state=state), repeat)
    return batch * steps / t


def sampled_ivp(rhs, x0: np.ndarray, ctrl, n: int, dt: float, method: str, rtol: float,
                atol: float) -> np.ndarray:
    """The sampled-data loop a user would write: controller every dt, solve_ivp in between."""
    x = np.array(x0, dtype=float)
    om = np.full(4, ctrl.model.omega_hover)
    out = np.empty((n + 1, 6))
    out[0] = x
    ctrl.reset(1)
    lo, hi = ctrl.model.omega_min, ctrl.model.omega_max
    for k in range(n):
        om = np.clip(ctrl.update(k * dt, x[None], om[None]).omega[0], lo, hi)
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, method=method, rtol=rtol, atol=atol,
                        args=(om,))
        x = sol.y[:, -1]
        out[k + 1] = x
    return out


def ivp_comparison(sc: Scenario, repeat: int) -> dict[str, Any]:
    """solve_ivp vs MuJoCo per simulated second, each at its own error level (see module)."""
    rig = sc.build_rig()
    model = sweep.controllers_model(sc)
    dt = sc.control_period_s
    n = sc.control_steps()
    x0 = np.concatenate([sc.initial_angles_rad, sc.initial_rates_rad_s])
    # MuJoCo's discretization error: the 1 ms run against the same closed loop at 1/20 step.
    coarse = simulate(sc, qc.make("lqr", model, {}), rig=rig)
    fine_sc = dataclasses.replace(sc, timestep_s=rig.model.opt.timestep / 20)
    fine = simulate(fine_sc, qc.make("lqr", model, {}))
    mj_err = float(np.max(np.abs(coarse.x[:, :3] - fine.x[:, :3])))
    job = sweep.Job(0, "lqr", sc)
    sweep.run_batch([job])
    mj_s = best(lambda: sweep.run_batch([job]), repeat) / sc.duration_s
    exact = ExactModel(rig.params)
    models = {
        "seed_rhs": lambda t, x, om: seed_rhs(model, x, om),
        "exact": lambda t, x, om: np.concatenate([x[3:], exact.locked_accel(x, om)]),
    }
    out: dict[str, Any] = {"mujoco_error_rad": mj_err, "mujoco_s_per_sim_s": mj_s,
                           "horizon_s": sc.duration_s}
    for name, rhs in models.items():
        ctrl = qc.make("lqr", model, {})
        ref = sampled_ivp(rhs, x0, ctrl, n, dt, "DOP853", 1e-12, 1e-14)
        chosen = None
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
            xs = sampled_ivp(rhs, x0, ctrl, n, dt, "RK45", rtol, rtol * 1e-3)
            err = float(np.max(np.abs(xs[:, :3] - ref[:, :3])))
            if err <= mj_err:
                chosen = (rtol, err)
                break
        if chosen is None:
            out[name] = {"matched": False}
            continue
        rtol, err = chosen
        t = best(lambda: sampled_ivp(rhs, x0, ctrl, n, dt, "RK45", rtol, rtol * 1e-3),
                 max(1, repeat - 1))
        out[name] = {"matched": True, "rtol": rtol, "atol": rtol * 1e-3, "error_rad": err,
                     "s_per_sim_s": t / sc.duration_s,
                     "speedup": t / sc.duration_s / mj_s}
    return out


def scaling(repeat: int, plot: str | None) -> dict[str, Any]:
    """Sweep wall time against run length and against the number of runs (all cores,
    the package's LQR, warm pool): linear growth shows as a constant time per step."""
    cores = sweep.default_workers()
    base = dataclasses.replace(Scenario(), name="nominal")
    sweep.run_sweep(sweep.monte_carlo_jobs(["lqr"], cores, 0, base)[:cores], workers=cores,
                    progress=False)

    def measure(n: int, duration: float) -> dict[str, float]:
        jobs = sweep.monte_carlo_jobs(["lqr"], n, 0, dataclasses.replace(base,
                                                                          duration_s=duration))
        sweep.run_sweep(jobs, workers=cores, progress=False)  # plants compiled in the workers
        t = best(lambda: sweep.run_sweep(jobs, workers=cores, progress=False), repeat)
        steps = n * round(duration / 1e-3)
        return {"runs": n, "duration_s": duration, "physics_steps": steps, "wall_s": t,
                "us_per_step": t / steps * 1e6}

    out = {"cores": cores,
           "by_duration": [measure(64, d) for d in (0.5, 1.0, 2.0, 4.0)],
           "by_runs": [measure(n, 1.0) for n in (16, 32, 64, 128, 256)]}
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
        for ax, key, xkey, xlabel in ((axes[0], "by_duration", "duration_s",
                                       "run length [s] (64 runs)"),
                                      (axes[1], "by_runs", "runs", "runs (1 s each)")):
            xs = np.array([r[xkey] for r in out[key]], dtype=float)
            ys = np.array([r["wall_s"] for r in out[key]])
            slope, icpt = np.polyfit(xs, ys, 1)
            ax.plot(xs, ys, "o", label="measured")
            sign = "+" if icpt >= 0 else "-"
            ax.plot(xs, slope * xs + icpt, "-",
                    label=f"linear fit: {slope:.3g} s per unit {sign} {abs(icpt):.2g} s")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("sweep wall time [s]")
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.suptitle(f"quadrig sweep cost, LQR, {cores} worker processes")
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        plt.close(fig)
    return out


def batching(repeat: int) -> dict[str, Any]:
    """Cost per run-step of one batch against its size, in this process (1 s runs on
    distinct random plants), next to bare ``mj_step``: where batched stepping pays."""
    rig = load_rig()
    sc = dataclasses.replace(Scenario(), name="nominal", duration_s=1.0)
    out: dict[str, Any] = {"bare_mj_step_us": bare_step_us(rig, 20000, repeat), "batches": []}
    for b in (1, 2, 4, 8, 16, 32, 64):
        row: dict[str, Any] = {"runs": b}
        for label, fac in (("vectorized_lqr", vectorized_factory),
                           ("per_run_lqr", sweep.default_factory)):
            jobs = sweep.monte_carlo_jobs(["lqr"], b, 0, sc)
            sweep.run_batch(jobs, fac)
            t = best(lambda: sweep.run_batch(jobs, fac), repeat)
            row[f"{label}_us_per_run_step"] = t / (b * 1000) * 1e6
        out["batches"].append(row)
    return out


# ------------------------------------------------------------------------ main

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions per timing (best kept)")
    ap.add_argument("--runs", type=int, default=512,
                    help="Monte-Carlo runs of the sweep measurements")
    ap.add_argument("--sweep-duration", type=float, default=10.0,
                    help="run length in the sweep measurements [s] (the nominal horizon)")
    ap.add_argument("--duration", type=float, default=10.0,
                    help="length of the single closed-loop run [s]")
    ap.add_argument("--ivp-duration", type=float, default=2.0,
                    help="horizon of the solve_ivp comparison [s]")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    ap.add_argument("--scaling", action="store_true",
                    help="instead: sweep cost vs run length and vs number of runs (JSON)")
    ap.add_argument("--plot", default=None, help="with --scaling: write this PNG")
    ap.add_argument("--batching", action="store_true",
                    help="instead: cost per run-step against the batch size (JSON)")
    args = ap.parse_args(argv)
    if args.batching:
        print(json.dumps(batching(args.repeat), indent=2))
        return 0
    if args.scaling:
        print(json.dumps(scaling(args.repeat, args.plot), indent=2))
        return 0
    if args.quick:
        args.repeat, args.runs, args.duration, args.ivp_duration = 2, 8, 0.5, 0.2
        args.sweep_duration = 0.2
    for name in ("repeat", "runs"):
        if getattr(args, name) < 1:
            print(f"bench: --{name} must be >= 1", file=sys.stderr)
            return 2
    if not (args.duration > 0 and args.ivp_duration > 0 and args.sweep_duration > 0):
        print("bench: durations must be > 0", file=sys.stderr)
        return 2

    cores = sweep.default_workers()
    rig = load_rig()
    sc = dataclasses.replace(Scenario(), name="nominal", duration_s=args.duration)
    raw: dict[str, Any] = {"machine": machine(), "cores": cores, "run_duration_s": args.duration,
                           "sweep_runs": args.runs, "repeat": args.repeat,
                           "load_average_before": os.getloadavg()[0]}

    bare = bare_step_us(rig, 20000 if not args.quick else 2000, args.repeat)
    raw["bare_mj_step_us"] = bare
    cl = closed_loop_us(sc, args.repeat)
    raw.update(cl)

    sweep_sc = dataclasses.replace(sc, duration_s=args.sweep_duration)

    def make_jobs(seed: int) -> list[sweep.Job]:
        return sweep.monte_carlo_jobs(["lqr"], args.runs, seed, sweep_sc)

    tasks = sweep.plan_tasks(make_jobs(1))
    raw.update(sweep_run_duration_s=args.sweep_duration, sweep_tasks=len(tasks),
               sweep_batch_runs=max(len(t.jobs) for t in tasks))
    sweep.run_sweep(make_jobs(0)[:cores], workers=cores, progress=False)  # start the pool
    # Repetitions interleave every variant (a burst of other work on the shared machine then
    # hits all of them alike); each keeps its best. Every repetition is a fresh Monte-Carlo
    # sweep (master seed 1, 2, ...: new plants, each compiled once as in real use).
    nstep = 1000 if not args.quick else 100
    variants = [(label, fac, w) for label, fac in (("vectorized_lqr", vectorized_factory),
                                                   ("per_run_lqr", sweep.default_factory))
                for w in (cores, 1)]
    rates: dict[str, float] = {}
    out: dict[str, sweep.SweepTable] = {}
    for rep in range(args.repeat):
        for key, threads, batch in (("engine_limit_steps_s", cores, 64 * cores),
                                    ("engine_limit_one_thread_steps_s", 0, 64)):
            rates[key] = max(rates.get(key, 0.0),
                             engine_limit_steps_s(rig, threads, batch, nstep, 1))
        jobs = make_jobs(rep + 1)
        for label, fac, w in variants:
            t0 = time.perf_counter()
            table = sweep.run_sweep(jobs, workers=w, factory=fac, progress=False)
            rate = sum(r["physics_steps"] for r in table.rows) / (time.perf_counter() - t0)
            key = f"sweep_{label}_{'all_cores' if w == cores else 'one_worker'}"
            out.setdefault(key, table)
            rates[f"{key}_steps_s"] = max(rates.get(f"{key}_steps_s", 0.0), rate)
    raw.update(rates)
    limit = raw["engine_limit_steps_s"]
    itse_diff = max(abs(a["itse"] - b["itse"]) / abs(b["itse"]) for a, b in
                    zip(out["sweep_vectorized_lqr_all_cores"].rows,
                        out["sweep_per_run_lqr_all_cores"].rows))
    raw["vectorized_vs_per_run_max_itse_rel_diff"] = itse_diff
    vec_all = raw["sweep_vectorized_lqr_all_cores_steps_s"]
    vec_one = raw["sweep_vectorized_lqr_one_worker_steps_s"]
    per_all = raw["sweep_per_run_lqr_all_cores_steps_s"]
    per_one = raw["sweep_per_run_lqr_one_worker_steps_s"]

    ivp_sc = dataclasses.replace(sc, duration_s=args.ivp_duration)
    ivp = ivp_comparison(ivp_sc, args.repeat)
    raw["solve_ivp"] = ivp

    ratios = {
        "closed_loop_vs_bare": cl["engine_single_run_us_per_step"] / bare,
        "closed_loop_simulate_vs_bare": cl["simulate_us_per_step"] / bare,
        "closed_loop_floor_vs_bare": (bare + cl["lqr_update_us"]) / bare,
        "sweep_vs_engine_limit": vec_all / limit,
        "sweep_vs_engine_limit_per_run_controller": per_all / limit,
        "parallel_efficiency": vec_all / (cores * vec_one),
        "parallel_efficiency_per_run_controller": per_all / (cores * per_one),
        "speedup_vs_solve_ivp": (ivp["seed_rhs"]["speedup"] if ivp["seed_rhs"].get("matched")
                                 else None),
        "speedup_vs_solve_ivp_exact_model": (ivp["exact"]["speedup"]
                                             if ivp["exact"].get("matched") else None),
    }
    goals = {}
    for k, (op, g) in GOALS.items():
        v = ratios[k]
        goals[k] = {"goal": f"{op} {g}", "met": (v is not None and (v <= g if op == "<=" else
                                                                      v >= g))}
    raw["load_average_after"] = os.getloadavg()[0]  # others' work on the machine, if any
    result = {"ratios": ratios, "goals": goals, "raw": raw}
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        print(f"machine: {raw['machine']['cpus']} x {raw['machine']['cpu_model']}")
        for k, v in ratios.items():
            g = goals.get(k)
            mark = "" if g is None else f"  (goal {g['goal']}: {'met' if g['met'] else 'MISSED'})"
            print(f"{k:45s} {v if v is None else f'{v:.3f}'}{mark}")
        print(json.dumps(raw, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
