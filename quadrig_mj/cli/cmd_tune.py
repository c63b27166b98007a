"""``quadrig tune CONTROLLER``: search the controller's parameters for minimum ITSE
(``--objective itse``, the seed's: one run of ``nominal``) or for robustness
(``--objective robust``: least 90th-percentile ITSE over a seeded design set of plants,
starts, sensors and faults with no failed run, by CMA-ES, validated on a separate set;
``quadrig_mj.studies.robust``).

Deterministic (grid, then compass search; ``quadrig_mj.studies.tuning``) on the ``nominal``
scenario by default, under the rotor limits. Writes the result into ``./tuned.toml`` (or
``--out FILE``; other controllers' entries already in that file are kept), a gains file
that every command that runs a controller takes as ``--gains FILE``; with the default
settings it reproduces the entry of the shipped ``paper`` set
(``controllers/gains/paper.toml``) exactly (``--out controllers/gains/paper.toml`` in a
checkout replaces it). ``--check`` compares with ``--out FILE`` (default: the ``paper``
set) instead of writing and exits 1 on a difference.

A robust tuning whose best candidate still fails runs of the design set is *infeasible*:
the command says so, lists the failed cases and writes nothing for that controller (exit
1) unless ``--allow-infeasible`` is given; then the entry has ``feasible = false`` and the
file's header says it is infeasible. Only the shipped ``controllers/gains/robust.toml``
calls itself the ``robust`` set; a file written with ``--out`` says it is a user's tuning.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from quadrig_mj.progress import bar as progress_bar, from_args

#: Where ``quadrig tune`` writes without ``--out``: the current directory.
DEFAULT_OUT = Path("tuned.toml")


def register(sub: argparse._SubParsersAction) -> None:
    from quadrig_mj.cli.names import controllers_help

    p = sub.add_parser("tune", help="tune a controller for minimum ITSE, write "
                       "./tuned.toml (or --out)", description=__doc__)
    p.add_argument("controller", metavar="CONTROLLER",
                   help=f"controller: {controllers_help()}; or all (every registered one)")
    p.add_argument("--scenario", default=None,
                   help="tuning scenario (default nominal, the seed's)")
    from quadrig_mj.cli.names import add_rig_argument
    add_rig_argument(p)
    p.add_argument("--max-evaluations", type=int, default=None, metavar="N",
                   help="run budget (default: per controller, tuning.DEFAULT_SETTINGS)")
    p.add_argument("--grid-points", type=int, default=None, metavar="G",
                   help="coarse grid points per parameter")
    p.add_argument("--quick", action="store_true",
                   help="a first look in about a minute on 2 cores (LQR; docs/robust-"
                   "tuning.md): itse: 12 runs of at most 5 s, checks from two corners; "
                   "robust: 2 generations of 4 on 5 design runs of 5 s; explicit options "
                   "still win. Not the shipped settings: --check does not go with it")
    p.add_argument("--no-regulation-checks", action="store_true",
                   help="do not require regulation from the tilt-range corners (quick tries)")
    p.add_argument("--out", type=Path, default=None,
                   help="tuned-gains file to write (default ./tuned.toml); with --check, "
                   "the file to compare with (default: the paper set, "
                   "controllers/gains/paper.toml); --gains FILE runs with it")
    p.add_argument("--check", action="store_true",
                   help="compare with the file instead of writing; exit 1 if it differs")
    p.add_argument("--objective", choices=("itse", "robust"), default="itse",
                   help="itse (default): least ITSE on the scenario, the paper set's "
                   "objective; robust: least 90th-percentile ITSE over the design set with "
                   "zero failures (writes ./robust.toml unless --out)")
    p.add_argument("--generations", type=int, default=None, metavar="G",
                   help="robust: safety cap on CMA-ES generations (default 200); the search "
                   "stops on CMA-ES's own criterion (tolfun 1e-2 on the score, tolx 1e-3, "
                   "flat fitness, stagnation; docs/robust-tuning.md), and says so if the "
                   "cap ended it instead; 0: evaluate the start alone")
    p.add_argument("--popsize", type=int, default=None, metavar="P",
                   help="robust: candidates per generation (default: cma's, 4 + 3 ln(dim))")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="robust: the optimizer's seed (default 1; the case sets have their "
                   "own fixed seeds)")
    p.add_argument("--design-plants", type=int, default=None, metavar="N",
                   help="robust: Monte-Carlo plants in the design set (default 6)")
    p.add_argument("--design-realistic", type=int, default=None, metavar="N",
                   help="robust: realistic-rig runs in the design set (default 4)")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="robust: write a result whose design runs did not all pass too "
                   "(marked feasible = false, and the file's header says so); without it "
                   "such a result is listed and nothing is written for it (exit 1)")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="robust: write the search's convergence plot there")
    p.add_argument("--force", action="store_true", help="robust: overwrite --plot")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="evaluate on this Dask distributed scheduler instead")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    from quadrig_mj.progress import add_progress_argument
    add_progress_argument(p)
    p.set_defaults(func=run)


def _controllers(args: argparse.Namespace) -> tuple[str, ...]:
    """The controllers CONTROLLER names (``all``: every registered one), each resolved (one
    line naming the known ones if it is unknown)."""
    import quadrig_controllers

    names = quadrig_controllers.names() if args.controller == "all" else (args.controller,)
    for name in names:
        quadrig_controllers.resolve(name)
    return tuple(names)


def _check_writable(option: str, path: Path, force: bool) -> None:
    """Fail before tuning, not after: ``path`` must be writable (``option`` names it)."""
    from quadrig_mj.errors import QuadrigError
    from quadrig_mj.outputs import check_output

    try:
        check_output(path, force=force)
    except QuadrigError as e:
        raise QuadrigError(f"{option}: {e}") from None


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import math

    import quadrig_controllers
    from quadrig_mj.studies import tuning
    from quadrig_mj.sim.scenarios import load_scenario
    from quadrig_mj.studies.sweep import SweepMapper

    from quadrig_mj import limits

    if args.max_evaluations is not None:
        limits.check_count("--max-evaluations", args.max_evaluations,
                           limits.MAX_TUNE_EVALUATIONS, minimum=-(1 << 63))
    if args.grid_points is not None:
        limits.check_count("--grid-points", args.grid_points, limits.MAX_GRID_POINTS,
                           minimum=-(1 << 63))  # the lower bounds: tuning.SearchSettings
    if args.scheduler:
        from quadrig_mj.studies.engine import check_scheduler_address, quiet_dask_logging

        quiet_dask_logging()
        check_scheduler_address(args.scheduler)
    if args.quick and args.check:
        from quadrig_mj.errors import QuadrigError

        raise QuadrigError("--quick does not go with --check (the files were made with the "
                           "full settings)")
    if args.objective == "robust":
        return run_robust(args)
    if args.allow_infeasible:
        from quadrig_mj.errors import QuadrigError

        raise QuadrigError("--allow-infeasible is for --objective robust (an ITSE tuning "
                           "that regulates nowhere is an error)")
    if args.out is not None:
        path = args.out
    else:  # --check: the gains in use; writing: never into the installed package
        path = tuning.PAPER_PATH if args.check else DEFAULT_OUT
    names = _controllers(args)
    spec = load_scenario(args.scenario or tuning.TUNING_SCENARIO).with_rig(args.rig)
    if args.quick and spec.scenario.duration_s > tuning.QUICK_DURATION_S:
        spec = spec.with_overrides(duration_s=tuning.QUICK_DURATION_S)
    if not args.check:  # tune always replaces its file
        _check_writable("--out", path, force=True)
    differ = 0
    for name in names:
        settings = tuning.default_settings(name)
        if args.quick:
            settings = dataclasses.replace(settings, **tuning.QUICK)
        if args.max_evaluations is not None:
            settings = dataclasses.replace(settings, max_evaluations=args.max_evaluations)
        if args.grid_points is not None:
            settings = dataclasses.replace(settings, grid_points=args.grid_points)
        if args.no_regulation_checks:
            settings = dataclasses.replace(settings, regulation_checks=())
        # start_from: the other controller's entry in the output file (e.g. just tuned by
        # `tune all`), else the paper set's (tuned for the same objective)
        start = settings.start_from
        source = (path if start and path.exists() and start in tuning.read_tuned_raw(path)
                  else tuning.PAPER_PATH)
        t0 = time.perf_counter()
        with progress_bar(settings.max_evaluations, unit="run", desc=f"tune {name}",
                          enabled=from_args(args)) as bar:
            r = tuning.tune(name, spec, settings, progress=None if args.quiet else bar.write,
                            tuned_path=source, mapper=_counted(
                                SweepMapper(args.workers, args.scheduler), bar, spec))
        wall = time.perf_counter() - t0
        params = ", ".join(f"{k} = {v!r}" for k, v in r.params.items())
        best = (f"ITSE {r.itse!r} rad^2 s^2 on {r.scenario} with {params}"
                if math.isfinite(r.itse) else
                f"no candidate regulated on {r.scenario} (to within "
                f"{settings.final_error_tol_rad:g} rad by the end); kept {params}")
        print(f"{name}: {best} "
              f"({r.evaluations} runs + {r.check_runs} check runs, stopped by {r.stopped_by}, "
              f"{wall:.1f} s wall)")
        if args.check:
            stored = (tuning.read_tuned_raw(path).get(quadrig_controllers.gains_key(name))
                      if path.exists() else None)
            same = stored == tuning.entry(r)
            print(f"{name}: {'matches' if same else 'DIFFERS FROM'} {path}")
            differ += not same
        elif args.quick:  # say in the file that it is a quick look, and on what horizon
            tuning.write_entries({quadrig_controllers.gains_key(name): {
                **tuning.entry(r), "quick": True,
                "duration_s": spec.scenario.duration_s}}, path)
        else:
            tuning.write_tuned({name: r}, path)
    if not args.check:
        print(f"wrote {path}")
    return 1 if differ else 0


def _counted(mapper: Any, bar: Any, spec: Any) -> Any:
    """``mapper`` advancing ``bar`` by the search's runs out of its budget; the
    regulation-check runs (the same candidates from other initial states, outside the
    budget) are counted beside the bar."""
    checks = [0]

    def mapped(fn: Any, candidates: Any) -> list[Any]:
        cands = list(candidates)
        out = mapper(fn, cands)
        search = sum(c.spec is spec for c in cands)  # checks run on spec.with_overrides()
        checks[0] += len(cands) - search
        bar.update(search)
        if checks[0]:
            bar.note(f"+{checks[0]} check runs")
        return out

    return mapped


def _counted_runner(runner: Any, bar: Any) -> Any:
    """``runner`` (robust tuning's) advancing ``bar`` by the runs it was given."""
    def run(jobs: Any) -> Any:
        rows = runner(jobs)
        bar.update(len(jobs))
        return rows

    return run


#: Where ``quadrig tune --objective robust`` writes without ``--out``.
DEFAULT_ROBUST_OUT = Path("robust.toml")


def _robust_runs(name: str, settings: Any) -> int:
    """Runs a robust search of ``settings`` takes at most (up to its safety cap on
    generations; it usually stops earlier, on CMA-ES's own criterion): the start and every
    generation's candidates on the design set, then the result on the validation set."""
    import math

    from quadrig_mj.studies import robust

    dim = len(robust.search_space(name)[0])
    popsize = settings.popsize or 4 + int(3 * math.log(dim))  # cma's default
    return ((1 + settings.generations * popsize) * len(robust.cases(settings.design))
            + len(robust.cases(settings.validation)))


def run_robust(args: argparse.Namespace) -> int:
    """``--objective robust`` (module doc): CMA-ES per controller, then write or check."""
    import dataclasses

    from quadrig_mj import limits
    from quadrig_mj.errors import QuadrigError
    import quadrig_controllers
    from quadrig_mj.studies import robust, tuning

    for opt in ("max_evaluations", "grid_points", "scenario"):
        if getattr(args, opt) is not None:
            raise QuadrigError(f"--{opt.replace('_', '-')} is for --objective itse; "
                               "robust tuning has --generations and --popsize")
    if args.rig is not None:  # its design set (plants, sensors, faults) is the seed rig's
        from quadrig_mj.sim.scenarios import load_scenario

        on = load_scenario(tuning.TUNING_SCENARIO).with_rig(args.rig).scenario
        if on.rig is not None:
            raise QuadrigError(f"--rig {args.rig}: --objective robust tunes on the default "
                               "rig's design set only; tune another rig with --objective itse")
    if args.no_regulation_checks:
        raise QuadrigError("--no-regulation-checks is for --objective itse (the robust "
                           "design set already holds the corners)")
    for opt, key, lo in (("generations", "generations", 0), ("popsize", "popsize", 2),
                         ("seed", "seed", 1)):
        v = getattr(args, opt)
        if v is not None:
            limits.check_count(f"--{opt}", v, limits.MAX_TUNE_EVALUATIONS, minimum=lo)
    for opt in ("design_plants", "design_realistic"):
        v = getattr(args, opt)
        if v is not None:
            limits.check_count(f"--{opt.replace('_', '-')}", v, limits.MAX_TUNE_EVALUATIONS,
                               minimum=0)

    def settings_for(name: str) -> robust.RobustSettings:
        st = robust.default_robust_settings(name)
        if args.quick:
            st = dataclasses.replace(st, **robust.QUICK_ROBUST)
        for key in ("generations", "popsize", "seed"):
            if getattr(args, key) is not None:
                st = dataclasses.replace(st, **{key: getattr(args, key)})
        design = st.design
        for opt, key in (("design_plants", "plants"), ("design_realistic", "realistic")):
            if getattr(args, opt) is not None:
                design = dataclasses.replace(design, **{key: getattr(args, opt)})
        return dataclasses.replace(st, design=design)

    if args.workers is not None:
        limits.check_count("--workers", args.workers, limits.MAX_WORKERS)
    path = args.out if args.out is not None else (
        robust.ROBUST_PATH if args.check else DEFAULT_ROBUST_OUT)
    names = _controllers(args)
    for name in names:
        robust.search_space(name)  # one line if it has nothing to tune
    if not args.check:
        _check_writable("--out", path, force=True)
    if args.plot is not None:
        _check_writable("--plot", args.plot, force=args.force)
    runner = robust.sweep_runner(args.workers, args.scheduler)
    differ = 0
    results = {}
    infeasible: list[str] = []
    wrote = False
    for name in names:
        settings = settings_for(name)
        # start_from: the other controller's entry in the output file (e.g. just tuned by
        # `tune all`), else in the shipped robust set; otherwise the paper gains
        src = settings.start_from
        source = (path if src and path.exists() and src in tuning.read_tuned_raw(path)
                  else None)
        start = robust.start_params(name, settings, source)
        if args.quick:  # a local look around the shipped robust gains, where there are some
            start.update(tuning.tuned_params(name, robust.ROBUST_PATH))
        with progress_bar(_robust_runs(name, settings), unit="run", desc=f"tune {name}",
                          enabled=from_args(args)) as bar:
            r = robust.tune_robust(name, start, settings, runner=_counted_runner(runner, bar),
                                   progress=None if args.quiet else bar.write)
        results[name] = r
        d, v = r.design, r.validation
        print(f"{name}: design {d.failures}/{d.runs} failures, p90 ITSE {d.itse_p90:.4g}; "
              f"validation {v.failures}/{v.runs} failures, p90 ITSE {v.itse_p90:.4g} "
              f"rad^2 s^2 ({r.candidates} candidates, {r.runs} runs, {r.wall_s:.0f} s wall)")
        print(f"{name}: {len(r.generations)} generations, {r.evaluations} CMA-ES "
              f"evaluations; stopped by {r.stop_text()}")
        print(f"{name}: " + ", ".join(f"{k} = {p!r}" for k, p in r.params.items()))
        if not r.feasible:
            print(f"{name}: INFEASIBLE: no candidate passed every design run; the best "
                  f"({d.failures} of {d.runs} failed) fails on:")
            for line in r.failed_cases:
                print(f"  {line}")
            if not args.allow_infeasible and not args.check:
                infeasible.append(name)
                print(f"{name}: nothing written (--allow-infeasible writes it, marked "
                      "infeasible)")
                continue
        if args.check:
            stored = (tuning.read_tuned_raw(path).get(quadrig_controllers.gains_key(name))
                      if path.exists() else None)
            same = stored is not None and robust.same_entry(stored, robust.entry(r))
            print(f"{name}: {'matches' if same else 'DIFFERS FROM'} {path}")
            differ += not same
        else:
            robust.write_robust({name: r}, path)
            wrote = True
    if not args.check and wrote:
        print(f"wrote {path}")
    if args.plot is not None:
        from quadrig_mj.report.convergence import plot_convergence

        plot_convergence({n: robust.entry(r) for n, r in results.items()}, args.plot,
                         force=args.force)
        print(f"wrote {args.plot}")
    if infeasible:
        print(f"quadrig: tune: no feasible candidate for {', '.join(infeasible)}: nothing "
              f"written for {'it' if len(infeasible) == 1 else 'them'}", file=sys.stderr)
    return 1 if differ or infeasible else 0
