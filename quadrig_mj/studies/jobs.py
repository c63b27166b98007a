"""The runs of a study: :class:`Job`, the Monte-Carlo plant spread, and job-list builders.

A sweep is a list of jobs (controller, configuration, scenario, seed, tags); every random
draw comes from a per-job ``numpy.random.SeedSequence`` spawned from one master seed, so a
job's outcome depends on the job alone, never on the workers or the scheduler that run it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import product
from typing import Any

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import Perturbation, Rig
from quadrig_mj.plant.voltage import VOLTAGE
from quadrig_mj.sim.scenario import Scenario

@dataclass(frozen=True)
class Job:
    """One run of a sweep.

    ``config`` is the controller configuration as sorted ``(key, value)`` pairs (hashable);
    ``seed`` the job's own seed (from :func:`job_seeds`); ``tags`` extra columns for the
    table (e.g. the grid values). With ``plant`` set, the run's plant is drawn from that
    spread with the job's seed (by the worker, see :meth:`PlantSpread.draw`) on top of the
    scenario's own perturbation, and the drawn factors become columns ``k_*``.
    """

    job_id: int
    controller: str
    scenario: Scenario
    config: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    tags: tuple[tuple[str, Any], ...] = ()
    plant: "PlantSpread | None" = None

    @staticmethod
    def freeze(config: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
        return tuple(sorted((config or {}).items()))


def job_seeds(master_seed: int, n: int) -> list[np.random.SeedSequence]:
    """``n`` independent child seed sequences of one master seed (job i gets child i)."""
    if isinstance(master_seed, bool) or not isinstance(master_seed, (int, np.integer)) \
            or master_seed < 0:
        raise QuadrigError(f"seed {master_seed!r} must be a whole number >= 0")
    return np.random.SeedSequence(int(master_seed)).spawn(n)


def _seed_int(ss: np.random.SeedSequence) -> int:
    return int(ss.generate_state(1, np.uint64)[0])


def plant_seeds(master_seed: int, n: int) -> list[int]:
    """The seeds of Monte-Carlo plants 0..n-1 of ``master_seed`` (plant i: child i, see
    :func:`job_seeds`); :meth:`PlantSpread.draw` turns one into a plant."""
    return [_seed_int(ss) for ss in job_seeds(master_seed, n)]


@dataclass(frozen=True)
class PlantSpread:
    """Spread of the Monte-Carlo plant: ``ln(factor) ~ N(0, sigma^2)``, independently.

    Each field is sigma of the natural log of one multiplicative factor: Ix, Iy, Iz (the
    assembly inertias), Jp (propeller spin inertia), b (thrust) and d (drag) coefficients.
    sigma = 0.1 puts 95 % of the factors within exp(+-1.96 * 0.1) = [0.82, 1.22].
    """

    Ix: float = 0.1
    Iy: float = 0.1
    Iz: float = 0.1
    Jp: float = 0.1
    b: float = 0.1
    d: float = 0.1

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0 or v > 1:
                raise QuadrigError(f"spread {f.name} = {v!r} must be a number in [0, 1] "
                                   "(sigma of the log factor)")

    @classmethod
    def uniform(cls, sigma: float) -> "PlantSpread":
        return cls(*(sigma,) * 6)

    @classmethod
    def for_scenario(cls, sigma: float, scenario: Scenario) -> "PlantSpread":
        """:meth:`uniform` on a rotor-speed rig; on a voltage rig (whose plant takes only
        the factors b and d, on Kf and Kt) ``sigma`` on b and d and none on the rest."""
        if scenario.input_kind == VOLTAGE:
            return cls(0.0, 0.0, 0.0, 0.0, sigma, sigma)
        return cls.uniform(sigma)

    def factors(self, rng: np.random.Generator) -> np.ndarray:
        """One draw of the six factors (Ix, Iy, Iz, Jp, b, d)."""
        sig = np.array([getattr(self, f.name) for f in dataclasses.fields(self)])
        return np.exp(sig * rng.standard_normal(6))

    def draw(self, seed: int, base: Perturbation,
             build: Callable[[Perturbation], Rig]) -> tuple[Perturbation, Rig, int]:
        """The plant of one job: factors from ``seed``'s stream times ``base``'s factors.

        Independent factors can make a body's inertia unphysical (MuJoCo requires
        A + B >= C for its principal inertias, and the frame must keep a positive inertia
        once the propellers' share is taken out); such draws are rejected and the next draw
        of the same stream is taken, so the distribution is the log-normal conditioned on a
        physical plant. Returns the perturbation, the compiled rig and the number of draws.
        """
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        for attempt in range(1, MAX_PLANT_DRAWS + 1):
            k = self.factors(rng)
            pert = Perturbation(inertia=(base.inertia[0] * float(k[0]),
                                         base.inertia[1] * float(k[1]),
                                         base.inertia[2] * float(k[2])),
                                jp=base.jp * float(k[3]), b=base.b * float(k[4]),
                                d=base.d * float(k[5]))
            try:
                return pert, build(pert), attempt
            except QuadrigError:
                continue
        raise QuadrigError(f"no physical plant in {MAX_PLANT_DRAWS} draws of spread {self} "
                           f"(seed {seed}): the spread is too wide for this model")


#: Draws of one job's plant before the spread is declared too wide.
MAX_PLANT_DRAWS = 100


def _perturbation_tags(p: Perturbation) -> tuple[tuple[str, float], ...]:
    return (("k_Ix", p.inertia[0]), ("k_Iy", p.inertia[1]), ("k_Iz", p.inertia[2]),
            ("k_Jp", p.jp), ("k_b", p.b), ("k_d", p.d))


def monte_carlo_jobs(controllers: Sequence[str], n: int, seed: int, scenario: Scenario,
                     spread: PlantSpread = PlantSpread(),
                     configs: Mapping[str, Mapping[str, Any]] | None = None) -> list[Job]:
    """Every controller on the same ``n`` random plants (common random numbers).

    Plant ``i`` is drawn from child ``i`` of the master ``seed`` (by the worker, see
    :meth:`PlantSpread.draw`), so the first plants of a larger sweep are the plants of a
    smaller one. Jobs are plant-major: job id ``i * len(controllers) + c``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise QuadrigError(f"number of runs {n!r} must be a whole number >= 1")
    if not controllers:
        raise QuadrigError("no controllers given")
    configs = configs or {}
    jobs = []
    for i, plant_seed in enumerate(plant_seeds(seed, n)):
        sc = dataclasses.replace(scenario, name=f"{scenario.name}-mc{i}")
        for c, name in enumerate(controllers):
            jobs.append(Job(job_id=i * len(controllers) + c, controller=name, scenario=sc,
                            config=Job.freeze(configs.get(name)), seed=plant_seed,
                            tags=(("plant", i),), plant=spread))
    return jobs


def grid_jobs(controller: str, grid: Mapping[str, Sequence[Any]], scenario: Scenario,
              base_config: Mapping[str, Any] | None = None, seed: int = 0) -> list[Job]:
    """A tuning grid: the Cartesian product of ``grid``'s values over ``base_config``."""
    keys = list(grid)
    for k in keys:
        if len(grid[k]) == 0:
            raise QuadrigError(f"grid parameter '{k}' has no values")
    combos = list(product(*(grid[k] for k in keys)))
    jobs = []
    for i, (vals, ss) in enumerate(zip(combos, job_seeds(seed, len(combos)))):
        cfg = dict(base_config or {})
        cfg.update(zip(keys, vals))
        jobs.append(Job(job_id=i, controller=controller, scenario=scenario,
                        config=Job.freeze(cfg), seed=_seed_int(ss), tags=tuple(zip(keys, vals))))
    return jobs


def initial_state_jobs(controller: str, angles_rad: Iterable[Sequence[float]],
                       scenario: Scenario, config: Mapping[str, Any] | None = None,
                       seed: int = 0) -> list[Job]:
    """One run per initial attitude (phi, theta, psi) [rad] (rates from ``scenario``)."""
    angles = [tuple(float(a) for a in v) for v in angles_rad]
    jobs = []
    for i, (a, ss) in enumerate(zip(angles, job_seeds(seed, len(angles)))):
        sc = dataclasses.replace(scenario, name=f"{scenario.name}-x0-{i}", initial_angles_rad=a)
        jobs.append(Job(job_id=i, controller=controller, scenario=sc,
                        config=Job.freeze(config), seed=_seed_int(ss),
                        tags=(("phi0", a[0]), ("theta0", a[1]), ("psi0", a[2]))))
    return jobs
