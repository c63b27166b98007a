"""What defines one run except the controller: :class:`Scenario`.

A run's exit statuses (:attr:`quadrig_mj.sim.loop.Result.status`: ``ok``, ``not-regulated``,
``diverged``, ``limit-hit``, ``saturated``), their precedence and the one function that
decides them are in :mod:`quadrig_mj.sim.verdict`; they are re-exported here.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.limits import check_horizon
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.plant.model import (DEFAULT_MODEL, Perturbation, Rig, load_nominal_params,
                                    load_rig)
from quadrig_mj.plant.params import ANGLE_JOINTS, ROTOR_SPEED
from quadrig_mj.plant.rigdesc import (RigDescription, VoltageRig, check_rotor_speed, default_rig,
                                      encoders_in_state_order, load_rig_folder,
                                      read_description)
from quadrig_mj.plant.voltage import VOLTAGE, VoltageRigParams
from quadrig_mj.sim.faults import Fault, Recovery, RotorFault, SensorDropout, TorqueDisturbance
from quadrig_mj.sim.hardware import HardwareConfig
from quadrig_mj.sim.reference import Reference
from quadrig_mj.sim.verdict import (DIVERGED, LIMIT_HIT, NOT_REGULATED, OK,  # noqa: F401
                                    SATURATED, STATUSES, Criteria)

#: Accepted values of :attr:`Scenario.stops`.
STOP_MODES = ("end", "hold")
#: Accepted values of :attr:`Scenario.plant_model`: the rig in MuJoCo (the exact gimbal,
#: default) or the seed's own eqs. 2.1-2.3 with the controllers' lumped parameters
#: (:class:`quadrig_mj.sim.loop.SeedEngine`).
MUJOCO, SEED_EQUATIONS = "mujoco", "seed-equations"
PLANT_MODELS = (MUJOCO, SEED_EQUATIONS)


@dataclass(frozen=True)
class Scenario:
    """Everything that defines one run except the controller.

    ``initial_angles_rad`` is (phi, theta, psi); the run starts at hover rotor speed with
    ``initial_rates_rad_s`` = (phi_dot, theta_dot, psi_dot). ``perturbation`` makes the plant
    differ from the controllers' (nominal) model. ``timestep_s=None`` keeps the model's.

    Realism and faults (defaults: the ideal rig of the paper): ``hardware`` models the
    sensors and the board (:class:`~quadrig_mj.sim.hardware.HardwareConfig`), ``faults`` are
    injected at stated times, ``stops`` says what reaching a joint stop does ("end" the
    run or "hold" the frame), ``max_saturation_s`` [s] ends a run whose command stays cut
    by the limits that long (``None``: never), ``seed`` seeds the run's own random
    generator (sensor noise), ``recovery`` decides whether a run recovered.
    ``criteria`` says when a run has passed (:class:`~quadrig_mj.sim.verdict.Criteria`:
    final error within 0.01 rad by default; :mod:`quadrig_mj.sim.verdict`).

    ``plant_model`` is what is simulated: ``"mujoco"`` (the rig of the MJCF) or
    ``"seed-equations"`` (eqs. 2.1-2.3 with the lumped parameters of the same, perturbed,
    MJCF, integrated between control samples: :class:`~quadrig_mj.sim.loop.SeedEngine`).
    The seed's equations hold no motor lag, joint stops that catch the frame, rotor faults
    or applied torques: a seed-equations scenario with ``motor_lag``, ``stops = "hold"``
    or a rotor or torque fault is refused (sensors, board and sensor dropouts work on both
    plants: they are the loop's, not the plant's).

    ``reference`` is what the angles should follow (:class:`~quadrig_mj.sim.reference.Reference`;
    the default, zero, is regulation to level); it must stay inside the joint ranges over the
    horizon (:meth:`check_initial_angles`).

    ``rig`` is the folder of the rig (``rig.toml``; docs/rigs.md), ``None`` for the default
    rig (the seed's); set it with :func:`rig_fields`. A rotor-speed rig's MJCF is also
    ``model_path`` (the seed's plant code reads it); a voltage rig is compiled from its
    folder and has no motor lag, rotor faults, freeze guard or seed-equations plant
    (refused), and of the ``[plant]`` factors only ``b`` and ``d``, which scale its thrust
    and torque constants Kf and Kt. The state's three angles, the initial angles and the
    reference columns are in the rig's state order (``rig.toml`` ``model.state``).
    """

    name: str = "nominal"
    initial_angles_rad: tuple[float, float, float] = (0.5, 0.3, -0.2)
    initial_rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float = 10.0
    timestep_s: float | None = None
    control_period_s: float = 0.001
    perturbation: Perturbation = field(default_factory=Perturbation)
    motor_lag: bool = False
    model_path: str | None = None
    description: str = ""
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    faults: tuple[Fault, ...] = ()
    stops: str = "end"
    max_saturation_s: float | None = None
    seed: int = 0
    recovery: Recovery = field(default_factory=Recovery)
    reference: Reference = field(default_factory=Reference)
    plant_model: str = MUJOCO
    criteria: Criteria = field(default_factory=Criteria)
    rig: str | None = None

    def __post_init__(self) -> None:
        def finite_pos(name: str, v: Any) -> None:
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0):
                raise QuadrigError(f"scenario {self.name}: {name} = {v!r} must be a finite "
                                   "number > 0")

        finite_pos("duration_s", self.duration_s)
        finite_pos("control_period_s", self.control_period_s)
        if self.timestep_s is not None:
            finite_pos("timestep_s", self.timestep_s)
        for name, vec in (("initial_angles_rad", self.initial_angles_rad),
                          ("initial_rates_rad_s", self.initial_rates_rad_s)):
            if len(vec) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                        and math.isfinite(v) for v in vec):
                raise QuadrigError(f"scenario {self.name}: {name} = {list(vec)!r} needs three "
                                   "finite numbers")
        if self.control_period_s > self.duration_s:
            raise QuadrigError(f"scenario {self.name}: control_period_s = "
                               f"{self.control_period_s} exceeds duration_s = {self.duration_s}")
        if not isinstance(self.hardware, HardwareConfig):
            raise QuadrigError(f"scenario {self.name}: hardware = {self.hardware!r} must be a "
                               "HardwareConfig")
        if not isinstance(self.recovery, Recovery):
            raise QuadrigError(f"scenario {self.name}: recovery = {self.recovery!r} must be a "
                               "Recovery")
        if not isinstance(self.criteria, Criteria):
            raise QuadrigError(f"scenario {self.name}: criteria = {self.criteria!r} must be a "
                               "Criteria")
        by = self.criteria.settle_by_s
        if by is not None and by > self.duration_s:
            raise QuadrigError(f"scenario {self.name}: criteria settle_by_s = {by:g} s is "
                               f"after the end of the run (duration_s = {self.duration_s:g})")
        if not isinstance(self.reference, Reference):
            raise QuadrigError(f"scenario {self.name}: reference = {self.reference!r} must be "
                               "a Reference")
        if not isinstance(self.faults, tuple):
            raise QuadrigError(f"scenario {self.name}: faults = {self.faults!r} must be a tuple")
        for f in self.faults:
            if not isinstance(f, (RotorFault, SensorDropout, TorqueDisturbance)):
                raise QuadrigError(f"scenario {self.name}: {f!r} is not a fault")
            if f.start_s >= self.duration_s:
                raise QuadrigError(f"scenario {self.name}: fault time_s = {f.start_s} is not "
                                   f"before the end of the run (duration_s = {self.duration_s})")
        if self.stops not in STOP_MODES:
            raise QuadrigError(f"scenario {self.name}: stops = {self.stops!r} must be one of "
                               f"{', '.join(STOP_MODES)}")
        if self.max_saturation_s is not None:
            finite_pos("max_saturation_s", self.max_saturation_s)
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)
                and self.seed >= 0):
            raise QuadrigError(f"scenario {self.name}: seed = {self.seed!r} must be an "
                               "integer >= 0")
        self._check_plant_model()
        self._check_rig()
        check_horizon(f"scenario {self.name}", self.duration_s,
                      math.ceil(self.duration_s / self.control_period_s - 1e-9))

    def _check_plant_model(self) -> None:
        """A known plant model, and nothing the seed's equations cannot model."""
        where = f"scenario {self.name}: plant_model = {self.plant_model!r}"
        if self.plant_model not in PLANT_MODELS:
            raise QuadrigError(f"{where} must be one of {', '.join(PLANT_MODELS)}")
        if self.plant_model != SEED_EQUATIONS:
            return
        if self.motor_lag:
            raise QuadrigError(f"{where} has no motor lag: set motor_lag = false")
        if self.stops == "hold":
            raise QuadrigError(f"{where} has no joint stops to hold the frame: use "
                               "stops = \"end\"")
        for f in self.faults:
            if isinstance(f, (RotorFault, TorqueDisturbance)):
                raise QuadrigError(f"{where} cannot model the {type(f).__name__} at "
                                   f"t = {f.start_s} s (only sensor dropouts)")

    def _check_rig(self) -> None:
        """What a voltage rig cannot have (class doc)."""
        if self.rig is None:
            return
        if not isinstance(self.rig, str) or not self.rig:
            raise QuadrigError(f"scenario {self.name}: rig = {self.rig!r} must be a rig "
                               "folder's path")
        if self.input_kind != VOLTAGE:
            return
        where = f"scenario {self.name}: rig {self.rig_name} (input kind {VOLTAGE})"
        if self.plant_model != MUJOCO:
            raise QuadrigError(f"{where} has no seed-equations plant: plant_model = "
                               f"{self.plant_model!r}")
        if self.motor_lag:
            raise QuadrigError(f"{where} has no motor lag: set motor_lag = false")
        p = self.perturbation
        if p.inertia != (1.0, 1.0, 1.0) or p.jp != 1.0:
            raise QuadrigError(f"{where} takes only the [plant] factors b and d (they scale "
                               f"its Kf and Kt); inertia = {list(p.inertia)}, jp = {p.jp}")
        if self.hardware.freeze_guard:
            raise QuadrigError(f"{where} has no freeze guard (it predicts rotor-speed "
                               "dynamics)")
        for f in self.faults:
            if isinstance(f, RotorFault):
                raise QuadrigError(f"{where} cannot model the rotor fault at t = "
                                   f"{f.start_s} s (no rotors)")

    @property
    def rig_description(self) -> RigDescription:
        """The rig's description (``rig.toml``; the default rig's when ``rig`` is None)."""
        return _description(self.rig if self.rig is not None else default_rig())

    @property
    def input_kind(self) -> str:
        """The rig's input kind (``"rotor-speed"`` for the default rig)."""
        return ROTOR_SPEED if self.rig is None else self.rig_description.kind

    @property
    def rig_name(self) -> str:
        """The rig's name (``rig.toml``)."""
        return self.rig_description.name

    @property
    def angle_names(self) -> tuple[str, str, str]:
        """The names of the state's three angles: the seed's ``phi, theta, psi`` on a
        rotor-speed rig, the roles in state order (e.g. ``yaw, pitch, roll``) on a voltage
        rig."""
        return ANGLE_JOINTS if self.input_kind == ROTOR_SPEED else self.rig_description.state

    def sensing(self) -> tuple[HardwareConfig, np.ndarray | None]:
        """The sensors' configuration with ``rig_encoders`` resolved, and the encoders'
        signs (3,) in state order (None: every sign +1)."""
        hw = self.hardware
        if not hw.rig_encoders:
            return hw, None
        enc = encoders_in_state_order(self.rig_description)
        cprs = {c for c, _ in enc}
        if len(cprs) > 1:
            raise QuadrigError(f"scenario {self.name}: rig {self.rig_name}'s encoders have "
                               f"different counts per revolution {sorted(cprs)}; the "
                               "sensor model quantizes the three angles alike")
        hw = dataclasses.replace(hw, rig_encoders=False, encoder_cpr=cprs.pop(),
                                 encoder_decoding=1)
        signs = np.array([float(sg) for _, sg in enc])
        return hw, (None if (signs == 1.0).all() else signs)

    @property
    def rng_seed(self) -> int | None:
        """``seed`` if the run draws random numbers (sensor noise), else None."""
        hw = self.hardware
        noisy = hw.angle_noise_std_rad > 0 or (hw.rotor_speed_noise_std_rad_s > 0
                                               and hw.rotor_speed_feedback == "measured")
        return self.seed if noisy else None

    def substeps(self, timestep: float) -> int:
        """Physics steps per control step; the period must be a whole multiple."""
        n = self.control_period_s / timestep
        k = round(n)
        if k < 1 or abs(n - k) > 1e-9 * max(1.0, n):
            raise QuadrigError(f"scenario {self.name}: control_period_s = {self.control_period_s}"
                               f" is not a whole multiple of the timestep {timestep}")
        return k

    def control_steps(self) -> int:
        n = self.duration_s / self.control_period_s
        k = round(n)
        if abs(n - k) > 1e-9 * max(1.0, n):
            raise QuadrigError(f"scenario {self.name}: duration_s = {self.duration_s} is not a "
                               f"whole multiple of control_period_s = {self.control_period_s}")
        return k

    def build_rig(self) -> Rig | VoltageRig:
        """The plant: the rig (a voltage rig's folder, else the model file with this
        scenario's perturbation and motor lag)."""
        if self.input_kind == VOLTAGE:
            p = self.perturbation
            rig: Rig | VoltageRig = load_rig_folder(  # type: ignore[assignment]
                self.rig, edit=None if p.is_identity else _scale_voltage_gears(p.b, p.d))
        else:
            rig = load_rig(self.model_path, motor_lag=self.motor_lag,
                           perturbation=self.perturbation)
        if self.timestep_s is not None:
            rig.model.opt.timestep = self.timestep_s
        self.check_initial_angles(rig)
        return rig

    def check_initial_angles(self, rig: Rig | VoltageRig) -> None:
        """The initial attitude, and the reference at every sample time, must lie strictly
        inside ``rig``'s joint ranges."""
        ranges = dict(zip(("phi", "theta", "psi"), rig.state_ranges()))
        for name, a in zip(("phi", "theta", "psi"), self.initial_angles_rad):
            lo, hi = ranges[name]
            if not (lo < a < hi):
                name = self.angle_names[("phi", "theta", "psi").index(name)]
                raise QuadrigError(f"scenario {self.name}: initial {name} = {a} rad is outside "
                                   f"the joint range ({lo:.4f}, {hi:.4f}) rad")
        self.check_reference(ranges)

    def sample_times(self) -> np.ndarray:
        """The control sample times 0, dt, ..., duration_s [s] (the state rows of a run)."""
        return np.arange(self.control_steps() + 1) * self.control_period_s

    def check_reference(self, ranges: dict[str, tuple[float, float]]) -> None:
        """The reference strictly inside ``ranges`` (name -> (lo, hi) [rad]) at every
        sample time of the horizon."""
        if not self.reference.is_zero:
            self.reference.check_inside(f"scenario {self.name}", self.sample_times(), ranges)

    @property
    def plant_key(self) -> tuple:
        """What the compiled plant depends on (runs with equal keys share one ``MjModel``)."""
        return (self.model_path, self.motor_lag, self.perturbation, self.timestep_s, self.rig)

    @property
    def layout_key(self) -> tuple:
        """What the plant's data layout depends on (one ``mujoco.batch`` holds one layout;
        one loop, one plant model)."""
        return (self.model_path, self.motor_lag, self.plant_model, self.rig)

    def nominal_ranges(self) -> dict[str, tuple[float, float]]:
        """The unperturbed rig's joint ranges, keyed by the reference's column names
        ``phi, theta, psi`` (the state's three angles in order)."""
        if self.input_kind == VOLTAGE:
            return dict(zip(("phi", "theta", "psi"), nominal_rig(self.rig).state_ranges()))
        from quadrig_mj.plant.model import load_nominal_joint_ranges
        return load_nominal_joint_ranges(self.model_path)

    def nominal_timestep(self) -> float:
        """The physics step the rig's MJCF gives (before ``timestep_s``) [s]."""
        if self.input_kind == VOLTAGE:
            return nominal_rig(self.rig).params.timestep_s
        return load_nominal_params(self.model_path).timestep_s


def controllers_model(scenario: Scenario) -> LumpedParams | VoltageRigParams:
    """What the controllers know: the parameters of the *unperturbed* rig -- the lumped
    parameters of a rotor-speed MJCF, the read-back parameters of a voltage rig."""
    if scenario.input_kind == VOLTAGE:
        return nominal_rig(scenario.rig).params
    return LumpedParams.from_rig(load_nominal_params(scenario.model_path))


def _scale_voltage_gears(kf: float, kt: float) -> Any:
    """An ``MjSpec`` edit scaling every actuator's thrust gear by ``kf`` and its torque gear
    by ``kt`` (a voltage rig's ``[plant]`` factors b and d)."""
    def edit(spec: Any) -> None:
        for a in spec.actuators:
            g = np.array(a.gear, dtype=float)
            g[2] *= kf
            g[5] *= kt
            a.gear = g
    return edit


def operating_input(model: LumpedParams | VoltageRigParams) -> float:
    """The input about which ``effort_about_hover`` is measured
    (:func:`quadrig_mj.sim.metrics.compute`): the hover speed of a rotor-speed model [rad/s], 0 V on a voltage rig (its keyframe's)."""
    if getattr(model, "input_kind", ROTOR_SPEED) == VOLTAGE:
        return 0.0
    return model.omega_hover  # type: ignore[union-attr]


def rig_fields(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The :class:`Scenario` fields that select a rig (``seed``, ``hover``, a folder or its
    ``rig.toml``): ``rig`` (the folder, absolute; None for the default rig) and
    ``model_path`` (a rotor-speed rig's MJCF; None for the default model). One line naming
    a bad value."""
    desc = read_description(name_or_path)
    if desc.kind == ROTOR_SPEED:
        check_rotor_speed(desc)
        default = desc.folder.resolve() == read_description(default_rig()).folder.resolve()
        same = Path(desc.mjcf).resolve() == Path(DEFAULT_MODEL).resolve()
        return {"rig": None if default else str(desc.folder.resolve()),
                "model_path": None if same else str(desc.mjcf.resolve())}
    return {"rig": str(desc.folder.resolve()), "model_path": None}


def _mtimes(folder: str) -> tuple[float, ...]:
    d = read_description(folder)
    return tuple(os.stat(p).st_mtime_ns for p in (d.source, d.mjcf))


@functools.lru_cache(maxsize=32)
def _description_at(folder: str, stamp: tuple[float, ...]) -> RigDescription:
    return read_description(folder)


def _description(folder: str) -> RigDescription:
    return _description_at(folder, _mtimes(folder))


@functools.lru_cache(maxsize=16)
def _nominal_at(folder: str, stamp: tuple[float, ...]) -> VoltageRig:
    rig = load_rig_folder(folder)
    assert isinstance(rig, VoltageRig)
    return rig


def nominal_rig(folder: str) -> VoltageRig:
    """The unperturbed voltage rig of ``folder`` (compiled once per file version)."""
    return _nominal_at(folder, _mtimes(folder))
