"""``quadrig compare --rig RIG`` on a rig other than the default one (docs/rigs.md).

The seed's Tables 2.1-2.2 and its paper gains are the default rig's, so on another rig
there are no paper tables: a scoreboard (:mod:`quadrig_mj.report.scoreboard`) and its
computed verdict of every controller that runs on the rig
(:func:`quadrig_controllers.names_for` its input kind, or ``--controllers``) with the
rig's gain set (``robust``: the rig folder's ``gains/robust.toml``, else the defaults), on

- the scenarios that name the rig (``rig = "NAME"`` in the file; the first one is the
  scoreboard's performance column, which the seed's board takes on ``nominal``), and
- the seed's scoreboard scenarios (nominal, uncertain, realistic, the faults) that the
  rig accepts (a voltage rig refuses motor lag, rotor faults and inertia factors);

plus a Monte-Carlo column: ``--mc N`` plants on the first scenario (:func:`api.sweep` with
``rig=``; default 5, 0: none; ``--workers``: processes, default 1). Reference scenarios (steps, sweeps) are left out. Writes
``<out-dir>/rig_<NAME>.md`` (default ``./compare/``) and prints the board.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from quadrig_mj.errors import QuadrigError

#: Monte-Carlo plants by default (``--mc``): 5 keeps the job under a minute on 2 cores
#: (a weak bound: 0/5 failures bound the rate by 45 % at 95 %; ask for more with --mc).
DEFAULT_MC = 5


def rig_scenarios(rig: str) -> tuple[list[Any], list[str]]:
    """The scenario specs a comparison on ``rig`` runs (module doc), its own first, and the
    seed scenarios it refused, each with the reason."""
    from quadrig_mj import api
    from quadrig_mj.sim.scenarios import FAULTS, PAPER, REALISTIC, SCENARIO_DIR

    target = api.load_scenario("nominal", rig=rig).scenario.rig_name
    own, seed, refused = [], [], []
    for p in sorted(SCENARIO_DIR.glob("*.toml")):
        spec = api.load_scenario(p.stem)
        if spec.scenario.rig is not None and spec.scenario.rig_name == target:
            own.append(spec.with_rig(rig))
    for name in PAPER + (REALISTIC,) + FAULTS:
        try:
            spec = api.load_scenario(name, rig=rig)
            spec.scenario.build_rig()
        except QuadrigError as e:
            refused.append(f"{name}: {e}")
            continue
        seed.append(spec)
    if not own:
        raise QuadrigError(f"compare --rig {rig}: no scenario names rig {target} "
                           f"(rig = \"{target}\" in a scenario file)")
    return own + seed, refused


def run(args: argparse.Namespace, rig: str, mc: int) -> int:
    from quadrig_mj import api
    from quadrig_mj.outputs import write_output
    from quadrig_mj.report import scoreboard as sb
    from quadrig_mj.studies import robustness as rb

    t0 = time.perf_counter()
    specs, refused = rig_scenarios(rig)
    first = specs[0]
    sc = first.scenario
    from quadrig_mj.cli.cmd_sweep import controller_list

    names = controller_list(args.controllers, kind=sc.input_kind)
    out_dir = args.out_dir if args.out_dir is not None else Path("compare")
    from quadrig_mj.cli.recording import check_writable_dir
    check_writable_dir(out_dir, "--out-dir")
    runs: list[dict[str, Any]] = []
    gains_of: dict[str, str] = {}
    pairs = [(c, spec) for c in names for spec in specs]
    outs = api.run_many([s for _, s in pairs], [c for c, _ in pairs])  # one loop
    for (c, spec), o in zip(pairs, outs):
        # a scoreboard row is named by the gains it really ran with
        gains_of.setdefault(c, f"{sc.rig_name} robust" if not o.gains_used.startswith(
            "defaults") else "no rig entry: defaults")
        # the board's first column is "nominal": the seed's nominal is another column
        group = (sb.NOMINAL if spec is first else
                 f"seed {spec.name}" if spec.name == sb.NOMINAL else spec.name)
        runs.append({"controller": c, "gains": gains_of[c], "group": group,
                     **o.metrics.as_dict()})
    t_runs = time.perf_counter() - t0
    if mc:
        # one process unless --workers: a pool costs more than it gains on 2 shared cores
        table = api.sweep(names, n=mc, scenario=first, rig=rig, progress=False,
                          workers=1 if args.workers is None else args.workers)
        runs += [{**r, "gains": gains_of[str(r["controller"])], "group": rb.MC_GROUP}
                 for r in table.rows]
    rows = sb.rows_from(runs)
    from quadrig_mj.sim.metrics import units_for
    effort = units_for(sc.build_rig().input_unit)["effort_about_hover"]
    board = sb.markdown(rows).split("\n", 1)
    head = (board[0].replace("effort about hover [rad]", f"effort about hover [{effort}]")
            .replace("faults passed", "other scenarios passed"))
    # the verdict's sentences give the effort in the seed's unit: the rig's instead
    verdict = [v.replace(" rad about hover", f" {effort} about hover") for v in sb.verdict(rows)]
    others = [f"seed {s.name}" if s.name == sb.NOMINAL else s.name for s in specs[1:]]
    text = "\n".join([
        f"# quadrig compare --rig {rig}: {sc.rig_description.title}", "",
        f"Every controller that runs on rig `{sc.rig_name}` (input {sc.input_kind}) with the "
        "rig's gain set (`robust`: the rig folder's `gains/robust.toml`; a controller it has "
        "no entry for runs on its defaults). The performance columns (ITSE, effort, settling, "
        f"overshoot) are on **`{first.name}`** (the column the seed's board takes on "
        f"`nominal`); \"other scenarios passed\" counts {', '.join(f'`{n}`' for n in others) or 'none'}; "
        f"Monte Carlo: {mc} plants on `{first.name}` (`api.sweep(rig=)`; a voltage rig "
        "draws only its Kf, Kt factors). No paper tables: the seed's Tables 2.1-2.2 and "
        "its paper gains are the seed rig's (`quadrig compare` without `--rig`). The "
        "verdict's words \"nominal\" and \"rotors\" mean the first scenario and the rig's "
        "inputs here.", "",
        head + "\n" + board[1], "",
        *[s + "\n" for s in verdict],
        "Seed scenarios the rig refuses:", "",
        *[f"- {r}" for r in refused], ""])
    path = write_output(out_dir / f"rig_{sc.rig_name}.md", text, True)
    from quadrig_mj.cli.cmd_compare import _plain
    for line in sb.terminal(rows) + [""] + [_plain(s) for s in verdict]:
        print(line)
    print(f"wrote {path}")
    print(f"compare --rig {rig}: done in {time.perf_counter() - t0:.0f} s "
          f"({len(runs) - mc * len(names)} runs in {t_runs:.0f} s, --mc {mc})")
    return 0

