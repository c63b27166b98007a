"""Robust tuning: gains that hold over plants, starts, sensors and faults, not one run.

The objective of ``quadrig tune CONTROLLER --objective robust``: the
:data:`ROBUST_PERCENTILE`-th percentile (the 90th) of the ITSE [rad^2 s^2] over a fixed,
seeded *case set*, with **zero failed runs** as a hard constraint (a failure as defined in
:mod:`quadrig_mj.studies.robustness`: status not ``ok`` -- a stop, a reset, a NaN, a run
saturated for longer than allowed -- or an angle farther than 0.01 rad from level at the
end). The 90th percentile rather than the mean or the maximum: the mean is ruled by the
largest starts (ITSE grows with the square of the initial error and a start at
psi = 3 rad weighs 100x one at 0.3 rad), the maximum by one case alone; the 90th
percentile asks that nearly every case be good, and the constraint takes care of the rest.

The case set (:class:`CaseSet`, :func:`cases`) spans what the shipped ``paper`` gains broke
on, each case a run at rest from a start inside ``|phi|, |theta| <= 0.68 rad``,
``|psi| <= 3.0 rad`` (:data:`START_BOUNDS`):

* the 8 corners of that box (``psi = +-3.0`` is 0.14 rad from the yaw stops) on the
  ideal rig and the controllers' own plant -- or only the 4 with ``phi > 0``
  (``corners = 4``, the design set's default): the ideal rig is symmetric under
  ``(phi, theta) -> (-phi, -theta)`` (a half turn about the yaw axis maps the rotor layout
  onto itself), and the paper gains' runs from mirrored corners agree to 4 digits;
* ``plants`` Monte-Carlo plants of the sweep's spread at ``sigma`` (0.1), each from a
  random start;
* two *stress* plants at ``stress_sigmas`` (2) standard deviations of the spread along the
  direction that matters most (``stress = True``): the spin-up kick of the yaw command
  on the frame scales as ``Jp sqrt(b) / (Iz d)`` (``c = Jp / (2 d Omega_ss)`` with
  ``Omega_ss ~ 1 / sqrt(b)``, per unit of ``Iz``; docs/controllers.md), so one plant has
  Iz, Ix, Iy and d low and Jp and b high by ``exp(2 sigma)`` (kick x2.0 = exp(0.7), past
  the 1-in-1000 tail of the spread, exp(3.1 * 0.18) = 1.75), the other the opposite
  (sluggish, weak authority), each from the corner start ``(0.68, 0.68, 3.0)``. Random
  plants alone miss that tail: the first robust LQR, tuned without them, failed on
  1 plant in 100 (Iz x0.73) in a limit cycle on the rotor limits;
* the ``uncertain`` plant, from a random start;
* ``realistic`` runs (encoders, estimated rates, delay, PWM levels, motor lag) with their
  own noise seeds, each on a Monte-Carlo plant and from a random start;
* the fault scenarios ``torque_step``, ``rotor_loss`` and ``stops`` (on the realistic rig,
  their own start), so that integral action and recovery are part of the objective.

Every random draw (plants, starts, noise seeds) comes from the set's ``seed``; the
validation set is the same recipe with another seed (:data:`VALIDATION_SEED`), so the
tuner never sees its plants, starts or noise. Horizons are the goals' (issue 16): runs
from a start have ``duration_s`` (30 s, the goals' start grid), the fault runs their
scenario's own (10 s) unless ``fault_duration_s`` is set. ``realistic_starts`` adds starts
on the realistic rig with its own noise seed (the goals' conditions: starts they failed on).

The search runs until CMA-ES's own stopping criterion (:data:`TOLFUN`), with a safety cap
on generations that is reported as such (``stopped_by``).

Search: CMA-ES (``cma``, Hansen's reference implementation: a kept, well-tested optimizer
that needs no gradient, copes with the rugged objective and is deterministic given its
seed) over the controller's ``robust_tunable`` parameters (falling back to ``tunable``)
mapped to the unit cube (log scales as logs), with its ``robust_options`` fixed (e.g.
integral action). The search starts from the ``paper`` gains where they lie inside the box
(else the box's centre). CMA-ES ranks candidates, so the constraint enters as a
lexicographic score, :func:`score`: ``failures * FAILURE_PENALTY + p90`` -- any candidate
with fewer failures ranks better, and among feasible ones the percentile decides. Each
generation's candidates are evaluated together as one sweep (``run_sweep``: all cores, or
a Dask cluster), and the result does not depend on the workers.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import Perturbation
from quadrig_mj.sim.scenario import Scenario
from quadrig_mj.sim.scenarios import load_scenario
from quadrig_mj.studies.engine import run_sweep
from quadrig_mj.studies.jobs import Job, PlantSpread, _seed_int, job_seeds
from quadrig_mj.studies import tuning
from quadrig_mj.studies.robustness import (START_HORIZON_S, TILT_BOUND_RAD, YAW_BOUND_RAD,
                                           SetSummary, failure_reason, summarize)

#: The percentile of the ITSE over the case set that the robust tuner minimizes.
ROBUST_PERCENTILE = 90.0
#: Bounds of the starts at rest [rad]: |phi|, |theta| <= 0.68, |psi| <= 3.0.
START_BOUNDS = (TILT_BOUND_RAD, TILT_BOUND_RAD, YAW_BOUND_RAD)
#: Score of each failed run: more than any ITSE percentile a candidate can reach.
FAILURE_PENALTY = 1.0e6
#: Seeds of the shipped design and validation sets (the Monte-Carlo goal uses neither).
DESIGN_SEED = 1
VALIDATION_SEED = 2
#: The shipped robust gain set (package data), written by ``quadrig tune --objective robust``.
ROBUST_PATH = tuning.gain_set_path("robust")
#: Fault scenarios in every case set.
FAULT_CASES = ("torque_step", "rotor_loss", "stops")


@dataclass(frozen=True)
class CaseSet:
    """A fixed, seeded set of runs a controller is scored on (module doc)."""

    seed: int = DESIGN_SEED
    plants: int = 6
    realistic: int = 4
    sigma: float = 0.1
    #: Horizon of the runs from a start (corners, plants, stress, uncertain, realistic)
    #: [s]: the goals' horizon for the start grid (robustness.START_HORIZON_S).
    duration_s: float = START_HORIZON_S
    #: Horizon of the fault runs [s]; 0: each fault scenario's own (the goals' horizon).
    fault_duration_s: float = 0.0
    corners: int = 4
    uncertain: bool = True
    faults: tuple[str, ...] = FAULT_CASES
    stress: bool = True
    stress_sigmas: float = 2.0
    #: Bounds of the starts [rad] (the corners and the random starts).
    start_bounds: tuple[float, float, float] = START_BOUNDS
    #: Starts at rest (phi, theta, psi) [rad] run on the ``realistic`` rig with its own
    #: noise seed (the goals' start-grid conditions), e.g. starts a goal failed on.
    realistic_starts: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        b = self.start_bounds
        if not (len(b) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                    and math.isfinite(v) and v >= 0 for v in b)):
            raise QuadrigError(f"case set: start_bounds = {b!r} needs three numbers >= 0 [rad]")
        for k in ("plants", "realistic"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise QuadrigError(f"case set: {k} = {v!r} must be a whole number >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise QuadrigError(f"case set: seed = {self.seed!r} must be a whole number >= 0")
        if not (isinstance(self.duration_s, (int, float)) and math.isfinite(self.duration_s)
                and self.duration_s > 0):
            raise QuadrigError(f"case set: duration_s = {self.duration_s!r} must be > 0")
        f = self.fault_duration_s
        if not (isinstance(f, (int, float)) and math.isfinite(f) and f >= 0):
            raise QuadrigError(f"case set: fault_duration_s = {f!r} must be >= 0 (0: the "
                               "fault scenario's own)")
        for x0 in self.realistic_starts:
            if not (len(x0) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v)
                                         for v in x0)):
                raise QuadrigError(f"case set: realistic start {x0!r} needs three angles "
                                   "[rad]")
        if self.corners not in (0, 4, 8):
            raise QuadrigError(f"case set: corners = {self.corners!r} must be 0, 4 or 8")
        PlantSpread.uniform(self.sigma)  # checks sigma


@dataclass(frozen=True)
class Case:
    """One run of a case set, without the controller: scenario, optional plant draw."""

    tag: str
    scenario: Scenario
    plant: PlantSpread | None = None
    seed: int = 0  # the plant draw's seed (Monte-Carlo cases)


def corners(bounds: Sequence[float] = START_BOUNDS) -> list[tuple[float, float, float]]:
    """The 8 corners of ``bounds`` (phi, theta, psi) [rad]."""
    a, b, c = (float(v) for v in bounds)
    return [(sa * a, sb * b, sc * c) for sa in (1, -1) for sb in (1, -1) for sc in (1, -1)]
    # (the first 4 have phi > 0: the mirror images of the last 4)


def _start(rng: np.random.Generator, bounds: Sequence[float]) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(-1.0, 1.0, 3) * np.asarray(bounds, float))


def cases(cs: CaseSet) -> list[Case]:
    """The runs of ``cs``, in a fixed order (module doc)."""
    seeds = job_seeds(cs.seed, 4)
    starts = np.random.default_rng(seeds[0])
    noise = np.random.default_rng(seeds[1])
    plant_seeds = iter(_seed_int(s) for s in seeds[2].spawn(cs.plants + cs.realistic))
    spread = PlantSpread.uniform(cs.sigma)

    def scenario(builtin: str, duration_s: float = cs.duration_s, **changes: Any) -> Scenario:
        sc = load_scenario(builtin).scenario
        return dataclasses.replace(sc, duration_s=float(duration_s or sc.duration_s),
                                   **changes)

    def start() -> tuple[float, float, float]:
        return _start(starts, cs.start_bounds)

    out: list[Case] = []
    if cs.corners:
        for i, x0 in enumerate(corners(cs.start_bounds)[:cs.corners]):
            out.append(Case(f"corner{i}", scenario("nominal", name=f"corner{i}",
                                                   initial_angles_rad=x0)))
    for i in range(cs.plants):
        out.append(Case(f"plant{i}", scenario("nominal", name=f"plant{i}",
                                              initial_angles_rad=start()),
                        plant=spread, seed=next(plant_seeds)))
    if cs.stress:
        k = math.exp(cs.stress_sigmas * cs.sigma)
        for tag, f in (("stress-kick", 1.0 / k), ("stress-sluggish", k)):
            pert = Perturbation(inertia=(f, f, f), jp=1.0 / f, b=1.0 / f, d=f)
            out.append(Case(tag, scenario("nominal", name=tag, perturbation=pert,
                                          initial_angles_rad=corners(cs.start_bounds)[0])))
    if cs.uncertain:
        out.append(Case("uncertain", scenario("uncertain", initial_angles_rad=start())))
    for i in range(cs.realistic):
        out.append(Case(f"realistic{i}",
                        scenario("realistic", name=f"realistic{i}",
                                 initial_angles_rad=start(),
                                 seed=int(noise.integers(0, 2**31))),
                        plant=spread, seed=next(plant_seeds)))
    for i, x0 in enumerate(cs.realistic_starts):
        out.append(Case(f"realistic-start{i}",
                        scenario("realistic", name=f"realistic-start{i}",
                                 initial_angles_rad=tuple(float(v) for v in x0))))
    for name in cs.faults:
        out.append(Case(name, scenario(name, cs.fault_duration_s)))
    return out


def case_jobs(controller: str, configs: Sequence[Mapping[str, Any]],
              set_cases: Sequence[Case]) -> list[Job]:
    """Every configuration on every case: job ``i * len(cases) + j`` is config i, case j."""
    jobs = []
    for i, cfg in enumerate(configs):
        frozen = Job.freeze(cfg)
        for j, c in enumerate(set_cases):
            jobs.append(Job(job_id=i * len(set_cases) + j, controller=controller,
                            scenario=c.scenario, config=frozen, seed=c.seed,
                            tags=(("candidate", i), ("case", c.tag)), plant=c.plant))
    return jobs


def score(summary: SetSummary) -> float:
    """The tuner's score of a candidate (lower is better): ``failures * FAILURE_PENALTY``
    plus the :data:`ROBUST_PERCENTILE`-th ITSE percentile (``itse_p90``) of the runs that
    did not fail (module doc)."""
    rest = summary.itse_p90
    if not math.isfinite(rest):
        rest = FAILURE_PENALTY  # nothing regulated: worse than one failure more
    return summary.failures * FAILURE_PENALTY + rest


Runner = Callable[[list[Job]], list[Mapping[str, Any]]]


def sweep_runner(workers: int | None = None, scheduler: str | None = None) -> Runner:
    """A runner that evaluates jobs with :func:`run_sweep` (rows in job order)."""
    def run(jobs: list[Job]) -> list[Mapping[str, Any]]:
        return run_sweep(jobs, workers=workers, scheduler=scheduler, progress=False).rows
    return run


def evaluate_configs(controller: str, configs: Sequence[Mapping[str, Any]],
                     set_cases: Sequence[Case], runner: Runner
                     ) -> list[tuple[SetSummary, list[Mapping[str, Any]]]]:
    """Summary and rows (case order) of each configuration on ``set_cases``."""
    rows = runner(case_jobs(controller, configs, set_cases))
    n = len(set_cases)
    out = []
    for i in range(len(configs)):
        mine = rows[i * n:(i + 1) * n]
        out.append((summarize(mine), mine))
    return out


#: CMA-ES's own stopping criteria (``es.stop()``; the search runs until one is met):
#: ``tolfun`` -- the scores of the last generation and the best scores of the recent
#: ones (cma's history, 10 + 30 dim / popsize generations) all lie within this many
#: rad^2 s^2 (the p90 ITSE of the design sets is 0.8-6 rad^2 s^2, so 1e-2 is 0.2-1.2 % of
#: it, below what a goal can tell apart: the goals are failures and a 0.01 rad bound;
#: with a failure in the generation its range is >= 1e6, so this stops only among
#: feasible candidates);
#: ``tolx`` -- every coordinate's step below this in unit-cube coordinates (1e-3 of a
#: log range of 2-4 decades is a 0.5-1 % change of a gain);
#: ``tolflatfitness`` -- this many generations in a row whose candidates all score the
#: same (once the steps are below the rounding, candidates round to one configuration);
#: ``tolstagnation`` (cma's default) -- no improvement of the median over many
#: generations. Any other cma criterion (``tolconditioncov``, ``tolfacupx``, ...) counts
#: too. ``generations`` is only a safety cap: a search it ends is reported as stopped by
#: the cap (``generation-cap``), not as converged. (The second round used 1e-3 and 1e-4:
#: measured, sliding mode's step fell by e only every ~20 generations of 30 s, so 1e-4
#: needed some 100+ generations per controller, 1-3 h each on 2 cores; issue 16.)
TOLFUN = 1e-2
TOLX = 1e-3
TOLFLATFITNESS = 3
#: The safety cap on generations (``quadrig tune --generations`` changes it).
GENERATION_CAP = 200
#: The ``stopped_by`` key of a search that the cap ended.
CAP_STOP = "generation-cap"


@dataclass(frozen=True)
class RobustSettings:
    """CMA-ES search: generations of ``popsize`` candidates (0: cma's default,
    4 + 3 ln(dim)) until CMA-ES's own stopping criterion (``tolfun``, ``tolx``,
    ``tolflatfitness``, ...; :data:`TOLFUN`) or at most ``generations`` (a safety cap),
    first step ``sigma0`` in unit-cube coordinates, the optimizer's ``seed``; parameters
    rounded to ``significant_digits`` before they are run.
    ``start_from``: another controller whose entry in the robust gains file is the start
    (same parameter names; e.g. gain scheduling from LQR's weights) instead of the
    ``paper`` set; ``generations = 0`` evaluates the start alone (no search)."""

    generations: int = GENERATION_CAP
    popsize: int = 0
    sigma0: float = 0.2
    seed: int = 1
    significant_digits: int = 4
    tolfun: float = TOLFUN
    tolx: float = TOLX
    tolflatfitness: int = TOLFLATFITNESS
    start_from: str = ""
    #: Start values that replace the start set's (e.g. when the paper gains cannot work
    #: with the robust options), as (key, value) pairs.
    start_values: tuple[tuple[str, float], ...] = ()
    design: CaseSet = field(default_factory=CaseSet)
    validation: CaseSet = field(default_factory=lambda: CaseSet(
        seed=VALIDATION_SEED, plants=12, realistic=6, corners=8))

    def __post_init__(self) -> None:
        for k, lo in (("generations", 0), ("popsize", 0), ("seed", 1)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise QuadrigError(f"robust tuning: {k} = {v!r} must be a whole number >= {lo}")
        if not (math.isfinite(self.sigma0) and 0 < self.sigma0 <= 0.5):
            raise QuadrigError(f"robust tuning: sigma0 = {self.sigma0!r} must be in (0, 0.5]")
        for k in ("tolfun", "tolx"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise QuadrigError(f"robust tuning: {k} = {v!r} must be a number >= 0")
        v = self.tolflatfitness
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise QuadrigError(f"robust tuning: tolflatfitness = {v!r} must be a whole "
                               "number >= 1")


#: Per-controller settings of ``quadrig tune --objective robust`` (the shipped set was made
#: with them). Gain scheduling shares LQR's weights and equals it at hover but costs more
#: per run (a Riccati solve per step, full CARE solves when its warm-started Newton steps
#: fail), so it takes LQR's robust weights.
#: Feedback linearization's paper gains rely on the spin-up reaction to damp yaw
#: (kd_psi = 1.5e-4) and are unstable with the spin-up feed-forward on, so its search
#: starts from gentle hand-checked gains instead (tilt natural frequency 10 rad/s, damping
#: 1, integral 100 < kp kd; yaw kp 3, kd 3.5, with the fixed yaw integral 1 < kp kd: no
#: failure on the design set; yaw kp 0.3 or 10 reach the yaw stop from the corners).
#: Issue 16's second round (horizons equal to the goals', runs to CMA-ES's own criterion):
#: feedback linearization and sliding mode start from their first-round robust entries
#: (tuned on 15 s horizons, stopped by their generation budgets), written out here so that
#: the search does not depend on the file it rewrites, with a smaller first step (a local
#: refinement), and their design sets add the starts on the realistic rig that the goals
#: or a trial failed on: sliding mode's (0.68, -0.68, 1.5), 0.0109 rad off at 30 s, and
#: its next worst (0.0, 0.68, -1.5), 0.0088 rad, and the one the 1,000-plant goals failed
#: on with the second round's gains, (0.0, -0.68, -1.5), 0.0122 rad off at 30 s; for
#: feedback linearization two corners next to the yaw stops (it ended 0.0113 rad off from
#: a start near a stop).
SMC_REALISTIC_STARTS = ((0.68, -0.68, 1.5), (0.0, 0.68, -1.5), (0.0, -0.68, -1.5))
FL_REALISTIC_STARTS = ((0.68, 0.68, 3.0), (0.68, -0.68, -3.0))
DEFAULT_ROBUST_SETTINGS: dict[str, RobustSettings] = {
    # LQR's robust weights (and LQI), checked on gain scheduling's own design and
    # validation runs; a search of its own would cost ~5x LQR's (measured: one design-set
    # candidate in 42 s against 9 s, issue 16).
    "gain-scheduled": RobustSettings(start_from="lqr", generations=0),
    # First step 0.05 (not 0.2): with 0.2 (a factor ~6 on each gain) 16 of 20 design runs
    # failed on the best candidate of the first generation, its feasible region is narrow.
    # (The first round started from gentle hand-checked gains, kp 100, kd 20, ki 100 on
    # the tilts and kp 3, kd 3.5 on yaw; its result is the start here.)
    "feedback-linearization": RobustSettings(
        sigma0=0.05, start_values=(
            ("kp_phi", 35.81), ("kd_phi", 18.32), ("ki_phi", 220.6),
            ("kp_theta", 58.31), ("kd_theta", 8.999), ("ki_theta", 62.9),
            ("kp_psi", 4.011), ("kd_psi", 3.21)),
        design=CaseSet(realistic_starts=FL_REALISTIC_STARTS)),
    "sliding-mode": RobustSettings(
        sigma0=0.1, start_values=(
            ("alpha_phi", 39.05), ("alpha_theta", 4.374), ("alpha_psi", 3.375),
            ("sta_l_phi", 3.666), ("sta_l_theta", 17.06), ("sta_l_psi", 10.72)),
        design=CaseSet(realistic_starts=SMC_REALISTIC_STARTS)),
}


#: ``quadrig tune --objective robust --quick``: a first look in about a minute on 2 cores
#: (the LQR, measured in docs/robust-tuning.md): 2 generations of 4 candidates on a design
#: set of one Monte-Carlo plant, the two stress plants, the uncertain plant and one
#: realistic run (no corners, no faults; the full 15 s and start box: the shipped LQR
#: fails the stress-kick plant in 8 s), started from the shipped robust gains where there
#: are some; validated on twice as many plants.
QUICK_CASES = CaseSet(plants=1, realistic=1, corners=0, faults=(), duration_s=15.0)
QUICK_ROBUST: dict[str, Any] = {
    "generations": 2, "popsize": 4, "design": QUICK_CASES,
    "validation": dataclasses.replace(QUICK_CASES, seed=VALIDATION_SEED, plants=2)}


def default_robust_settings(controller: str) -> RobustSettings:
    """The settings ``quadrig tune CONTROLLER --objective robust`` uses."""
    return DEFAULT_ROBUST_SETTINGS.get(controller, RobustSettings())


def start_params(controller: str, settings: RobustSettings, robust_path=None) -> dict[str, Any]:
    """Where the search starts: ``settings.start_from``'s entry in ``robust_path`` (default
    the shipped robust set), else ``controller``'s ``paper`` gains (else the box centre)."""
    if not settings.start_from:
        base = tuning.tuned_params(controller, tuning.PAPER_PATH)
    else:
        path = ROBUST_PATH if robust_path is None else robust_path
        base = tuning.tuned_params(settings.start_from, path)
        if not base:
            raise QuadrigError(f"tune {controller}: start_from = {settings.start_from!r} has "
                               f"no entry in {path} (tune it first)")
    return {**base, **dict(settings.start_values)}


@dataclass(frozen=True)
class Generation:
    """One CMA-ES generation: best score in it, best so far, its candidates' scores."""

    index: int
    best: float
    best_so_far: float
    feasible: int
    scores: tuple[float, ...]


@dataclass(frozen=True)
class RobustResult:
    controller: str
    params: dict[str, Any]
    design: SetSummary
    validation: SetSummary
    start_params: dict[str, Any]
    start_design: SetSummary
    generations: tuple[Generation, ...]
    candidates: int
    runs: int
    wall_s: float
    settings: RobustSettings
    #: The design cases the result failed, one line each (``case: reason (final error)``);
    #: empty for a feasible result.
    failed_cases: tuple[str, ...] = ()
    #: What ended the search: CMA-ES's ``es.stop()`` (criterion -> its value), or
    #: ``{CAP_STOP: generations}`` when the safety cap did; empty with no search.
    stopped_by: tuple[tuple[str, Any], ...] = ()
    #: Candidates CMA-ES evaluated (``es.countevals``, repeats included; the start not).
    evaluations: int = 0

    @property
    def converged(self) -> bool:
        """Whether a CMA-ES criterion, not the safety cap, ended the search."""
        return bool(self.stopped_by) and CAP_STOP not in dict(self.stopped_by)

    def stop_text(self) -> str:
        """What ended the search, for a person."""
        stop = dict(self.stopped_by)
        if not stop:
            return "no search (the start alone)"
        if CAP_STOP in stop:
            return (f"the safety cap of {stop[CAP_STOP]} generations, NOT a CMA-ES stopping "
                    "criterion (not converged)")
        return "CMA-ES's " + ", ".join(f"{k} ({v!r})" for k, v in stop.items())

    @property
    def feasible(self) -> bool:
        """Whether the result ran its whole design set without a failure (the constraint)."""
        return self.design.failures == 0


def search_space(controller: str) -> tuple[dict[str, tuple[float, float, str]], dict[str, Any]]:
    """The parameters the robust tuner searches and the options it fixes for ``controller``."""
    cls = qc.resolve(controller)
    box = getattr(cls, "robust_tunable", None) or getattr(cls, "tunable", None)
    if not isinstance(box, Mapping) or not box:
        raise QuadrigError(f"tune: controller {controller!r} has no tunable ranges (a class "
                           "attribute robust_tunable or tunable = {key: (low, high, 'log' or "
                           "'linear')}; see docs/adding-a-controller.md)")
    return dict(box), dict(getattr(cls, "robust_options", None) or {})


def tune_robust(controller: str, start: Mapping[str, Any] | None = None,
                settings: RobustSettings = RobustSettings(), runner: Runner | None = None,
                progress: Callable[[str], None] | None = None) -> RobustResult:
    """Search ``controller``'s gains for least 90th-percentile ITSE with no failure on
    ``settings.design``, then evaluate the result on ``settings.validation`` (module doc).

    ``start``: parameter values to start from (default: the box's centre); values outside
    the box are clipped into it.
    """
    import cma

    runner = runner or sweep_runner()
    box, options = search_space(controller)
    space = tuning._Space(box, settings.significant_digits, controller)
    start = dict(start or {})
    x0 = [space.unit(k, float(start[k])) if k in start else 0.5 for k in space.keys]
    design_cases = cases(settings.design)
    t0 = time.perf_counter()
    runs = [0]

    def config(u: Sequence[float]) -> dict[str, Any]:
        return {**options, **dict(space.params(tuple(float(v) for v in u)))}

    cache: dict[tuple, tuple[float, SetSummary]] = {}
    failed: dict[tuple, tuple[str, ...]] = {}  # per candidate: its failed design cases

    def evaluate(us: Sequence[Sequence[float]]) -> list[tuple[float, SetSummary]]:
        cfgs = [config(u) for u in us]
        keys = [tuple(sorted(c.items())) for c in cfgs]
        new = [i for i, k in enumerate(keys) if k not in cache and k not in keys[:i]]
        for i, (s, rows) in zip(new, evaluate_configs(controller, [cfgs[i] for i in new],
                                                      design_cases, runner)):
            cache[keys[i]] = (score(s), s)
            failed[keys[i]] = failed_case_lines(rows)
        runs[0] += len(new) * len(design_cases)
        return [cache[k] for k in keys]

    (f_start, s_start), = evaluate([x0])
    best_u, best_f = list(x0), f_start
    if progress:
        progress(f"{controller}: start {s_start.failures}/{s_start.runs} failures, "
                 f"p90 ITSE {s_start.itse_p90:.4g} ({len(design_cases)} cases)")
    # cma's own maxiter is set past the cap so that the cap is the tuner's, reported as such
    opts = {"seed": settings.seed, "bounds": [0.0, 1.0], "verbose": -9,
            "maxiter": settings.generations + 1, "tolx": settings.tolx,
            "tolfun": settings.tolfun, "tolflatfitness": settings.tolflatfitness}
    if settings.popsize:
        opts["popsize"] = settings.popsize
    es = cma.CMAEvolutionStrategy(x0, settings.sigma0, opts) if settings.generations else None
    gens: list[Generation] = []
    while es is not None and not es.stop() and len(gens) < settings.generations:
        us = es.ask()
        evals = evaluate(us)
        fs = [f for f, _ in evals]
        es.tell(us, fs)
        j = min(range(len(fs)), key=lambda i: (fs[i], i))
        if fs[j] < best_f:
            best_u, best_f = list(us[j]), fs[j]
        gens.append(Generation(len(gens), fs[j], best_f,
                               sum(s.failures == 0 for _, s in evals), tuple(fs)))
        if progress:
            progress(f"{controller}: generation {len(gens)} (cap {settings.generations}): "
                     f"best {_fmt(fs[j])}, best so far {_fmt(best_f)}, step "
                     f"{es.sigma:.3g} ({runs[0]} runs, {time.perf_counter() - t0:.0f} s)")
    stopped_by: tuple[tuple[str, Any], ...] = ()
    if es is not None:
        stop = es.stop()
        stopped_by = (tuple((str(k), _plain(v)) for k, v in stop.items()) if stop
                      else ((CAP_STOP, settings.generations),))
    params = config(best_u)
    _, design = cache[tuple(sorted(params.items()))]
    failed_cases = failed[tuple(sorted(params.items()))]
    validation, rows = evaluate_configs(controller, [params], cases(settings.validation),
                                        runner)[0]
    runs[0] += len(rows)
    return RobustResult(controller=controller, params=params, design=design,
                        validation=validation, start_params=config(x0), start_design=s_start,
                        generations=tuple(gens), candidates=len(cache), runs=runs[0],
                        wall_s=time.perf_counter() - t0, settings=settings,
                        failed_cases=failed_cases, stopped_by=stopped_by,
                        evaluations=int(es.countevals) if es is not None else 0)


def _plain(v: Any) -> Any:
    """A criterion's value from ``es.stop()`` as a plain TOML value."""
    if isinstance(v, (bool, int, float, str)):
        return v
    try:
        return [float(x) for x in v]
    except TypeError:
        return float(v) if isinstance(v, (np.floating, np.integer)) else str(v)


def failed_case_lines(rows: Sequence[Mapping[str, Any]]) -> tuple[str, ...]:
    """``case: reason (final error E rad)`` for each failed run of ``rows`` (case order)."""
    out = []
    for row in rows:
        why = failure_reason(row)
        if why:
            e = row.get("max_final_error_rad")
            err = f"final error {e:.3g} rad" if isinstance(e, (int, float)) else "no final error"
            out.append(f"{row.get('case', '?')}: {why} ({err})")
    return tuple(out)


def _fmt(f: float) -> str:
    n = int(f // FAILURE_PENALTY)
    return f"{n} failures" if n else f"p90 ITSE {f:.4g}"


def summary_table(s: SetSummary) -> dict[str, Any]:
    """A :class:`SetSummary` as a gains-file subtable (NaN entries left out, the failure
    reasons as one string)."""
    out: dict[str, Any] = {}
    for k, v in s.as_dict().items():
        if k == "reasons":
            out[k] = ", ".join(f"{why}: {n}" for why, n in v.items())
        elif not (isinstance(v, float) and not math.isfinite(v)):
            out[k] = v
    return out


#: Entry keys that change from one identical run to the next (left out by ``--check``).
VOLATILE_KEYS = ("wall_s",)


def entry(r: RobustResult) -> dict[str, Any]:
    """The gains-file entry of a robust result: what it optimized, the budget spent, the
    parameters, the search settings, the start's, design and validation summaries, and
    the convergence history (per generation: best score, best so far, feasible
    candidates; a score is ``failures * FAILURE_PENALTY + p90 ITSE``)."""
    st = r.settings

    def case_set(cs: CaseSet) -> dict[str, Any]:
        d = dataclasses.asdict(cs)
        d["faults"] = list(cs.faults)
        d["start_bounds"] = list(cs.start_bounds)
        d["realistic_starts"] = [list(x) for x in cs.realistic_starts]
        return d

    search = {"optimizer": "cma-es", "generations": st.generations, "popsize": st.popsize,
              "sigma0": st.sigma0, "seed": st.seed,
              "significant_digits": st.significant_digits, "tolfun": st.tolfun,
              "tolx": st.tolx, "tolflatfitness": st.tolflatfitness,
              "start_from": st.start_from, "start_values": dict(st.start_values)}
    search.update({f"design_{k}": v for k, v in case_set(st.design).items()})
    search.update({f"validation_{k}": v for k, v in case_set(st.validation).items()})
    infeasible = {} if r.feasible else {"feasible": False}
    return {"objective": "robust", **infeasible, "percentile": ROBUST_PERCENTILE,
            "generations_run": len(r.generations), "evaluations": r.evaluations,
            "stopped_by": dict(r.stopped_by), "converged": r.converged,
            "candidates": r.candidates, "runs": r.runs, "wall_s": round(r.wall_s, 1),
            "history_best": [g.best for g in r.generations],
            "history_best_so_far": [g.best_so_far for g in r.generations],
            "history_feasible": [g.feasible for g in r.generations],
            "params": dict(r.params), "search": search,
            "start": {**summary_table(r.start_design),
                      **{f"param_{k}": v for k, v in r.start_params.items()}},
            "design": summary_table(r.design), "validation": summary_table(r.validation)}


def same_entry(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two entries agree apart from :data:`VOLATILE_KEYS`."""
    def strip(e: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in e.items() if k not in VOLATILE_KEYS}
    return strip(a) == strip(b)


ROBUST_HEADER = """\
# The `robust` gain set: the default of every command except the reproduction of the
# seed's Tables 2.1-2.2 (which uses `paper`). Generated by
# `quadrig tune CONTROLLER --objective robust` (quadrig_mj/studies/robust.py), which
# reproduces each entry exactly (apart from wall_s); do not edit by hand. Each entry:
# least 90th-percentile ITSE [rad^2 s^2] over a seeded design set of plants, starts,
# realistic sensors and faults with zero failed runs as a hard constraint, searched by
# CMA-ES. `params` are the controller's parameters; `design`, `validation` (a separate
# set, other seeds) and `start` (the paper gains, clipped into the search box) summarize
# the runs; `history_*`: per generation, the best score (failures * 1e6 + p90 ITSE), the
# best so far, and how many candidates had no failure; `stopped_by`: the CMA-ES stopping
# criterion that ended the search (`generation-cap` if the safety cap did: not converged),
# `evaluations` the candidates CMA-ES evaluated. Entries without `stopped_by` predate it
# (they stopped on their generation budget).
"""


#: The header of a robust gains file that is not the shipped set (``--out FILE``).
USER_ROBUST_HEADER = """\
# Robust gains (quadrig --gains FILE), written by
# `quadrig tune CONTROLLER --objective robust --out FILE` (quadrig_mj/studies/robust.py):
# a user's tuning, not one of the shipped gain sets. Each entry: least 90th-percentile
# ITSE [rad^2 s^2] over a seeded design set of plants, starts, realistic sensors and
# faults with zero failed runs as a hard constraint, searched by CMA-ES. `params` are the
# controller's parameters; `design`, `validation` (a separate set, other seeds) and
# `start` summarize the runs; `history_*`: per generation, the best score
# (failures * 1e6 + p90 ITSE), the best so far, and how many candidates had no failure;
# `stopped_by`: the CMA-ES stopping criterion that ended the search (`generation-cap` if
# the safety cap did: not converged), `evaluations` the candidates CMA-ES evaluated.
"""

#: Added to a file's header while it holds an infeasible entry (``--allow-infeasible``).
INFEASIBLE_HEADER = """\
# INFEASIBLE: the entries with `feasible = false` ({names}) found no candidate without a
# failed design run (see their [NAME.design] reasons); written with --allow-infeasible.
"""


def is_shipped(path) -> bool:
    """Whether ``path`` is the shipped robust set's file."""
    from pathlib import Path

    try:
        return Path(path).resolve() == Path(ROBUST_PATH).resolve()
    except OSError:
        return False


def write_robust(results: Mapping[str, RobustResult], path=ROBUST_PATH) -> None:
    """Write (or update) a robust gains file; other controllers' entries are kept. Its
    header is the shipped set's (:data:`ROBUST_HEADER`) only in the shipped file, else
    :data:`USER_ROBUST_HEADER`; either gets :data:`INFEASIBLE_HEADER` while an entry of
    the file is infeasible."""
    from pathlib import Path

    new = {qc.gains_key(n): entry(r) for n, r in results.items()}
    path = Path(path)
    entries = {**(tuning.read_tuned_raw(path) if path.exists() else {}), **new}
    bad = [n for n, e in entries.items() if isinstance(e, Mapping) and e.get("feasible") is False]
    header = ROBUST_HEADER if is_shipped(path) else USER_ROBUST_HEADER
    if bad:
        header += INFEASIBLE_HEADER.format(names=", ".join(bad))
    tuning.write_entries(new, path, header=header, keep_header=False)
