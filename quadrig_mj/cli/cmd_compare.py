"""quadrig compare: which controller, and the reproduction of the seed's Tables 2.1-2.2.

The main job (without --scenario) writes into ./compare/ (or --out-dir DIR; --docs: the
source checkout's docs/, how the committed docs are regenerated) reproduction.md, its CSV
tables and figures, and prints the same scoreboard first. Its phases:

1. tables: every controller (--controllers LIST, default all) with the ``paper`` gains
   (controllers/gains/paper.toml: least ITSE on nominal, as the seed tunes) on nominal and
   uncertain, on MuJoCo and on the seed's own equations: the analogs of Tables 2.1-2.2
   and Figures 2.3-2.4, the paper's values quoted beside them;
2. scenarios: both gain sets (paper, robust) on nominal, realistic, uncertain and every
   fault scenario;
3. monte-carlo: --mc N plants per controller and gain set (default 50, sigma 0.1, seed
   20261216; with no failure the 95 % upper bound on the failure rate is 5.8 %, with
   --mc 200 1.5 %; --mc 0 leaves phases 2-4 out);
4. figure: the robust gains on realistic.

reproduction.md opens with the verdict: per controller and gain set the nominal ITSE,
effort about hover, settling time, overshoot, peak saturated share, Monte-Carlo failures
with their 95 % upper bound, realistic and fault results, and computed sentences on which
is best for what and why. Progress with an ETA goes to stderr when it is a terminal
(--no-progress: none). Ctrl-C (or SIGTERM) writes a partial report of the phases that
finished, marked partial, and exits non-zero (130 for Ctrl-C).

With --scenario NAME (repeatable; faults = every fault scenario) it instead runs the
controllers on those scenarios with --gains (default ``robust``) and prints, per
controller, the status, ITSE, effort (and its % against LQR), whether the run recovered
(scenarios with faults only) and warnings; the runs are recorded like the report's.
A controller a gain set has no entry for runs on its defaults, and the output says so.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    from quadrig_mj.cli.names import controllers_help, scenarios_help

    p = sub.add_parser("compare", help="the main job: a scoreboard of every controller and "
                       "gain set, and the seed's tables, into ./compare/reproduction.md",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--out-dir", type=Path, default=None,
                       help="output directory (default ./compare)")
    where.add_argument("--docs", action="store_true",
                       help="write into the source checkout's docs/ (regenerates the "
                       "committed docs/reproduction.md)")
    p.add_argument("--scenario", action="append", default=None, metavar="NAME",
                   help=f"compare on this scenario instead ({scenarios_help()}; "
                   "repeatable; 'faults' = all fault scenarios); prints a table")
    p.add_argument("--controllers", default="all", metavar="LIST",
                   help=f"comma-separated controllers ({controllers_help()}), or 'all' "
                   "(default: every registered one)")
    from quadrig_mj.cli.gains import add_gains_argument
    add_gains_argument(p, extra="with --scenario; the report of the seed's tables always "
                       "uses paper")
    from quadrig_mj.cli.overrides import add_set_argument
    add_set_argument(p)
    p.add_argument("--json", action="store_true",
                   help="with --scenario: print exactly one JSON object on stdout")
    p.add_argument("--mc", type=int, default=None, metavar="N",
                   help="report: Monte-Carlo plants per controller and gain set (default "
                   "20; 0: no robustness runs)")
    p.add_argument("--workers", type=int, default=None,
                   help="report: worker processes of the robustness runs (default: all "
                   "cores)")
    from quadrig_mj.cli.names import add_rig_argument
    add_rig_argument(p)
    p.epilog = ("--rig RIG (not the default rig): a scoreboard and verdict of the "
                "controllers that run on it, no paper tables (quadrig_mj/cli/compare_rig.py)")
    from quadrig_mj.cli.recording import add_arguments
    add_arguments(p, many=True)
    from quadrig_mj.progress import add_progress_argument
    add_progress_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.report import reproduction as report

    if args.rig is not None:
        from quadrig_mj.sim.scenarios import load_scenario

        if load_scenario("nominal").with_rig(args.rig).scenario.rig is not None:
            return _run_rig(args)
    if args.scenario is not None:
        if args.out_dir is not None or args.docs:
            raise QuadrigError("compare: --out-dir and --docs write the paper's report; they "
                               "do not go with --scenario (recordings: --record-dir)")
        if args.mc is not None or args.workers is not None:
            raise QuadrigError("compare: --mc and --workers go with the report (without "
                               "--scenario)")
        return run_scenarios(args, args.scenario, args.gains, args.json)
    if args.json or args.gains not in (None, report.GAINS):
        raise QuadrigError(f"compare: --json and --gains go with --scenario (the report of "
                           f"the seed's tables uses the {report.GAINS} gains)")
    if args.set:
        raise QuadrigError(f"compare: --set goes with --scenario (the report of the seed's "
                           f"tables uses the {report.GAINS} gains as shipped)")
    mc = robustness_plants(args)

    if args.docs:
        from quadrig_mj.resources import checkout_docs_dir
        out_dir = checkout_docs_dir()
    else:
        out_dir = args.out_dir if args.out_dir is not None else report.DEFAULT_OUT_DIR
    from quadrig_mj.cli.recording import check_writable_dir, recording_mapper
    check_writable_dir(out_dir, "--docs" if args.docs else "--out-dir")  # before the runs
    from quadrig_mj.cli.cmd_sweep import controller_list

    names = controller_list(args.controllers)
    job = MainJob(args, names, mc, out_dir)
    mapper, notes = recording_mapper(args, report.GAINS, progress=job.step_observer)
    try:
        job.run(mapper)
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM (errors.Terminated): keep what finished
        from quadrig_mj import interrupts

        interrupts.allow_cleanup(PARTIAL_REPORT_S)  # the exit guard waits for the report
        job.progress.close()
        written = job.write(partial=True)
        print(f"compare: interrupted during {job.phase}: wrote a partial report "
              f"({', '.join(str(p) for p in written if p.suffix == '.md') or 'nothing'})",
              file=sys.stderr)
        raise
    written = job.write(partial=False)
    for line in job.terminal_lines():
        print(line)
    for p in written:
        print(f"wrote {p}")
    for note in notes:
        print(note)
    print("compare: " + job.timing_line())
    return 0


def _run_rig(args: argparse.Namespace) -> int:
    """``--rig`` naming another rig than the default one: :mod:`quadrig_mj.cli.compare_rig`."""
    from quadrig_mj.cli import compare_rig
    from quadrig_mj import limits

    for opt in ("scenario", "json", "set"):
        if getattr(args, opt):
            raise QuadrigError(f"compare --rig {args.rig}: --{opt} does not go with another "
                               "rig's scoreboard")
    if args.docs or args.gains not in (None, "robust"):
        raise QuadrigError(f"compare --rig {args.rig}: --docs and --gains are the seed's "
                           "report's (another rig's board uses the rig's robust set)")
    mc = compare_rig.DEFAULT_MC if args.mc is None else args.mc
    limits.check_count("--mc", mc, limits.MAX_SWEEP_PLANTS, minimum=0)
    return compare_rig.run(args, args.rig, mc)


#: Time the exit guard grants for writing the partial report after a signal [s] (its
#: figures take a few seconds on an idle machine).
PARTIAL_REPORT_S = 60.0
#: The phases of the main job, in order (name, what it runs).
PHASES = ("tables", "scenarios", "monte-carlo", "figure")


class MainJob:
    """The report's runs, phase by phase (:data:`PHASES`), keeping what each finished so
    that an interrupted job still writes a partial report of it."""

    def __init__(self, args: argparse.Namespace, names: list[str], mc: int,
                 out_dir: Path) -> None:
        from quadrig_mj.progress import bar, from_args

        self.args, self.names, self.mc, self.out_dir = args, names, mc, out_dir
        self.enabled = from_args(args)
        self.progress = bar(None, enabled=False)  # replaced per phase
        self.phase = "setup"
        self.outputs: dict | None = None
        self.scen: dict | None = None
        self.mc_evs: dict | None = None
        self.figure: dict | None = None
        self.seconds: dict[str, float] = {}
        self.t0 = time.perf_counter()

    # -- progress ------------------------------------------------------------------
    def _start(self, phase: str, what: str, total: float | None, unit: str) -> None:
        from quadrig_mj.progress import bar

        self.progress.close()
        self.phase = phase
        k = PHASES.index(phase) + 1
        self.progress = bar(total, desc=f"compare {k}/{len(PHASES)} {phase}", unit=unit,
                            enabled=self.enabled)
        if self.progress.shown:
            self.progress.write(f"compare {k}/{len(PHASES)}: {what}")
        self._t = time.perf_counter()

    def _done(self) -> None:
        self.progress.close()
        self.seconds[self.phase] = time.perf_counter() - self._t

    def step_observer(self) -> object:
        """A loop observer advancing the current bar by one control step of its run."""
        job = self

        class _Steps:
            def start(self, run: object) -> None:
                pass

            def step(self, run: object, k: int) -> None:
                job.progress.update(1)

            def finish(self, run: object, result: object) -> None:
                pass

        return _Steps()

    # -- the runs ------------------------------------------------------------------
    def run(self, mapper: object) -> None:
        from quadrig_mj.report import reproduction as report
        from quadrig_mj.report import robustness as rob
        from quadrig_mj.sim.scenarios import load_scenario

        steps = load_scenario(report.TABLES[0].scenario).scenario.control_steps()
        n_tables = len(self.names) * (len(report.TABLES) + len(report.SEED_TABLES))
        self._start("tables", f"the seed's Tables 2.1-2.2 on MuJoCo and on the seed's "
                    f"equations ({n_tables} runs in one loop)", steps, "step")
        self.outputs = report.run_all(mapper, self.names)
        self._done()
        if self.mc == 0:
            return
        progress = self.enabled
        n_sc = len(self.names) * len(rob.GAIN_SETS) * len(rob.STUDY_SCENARIOS)
        self._start("scenarios", f"{len(rob.GAIN_SETS)} gain sets x {len(self.names)} "
                    f"controllers on {', '.join(rob.STUDY_SCENARIOS)} (<= {n_sc} runs)",
                    None, "run")
        self.progress.close()  # the sweep engine shows its own bar with an ETA
        self.scen = rob.study(self.names, 0, workers=self.args.workers, progress=progress)
        self._done()
        self._start("monte-carlo", f"{self.mc} Monte-Carlo plants x {len(self.names)} "
                    f"controllers x {len(rob.GAIN_SETS)} gain sets", None, "run")
        self.progress.close()
        self.mc_evs = rob.study(self.names, self.mc, workers=self.args.workers,
                                progress=progress, scenarios=())
        self._done()
        self._start("figure", f"the {rob.FIGURE_GAINS} gains on {rob.FIGURE_SCENARIO} "
                    f"({len(self.names)} runs in one loop)",
                    load_scenario(rob.FIGURE_SCENARIO).scenario.control_steps(), "step")
        self.figure = rob.figure_runs(self.names, self.step_observer())
        self._done()

    # -- the report ----------------------------------------------------------------
    def write(self, partial: bool) -> list[Path]:
        from quadrig_mj.report import reproduction as report
        from quadrig_mj.report import robustness as rob

        missing = [p for p in PHASES if p not in self.seconds and
                   not (self.mc == 0 and p != "tables")]
        note = ""
        if partial:
            note = (f"**Partial report**: the job was interrupted during its `{self.phase}` "
                    "phase; missing: " + ", ".join(f"`{p}`" for p in missing) + ". Rerun "
                    "`quadrig compare` for the whole report.")
        if self.outputs is None:
            from quadrig_mj.outputs import write_output

            p = write_output(self.out_dir / "reproduction.md",
                             f"# {report.TITLE} (partial)\n\n{note}\n\nNo run finished.\n",
                             True)
            return [p]
        evs = rob.merged(self.scen, self.mc_evs)
        files, sections = ([], []) if evs is None or self.mc_evs is None else \
            rob.write_robustness(evs, self.out_dir, self.names, self.figure)
        self.board = report.board_rows(self.outputs, evs)
        return report.write_report(self.outputs, self.out_dir, sections, board=self.board,
                                   partial=note, mc_planned=self.mc) + files

    def terminal_lines(self) -> list[str]:
        from quadrig_mj.report import scoreboard as sb

        lines = sb.terminal(self.board) + [""]
        lines += [_plain(s) for s in sb.verdict(self.board)]
        note = sb.gain_set_note(self.board)
        lines += [_plain(note)] if note else []
        lines.append("")
        for (scenario, controller), out in (self.outputs or {}).items():
            m = out.metrics
            lines.append(f"{scenario:<14} {controller:<24} ITSE {m.itse:10.5g} rad^2 s^2  "
                         f"effort {m.effort:9.1f} rad  status {m.status}")
        return lines

    def timing_line(self) -> str:
        total = time.perf_counter() - self.t0
        return (f"done in {total:.0f} s (" + ", ".join(
            f"{p} {s:.0f} s" for p, s in self.seconds.items())
            + f"; --mc {self.mc}, {_workers(self.args.workers)} workers)")


def _workers(n: int | None) -> int:
    from quadrig_mj.studies.engine import default_workers

    return default_workers() if n is None else n


def _plain(text: str) -> str:
    """Markdown sentence -> terminal text."""
    return text.replace("**", "").replace("`", "").replace("²", "^2")


def robustness_plants(args: argparse.Namespace) -> int:
    """The --mc plants of the robustness section (checked before any run)."""
    from quadrig_mj import limits
    from quadrig_mj.report.robustness import DEFAULT_MC

    mc = DEFAULT_MC if args.mc is None else args.mc
    limits.check_count("--mc", mc, limits.MAX_SWEEP_PLANTS, minimum=0)
    if args.workers is not None:
        limits.check_count("--workers", args.workers, limits.MAX_WORKERS)
    return mc


def run_scenarios(args: argparse.Namespace, names: list[str], gains: str | None,
                  as_json: bool) -> int:
    """All controllers on each scenario: status, ITSE, effort, recovered (one table each);
    every run recorded as the recording options ask (status included)."""
    from quadrig_mj import api
    from quadrig_mj.cli.cmd_sweep import controller_list
    from quadrig_mj.cli.recording import DEFAULT_DIR, RunRecording, _make_dir, _slug, metrics_for
    from quadrig_mj.sim.scenarios import FAULTS

    names_c = controller_list(args.controllers)
    gset = api.gain_set(gains)  # a bad --gains fails before any run
    from quadrig_mj.cli import overrides

    sets = overrides.overrides(args.set, names_c)
    expanded = [n for name in names for n in (FAULTS if name == "faults" else (name,))]
    specs = [api.load_scenario(n) for n in expanded]  # every file checked before any run
    for spec in specs:
        spec.scenario.build_rig()  # plant and initial angles inside the joint ranges
        for c in names_c:
            overrides.check(c, api.controllers_model(spec.scenario),
                            api.controller_config(c, spec, sets[c], gains=gset), sets[c])
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = Path(args.out) if args.out else DEFAULT_DIR / f"compare_{stamp}"
    video_dir = Path(args.video) if args.video else None
    if not args.no_record:
        _make_dir(out_dir, "--record-dir")
    if video_dir is not None:
        _make_dir(video_dir, "--video-dir")
    notes: list[str] = []
    out: dict[str, dict[str, dict]] = {}
    for spec in specs:
        rows = out[spec.name] = {}
        for c in names_c:
            stem = f"{_slug(spec.name)}_{_slug(c)}"
            rr = RunRecording(args, spec.name, c, metrics_for(spec),
                              out=None if args.no_record else out_dir / f"{stem}.mcap",
                              video=None if video_dir is None else video_dir / f"{stem}.mp4",
                              metadata={**gset.metadata(c, spec), "compare": stamp,
                                        "overrides": sets[c]})
            with rr:
                o = api.run(spec, c, config=sets[c], gains=gset, observers=rr.observers)
            notes.extend(rr.finish())
            m, r = o.metrics, o.result
            rows[c] = {"status": r.status, "message": r.message, "itse": m.itse,
                       "effort": m.effort, "effort_about_hover": m.effort_about_hover,
                       "recovered": r.recovered if spec.scenario.faults else None,
                       "horizon_s": m.horizon_s, "saturated_share": m.saturated_share,
                       "warnings": o.warnings,
                       "gains_used": o.gains_used + (f" + --set {overrides.describe(sets[c])}"
                                                     if sets[c] else "")}
        ref = rows.get("lqr", {}).get("effort", math.nan)
        for row in rows.values():
            row["effort_vs_lqr_pct"] = ((row["effort"] - ref) / ref * 100.0
                                        if ref and math.isfinite(ref) else math.nan)
    if as_json:
        clean = {s: {c: {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                         for k, v in row.items()} for c, row in rows.items()}
                 for s, rows in out.items()}
        print(json.dumps({"gains": gset.label,
                          "gains_path": None if gset.path is None else str(gset.path),
                          "scenarios": clean,
                          "units": {"itse": "rad^2 s^2", "effort": "rad",
                                    "effort_about_hover": "rad", "horizon_s": "s",
                                    "effort_vs_lqr_pct": "%", "saturated_share": "1"}}, allow_nan=False))
        for note in notes:
            print(note, file=sys.stderr)
        return 0
    print(f"gains {gset.label}" + (f" ({gset.where})" if gset.path else "") + ":")
    first = out[specs[0].name]
    for c, row in first.items():
        print(f"  {c:<24} {row['gains_used']}")
    for spec in specs:
        rows = out[spec.name]
        print(f"scenario {spec.name}: {spec.scenario.description or '-'} ({gset.label} gains)")
        print(f"  {'controller':<24} {'status':<10} {'ITSE [rad^2 s^2]':>17} "
              f"{'effort [rad]':>13} {'vs LQR':>8} {'about hover [rad]':>18} "
              f"{'horizon [s]':>11}" + ("  recovered" if spec.scenario.faults else ""))
        for c, row in rows.items():
            rec = row["recovered"]
            print(f"  {c:<24} {row['status']:<10} {row['itse']:>17.5g} {row['effort']:>13.1f} "
                  f"{_vs_lqr(row['effort_vs_lqr_pct']):>8} {row['effort_about_hover']:>18.2f} "
                  f"{row['horizon_s']:>11.3f}"
                  + ("" if rec is None else f"  {'yes' if rec else 'no'}"))
        for c, row in rows.items():
            if row["message"]:
                print(f"  {c}: {row['message']}")
            if row["gains_used"] != first[c]["gains_used"]:
                print(f"  {c}: gains {row['gains_used']}")
            for w in row["warnings"]:
                print(f"  {c}: warning: {w}")
    for note in notes:
        print(note)
    return 0


def _vs_lqr(pct: float) -> str:
    """``+12.3%``, or ``-`` where there is no LQR run to compare with."""
    return f"{pct:+.1f}%" if math.isfinite(pct) else "-"
