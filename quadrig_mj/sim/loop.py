"""The closed-loop simulation: a scenario, a controller, the MuJoCo rig, arrays out.

One control step: read the frame state and rotor speeds through the rig's sensors, ask
the controller for rotor speeds, pass them through the board's actuation (limits,
command resolution, delay), then run ``control_period / timestep`` physics steps with
the rotor model updating thrust and drag before every one (zero-order hold). With the
default :class:`~quadrig_mj.sim.hardware.HardwareConfig` the sensors and the board are ideal
(the paper's setting); faults (:mod:`quadrig_mj.sim.faults`) are applied at control samples.

Exit statuses of a run (:attr:`Result.status`):

``ok``
    ran for the scenario's whole duration.
``diverged``
    a non-finite state or command, a MuJoCo warning (MuJoCo resets the data itself after
    a bad acceleration; the loop sees the clock jump back) or a controller that raised an
    arithmetic or linear-algebra error.
``limit-hit``
    an angle reached its joint stop (tilt +/-40 deg, yaw +/-180 deg) with
    ``stops = "end"``. With ``stops = "hold"`` the joint limit catches the frame (MuJoCo's
    limit constraint, the rig's mechanical stop) and the run goes on.
``saturated``
    the command was cut by the rotor-speed limits at every control sample for longer than
    the scenario's ``max_saturation_s`` (the rig has lost control authority; a supervisor
    on the real rig would stop it). Off unless a scenario sets it.
Whatever the status, the arrays up to the stop are kept and every observer's ``finish``
is called, so a recorder loses nothing. An exception (Ctrl-C included) propagates
without ``finish``: a recorder used as a context manager closes its file then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.sim.faults import Fault, FaultSchedule, Recovery, RotorFault, SensorDropout, TorqueDisturbance
from quadrig_mj.sim.hardware import Actuators, FaultableDrive, HardwareConfig, Sensors
from quadrig_mj.plant.model import Perturbation, Rig, load_rig

#: Exit statuses of a run.
OK, DIVERGED, LIMIT_HIT, SATURATED = "ok", "diverged", "limit-hit", "saturated"
STATUSES = (OK, DIVERGED, LIMIT_HIT, SATURATED)
#: Accepted values of :attr:`Scenario.stops`.
STOP_MODES = ("end", "hold")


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

    @property
    def is_ideal(self) -> bool:
        """True for the paper's loop: ideal sensors and board, no faults, a stop ends the
        run, no saturation limit. Engines that re-implement :func:`simulate` (batched
        sweeps) must run any other scenario through :func:`simulate` itself."""
        return (self.hardware.is_ideal and not self.faults and self.stops == "end"
                and self.max_saturation_s is None)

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

    def build_rig(self) -> Rig:
        """The plant: the model file with this scenario's perturbation and motor lag."""
        rig = load_rig(self.model_path, motor_lag=self.motor_lag,
                       perturbation=self.perturbation)
        if self.timestep_s is not None:
            rig.model.opt.timestep = self.timestep_s
        for name, a in zip(("phi", "theta", "psi"), self.initial_angles_rad):
            lo, hi = rig.joint_range(name)
            if not (lo < a < hi):
                raise QuadrigError(f"scenario {self.name}: initial {name} = {a} rad is outside "
                                   f"the joint range ({lo:.4f}, {hi:.4f}) rad")
        return rig


class Observer(Protocol):
    """Receives a run as it happens (recorders, progress displays)."""

    def start(self, run: "Run") -> None: ...

    def step(self, run: "Run", k: int) -> None: ...

    def finish(self, run: "Run", result: "Result") -> None: ...


@dataclass
class Result:
    """Trajectory and outcome of one run (arrays over control steps).

    ``t[k], x[k], omega[k]`` are the rig's true state and rotor speeds sampled *before*
    command k; the last row is the final state (NaN when the run diverged into an invalid
    state). ``omega_cmd[k]`` is command k after the rig's limits (and the board's command
    resolution), ``saturated[k]`` whether the controller's own or the rig's limits cut
    it. ``x_sensed[k], omega_sensed[k]`` are what the controller saw for command k and
    ``omega_out[k]`` what the motors got during sample k (``omega_cmd`` delayed by the
    board); ``events`` lists (time [s], text) of faults starting and ending.
    """

    scenario: Scenario
    controller: str
    t: np.ndarray
    x: np.ndarray
    omega: np.ndarray
    omega_cmd: np.ndarray
    saturated: np.ndarray
    info: dict[str, np.ndarray]
    status: str
    message: str = ""
    x_sensed: np.ndarray | None = None
    omega_sensed: np.ndarray | None = None
    omega_out: np.ndarray | None = None
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of control steps actually run."""
        return len(self.omega_cmd)

    @property
    def recovered(self) -> bool:
        """Whether the run recovered by its scenario's :class:`~quadrig_mj.sim.faults.Recovery`."""
        return self.scenario.recovery(self)


class Run:
    """One run in progress: the plant, its data, the board and the arrays being filled."""

    def __init__(self, scenario: Scenario, controller: Any, rig: Rig | None = None) -> None:
        self.scenario = scenario
        self.controller = controller
        self.rig = rig if rig is not None else scenario.build_rig()
        if rig is not None:
            _check_initial_angles(scenario, rig)
        self.data = self.rig.make_data("hover")
        self.drive = FaultableDrive(self.rig, self.data)
        self.substeps = scenario.substeps(self.rig.model.opt.timestep)
        self.n_steps = scenario.control_steps()
        self.period_s = self.substeps * self.rig.model.opt.timestep
        x0 = np.concatenate([scenario.initial_angles_rad, scenario.initial_rates_rad_s])
        self.rig.set_state(self.data, x0)
        #: the run's own random generator (sensor noise), seeded by the scenario
        self.rng = np.random.default_rng(scenario.seed)
        hw = scenario.hardware
        p = self.rig.params
        omega0 = self.rig.rotor_speeds(self.data)
        self.sensors = Sensors(hw, self.period_s, self.rng)
        self.sensors.reset(x0)
        self.actuators = Actuators(hw, p.omega_min, p.omega_max, omega0)
        self.faults = FaultSchedule(scenario.faults)
        self.omega_sent = omega0
        n = self.n_steps
        self.t = np.zeros(n + 1)
        self.x = np.full((n + 1, 6), np.nan)
        self.omega = np.full((n + 1, 4), np.nan)
        self.omega_cmd = np.full((n, 4), np.nan)
        self.saturated = np.zeros(n, dtype=bool)
        self.x_sensed = np.full((n, 6), np.nan)
        self.omega_sensed = np.full((n, 4), np.nan)
        self.omega_out = np.full((n, 4), np.nan)
        #: per state row: the share of each rotor's nominal thrust (and drag) it still has
        self.thrust_scale = np.ones((n + 1, 4))
        self.info: dict[str, np.ndarray] = {}
        self.k = 0
        self.status = OK
        self.message = ""


def _check_initial_angles(scenario: Scenario, rig: Rig) -> None:
    for name, a in zip(("phi", "theta", "psi"), scenario.initial_angles_rad):
        lo, hi = rig.joint_range(name)
        if not (lo < a < hi):
            raise QuadrigError(f"scenario {scenario.name}: initial {name} = {a} rad is outside "
                               f"the joint range ({lo:.4f}, {hi:.4f}) rad")


def simulate(scenario: Scenario, controller: Any, observers: Sequence[Observer] = (),
             rig: Rig | None = None) -> Result:
    """Run ``controller`` on ``scenario``'s plant; never raises on divergence.

    The run stops early with status ``diverged``, ``limit-hit`` or ``saturated`` (see the
    module docstring); what was simulated up to then is kept and handed to every
    observer's ``finish``.
    """
    run = Run(scenario, controller, rig)
    controller.reset()
    m, d, rig = run.rig.model, run.data, run.rig
    lims = np.array([rig.joint_range(n) for n in ("phi", "theta", "psi")])
    i_ang = rig.angle_qpos
    hold = scenario.stops == "hold"
    hw = scenario.hardware
    ideal_act = hw.ideal_actuation
    use_sensors = not hw.ideal_sensing or any(isinstance(f, SensorDropout)
                                              for f in scenario.faults)
    has_faults = bool(scenario.faults)
    frame = rig.body["frame"]
    d.time = 0.0
    dt_ctrl = run.period_s
    eps_t = 0.5 * m.opt.timestep
    sat_steps = (math.inf if scenario.max_saturation_s is None
                 else scenario.max_saturation_s / dt_ctrl)
    n_sat = 0
    warnings = d.warning.number  # a live view of MuJoCo's warning counters
    warn0 = int(warnings.sum())
    if warn0:
        raise QuadrigError(f"MuJoCo warned before the run started: {_warning_names(d, 0)}")
    for o in observers:
        o.start(run)
    status, message = OK, ""
    n_done = run.n_steps
    for k in range(run.n_steps):
        t = k * dt_ctrl
        if has_faults and run.faults.apply(t, run.drive, d, frame, eps_t):
            run.thrust_scale[k:] = run.drive.thrust_scale
        x = rig.state(d)
        om = rig.rotor_speeds(d)
        run.t[k], run.x[k], run.omega[k] = t, x, om
        if use_sensors:
            xs, oms = run.sensors.measure(x, om, run.omega_sent, run.faults.frozen)
        else:
            xs, oms = x, om
        run.x_sensed[k], run.omega_sensed[k] = xs, oms
        try:
            cmd = controller.update(t, xs, oms)
        except (ArithmeticError, ValueError) as e:
            status = DIVERGED
            message = f"controller raised {type(e).__name__} at t = {t:.4f} s: {e}"
            n_done = k
            break
        w = np.asarray(cmd.omega, dtype=float)
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            status, message = DIVERGED, f"controller returned {w!r} at t = {t:.4f} s"
            n_done = k
            break
        if ideal_act:
            out = applied = run.drive.command(w)
            clipped = not np.array_equal(applied, w)
        else:
            applied = run.actuators.quantize(w)
            out = run.drive.command(run.actuators.delay(applied))
            clipped = bool(np.any(w < run.actuators.omega_min)
                           or np.any(w > run.actuators.omega_max))
        run.omega_sent = out
        run.omega_cmd[k] = applied
        run.omega_out[k] = out
        sat = bool(cmd.saturated) or clipped
        run.saturated[k] = sat
        for key, val in cmd.info.items():
            arr = run.info.get(key)
            val = np.asarray(val, dtype=float)
            if arr is None:
                arr = run.info[key] = np.full((run.n_steps,) + val.shape, np.nan)
            arr[k] = val
        run.k = k
        for o in observers:
            o.step(run, k)
        run.drive.step(run.substeps)
        t_next = t + dt_ctrl
        ang = d.qpos[i_ang]
        n_sat = n_sat + 1 if sat else 0
        if d.time < t_next - eps_t or warnings.sum() > warn0:
            # MuJoCo resets the data itself after a bad acceleration (and warns).
            status, message = DIVERGED, (f"MuJoCo warning at t = {t_next:.4f} s: "
                                         f"{_warning_names(d, warn0)}")
        elif not math.isfinite(float(d.qvel.sum()) + float(d.qpos.sum())):
            status, message = DIVERGED, f"non-finite state at t = {t_next:.4f} s"
        elif not hold and not np.all((lims[:, 0] < ang) & (ang < lims[:, 1])):
            status, message = LIMIT_HIT, (
                f"an angle reached its stop at t = {t_next:.4f} s: phi = {ang[0]:.4f}, "
                f"theta = {ang[1]:.4f}, psi = {ang[2]:.4f} rad")
        elif n_sat > sat_steps:
            status, message = SATURATED, (
                f"command cut by the rotor-speed limits for {n_sat * dt_ctrl:.4f} s > "
                f"max_saturation_s = {scenario.max_saturation_s} s at t = {t_next:.4f} s")
        if status != OK:
            n_done = k + 1
            break
    run.status, run.message = status, message
    run.t[n_done] = n_done * dt_ctrl
    if status == DIVERGED and (d.time < n_done * dt_ctrl - eps_t
                               or not math.isfinite(float(d.qvel.sum() + d.qpos.sum()))):
        run.x[n_done] = np.nan
        run.omega[n_done] = np.nan
    else:
        run.x[n_done] = rig.state(d)
        run.omega[n_done] = rig.rotor_speeds(d)
    result = Result(scenario=scenario, controller=getattr(controller, "name", "?"),
                    t=run.t[:n_done + 1], x=run.x[:n_done + 1], omega=run.omega[:n_done + 1],
                    omega_cmd=run.omega_cmd[:n_done], saturated=run.saturated[:n_done],
                    info={k: v[:n_done] for k, v in run.info.items()},
                    status=status, message=message, x_sensed=run.x_sensed[:n_done],
                    omega_sensed=run.omega_sensed[:n_done], omega_out=run.omega_out[:n_done],
                    events=list(run.faults.events))
    for o in observers:
        o.finish(run, result)
    return result


def _warning_names(d: mujoco.MjData, since: int) -> str:
    names = [mujoco.mjtWarning(i).name for i, w in enumerate(d.warning) if w.number > 0]
    return ", ".join(names) or "data reset"
