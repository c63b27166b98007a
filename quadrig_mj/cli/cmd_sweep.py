"""``quadrig sweep``: Monte-Carlo robustness of the controllers over random plants.

Each of N plants multiplies the scenario's plant by six independent log-normal factors,
``k = exp(sigma z)`` with ``z ~ N(0, 1)``, on Ix, Iy, Iz (assembly inertias), Jp
(propeller spin inertia), b (thrust) and d (drag torque coefficient); ``--spread`` is
sigma (default 0.1: 95 % of the factors within [0.82, 1.22]). Draws that make a body's
inertia unphysical are redrawn (docs/model.md, "Perturbed plants"; the same plants in
Python: ``quadrig_mj.api.perturb``). Plant i is drawn from child i of
the ``--seed`` (numpy SeedSequence), and every controller sees the same N plants. The
controllers keep the nominal model and the gains of ``--gains`` (default ``robust``; a
controller the set has no entry for runs on its defaults, and the sweep says so).

A run fails if it does not end with status ok or its final attitude error exceeds
0.01 rad. Per controller the command prints the failures and the median and 95th
percentile of the ITSE over the runs that completed their horizon, and writes
``runs.csv`` (one row per run), ``summary.csv`` and ``itse.png`` into ``--out-dir``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="Monte-Carlo robustness of the controllers over random "
                       "plant perturbations", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    from quadrig_mj.cli.names import controllers_help, scenarios_help

    p.add_argument("--controllers", default="all", metavar="LIST",
                   help=f"comma-separated controllers ({controllers_help()}), or 'all' "
                   "(default: every registered one)")
    p.add_argument("--n", type=int, default=100, help="random plants (default 100)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--spread", type=float, default=0.1,
                   help="sigma of each log factor (default 0.1)")
    p.add_argument("--scenario", default="nominal",
                   help=f"base scenario: {scenarios_help()} (default nominal)")
    p.add_argument("--duration", type=float, default=None,
                   help="run length [s] (default: the scenario's)")
    from quadrig_mj.cli.names import add_rig_argument
    add_rig_argument(p)
    from quadrig_mj.cli.gains import add_gains_argument
    add_gains_argument(p)
    from quadrig_mj.cli.overrides import add_set_argument
    add_set_argument(p)
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead")
    p.add_argument("--out-dir", type=Path, default=Path("sweep"),
                   help="output directory (default ./sweep)")
    from quadrig_mj.progress import add_progress_argument
    add_progress_argument(p)
    p.set_defaults(func=run)


def controller_list(text: str, option: str = "--controllers", kind: str | None = None
                    ) -> list[str]:
    """Controller names from a comma-separated ``LIST`` (or ``all``: every registered one
    that runs on a rig of input kind ``kind``, default rotor speed); each is checked
    against the registry (``module:Class`` references are imported)."""
    import quadrig_controllers as qc

    if text == "all":
        return list(qc.names_for(kind) if kind is not None else qc.names_for())
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise QuadrigError(f"{option} {text!r} names no controller")
    for n in names:
        try:
            qc.resolve(n)
        except QuadrigError as e:
            raise QuadrigError(f"{option}: {e}") from None
    if len(set(names)) != len(names):
        raise QuadrigError(f"--controllers {text!r} names a controller twice")
    return names


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.studies import sweep
    from quadrig_mj.studies.engine import SweepIncomplete
    from quadrig_mj.api import controller_config, gain_set, load_scenario
    from quadrig_mj.progress import from_args

    from quadrig_mj import limits

    limits.check_count("--n", args.n, limits.MAX_SWEEP_PLANTS)
    if args.seed < 0:
        raise QuadrigError(f"--seed {args.seed} must be >= 0")
    if not (math.isfinite(args.spread) and 0 <= args.spread <= 1):
        raise QuadrigError(f"--spread {args.spread!r} must be in [0, 1]")
    if args.workers is not None:
        limits.check_count("--workers", args.workers, limits.MAX_WORKERS)
    if args.duration is not None:
        limits.check_duration("--duration", args.duration)
    if args.scheduler:
        from quadrig_mj.studies.engine import check_scheduler_address, quiet_dask_logging

        check_scheduler_address(args.scheduler)
        quiet_dask_logging()
    gains = gain_set(args.gains)
    spec = load_scenario(args.scenario, duration_s=args.duration, rig=args.rig)
    names = controller_list(args.controllers, kind=spec.scenario.input_kind)
    from quadrig_mj.api import controllers_model
    from quadrig_mj.cli import overrides

    sets = overrides.overrides(args.set, names)
    configs = {n: controller_config(n, spec, sets[n], gains=gains) for n in names}
    for n in names:
        overrides.check(n, controllers_model(spec.scenario), configs[n], sets[n])
    jobs = sweep.monte_carlo_jobs(names, args.n, args.seed, spec.scenario,
                                  sweep.PlantSpread.for_scenario(args.spread, spec.scenario),
                                  configs)
    from quadrig_mj.cli.recording import check_writable_dir

    check_writable_dir(args.out_dir, "--out-dir")  # before the runs, not after
    nw = args.workers or sweep.default_workers()
    where = args.scheduler or f"{nw} worker process{'es' if nw != 1 else ''}"
    print(f"sweep: {len(names)} controllers x {args.n} plants (sigma {args.spread:g}, seed "
          f"{args.seed}) on {spec.name}, {spec.scenario.duration_s:g} s each, {where}",
          file=sys.stderr)
    for n in names:
        print(f"  {n}: gains {gains.source(n, spec)}"
              + (f" + --set {overrides.describe(sets[n])}" if sets[n] else ""), file=sys.stderr)
    t0 = time.perf_counter()
    try:
        table = sweep.run_sweep(jobs, workers=args.workers, scheduler=args.scheduler,
                                progress=from_args(args))
    except SweepIncomplete as e:  # the cluster failed: keep the runs that finished
        if not e.table.rows:
            raise
        kept = e.table.write_csv(args.out_dir / "runs.incomplete.csv")
        raise QuadrigError(f"{e} (kept in {kept})") from None
    wall = time.perf_counter() - t0
    out = args.out_dir
    runs_csv = table.write_csv(out / "runs.csv")
    summary = sweep.summarize(table)
    sweep.SweepTable(summary).write_csv(out / "summary.csv")
    png = sweep.plot_summary(table, out / "itse.png", title=(
        f"ITSE over {args.n} random plants (sigma {args.spread:g}, seed {args.seed})"))
    steps = sum(r["physics_steps"] for r in table.rows)
    print(f"{'controller':24s} {'runs':>5s} {'failures':>8s} {'ITSE median':>12s} "
          f"{'ITSE p95':>12s}  [rad^2 s^2]")
    for s in summary:
        print(f"{s['controller']:24s} {s['runs']:5d} {s['failures']:8d} "
              f"{_itse(s['itse_median']):>12s} {_itse(s['itse_p95']):>12s}")
    print(f"wrote {runs_csv}, {out / 'summary.csv'}, {png} ({len(table.rows)} runs, "
          f"{rate(steps / wall if wall > 0 else math.inf)}, {wall:.1f} s wall)")
    return 0


def rate(steps_per_s: float) -> str:
    """A physics-step rate in the unit that reads best (steps/s, k steps/s, M steps/s)."""
    if not math.isfinite(steps_per_s):
        return "too fast to time"
    for scale, unit in ((1e6, "M"), (1e3, "k")):
        if steps_per_s >= scale:
            return f"{steps_per_s / scale:.3g} {unit} physics steps/s"
    return f"{steps_per_s:.3g} physics steps/s"


def _itse(v: float) -> str:
    """An ITSE for the table: the number, or "-" where no run completed its horizon."""
    return f"{v:.6g}" if math.isfinite(v) else "-"
