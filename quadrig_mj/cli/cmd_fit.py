"""quadrig fit LOG --rig RIG -o FOLDER: fit a rig's free parameters to a logged run.

LOG is a quadrig recording (MCAP) or a CSV with the columns t_s, yaw_rad, pitch_rad,
roll_rad, optionally yaw_ref_rad, pitch_ref_rad, roll_ref_rad, and the commands:
v_<actuator> [V] for a voltage rig (the Hover: v_front, v_back, v_right, v_left),
omega1 ... omega4 [rad/s] for a rotor-speed rig. The span (--window) is cut into short
segments, each simulated from the state measured at its start with the logged commands
(clipped as the actuators clip them): a plant unstable in open loop is never replayed
for long. mujoco.sysid fits the parameters (--params) and their 95 % confidence
intervals. FOLDER becomes a rig folder (rig.toml and the MJCF with the fitted values)
that every command takes as --rig FOLDER, with the report fit.md, fit.json and two
figures. Nothing is overwritten without --force.

quadrig fit --check LOG --rig RIG prints the rig's prediction error on the log instead:
the RMS angle error after --horizon (0.2 s), each segment simulated from its measured
state with the logged commands, over --window. See docs/fit.md.
"""

from __future__ import annotations

import argparse
import shlex
import sys


def register(sub: argparse._SubParsersAction) -> None:
    from quadrig_mj.fit import (CHECK_HORIZON_S, DEFAULT_PARAMS, DEFAULT_PARAMS_ROTOR,
                                FIT_HORIZON_S, PARAM_KEYS)

    p = sub.add_parser("fit", help="fit a rig's parameters to a log (mujoco.sysid), or "
                       "--check a rig's prediction error on one", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="the log: a quadrig recording (.mcap) or CSV")
    p.add_argument("--rig", required=True, metavar="RIG",
                   help="the rig: a built-in rig's name (hover, seed) or a rig folder")
    p.add_argument("-o", "--output", metavar="FOLDER", default=None,
                   help="write the fitted rig folder and its report here")
    p.add_argument("--check", action="store_true",
                   help="print the rig's prediction error on LOG; fit nothing")
    p.add_argument("--params", default=None, metavar="P,P,...",
                   help=f"the parameters to free (default {','.join(DEFAULT_PARAMS)}; on a "
                   f"rotor-speed rig {','.join(DEFAULT_PARAMS_ROTOR)}; "
                   f"known: {', '.join(PARAM_KEYS)})")
    p.add_argument("--window", default=None, metavar="T0:T1",
                   help="the span of the log to use [s] (default: all of it)")
    p.add_argument("--holdout", default=None, metavar="T0:T1",
                   help="a span the fit does not see, on which the report measures the "
                   "prediction error before and after (default: the longer part of the log "
                   "outside --window, if any)")
    p.add_argument("--horizon", type=float, default=None, metavar="S",
                   help=f"segment length [s] (default {FIT_HORIZON_S:g} for the fit, "
                   f"{CHECK_HORIZON_S:g} for --check)")
    p.add_argument("--max-iter", type=int, default=50, metavar="N",
                   help="most optimizer iterations (default 50)")
    p.add_argument("--force", action="store_true", help="overwrite an earlier fit's files")
    p.set_defaults(func=run)


def _span(log, text, what):  # type: ignore[no-untyped-def]
    from quadrig_mj.fit.logs import parse_window

    w = parse_window(text, what)
    return log if w is None else log.window(*w, what=what)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.errors import QuadrigError
    from quadrig_mj.fit import core
    from quadrig_mj.fit.logs import read_log
    from quadrig_mj.limits import check_count
    from quadrig_mj.plant.rigdesc import read_description

    desc = read_description(args.rig)
    log = read_log(args.log, desc)
    if args.check:
        if args.output is not None or args.params is not None or args.holdout is not None:
            raise QuadrigError("fit --check measures a rig; it takes no -o, --params or "
                               "--holdout")
        span = _span(log, args.window, "--window")
        rig = core.load_fit_rig(args.rig)
        pred = core.predict(rig, span, args.horizon or core.CHECK_HORIZON_S)
        print(f"rig {desc.name} on {args.log}: {pred.line()}")
        return 0
    if args.output is None:
        raise QuadrigError("fit: -o FOLDER is required (or --check)")
    check_count("--max-iter", args.max_iter, 10_000)
    keys = core.parse_params(args.params, desc.kind)
    span = _span(log, args.window, "--window")
    holdout = {}
    if args.holdout is not None:
        holdout["held out"] = _span(log, args.holdout, "--holdout")
    elif args.window is not None:
        rest = [p for p in (_outside(log, span, before=True), _outside(log, span, before=False))
                if p is not None]
        if rest:
            holdout["held out"] = max(rest, key=len)
    from quadrig_mj.fit.write import write_fit
    from quadrig_mj.outputs import check_distinct

    check_distinct([("-o", args.output)], [("LOG", args.log)])
    res = core.fit(args.rig, span, keys, horizon_s=args.horizon or core.FIT_HORIZON_S,
                   max_iter=args.max_iter, holdout=holdout)
    command = "quadrig " + " ".join(shlex.quote(a) for a in sys.argv[1:]) \
        if sys.argv and sys.argv[0].endswith("quadrig") else \
        f"quadrig fit {args.log} --rig {args.rig} -o {args.output}"
    written = write_fit(res, args.output, args.force, rig_text=args.rig, log_text=args.log,
                        command=command)
    print(f"fit of rig {desc.name} to {args.log}: {len(res.segments)} segments of "
          f"{res.segments.horizon_s:g} s, {res.evaluations} rollouts")
    for e in res.estimates:
        note = " (at a bound)" if e.at_bound else ""
        print(f"  {e.label:<16} {e.value:11.5g} +- {e.half_width:<9.3g} {e.unit:<9} "
              f"(unfitted {e.nominal:.5g}){note}")
    for label, (a, b) in res.predictions.items():
        print(f"  prediction error, {label}: {a.line()}\n    -> fitted: "
              f"{b.line().split(': ', 1)[1]}")
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _outside(log, span, before: bool):  # type: ignore[no-untyped-def]
    import numpy as np

    from quadrig_mj.fit.core import CHECK_HORIZON_S

    keep = log.t < span.t[0] if before else log.t > span.t[-1]
    idx = np.flatnonzero(keep)
    if len(idx) < 2 or log.t[idx[-1]] - log.t[idx[0]] < 2 * CHECK_HORIZON_S:
        return None
    return log.window(float(log.t[idx[0]]), float(log.t[idx[-1]]))
