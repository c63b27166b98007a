"""Scripted runs without the CLI: load a scenario, make a controller, run, get arrays.

Example::

    from quadrig_mj import api

    spec = api.load_scenario("nominal", initial_angles_rad=(0.2, 0.0, 0.0), duration_s=5.0)
    out = api.run(spec, "lqr")               # the robust gains (gains="paper", "defaults", FILE)
    out.t, out.angles, out.omega_cmd         # numpy arrays [s], [rad], [rad/s]
    out.metrics.itse                         # [rad^2 s^2], see quadrig_mj.sim.metrics
    out.passed, out.status, out.message      # the verdict, as quadrig run: quadrig_mj.sim.verdict
    api.run(spec, "pid", config={"kd_psi": 2.0})  # one parameter changed (CLI: --set)
    plants = api.perturb(20, sigma=0.1, seed=0)   # the sweep's random plants
    table = api.sweep(["lqr", "pid"], n=20)       # quadrig sweep without the files

Every function raises :class:`quadrig_mj.QuadrigError` (one line) on bad input.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError
from quadrig_mj.sim.loop import Observer, Result, run_batch
from quadrig_mj.sim.metrics import Metrics, compute
from quadrig_mj.sim.verdict import passed
from quadrig_mj.sim.reference import Reference, parse_steps  # noqa: F401
from quadrig_mj.sim.scenario import operating_input
from quadrig_mj.sim.scenarios import ScenarioSpec, controllers_model, load_scenario as _load
from quadrig_mj.sim.gains import (GAINS, GainSet, Gains, controller_config,  # noqa: F401
                                  gain_set, make_controller)

def load_scenario(name_or_path: str | Path = "nominal", *,
                  initial_angles_rad: Sequence[float] | None = None,
                  duration_s: float | None = None,
                  reference: Reference | None = None,
                  rig: str | Path | None = None) -> ScenarioSpec:
    """A built-in scenario or a TOML file, optionally on another rig (``"seed"``,
    ``"hover"`` or a rig folder: docs/rigs.md; a scenario file that names its rig takes
    only that one) and with another initial attitude [rad] (the rig's three state angles:
    phi, theta, psi on the seed's rig), horizon [s] or
    :class:`~quadrig_mj.sim.reference.Reference` (which replaces the file's
    ``[reference]``; e.g. ``parse_steps(["psi=0.5@1"])``)."""
    spec = _load(name_or_path).with_rig(rig)
    if initial_angles_rad is None and duration_s is None and reference is None:
        return spec
    angles = None if initial_angles_rad is None else tuple(float(a) for a in initial_angles_rad)
    return spec.with_overrides(initial_angles_rad=angles, duration_s=duration_s,
                               reference=reference)


@dataclass(frozen=True)
class RunOutput:
    """A finished run: the raw :class:`Result`, its :class:`Metrics` and array views;
    ``gains_used``: which gains a controller given by name ran with, in words
    (:meth:`GainSet.source`: says when the set had no entry and the defaults ran; empty
    for a controller object)."""

    result: Result
    metrics: Metrics
    gains_used: str = ""
    #: Warnings about the run itself (not its metrics), e.g. a reference the controller
    #: ignored (:func:`reference_warning`).
    notes: tuple[str, ...] = ()
    #: The parameters a controller given by name ran with: its overrides of the defaults,
    #: resolved once (:func:`controller_config`; ``{}`` for a controller object).
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def warnings(self) -> list[str]:
        """Every warning of the run: :attr:`notes`, then the metrics'
        (:func:`~quadrig_mj.sim.metrics.status_warnings`, naming the rig's input limits)."""
        from quadrig_mj.sim.metrics import status_warnings

        return list(self.notes) + status_warnings(
            self.metrics, input_kind=self.result.input_kind)

    @property
    def status(self) -> str:
        """The run's status (``ok``, ``not-regulated``, ``diverged``, ``limit-hit``,
        ``saturated``): :func:`quadrig_mj.sim.verdict.verdict`, as everywhere."""
        return self.result.status

    @property
    def message(self) -> str:
        """Why the run did not pass, in one line (``""`` when it passed)."""
        return self.result.message

    @property
    def passed(self) -> bool:
        """Whether the run passed (status ``ok``: within its scenario's ``[criteria]``)."""
        return passed(self.result.status)

    @property
    def t(self) -> np.ndarray:
        """Sample times [s], one per control step plus the final state."""
        return self.result.t

    @property
    def x(self) -> np.ndarray:
        """Frame state (phi, theta, psi, phi_dot, theta_dot, psi_dot) [rad, rad/s]."""
        return self.result.x

    @property
    def angles(self) -> np.ndarray:
        """(phi, theta, psi) [rad]."""
        return self.result.x[:, :3]

    @property
    def omega(self) -> np.ndarray:
        """Measured rotor speeds [rad/s] at the sample times."""
        return self.result.omega

    @property
    def omega_cmd(self) -> np.ndarray:
        """Rotor-speed commands after the limits [rad/s], one per control step."""
        return self.result.omega_cmd

    @property
    def saturated(self) -> np.ndarray:
        return self.result.saturated


def run(spec: ScenarioSpec | str | Path = "nominal", controller: Any = "lqr", *,
        config: Mapping[str, Any] | None = None, gains: Gains = None,
        observers: Sequence[Observer] = (), rig: str | Path | None = None) -> RunOutput:
    """Simulate one run and compute its metrics.

    Parameters
    ----------
    spec:
        A :class:`ScenarioSpec`, a built-in scenario name or a TOML path.
    controller:
        A controller name (built with :func:`make_controller`) or a controller object
        (the batch interface of :class:`quadrig_controllers.base.Controller`, or a scalar
        ``update(t, x, omega) -> Command`` with ``reset()``); ``config``/``gains`` apply to
        names only.
    gains:
        ``"robust"`` (None: the default), ``"paper"``, ``"defaults"`` or a gains file's
        path (:func:`gain_set`); a controller the set has no entry for runs on its
        defaults (:meth:`GainSet.source` says so). Gain sets are per rig.
    rig:
        ``"seed"``, ``"hover"`` or a rig folder (None: the scenario's rig, by default the
        seed's; :meth:`ScenarioSpec.with_rig`).
    """
    return run_many([spec], [controller], config=config, gains=gains,
                    observers=[observers], rig=rig)[0]


def run_many(specs: Sequence[ScenarioSpec | str | Path], controllers: Sequence[Any], *,
             config: Mapping[str, Any] | None = None, gains: Gains = None,
             observers: Sequence[Sequence[Observer]] | None = None,
             rig: str | Path | None = None) -> list[RunOutput]:
    """Simulate ``controllers[i]`` on ``specs[i]`` for every i, all in one closed loop
    (:func:`quadrig_mj.sim.loop.run_batch`): the same results as one :func:`run` each,
    in one pass. Runs of one controller name with the same parameters and model share one
    batch controller. ``observers[i]`` watch run i; ``rig`` as :func:`run`."""
    if len(specs) != len(controllers):
        raise QuadrigError(f"run_many: {len(specs)} scenarios but {len(controllers)} "
                           "controllers")
    specs = [(s if isinstance(s, ScenarioSpec) else _load(s)).with_rig(rig) for s in specs]
    gains = gain_set(gains)  # the file read and checked once
    shared: dict[tuple, Any] = {}
    ctls, used, cfgs = [], [], []
    for spec, c in zip(specs, controllers):
        used.append(gains.source(c, spec) if isinstance(c, str) else "")
        if isinstance(c, str):
            cfg = controller_config(c, spec, config, gains)
            cfgs.append(cfg)
            model = controllers_model(spec.scenario)
            key = (c, model, tuple(sorted(cfg.items(), key=str)))
            try:
                hash(key)
            except TypeError:  # unhashable configuration values: no sharing
                key = (id(spec), c)
            if key not in shared:
                shared[key] = qc.make(c, model, cfg)  # what make_controller builds
            ctls.append(shared[key])
        elif config:
            raise QuadrigError("run: config applies to a controller given by name, not to "
                               f"the controller object {c!r}")
        else:
            ctls.append(c)
            cfgs.append({})
    notes = [reference_warning(s, c) for s, c in zip(specs, ctls)]
    results = run_batch([s.scenario for s in specs], ctls, observers=observers)
    return [RunOutput(result=r, metrics=compute(r, operating_input(controllers_model(s.scenario))),
                      gains_used=u, notes=(w,) if w else (), config=cfg)
            for s, r, u, w, cfg in zip(specs, results, used, notes, cfgs)]


def ignores_reference(controller: Any) -> str:
    """The method (``"update"`` or ``"torques"``) through which ``controller`` (a class or
    an instance; batch or scalar) would be called without the reference, else ``""``: its
    ``update`` takes no ``ref``, or it is a
    :class:`~quadrig_controllers.allocation.TorqueController` with the library's
    ``update`` whose ``torques`` takes none. Such controllers (written before
    references) regulate to zero."""
    from quadrig_controllers.allocation import TorqueController
    from quadrig_controllers.base import PerRun, accepts_ref

    if isinstance(controller, PerRun):
        return "" if controller._takes_ref else "update"
    cls = controller if isinstance(controller, type) else type(controller)
    update = getattr(cls, "update", None)
    if issubclass(cls, TorqueController) and getattr(update, "__module__", "") in _LIBRARY:
        return "" if accepts_ref(cls.torques) else "torques"
    return "" if accepts_ref(update) else "update"


#: Modules whose torque-controller ``update`` hands ``ref`` on to ``torques``.
_LIBRARY = ("quadrig_controllers.allocation", "quadrig_controllers.integral")


def reference_warning(spec: ScenarioSpec, controller: Any) -> str:
    """A warning line when ``spec`` has a reference that ``controller`` (a name, class or
    instance) would not see (:func:`ignores_reference`), else ``""``."""
    if spec.scenario.reference.is_zero:
        return ""
    obj = qc.resolve(controller) if isinstance(controller, str) else controller
    method = ignores_reference(obj)
    if not method:
        return ""
    name = controller if isinstance(controller, str) else getattr(obj, "name",
                                                                  type(obj).__name__)
    return (f"controller {name} ignores the reference of scenario {spec.name}: its "
            f"{method}() takes no ref, so it regulated to zero (add ref=None and feed back "
            "x - ref: docs/adding-a-controller.md)")


def perturb(n: int, sigma: float = 0.1, seed: int = 0,
            scenario: ScenarioSpec | str | Path = "nominal") -> list[ScenarioSpec]:
    """The ``n`` random plants of ``quadrig sweep --n N --spread SIGMA --seed SEED``, each
    as a copy of ``scenario`` (named ``<scenario>-mc<i>``) with its drawn
    :class:`~quadrig_mj.plant.model.Perturbation` in ``.scenario.perturbation``.

    Each factor on Ix, Iy, Iz, Jp, b and d is ``exp(sigma z)``, ``z ~ N(0, 1)``
    independently, times the scenario's own factor. Plant i comes from child i of ``seed``
    (``numpy.random.SeedSequence``), so the first plants of a larger ``n`` are the plants of
    a smaller one, and ``run(perturb(n, sigma, seed)[i], c)`` is the sweep's run of ``c``
    on plant i. **Redraw rule** (:meth:`quadrig_mj.studies.jobs.PlantSpread.draw`):
    independent factors can make an inertia unphysical (MuJoCo needs A + B >= C for a
    body's principal inertias, and the frame must keep a positive inertia once the
    propellers' share is taken out); such a draw is rejected and the next draw of the same
    stream is taken (at most 100), so the plants follow the log-normal conditioned on a
    physical plant. Drawing factors by hand and applying them skips that rule: the
    rejected draws fail with ``inertia must satisfy A + B >= C``.

    Example:

    >>> from quadrig_mj import api
    >>> plants = api.perturb(3, sigma=0.1, seed=0)
    >>> [p.name for p in plants]
    ['nominal-mc0', 'nominal-mc1', 'nominal-mc2']
    >>> k = plants[0].scenario.perturbation
    >>> all(0.6 < f < 1.6 for f in (*k.inertia, k.jp, k.b, k.d))
    True
    >>> out = api.run(plants[0].with_overrides(duration_s=0.5), "lqr")
    >>> out.metrics.horizon_s
    0.5
    """
    import dataclasses

    from quadrig_mj.limits import MAX_SWEEP_PLANTS, check_count
    from quadrig_mj.plant.model import load_rig
    from quadrig_mj.studies.jobs import PlantSpread, plant_seeds

    if isinstance(n, bool) or not isinstance(n, int):
        raise QuadrigError(f"perturb: n = {n!r} must be a whole number >= 1")
    check_count("perturb: n", n, MAX_SWEEP_PLANTS)
    spec = scenario if isinstance(scenario, ScenarioSpec) else _load(scenario)
    spread = PlantSpread.uniform(sigma)
    sc = spec.scenario
    out = []
    for i, s in enumerate(plant_seeds(seed, n)):
        pert, _, _ = spread.draw(s, sc.perturbation, lambda p: load_rig(
            sc.model_path, motor_lag=sc.motor_lag, perturbation=p))
        out.append(dataclasses.replace(spec, scenario=dataclasses.replace(
            sc, name=f"{sc.name}-mc{i}", perturbation=pert)))
    return out


def sweep(controllers: Sequence[str] | str = "lqr", n: int = 100, sigma: float = 0.1,
          seed: int = 0, scenario: ScenarioSpec | str | Path = "nominal", *,
          gains: Gains = None, config: Mapping[str, Mapping[str, Any]] | None = None,
          workers: int | None = None, progress: bool = False,
          rig: str | Path | None = None) -> Any:
    """``quadrig sweep`` without the files: every controller on the same ``n`` random plants
    of :func:`perturb` (``sigma``, ``seed``), with the gains of ``gains`` and, per
    controller name, the overrides ``config[name]``. Returns the
    :class:`~quadrig_mj.studies.tables.SweepTable` (``.rows``: one dict per run, plant-major,
    with ``controller``, ``plant``, the drawn factors ``k_*``, ``status`` and the metrics;
    ``.write_csv(path)``); :func:`quadrig_mj.studies.tables.summarize` gives the sweep's
    per-controller summary. ``workers``: processes (default all cores; 1: this one).
    ``rig``: as :func:`run` (a voltage rig takes no ``[plant]`` factors: its sweep runs
    ``n`` copies of the nominal plant unless ``sigma`` is 0).

    Example:

    >>> from quadrig_mj import api
    >>> spec = api.load_scenario("nominal", duration_s=0.5)
    >>> table = api.sweep(["lqr", "pid"], n=2, scenario=spec, workers=1)
    >>> [(r["controller"], r["plant"]) for r in table.rows]
    [('lqr', 0), ('pid', 0), ('lqr', 1), ('pid', 1)]
    >>> table.rows[0]["k_Ix"] == api.perturb(2, scenario=spec)[0].scenario.perturbation.inertia[0]
    True
    """
    from quadrig_mj.studies.engine import run_sweep
    from quadrig_mj.studies.jobs import PlantSpread, monte_carlo_jobs

    names = [controllers] if isinstance(controllers, str) else list(controllers)
    for c in names:
        qc.resolve(c)
    for c in config or {}:
        if c not in names:
            raise QuadrigError(f"sweep: config names {c!r}, which is not among the "
                               f"controllers ({', '.join(names)})")
    spec = (scenario if isinstance(scenario, ScenarioSpec) else _load(scenario)).with_rig(rig)
    gset = gain_set(gains)
    configs = {c: controller_config(c, spec, (config or {}).get(c), gset) for c in names}
    jobs = monte_carlo_jobs(names, n, seed, spec.scenario,
                            PlantSpread.for_scenario(sigma, spec.scenario), configs)
    return run_sweep(jobs, workers=workers, progress=progress)
