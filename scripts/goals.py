"""Measure issue 10's goals: each controller with a gain set, pass/fail and the numbers.

    .venv/bin/python scripts/goals.py                          # robust gains, the four, 1,000 plants
    .venv/bin/python scripts/goals.py --gains paper --mc 100 --json goals.json

Per controller and gain set (quadrig_mj/studies/robustness.py, one sweep on all cores):
the start grid at rest (|phi|, |theta| <= 0.68 rad, |psi| <= 3.0 rad: corners, starts near
the yaw stops, interior points) on the ideal and on the realistic rig at a 30 s horizon;
--mc Monte-Carlo plants (sigma 0.1, plant i from child i of --mc-seed, a seed the tuners
never use); one run on realistic, uncertain and each fault scenario. A goal measured in
other conditions than it states (fewer than 1,000 plants) is printed "not measured"
unless it failed anyway. Cost with the defaults, per controller and gain set: 1,000 x
10 s + 90 x 30 s + 6 x 10 s simulated (12.8 M physics steps); on 2 cores about half an
hour for the four controllers and one gain set, gain scheduling most of it
(docs/performance.md: 25 min for the 1,000-plant sweep of the four).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from quadrig_mj import QuadrigError

#: The four controllers of the seed paper (the goals are theirs).
SEED_CONTROLLERS = "lqr,gain-scheduled,feedback-linearization,sliding-mode"


def parse(argv: list[str] | None) -> argparse.Namespace:
    from quadrig_mj.studies.robustness import GOAL_MC_N, MC_SEED

    p = argparse.ArgumentParser(prog="goals.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controllers", default=SEED_CONTROLLERS, metavar="LIST",
                   help=f"comma-separated controllers, or 'all' (default {SEED_CONTROLLERS})")
    p.add_argument("--gains", default="robust", metavar="LIST",
                   help="comma-separated gain sets (default robust; e.g. paper,robust)")
    p.add_argument("--mc", type=int, default=GOAL_MC_N, metavar="N",
                   help=f"Monte-Carlo plants (default {GOAL_MC_N}; 0: none)")
    p.add_argument("--mc-seed", type=int, default=MC_SEED,
                   help=f"master seed of the plants (default {MC_SEED})")
    p.add_argument("--no-starts", action="store_true",
                   help="skip the start grid (its goal is then not measured)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: all cores)")
    p.add_argument("--json", type=Path, default=None, metavar="OUT",
                   help="also write every goal and summary as JSON to OUT")
    p.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def _mark(passed: bool | None) -> str:
    return {True: "pass", False: "FAIL", None: "not measured"}[passed]


def _clean(v):
    """JSON has no inf or NaN: None instead."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        return run(args)
    except QuadrigError as e:
        print(f"goals.py: {e}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    from quadrig_mj import limits
    from quadrig_mj.cli.cmd_sweep import controller_list
    from quadrig_mj.outputs import check_output, write_output
    from quadrig_mj.studies import robustness as rb

    limits.check_count("--mc", args.mc, limits.MAX_SWEEP_PLANTS, minimum=0)
    if args.mc_seed < 0:
        raise QuadrigError(f"--mc-seed {args.mc_seed} must be >= 0")
    if args.workers is not None:
        limits.check_count("--workers", args.workers, limits.MAX_WORKERS)
    names = controller_list(args.controllers)
    gains = [g.strip() for g in args.gains.split(",") if g.strip()]
    if not gains or len(set(gains)) != len(gains):
        raise QuadrigError(f"--gains {args.gains!r} must name each gain set once")
    if args.json is not None:
        check_output(args.json, args.force)  # before the runs, not after
    print(f"goals: {', '.join(names)} with {', '.join(gains)} gains; {args.mc} plants "
          f"(seed {args.mc_seed}), {0 if args.no_starts else len(rb.start_grid())} starts x 2 rigs, "
          f"{len(rb.SCENARIOS)} scenarios", file=sys.stderr)
    t0 = time.perf_counter()
    evs = rb.evaluate(names, gains, mc_n=args.mc, mc_seed=args.mc_seed,
                      starts=() if args.no_starts else None,
                      workers=args.workers, progress=False if args.no_progress else None)
    wall = time.perf_counter() - t0
    out = []
    for (c, g), ev in evs.items():
        gl = rb.goals(ev)
        print(f"\n{c} ({g} gains)")
        for x in gl:
            print(f"  {_mark(x.passed):<12} {x.goal}\n  {'':<12} {x.measured}")
        met = sum(x.passed is True for x in gl)
        print(f"  {met}/{len(gl)} goals met, {sum(x.passed is False for x in gl)} missed")
        out.append({**ev.as_dict(), "goals": [x.as_dict() for x in gl]})
    print(f"\n{sum(len(ev.rows) for ev in evs.values())} runs in {wall:.0f} s wall")
    if args.json is not None:
        write_output(args.json, json.dumps(_clean({"mc": args.mc, "mc_seed": args.mc_seed,
                                                   "evaluations": out}), indent=1,
                                           allow_nan=False) + "\n", args.force)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
