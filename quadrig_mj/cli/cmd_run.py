"""``quadrig run``: one controller on one scenario, metrics printed (or as one JSON object).

The controller uses the gain set of ``--gains`` (default ``robust``; ``paper``, ``defaults``
or a gains file written by ``quadrig tune --out FILE``) when that set has an entry for it,
else its defaults (and ``gains:`` says so), then the scenario file's ``[controller.config]``.
Metrics and units: ``quadrig_mj.sim.metrics``; the attitude error is (phi, theta, psi) [rad]
over the scenario's horizon. The status is the run's verdict (quadrig_mj.sim.verdict): ``ok``
when it ends within the scenario's ``[criteria]`` (final error <= 0.01 rad by default),
else ``not-regulated``, ``diverged``, ``limit-hit`` or ``saturated`` with the reason. A run
that reached its horizon but spent more than ``SATURATED_SHARE_WARN`` (0.2) of its control
samples saturated gets a ``warning:`` line (``warnings`` in ``--json``); "recovered" is
reported only for a scenario with faults (``null`` in ``--json`` otherwise).

Exit status: 0 the run passed (status ok); 1 it ran but did not pass (the metrics are
printed all the same, then one line ``quadrig: run did not pass: STATUS: REASON`` on
stderr); 2 bad input (one line on stderr); 130 interrupted, 128 + N ended by signal N.

``--set KEY=VALUE`` overrides one controller parameter (``quadrig_mj/cli/overrides.py``;
printed with the gains, in ``--json`` as ``overrides`` and ``params``, in the recording's
metadata and controller configuration); ``--reference ANGLE=RAD[@S]`` replaces the
scenario's reference with a step (docs/references.md). A controller whose ``update`` (or
``torques``) takes no ``ref`` gets a ``warning:`` line on a scenario with a reference.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    from quadrig_mj.cli.names import controllers_help, scenarios_help

    p = sub.add_parser("run", help="run one controller on a scenario and print its metrics",
                       description=__doc__)
    p.add_argument("--controller", default=None, metavar="NAME",
                   help=f"controller: {controllers_help()} (default: the one the scenario "
                   "file names)")
    p.add_argument("--scenario", default="nominal",
                   help=f"scenario: {scenarios_help()} (default nominal)")
    from quadrig_mj.cli.names import add_rig_argument
    add_rig_argument(p)
    p.add_argument("--initial", nargs=3, type=float, metavar=("PHI", "THETA", "PSI"),
                   default=None, help="initial angles [rad] instead of the scenario's (in the "
                   "rig's state order: phi, theta, psi on the seed's rig)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="horizon [s] instead of the scenario's")
    p.add_argument("--reference", action="append", default=[], metavar="ANGLE=RAD[@S]",
                   help="track a step instead of the scenario's reference: ANGLE (phi, "
                   "theta or psi; the seed's pitch, roll and yaw) steps to RAD [rad] at S "
                   "[s] (default 0), e.g. --reference psi=0.5 or --reference "
                   "theta=0.1@1.0; one per angle, repeatable for several angles "
                   "(docs/references.md)")
    from quadrig_mj.cli.overrides import add_set_argument
    add_set_argument(p)
    from quadrig_mj.cli.gains import add_gains_argument
    add_gains_argument(p)
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout")
    from quadrig_mj.cli.recording import add_arguments
    add_arguments(p)
    from quadrig_mj.cli import live
    live.add_arguments(p)
    p.set_defaults(func=run)


#: Exit status of a run that did not pass (bad input is 2: :mod:`quadrig_mj.cli.main`).
EXIT_NOT_PASSED = 1


def not_passed(status: str, message: str) -> int:
    """0 for a passing status, else one line on stderr and :data:`EXIT_NOT_PASSED`."""
    from quadrig_mj.sim.verdict import passed

    if passed(status):
        return 0
    print(f"quadrig: run did not pass: {status}" + (f": {message}" if message else ""),
          file=sys.stderr)
    return EXIT_NOT_PASSED


def run(args: argparse.Namespace) -> int:
    from quadrig_mj import api
    from quadrig_mj.sim.metrics import labels_for, units_for

    from quadrig_mj.limits import check_duration

    if args.duration is not None:
        check_duration("--duration", args.duration)
    if args.initial is not None and not all(math.isfinite(a) for a in args.initial):
        raise QuadrigError(f"--initial {list(args.initial)!r} needs three finite angles")
    gains = api.gain_set(args.gains)  # a bad --gains fails before anything else is read
    reference = api.parse_steps(args.reference) if args.reference else None
    spec = api.load_scenario(args.scenario, initial_angles_rad=args.initial,
                             duration_s=args.duration, reference=reference, rig=args.rig)
    name = args.controller or spec.controller
    if name is None:
        raise QuadrigError(f"run: scenario {spec.name} names no controller: give --controller")
    if spec.controller is not None and name != spec.controller:
        raise QuadrigError(f"run: scenario {spec.name} is written for controller "
                           f"{spec.controller!r}, not --controller {name!r}")
    import quadrig_controllers

    quadrig_controllers.resolve(name)  # an unknown name fails before the recording starts
    from quadrig_mj.cli import overrides

    sets = overrides.overrides(args.set, [name])[name]
    if sets:  # a value the controller refuses fails here, before the recording starts
        overrides.check(name, api.controllers_model(spec.scenario),
                        api.controller_config(name, spec, sets, gains=gains), sets)
    meta = gains.metadata(name, spec)
    if sets:
        meta["gains_used"] += f" + --set {overrides.describe(sets)}"
    meta["overrides"] = sets
    ref_note = api.reference_warning(spec, name)
    if ref_note:  # the recording's run metadata keeps it (the result's has the others)
        meta["reference_warning"] = ref_note
    used = meta["gains_used"]
    if getattr(args, "video", None):  # before the run, not after it
        from quadrig_mj.recording.render import check_renderable
        check_renderable(spec.scenario.input_kind, spec.scenario.rig_name, "--video: ")
    from quadrig_mj.cli.live import live_observers
    from quadrig_mj.cli.recording import RunRecording, metrics_for
    with RunRecording(args, spec.name, name, metrics_for(spec), metadata=meta) as rr, \
            live_observers(args, metrics_for(spec)) as live:
        out = api.run(spec, name, config=sets, gains=gains, observers=rr.observers + live)
    config = dict(out.config)  # the parameters the run resolved (api.RunOutput.config)
    notes = rr.finish()
    m = out.metrics
    sc = spec.scenario
    recovered = out.result.recovered if sc.faults else None
    units = units_for(out.result.input_unit)  # the rig's input unit (docs/rigs.md)
    labels = labels_for(out.result.input_kind)
    if args.json:
        obj = {"controller": name, "scenario": sc.name,
               **({"rig": sc.rig_name, "input_kind": sc.input_kind} if sc.rig else {}),
               "initial_angles_rad": list(sc.initial_angles_rad),
               "reference": sc.reference.describe(),
               **meta, "params": config, **m.json_dict(),
               "message": out.result.message, "recovered": recovered,
               "warnings": out.warnings,
               "units": units,
               "recording": str(rr.path) if rr.keep and rr.path else None,
               "video": str(rr.video) if rr.video else None}
        print(json.dumps(obj, allow_nan=False))
        return not_passed(m.status, out.result.message)
    origin = quadrig_controllers.describe(name)
    print(f"controller {name}" + (f" ({origin})" if origin != "built-in" else ""))
    print(f"gains: {used}"
          + (": " + ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                              for k, v in config.items()) if config else ""))
    if sc.rig is not None:
        print(f"rig {sc.rig_name} ({sc.rig_description.title}; input {sc.input_kind})")
    print(f"scenario {sc.name}: initial ({', '.join(sc.angle_names)}) = "
          f"({', '.join(f'{a:g}' for a in sc.initial_angles_rad)}) rad, "
          f"horizon {sc.duration_s:g} s, control period {sc.control_period_s * 1e3:g} ms")
    if not sc.reference.is_zero:
        print(f"reference{' (--reference)' if reference is not None else ''}: "
              f"{sc.reference.describe(sc.angle_names)}")
    print(f"status {m.status}" + (f": {out.result.message}" if out.result.message else ""))
    for w in out.warnings:
        print(f"warning: {w}")
    if recovered is not None:
        print(f"recovered {'yes' if recovered else 'no'} (docs/hardware.md)")
    for k, v in m.as_dict().items():
        if k == "status":
            continue
        print(f"  {labels[k]:<24} {v:>14.6g} {units[k]}")
    for note in notes:
        print(note)
    return not_passed(m.status, out.result.message)
