"""Tuning: each controller's ``tunable`` parameters set for minimum ITSE under the rotor limits.

The objective is the ITSE [rad^2 s^2] of a full run of the tuning scenario (``nominal``,
the seed's initial state and accurate plant: the seed tunes there and then shows the
*same* controllers on the uncertain plant). The rotor limits are part of the plant (the
rotor drive clips every command), which is what keeps the optimum finite: past some gain
the commands ride the limits and chatter, and the ITSE rises again. A candidate counts
only if its run passed (status ``ok``, :mod:`quadrig_mj.sim.verdict`: the tuning runs'
``[criteria]`` with ``final_error_rad`` = the settings' ``final_error_tol_rad``, 0.01 rad);
any other run scores ``inf``. Before a candidate can become the best so far it
must also regulate from the ``regulation_checks`` initial states (the corners of the tilt
range, :data:`CORNERS`), checked lazily, best candidate first; one that fails scores inf.

Search (deterministic, no random numbers): each parameter is mapped to ``u`` in [0, 1]
over its ``(low, high)`` range, logarithmically for ``"log"`` scales. First a full grid of
``grid_points`` cell centres per parameter (fewer when the grid would take more than half
the evaluation budget) plus the controller's default values (or, with ``start_from``, just
another controller's tuned values, for controllers that share them); then a compass
search from the best point: poll ``u +/- s`` along every axis, then (when two or more axes
improved) the point that takes every axis's improving step at once; move to the best of
them if it improves, else halve ``s``; stop when ``s < min_step`` or the budget is spent.
Parameter values are rounded to ``significant_digits`` before they are evaluated, so the
values written to a gains file (``controllers/gains/paper.toml``) are exactly the ones
that reached the ITSE stored next to them.

Candidates are evaluated through ``mapper(evaluate, candidates)`` (default: the builtin
``map``); a parallel engine with the same signature can be plugged in, and since every
batch is evaluated as a whole and reduced in order, the result does not depend on it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError
from quadrig_mj.outputs import AtomicOutput
# Gain-set and controller-config resolution live in quadrig_mj.sim.gains (below the studies
# layer: one run does not depend on studies); re-exported here for existing imports.
from quadrig_mj.sim.gains import (DEFAULT_GAINS, DEFAULT_RIG, GAIN_SETS, GAINS,  # noqa: F401
                                  PAPER_GAINS,
                                  PAPER_PATH, GainSet, Gains, controller_config, gain_set,
                                  gain_set_path, gains_source, make_controller, read_gains,
                                  read_tuned_raw, tuned_params)
from quadrig_mj.sim.loop import simulate
from quadrig_mj.sim.metrics import SETTLE_TOL_RAD, Metrics, compute
from quadrig_mj.sim.scenario import operating_input
from quadrig_mj.sim.scenarios import ScenarioSpec, controllers_model, load_scenario
from quadrig_mj.sim.verdict import OK
from quadrig_mj.studies.engine import run_sweep
from quadrig_mj.studies.jobs import Job

#: Scenario the controllers are tuned on.
TUNING_SCENARIO = "nominal"

Mapper = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]


@dataclass(frozen=True)
class SearchSettings:
    """Budget and resolution of the search (see the module docstring).

    ``start_from`` names another controller whose entry in the gains file is the
    single starting point (instead of the grid and the defaults); ``initial_step`` is the
    first compass step in unit-cube coordinates (0: half the grid spacing, at most 0.25).
    ``regulation_checks``: initial attitudes (phi, theta, psi) [rad] from which a candidate
    must also regulate (same scenario otherwise) before it can become the incumbent.
    """

    grid_points: int = 3
    max_evaluations: int = 60
    min_step: float = 1.0 / 64.0
    significant_digits: int = 4
    final_error_tol_rad: float = SETTLE_TOL_RAD
    start_from: str = ""
    initial_step: float = 0.0
    regulation_checks: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        checks = []
        for x0 in self.regulation_checks:
            if not (len(x0) == 3 and all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                         and math.isfinite(a) for a in x0)):
                raise QuadrigError(f"tuning: regulation_checks entry {x0!r} needs three finite "
                                   "angles [rad]")
            checks.append(tuple(float(a) for a in x0))
        object.__setattr__(self, "regulation_checks", tuple(checks))
        if not (math.isfinite(self.initial_step) and 0 <= self.initial_step <= 0.5):
            raise QuadrigError(f"tuning: initial_step = {self.initial_step!r} must be in "
                               "[0, 0.5]")
        if not (isinstance(self.grid_points, int) and self.grid_points >= 1):
            raise QuadrigError(f"tuning: grid_points = {self.grid_points!r} must be a whole "
                               "number >= 1")
        if not (isinstance(self.max_evaluations, int) and self.max_evaluations >= 2):
            raise QuadrigError(f"tuning: max_evaluations = {self.max_evaluations!r} must be a "
                               "whole number >= 2")
        if not (math.isfinite(self.min_step) and 0 < self.min_step <= 0.5):
            raise QuadrigError(f"tuning: min_step = {self.min_step!r} must be in (0, 0.5]")
        if not (isinstance(self.significant_digits, int) and 2 <= self.significant_digits <= 15):
            raise QuadrigError(f"tuning: significant_digits = {self.significant_digits!r} must "
                               "be a whole number in [2, 15]")
        if not (math.isfinite(self.final_error_tol_rad) and self.final_error_tol_rad > 0):
            raise QuadrigError(f"tuning: final_error_tol_rad = {self.final_error_tol_rad!r} "
                               "must be > 0")


#: Initial attitudes (phi, theta, psi) [rad] besides the scenario's own from which a tuned
#: controller must regulate: the corners of the tilt range at +/-0.6 rad (34 deg, inside
#: the 40 deg stops with room for overshoot) with yaw errors of both signs. A controller
#: tuned on the seed's state alone need not regulate elsewhere in the operating range
#: (sliding mode did not: its yaw drifted away from these corners).
CORNERS: tuple[tuple[float, float, float], ...] = (
    (0.6, 0.6, 0.5), (0.6, -0.6, -0.5), (-0.6, 0.6, -0.5), (-0.6, -0.6, 0.5))

#: Per-controller search settings (``quadrig tune`` defaults; the committed file was made
#: with them). LQR: a 2^4 grid, then compass search. Gain scheduling has the same weights
#: and equals LQR at hover, but costs about 10x more per run at the tuned weights (its
#: warm-started Newton steps miss their tolerance there and fall back to full CARE
#: solves), so it gets a local search started from LQR's tuned weights. Feedback
#: linearization: a 2^6 grid (it finds a far better basin than the defaults) and as many
#: compass runs. Sliding mode: none of the 2^6 grid points beats the defaults, so its whole
#: budget goes to the compass search from the centre and the defaults.
DEFAULT_SETTINGS: dict[str, SearchSettings] = {
    "lqr": SearchSettings(max_evaluations=100, regulation_checks=CORNERS),
    "gain-scheduled": SearchSettings(max_evaluations=30, start_from="lqr",
                                     initial_step=1.0 / 16.0, regulation_checks=CORNERS),
    "feedback-linearization": SearchSettings(max_evaluations=150, regulation_checks=CORNERS),
    "sliding-mode": SearchSettings(grid_points=1, max_evaluations=200,
                                   regulation_checks=CORNERS),
}


#: ``quadrig tune --quick`` (objective ITSE): a first look in about a minute on 2 cores
#: (measured in docs/robust-tuning.md), not the shipped result. The horizon is cut to
#: :data:`QUICK_DURATION_S`, the budget to 12 runs (a 2-point grid where it fits in half
#: of it, else the centre and the defaults, then compass steps) and the regulation checks
#: to two opposite corners.
QUICK: dict[str, Any] = {"max_evaluations": 12, "grid_points": 2,
                         "regulation_checks": CORNERS[::3]}
#: The tuning scenario's horizon under ``--quick`` [s] (at most; a shorter one is kept).
QUICK_DURATION_S = 5.0


def default_settings(controller: str) -> SearchSettings:
    """The settings ``quadrig tune CONTROLLER`` uses (and the committed file was made with)."""
    return DEFAULT_SETTINGS.get(controller, SearchSettings())


@dataclass(frozen=True)
class Candidate:
    """One evaluation: a controller with some parameter values on a scenario (picklable)."""

    controller: str
    params: tuple[tuple[str, float], ...]
    spec: ScenarioSpec


@dataclass(frozen=True)
class Evaluation:
    candidate: Candidate
    metrics: Metrics
    objective: float  # ITSE [rad^2 s^2], inf when the run failed or did not regulate
    failed_check: tuple[float, float, float] | None = None  # first check state it failed


@dataclass(frozen=True)
class TuneResult:
    """What ``quadrig tune`` writes for one controller."""

    controller: str
    params: dict[str, float]
    itse: float
    evaluations: int
    scenario: str
    settings: SearchSettings
    stopped_by: str = ""  # "step" (compass step below min_step) or "budget"
    start_itse: float = math.inf  # best ITSE among the starting points [rad^2 s^2]
    check_runs: int = 0  # runs spent on regulation_checks (not counted in evaluations)
    history: tuple[Evaluation, ...] = field(default=(), repr=False, compare=False)
    #: The rig it was tuned on (the scenario's, ``rig.toml`` name); the entry says so
    #: (``rig = "NAME"``) unless it is the default rig's (``gains.DEFAULT_RIG``).
    rig: str = DEFAULT_RIG


def objective(m: Metrics) -> float:
    """ITSE of a run that passed (status ``ok``: :mod:`quadrig_mj.sim.verdict`), else inf."""
    if m.status != OK or not math.isfinite(m.itse):
        return math.inf
    return m.itse


def with_tolerance(spec: ScenarioSpec, tol_rad: float) -> ScenarioSpec:
    """``spec`` whose ``[criteria]`` ask a final error of at most ``tol_rad`` [rad]."""
    sc = spec.scenario
    crit = dataclasses.replace(sc.criteria, final_error_rad=tol_rad)
    return dataclasses.replace(spec, scenario=dataclasses.replace(sc, criteria=crit))


def evaluate(c: Candidate) -> Metrics:
    """Run one candidate (top-level function, so process pools can pickle it)."""
    ctl = make_controller(c.controller, c.spec, dict(c.params), gains="defaults")
    result = simulate(c.spec.scenario, ctl, keep="metrics")
    return compute(result, operating_input(controllers_model(c.spec.scenario)))


def round_sig(v: float, digits: int) -> float:
    """``v`` rounded to ``digits`` significant digits (a float that prints exactly so)."""
    if v == 0 or not math.isfinite(v):
        return v
    return float(f"{v:.{digits - 1}e}")


class _Space:
    """Maps the ``tunable`` box to the unit cube (log or linear per parameter)."""

    def __init__(self, tunable: Mapping[str, tuple[float, float, str]], digits: int,
                 name: str) -> None:
        self.keys = list(tunable)
        self.box = {}
        for k, spec in tunable.items():
            lo, hi, scale = spec
            if scale not in ("log", "linear") or not (lo < hi) or (scale == "log" and lo <= 0):
                raise QuadrigError(f"controller {name}: tunable {k} = {spec!r} needs low < "
                                   "high and scale 'log' (low > 0) or 'linear'")
            self.box[k] = (float(lo), float(hi), scale)
        self.digits = digits

    def value(self, k: str, u: float) -> float:
        lo, hi, scale = self.box[k]
        u = min(1.0, max(0.0, u))
        v = lo * (hi / lo) ** u if scale == "log" else lo + u * (hi - lo)
        return round_sig(v, self.digits)

    def unit(self, k: str, v: float) -> float:
        lo, hi, scale = self.box[k]
        u = math.log(v / lo) / math.log(hi / lo) if scale == "log" else (v - lo) / (hi - lo)
        return min(1.0, max(0.0, u))

    def params(self, u: tuple[float, ...]) -> tuple[tuple[str, float], ...]:
        return tuple((k, self.value(k, ui)) for k, ui in zip(self.keys, u))


def tune(controller: str, spec: ScenarioSpec | None = None,
         settings: SearchSettings = SearchSettings(), mapper: Mapper = map,
         progress: Callable[[str], None] | None = None,
         tuned_path: Path = PAPER_PATH) -> TuneResult:
    """Search ``controller``'s ``tunable`` parameters for minimum ITSE on ``spec``.

    Parameters
    ----------
    controller:
        A registered name (``quadrig_controllers.names()``) or ``module:Class``.
    spec:
        Tuning scenario; default the built-in ``nominal``.
    settings:
        Search budget and resolution.
    mapper:
        ``mapper(evaluate, candidates)`` returns the :class:`Metrics` of each candidate in
        order (default: builtin ``map``).
    progress:
        Called with a one-line message after each batch (e.g. print to stderr).
    tuned_path:
        Gains file that ``settings.start_from`` is read from (default: the ``paper`` set).
    """
    cls = qc.resolve(controller)
    tunable = getattr(cls, "tunable", None)
    if not isinstance(tunable, Mapping) or not tunable:
        raise QuadrigError(f"tune: controller {controller!r} has no tunable ranges (a class "
                           "attribute tunable = {key: (low, high, 'log' or 'linear')}; see "
                           "docs/adding-a-controller.md)")
    spec = with_tolerance(spec if spec is not None else load_scenario(TUNING_SCENARIO),
                          settings.final_error_tol_rad)
    space = _Space(tunable, settings.significant_digits, controller)
    dim = len(space.keys)
    Key = tuple[tuple[str, float], ...]
    cache: dict[Key, Evaluation] = {}
    order: list[Key] = []  # evaluation order (the history)
    incumbent = [math.inf]  # best objective that passed the regulation checks
    check_runs = [0]

    def failed_check(c: Candidate) -> tuple[float, float, float] | None:
        """First check state from which ``c`` does not regulate (None: all pass)."""
        cs = [Candidate(c.controller, c.params,
                        spec.with_overrides(initial_angles_rad=x0))
              for x0 in settings.regulation_checks]
        check_runs[0] += len(cs)
        for x0, m in zip(settings.regulation_checks, mapper(evaluate, cs)):
            if objective(m) == math.inf:
                return x0
        return None

    def batch(points: list[tuple[float, ...]]) -> list[float]:
        """Objectives of ``points`` (u vectors); new ones evaluated together, within budget.

        Candidates that would become the incumbent are then checked against the
        regulation states, best first, until one passes; those that fail score inf.
        """
        keys = [space.params(u) for u in points]
        new: list[Key] = []
        for p in keys:
            if p not in cache and p not in new:
                new.append(p)
        new = new[:max(0, settings.max_evaluations - len(order))]
        cands = [Candidate(controller, p, spec) for p in new]
        for c, m in zip(cands, mapper(evaluate, cands)):
            cache[c.params] = Evaluation(c, m, objective(m))
            order.append(c.params)
        for i in sorted(range(len(new)), key=lambda i: (cache[new[i]].objective, i)):
            ev = cache[new[i]]
            if not ev.objective < incumbent[0]:
                break
            bad = failed_check(ev.candidate) if settings.regulation_checks else None
            if bad is None:
                incumbent[0] = ev.objective
                break
            cache[new[i]] = dataclasses.replace(ev, objective=math.inf, failed_check=bad)
        return [cache[p].objective if p in cache else math.inf for p in keys]

    if settings.start_from:
        # One starting point: another controller's tuned values (same parameter names).
        base = tuned_params(settings.start_from, tuned_path)
        missing = [k for k in space.keys if k not in base]
        if missing:
            raise QuadrigError(f"tune {controller}: start_from = {settings.start_from!r} has no "
                               f"tuned {', '.join(missing)} in {tuned_path} (tune it first)")
        start = [tuple(space.unit(k, float(base[k])) for k in space.keys)]
        g = 0
    else:
        # Coarse grid of cell centres (shrunk to fit half the budget) plus the defaults.
        g = settings.grid_points
        while g > 1 and g ** dim > settings.max_evaluations // 2:
            g -= 1
        centres = [(i + 0.5) / g for i in range(g)]
        start = [tuple(u) for u in itertools.product(centres, repeat=dim)]
        start.append(tuple(space.unit(k, float(cls.defaults[k])) for k in space.keys))
    fs = batch(start)
    j = min(range(len(start)), key=lambda i: (fs[i], i))
    best_u, best_f = start[j], fs[j]
    start_itse = best_f
    if progress:
        what = (f"start from {settings.start_from}" if settings.start_from
                else f"grid {g}^{dim} + defaults")
        progress(f"{controller}: {what}, best ITSE {best_f:.6g} ({len(order)} runs)")
    step = settings.initial_step or min(0.25, 0.5 / max(g, 1))
    while step >= settings.min_step and len(order) < settings.max_evaluations:
        polls = []
        for i in range(dim):
            for sgn in (1.0, -1.0):
                u = list(best_u)
                u[i] = min(1.0, max(0.0, u[i] + sgn * step))
                polls.append(tuple(u))
        fs = batch(polls)
        # Combined move: every axis's better improving poll at once (the objective is
        # nearly a sum over the three angles, so improvements on different axes add up).
        combined = list(best_u)
        gains = 0
        for i in range(dim):
            k = min((2 * i, 2 * i + 1), key=lambda k: (fs[k], k))
            if fs[k] < best_f:
                combined[i] = polls[k][i]
                gains += 1
        if gains >= 2:
            polls.append(tuple(combined))
            fs += batch([tuple(combined)])
        j = min(range(len(polls)), key=lambda i: (fs[i], i))
        if fs[j] < best_f:
            best_u, best_f = polls[j], fs[j]
        else:
            step /= 2.0
        if progress:
            progress(f"{controller}: step {step:.4g}, best ITSE {best_f:.6g} "
                     f"({len(order)} runs)")
    if not math.isfinite(best_f):
        raise QuadrigError(f"tune {controller}: no candidate regulated the {spec.name} "
                           f"scenario in {len(order)} runs")
    best = cache[space.params(best_u)]
    return TuneResult(controller=controller, params=dict(best.candidate.params),
                      itse=best.metrics.itse, evaluations=len(order), scenario=spec.name,
                      settings=settings,
                      stopped_by="step" if step < settings.min_step else "budget",
                      start_itse=start_itse, check_runs=check_runs[0],
                      history=tuple(cache[k] for k in order), rig=spec.scenario.rig_name)


# ------------------------------------------------------------------ gains files

_HEADER = """\
# Controller gains (quadrig --gains FILE): one [NAME] entry per controller, whose
# [NAME.params] overrides that controller's defaults; every other key is metadata.
# Generated by `quadrig tune CONTROLLER --out FILE` (quadrig_mj/studies/tuning.py), which
# reproduces every entry exactly; do not edit by hand. `itse` [rad^2 s^2] is the least ITSE
# on `scenario`, reached by exactly these values (`start_itse`: the best starting point's);
# `check_runs`: runs spent checking regulation from the `search.regulation_checks` states;
# `stopped_by`: "step" (converged to min_step) or "budget"; `search`: the settings.
"""


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        if not math.isfinite(v):
            raise QuadrigError(f"cannot write non-finite value {v!r} to a gains file")
        return repr(v)
    raise TypeError(f"cannot write {v!r} as TOML")


def entry(r: TuneResult) -> dict[str, Any]:
    """The file entry of one result (what ``write_tuned`` stores and ``--check`` compares)."""
    e: dict[str, Any] = {"scenario": r.scenario, "itse": r.itse, "evaluations": r.evaluations,
                         "check_runs": r.check_runs, "stopped_by": r.stopped_by}
    if r.rig != DEFAULT_RIG:  # the default rig's entries stay as they were (paper.toml)
        e["rig"] = r.rig
    if math.isfinite(r.start_itse):
        e["start_itse"] = r.start_itse
    e["params"] = dict(r.params)
    e["search"] = {k: [list(x) for x in v] if k == "regulation_checks" else v
                   for k, v in dataclasses.asdict(r.settings).items()}
    return e


def write_tuned(results: Mapping[str, TuneResult], path: Path) -> None:
    """Write (or update) the gains file ``path`` with ITSE results (see
    :func:`write_entries`)."""
    write_entries({qc.gains_key(name): entry(r) for name, r in results.items()}, path)


def write_entries(new: Mapping[str, Mapping[str, Any]], path: Path,
                  header: str = _HEADER, keep_header: bool = True) -> None:
    """Write (or update) the gains file ``path`` with ``new`` entries (controller ->
    entry: its values, then each dict-valued key as a subtable): other controllers'
    entries are kept whole (every key and subtable, metadata the writer does not know
    included), and so is the comment block the file starts with (a shipped set's header
    says what the set is) unless ``keep_header`` is False; a new file gets ``header``."""
    entries = read_tuned_raw(path) if path.exists() else {}
    entries.update(new)
    lines = [_header(path, header) if keep_header else header]
    order = [n for n in qc.NAMES if n in entries] + sorted(set(entries) - set(qc.NAMES))
    for name in order:
        lines += _table_lines((name,), entries[name]) + [""]
    # A fresh temporary file renamed over the old one: a killed run never leaves a
    # half-written file, and a symlink planted anywhere is never followed.
    try:
        with AtomicOutput(path, force=True) as out:
            out.file.write("\n".join(lines).encode())
    except OSError as e:
        raise QuadrigError(f"cannot write gains file {path}: {e.strerror or e}") from None


def _header(path: Path, default: str = _HEADER) -> str:
    """The comment lines ``path`` starts with (plus a blank line), else ``default``."""
    try:
        text = path.read_text() if path.exists() else ""
    except (OSError, UnicodeDecodeError):
        text = ""
    head = list(itertools.takewhile(lambda line: line.startswith("#"), text.splitlines()))
    return "\n".join(head) + "\n" if head else default


def _table_lines(keys: tuple[str, ...], table: Mapping[str, Any]) -> list[str]:
    """``[a.b]`` and its values, then its subtables (blank line before each)."""
    lines = [f"[{'.'.join(_toml_key(k) for k in keys)}]"]
    subs = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()
              if not isinstance(v, Mapping)]
    for k, v in subs:
        lines += [""] + _table_lines(keys + (k,), v)
    return lines


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "-_" for c in k) else _toml_value(k)


def settings_from_file(controller: str, path: Path = PAPER_PATH) -> SearchSettings | None:
    """The search settings recorded for ``controller`` (None if it has no entry)."""
    if not path.exists():
        return None
    entry = read_tuned_raw(path).get(controller)
    if entry is None:
        return None
    try:
        return SearchSettings(**entry["search"])
    except (KeyError, TypeError) as e:
        raise QuadrigError(f"gains file {path}: [{controller}.search] is malformed: {e}") from None


class SweepMapper:
    """``mapper(evaluate, candidates)`` for :func:`quadrig_mj.studies.tuning.tune` on this engine.

    Each candidate becomes a job with the configuration :func:`evaluate` would give it; the
    engine runs the same loop, so the metrics are exactly those of :func:`evaluate`, in
    candidate order; only the time differs.
    Any other function is mapped with the builtin ``map``.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        self.workers, self.scheduler = workers, scheduler

    def __call__(self, fn: Callable[[Any], Any], candidates: Iterable[Any]) -> list[Any]:
        cands = list(candidates)
        if fn is not evaluate:
            return list(map(fn, cands))
        if not cands:
            return []
        jobs = [Job(job_id=i, controller=c.controller, scenario=c.spec.scenario,
                    config=Job.freeze(controller_config(c.controller, c.spec, dict(c.params),
                                                        gains="defaults")))
                for i, c in enumerate(cands)]
        table = run_sweep(jobs, workers=self.workers, scheduler=self.scheduler, progress=False)
        names = [f.name for f in dataclasses.fields(Metrics)]
        return [Metrics(**{k: r[k] for k in names}) for r in table.rows]
