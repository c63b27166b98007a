"""The closed loop, written once: N >= 1 runs stepped in lockstep on ``mujoco.batch``.

One control step of every active run: apply the faults due at this sample, read the frame
state and rotor speeds, pass them through the sensor models, ask each run's controller for
rotor speeds (runs sharing a controller object are one call with their rows stacked),
pass the commands through the board (limits, command resolution, delay), then run
``control_period / timestep`` physics steps with the rotor law writing thrust and drag
before every one (zero-order hold), and classify the new state. :func:`simulate` is a
batch of one; :func:`run_batch` is the batch; :class:`Loop` is the same loop driven from
outside (the dm_env and gym environments, whose agent is the controller).

The plant is one of three engines behind the same (N, ...) arrays in MuJoCo's layout:
:class:`DataEngine` (one ``MjData``, N = 1), :class:`BatchEngine` (``mujoco.batch``) or,
for scenarios with ``plant_model = "seed-equations"``, :class:`SeedEngine` (the seed's
eqs. 2.1-2.3 integrated between the samples); everything else in the loop is the same
code for all three.

Each law is a compiled kernel (numba) applied here over the runs: the rotor law
(:mod:`quadrig_mj.plant.rotor`), sensors and board (:mod:`quadrig_mj.sim.hardware`),
faults (:mod:`quadrig_mj.sim.faults`) and the in-loop statuses
(:mod:`quadrig_mj.sim.kernels`); a finished run's status is its verdict
(:mod:`quadrig_mj.sim.verdict`).
Runs that the compiled whole-run loop covers (:func:`quadrig_mj.sim.wholerun.covers`:
built-in LQR / LQI / gain scheduling / feedback linearization / sliding mode / PID on the
MuJoCo plant, any board but the freeze guard,
any faults, no observers) skip the per-sample loop: :func:`run_batch` sets the loop up,
then runs each of them to its end in one compiled call on its own ``MjData``
(:func:`quadrig_mj.sim.wholerun.run_compiled`), calling the same kernels, so both paths
give bit for bit the same results (``tests/test_wholerun.py``).
A run's numbers never depend on the other runs of its batch: every operation is row-wise,
and ``mujoco.batch`` is bit-identical to a serial loop at any thread count, so a run gives
the same status, trajectory and metrics alone as inside any batch of other plants and
controllers (tested). Runs end independently; an ended run is no longer stepped.

Whatever the status, the arrays up to the stop are kept and every observer's ``finish`` is
called, so a recorder loses nothing. An exception (Ctrl-C included) propagates without
``finish``: a recorder used as a context manager closes its file then.

MuJoCo's own warnings are not visible through ``mujoco.batch``; the loop detects what they
stand for: a state beyond MuJoCo's threshold for a huge value (``mjMAXVAL`` = 1e10, after
which MuJoCo would reset the data), a data reset (the clock jumping back), and a command or
aerodynamic ctrl that is not finite or beyond that threshold (which MuJoCo would zero).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import mujoco.batch
import numpy as np

from quadrig_controllers.base import accepts_ref, as_batch
from quadrig_mj.errors import QuadrigError
from quadrig_mj.limits import MAX_LOOP_BYTES
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.plant.model import Rig, load_nominal_params
from quadrig_mj.plant.params import ANGLE_JOINTS, MOTORS
from quadrig_mj.plant.voltage import VOLTAGE
from quadrig_mj.plant.rotor import aero_rows, drive_rows
from quadrig_mj.sim.faults import ANGLES, FaultPlan
from quadrig_mj.sim import kernels
from quadrig_mj.sim.hardware import Actuators, Sensors
from quadrig_mj.sim.seedstep import seed_rk4, stack_params
from quadrig_mj.sim.scenario import controllers_model
from quadrig_mj.sim.scenario import DIVERGED, OK, SEED_EQUATIONS, Scenario
from quadrig_mj.sim import wholerun
from quadrig_mj.sim.verdict import verdict

#: Which optional histories a loop keeps: ``"full"`` (sensed values, board output and
#: controller info, for recordings and plots) or ``"metrics"`` (what metrics need).
KEEP = ("full", "metrics")


class Observer(Protocol):
    """Receives a run as it happens (recorders, progress displays)."""

    def start(self, run: "Run") -> None: ...

    def step(self, run: "Run", k: int) -> None: ...

    def finish(self, run: "Run", result: "Result") -> None: ...


@dataclass
class Result:
    """Trajectory and outcome of one run (arrays over control steps).

    ``status`` and ``message`` are the run's verdict, decided when the result is built
    (:func:`quadrig_mj.sim.verdict.verdict`, from the loop's ending status and the whole run).
    ``t[k], x[k], omega[k]`` are the rig's true state and rotor speeds sampled *before*
    command k; the last row is the final state (NaN when the run diverged into an invalid
    state). ``omega_cmd[k]`` is command k after the rig's limits (and the board's command
    resolution), ``saturated[k]`` whether the controller's own or the rig's limits cut
    it. ``x_sensed[k], omega_sensed[k]`` are what the controller saw for command k and
    ``omega_out[k]`` what the motors got during sample k (``omega_cmd`` delayed by the
    board); ``ref[k]`` is the reference at ``t[k]`` (angles [rad], rates [rad/s]; zeros
    for regulation, None only in results built by hand, meaning zero) and the tracking
    error is ``x - ref``; ``events`` lists (time [s], text) of faults starting and ending. With
    ``keep="metrics"`` the sensed values, board output and info are not kept (None, {}).

    The rig's input kind decides what the input columns hold: rotor speeds [rad/s] on a
    rotor-speed rig; on a voltage rig the motor voltages [V] (``omega_cmd`` the command
    after the limits, ``omega`` the voltage held during the sample before, ``omega_out``
    what the motors got): :attr:`input_names` (the rig's actuators, in input order) and
    :attr:`input_unit` say which, :attr:`angle_names` names the state's three angles.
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
    ref: np.ndarray | None = None
    input_kind: str = "rotor-speed"
    input_names: tuple[str, ...] = MOTORS
    input_unit: str = "rad/s"
    angle_names: tuple[str, str, str] = ANGLE_JOINTS

    @property
    def u_cmd(self) -> np.ndarray:
        """The commanded input after the limits (N, 4) [:attr:`input_unit`]: ``omega_cmd``."""
        return self.omega_cmd

    def __post_init__(self) -> None:
        self.status, self.message = verdict(self)  # the one definition of success

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``x - ref`` (state rows, 6 columns) [rad, rad/s]."""
        return self.x if self.ref is None else self.x - self.ref

    @property
    def n(self) -> int:
        """Number of control steps actually run."""
        return len(self.omega_cmd)

    @property
    def recovered(self) -> bool:
        """Whether the run recovered by its scenario's :class:`~quadrig_mj.sim.faults.Recovery`."""
        return self.scenario.recovery(self)


class Run:
    """One run of a loop in progress, as observers see it: views onto the loop's arrays.

    ``t, x, omega`` (state rows), ``omega_cmd, saturated`` (command rows), ``info`` and
    ``thrust_scale`` (per state row, each rotor's remaining share of thrust) are filled up
    to the current sample; ``ref`` (state rows, (phi, theta, psi) [rad] and their rates
    [rad/s]) is the run's whole reference; ``qpos`` is the run's current MuJoCo ``qpos``.
    """

    def __init__(self, loop: "Loop", i: int, controller: Any) -> None:
        self._loop, self.i = loop, i
        self.scenario: Scenario = loop.scenarios[i]
        self.rig: Rig = loop.rigs[i]
        self.controller = controller
        self.substeps = loop.substeps
        self.period_s = loop.period_s
        self.n_steps = int(loop.n_steps[i])
        self.t = loop.t
        self.x = loop.x[:, i]
        self.omega = loop.omega[:, i]
        self.omega_cmd = loop.omega_cmd[:, i]
        self.saturated = loop.saturated[:, i]
        self.info: dict[str, np.ndarray] = loop._info(i, None)

    @property
    def thrust_scale(self) -> np.ndarray:
        ts = self._loop.thrust_scale
        return np.broadcast_to(np.ones(4), (len(self.t), 4)) if ts is None else ts[:, self.i]

    @property
    def ref(self) -> np.ndarray:
        r = self._loop.ref
        return np.broadcast_to(np.zeros(6), (len(self.t), 6)) if r is None else r[:, self.i]

    @property
    def qpos(self) -> np.ndarray:
        return self._loop.qpos[self.i]

    @property
    def k(self) -> int:
        return self._loop.k

    @property
    def status(self) -> str:
        return self._loop.status[self.i]


def _batch_rigs(scenarios: Sequence[Scenario], rigs: Sequence[Rig | None] | None) -> list[Rig]:
    """Each run's plant: given, or compiled once per distinct plant."""
    out: list[Rig] = []
    cache: dict[tuple, Rig] = {}
    for i, sc in enumerate(scenarios):
        rig = rigs[i] if rigs is not None else None
        if rig is None:
            rig = cache.get(sc.plant_key)
            if rig is None:
                rig = cache[sc.plant_key] = sc.build_rig()
        sc.check_initial_angles(rig)
        out.append(rig)
    return out


class _RotorLaw:
    """The rotor law on MuJoCo's actuators (:mod:`quadrig_mj.plant.rotor`), written once for
    both MuJoCo engines: :meth:`drive` sets the speed servos, :meth:`sample` writes the
    aerodynamic ctrl from the actual propeller speeds before every physics step."""

    qvel: np.ndarray
    ctrl: np.ndarray

    def _bind_rotors(self, rig: Rig, ff: np.ndarray, substeps: int) -> None:
        self.imotor, self.iaero, self.iprop = rig.motor, rig.aero, rig.prop_dof
        self.ff, self.substeps = np.ascontiguousarray(ff[:, 0]), substeps
        self.intact = np.ones((len(ff), 4))  # every rotor's full share of thrust

    def step(self, ids: np.ndarray | None) -> None:
        raise NotImplementedError

    def drive(self, omega: np.ndarray) -> None:
        """Rotor-speed commands (N, 4) [rad/s], after the board, to the speed servos."""
        drive_rows(np.ascontiguousarray(omega, dtype=float), self.ff, self.ctrl, self.imotor)

    def sample(self, ids: np.ndarray | None, scale: np.ndarray | None) -> None:
        """One control period of the runs ``ids`` (None: all): the rotor law, then a
        physics step, ``substeps`` times (``scale``: each rotor's remaining thrust)."""
        s = self.intact if scale is None else scale
        for _ in range(self.substeps):
            aero_rows(self.qvel, self.iprop, s, self.ctrl, self.iaero)
            self.step(ids)


class BatchEngine(_RotorLaw):
    """N simulations on ``mujoco.batch`` (one model per simulation if they differ), seen
    through live (N, ...) arrays: the loop's engine for N > 1."""

    def __init__(self, models: Sequence[mujoco.MjModel], nthread: int) -> None:
        m0 = models[0]
        b = self.batch = mujoco.batch.Batch(m0, nsim=len(models), nthread=nthread)
        if any(m is not m0 for m in models):
            b.set_models(list(models))
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.xfrc, self.act, self._time = b.bind("xfrc_applied"), b.bind("act"), b.bind("time")

    def reset(self, keyframe: int) -> None:
        self.batch.reset(keyframe=keyframe, stage=mujoco.mjtStage.mjSTAGE_NONE)

    def forward(self) -> None:
        self.batch.forward()

    def times(self) -> np.ndarray:
        return self._time

    def step(self, ids: np.ndarray | None) -> None:
        self.batch.step(ids)


class DataEngine(_RotorLaw):
    """One simulation on one ``MjData`` with ``mj_step``, seen through the same live (1, ...)
    arrays as :class:`BatchEngine`: the loop's engine for N = 1, where a batch call's fixed
    cost (loading and saving the state row) would add about a bare step's time to each
    physics step (docs/performance.md). ``mujoco.batch`` is bit-identical to this serial
    stepping, so a run gives the same numbers through either engine (tested)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model, d = model, mujoco.MjData(model)
        self.data = d
        self.qpos, self.qvel, self.ctrl = d.qpos[None], d.qvel[None], d.ctrl[None]
        self.xfrc, self.act = d.xfrc_applied[None], d.act[None]

    def reset(self, keyframe: int) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, keyframe)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def times(self) -> np.ndarray:
        return np.array([self.data.time])

    def step(self, ids: np.ndarray | None) -> None:
        mujoco.mj_step(self.model, self.data)

    def sample(self, ids: np.ndarray | None, scale: np.ndarray | None) -> None:
        """One control period in one compiled call (:func:`~quadrig_mj.sim.wholerun.physics_sample`,
        the same kernel the compiled whole-run loop steps with)."""
        d = self.data
        wholerun.physics_sample(self.model._address, d._address, d.qvel, d.ctrl, self.iprop,
                                self.iaero, (self.intact if scale is None else scale)[0],
                                self.substeps)


class SeedEngine:
    """The seed's eqs. 2.1-2.3 as the plant (``plant_model = "seed-equations"``), seen
    through the same live (N, ...) MuJoCo-layout arrays as the MuJoCo engines, so the loop,
    its sensors, board, faults, observers and statuses are the same code for both plants.

    Plant: :func:`quadrig_mj.plant.analytic.seed_rhs` (corrected conventions, the
    controllers' own equations) with each run's lumped parameters
    ``LumpedParams.from_rig(rig.params)`` of its compiled (possibly perturbed) rig, so a
    ``[plant]`` perturbation changes the plant and not the controllers' model, as on
    MuJoCo. Rotors: the seed's ideal speed control -- the rotor law of
    :mod:`quadrig_mj.plant.rotor` with its speed servo taken as exact (on MuJoCo its time
    constant Jp/kv is 10 us): each rotor turns at its command after the board (clipped to
    the rig's limits, quantized, delayed by :class:`~quadrig_mj.sim.hardware.Actuators`)
    for the whole control period (zero-order hold), and that is the speed the loop reads
    back. Joint stops end a run through the loop's own classification (``stops = "end"``);
    nothing holds the frame, there is no spin-up reaction, no motor lag and no applied
    torque (the scenario refuses what this plant cannot model).

    Integration: classical fixed-step RK4, ``substeps`` steps of the scenario's physics
    step h per control period (1 ms by default) -- not ``solve_ivp``. Between samples the
    rotor speeds are constant, so the right-hand side is a smooth quadratic in the rates
    whose Jacobian has entries of the order of Jp Omega_r / I and the rates times inertia
    ratios (below 10 1/s on this rig: h lambda < 0.01 at 1 ms); RK4's local error
    ~ (h lambda)^5 / 120 is then at the rounding level of the state, and a closed loop
    through this engine agrees with the same loop integrated by ``solve_ivp`` (DOP853,
    rtol 1e-12) to 2e-13 rad (measured; asserted below 1e-9 in
    ``tests/test_seed_plant.py``). A fixed step keeps what an adaptive one would lose:
    one vectorized step for all runs whose numbers do not depend on the other runs of the
    batch (every operation is elementwise), at a fraction of ``solve_ivp``'s cost.
    """

    def __init__(self, rigs: Sequence[Rig], substeps: int) -> None:
        r0 = rigs[0]
        m = self.model = r0.model
        n = len(rigs)
        self.qpos, self.qvel = np.zeros((n, m.nq)), np.zeros((n, m.nv))
        self.ctrl, self.act = np.zeros((n, m.nu)), np.zeros((n, m.na))
        self.xfrc = np.zeros((n, m.nbody, 6))
        self._time = np.zeros(n)
        self.iq, self.iv = r0.angle_qpos, r0.angle_dof
        self.iprop, self.iprop_q = r0.prop_dof, r0.prop_qpos
        self.h, self.substeps = float(m.opt.timestep), substeps
        self.params = stack_params([LumpedParams.from_rig(r.params) for r in rigs])
        self._sub: tuple[bytes, LumpedParams] | None = None  # parameters of a subset of runs
        self.omega = np.zeros((n, 4))  # the speeds the rotors hold [rad/s]

    def reset(self, keyframe: int) -> None:
        m = self.model
        self.qpos[:], self.qvel[:] = m.key_qpos[keyframe], m.key_qvel[keyframe]
        self.ctrl[:], self._time[:] = m.key_ctrl[keyframe], m.key_time[keyframe]
        self.act[:] = m.key_act[keyframe]

    def forward(self) -> None:
        self.omega = self.qvel[:, self.iprop].copy()

    def times(self) -> np.ndarray:
        return self._time

    def drive(self, omega: np.ndarray) -> None:
        """Rotor-speed commands (N, 4) [rad/s], after the board: the speeds held over the
        next control period (ideal speed control)."""
        self.omega = np.array(omega, dtype=float)

    def _params(self, ids: np.ndarray) -> LumpedParams:
        key = ids.tobytes()
        if self._sub is None or self._sub[0] != key:
            p = self.params
            self._sub = key, LumpedParams(**{f.name: getattr(p, f.name)[ids]
                                             for f in dataclasses.fields(LumpedParams)})
        return self._sub[1]

    def sample(self, ids: np.ndarray | None, scale: np.ndarray | None) -> None:
        """One control period of the runs ``ids`` (None: all) by RK4 at the physics step."""
        if scale is not None:  # Scenario refuses rotor faults on this plant
            raise QuadrigError("the seed's equations model no rotor faults")
        rows = slice(None) if ids is None else ids
        p = self.params if ids is None else self._params(ids)
        w = self.omega[rows]
        x = np.concatenate([self.qpos[rows][:, self.iq], self.qvel[rows][:, self.iv]], axis=1)
        h = self.h
        with np.errstate(all="ignore"):  # a diverging run ends on its non-finite state
            x = seed_rk4(p, x, w, h, self.substeps)
        dt = self.substeps * h
        if ids is None:
            self.qpos[:, self.iq], self.qvel[:, self.iv] = x[:, :3], x[:, 3:]
            self.qpos[:, self.iprop_q] += w * dt
            self.qvel[:, self.iprop] = w
            self._time += dt
        else:
            self.qpos[np.ix_(ids, self.iq)], self.qvel[np.ix_(ids, self.iv)] = x[:, :3], x[:, 3:]
            self.qpos[np.ix_(ids, self.iprop_q)] += w * dt
            self.qvel[np.ix_(ids, self.iprop)] = w
            self._time[ids] += dt


class Loop:
    """N runs in lockstep, driven one control sample at a time.

    ``observe()`` applies the faults due at the current sample and returns what the
    controllers see; ``act(omega, saturated)`` applies the commands, steps the physics and
    classifies every active run. Scenarios must share the control period and physics
    step and the plant's data layout (model file, motor lag, plant model); plants,
    durations, hardware and faults may differ per run.

    Parameters
    ----------
    scenarios:
        One per run.
    rigs:
        Each run's compiled plant (``None`` entries or no list: built from the scenario).
    nthread:
        Threads of the ``mujoco.batch`` (1: the calling thread only).
    keep:
        ``"full"`` or ``"metrics"`` (see :data:`KEEP`).
    engine:
        ``"auto"`` (the engines above) or ``"datas"``: each run on its own ``MjData``
        (:class:`~quadrig_mj.sim.wholerun.DatasEngine`), for the compiled whole-run loop
        (:func:`~quadrig_mj.sim.wholerun.run_compiled`), which then drives the loop.
    """

    def __init__(self, scenarios: Sequence[Scenario], rigs: Sequence[Rig | None] | None = None,
                 nthread: int = 1, keep: str = "full", engine: str = "auto") -> None:
        if not scenarios:
            raise QuadrigError("a loop needs at least one run")
        if keep not in KEEP:
            raise QuadrigError(f"keep = {keep!r} must be one of {', '.join(KEEP)}")
        self.scenarios = list(scenarios)
        n = self.n = len(self.scenarios)
        self.rigs = _batch_rigs(self.scenarios, rigs)
        layouts = {sc.layout_key for sc in self.scenarios}
        if len(layouts) > 1:
            raise QuadrigError(f"one loop needs one plant layout (model file, motor lag, plant "
                               f"model); got "
                               f"{sorted(map(str, layouts))}")
        steps = {sc.substeps(r.model.opt.timestep) for sc, r in zip(self.scenarios, self.rigs)}
        periods = {sc.control_period_s for sc in self.scenarios}
        if len(steps) > 1 or len(periods) > 1:
            raise QuadrigError("one loop needs one control period and physics step; got "
                               f"periods {sorted(periods)} s, substeps {sorted(steps)}")
        rig0 = self.rigs[0]
        m0 = rig0.model
        self.substeps = steps.pop()
        self.period_s = self.substeps * m0.opt.timestep
        self.n_steps = np.array([sc.control_steps() for sc in self.scenarios])
        N = int(self.n_steps.max())
        self.keep_full = keep == "full"
        tracking = not all(sc.reference.is_zero for sc in self.scenarios)
        per_step = 8 * (15 + (14 if self.keep_full else 0) + 4 + (6 if tracking else 0))
        if (N + 1) * n * per_step > MAX_LOOP_BYTES:
            raise QuadrigError(f"{n} runs of {N} control steps need "
                               f"{(N + 1) * n * per_step / 2**30:.1f} GiB of histories, more "
                               f"than the limit of {MAX_LOOP_BYTES / 2**30:.0f} GiB "
                               "(quadrig_mj/limits.py): run fewer or shorter runs at once")

        # ---- the engine: the seed's equations, or one batch with each run on its own model
        # if plants differ. The input kind decides the law between the command and ctrl:
        # rotor speed -> the rotor law (speed servos with drag feed-forward, aero ctrl from
        # the propellers' speeds); voltage -> the command is ctrl (no propellers, ff = 0).
        self.input_kind = rig0.input_kind
        self._voltage = self.input_kind == VOLTAGE
        if self._voltage:
            key = rig0.key
            self.ff = np.zeros((n, 1))
        else:
            key = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_KEY, "hover")
            if key < 0:
                raise QuadrigError(f"model {rig0.path} lacks keyframe 'hover'")
            params = [r.params for r in self.rigs]
            self.ff = np.array([p.d / p.kv for p in params])[:, None]  # servo drag feed-forward
        eng: SeedEngine | _RotorLaw | wholerun.DatasEngine
        if self.scenarios[0].plant_model == SEED_EQUATIONS:
            eng = SeedEngine(self.rigs, self.substeps)
        elif engine == "datas":
            eng = wholerun.DatasEngine([r.model for r in self.rigs])
        else:
            eng = (DataEngine(m0) if n == 1 else
                   BatchEngine([r.model for r in self.rigs], nthread))
            eng._bind_rotors(rig0, self.ff, self.substeps)
        self.engine = eng
        self.qpos, self.qvel, self.ctrl, self.xfrc = eng.qpos, eng.qvel, eng.ctrl, eng.xfrc
        eng.reset(key)
        self.iq, self.iv = rig0.angle_qpos, rig0.angle_dof
        self.iprop, self.imotor, self.iaero = rig0.prop_dof, rig0.motor, rig0.aero
        if m0.na:
            eng.act[:] = self.ctrl[:, self.imotor]
        x0 = np.array([sc.initial_angles_rad + sc.initial_rates_rad_s for sc in self.scenarios],
                      dtype=float)
        self.qpos[:, self.iq] = x0[:, :3]
        self.qvel[:, self.iv] = x0[:, 3:]
        eng.forward()

        # ---- per-run constants
        lims = np.array([r.state_ranges() for r in self.rigs])
        self.lo, self.hi = lims[:, :, 0], lims[:, :, 1]
        self.hold = np.array([sc.stops == "hold" for sc in self.scenarios])
        self.sat_limit = np.array([math.inf if sc.max_saturation_s is None
                                   else sc.max_saturation_s / self.period_s
                                   for sc in self.scenarios])
        self.frame_body = rig0.frame_body
        self.eps_t = 0.5 * m0.opt.timestep
        omega0 = self._inputs().copy()
        sensing = [sc.sensing() for sc in self.scenarios]
        hw = [h for h, _ in sensing]
        #: (N, 6) the encoders' signs on the angles and rates (None: all +1): the sensors
        #: read sign * angle, the controllers get sign * reading (the count's direction).
        self._enc_sign: np.ndarray | None = None
        if any(sg is not None for _, sg in sensing):
            self._enc_sign = np.array([np.tile(np.ones(3) if sg is None else sg, 2)
                                       for _, sg in sensing])
        rngs = [np.random.default_rng(sc.seed) if sc.rng_seed is not None else None
                for sc in self.scenarios]
        models = [controllers_model(sc) if sc.hardware.freeze_guard else None
                  for sc in self.scenarios]
        lags = [load_nominal_params(sc.model_path).motor_time_constant_s if sc.motor_lag
                else 0.0 for sc in self.scenarios]
        self.sensors = Sensors(hw, self.period_s, rngs, N + 1, models, lags,  # + final sample
                               (self.lo, self.hi))
        self.sensors.reset(x0 if self._enc_sign is None else x0 * self._enc_sign)
        self.actuators = Actuators(hw, np.array([r.input_limits[0] for r in self.rigs]),
                                   np.array([r.input_limits[1] for r in self.rigs]), omega0, N)
        self.faults = FaultPlan([sc.faults for sc in self.scenarios], self.period_s,
                                self.eps_t, self.n_steps)
        self.omega_sent = omega0

        # ---- histories, sample-major (row k: sample k; state rows have one more)
        self.t = np.arange(N + 1) * self.period_s
        self.x = np.full((N + 1, n, 6), np.nan)
        self.omega = np.full((N + 1, n, 4), np.nan)
        self.omega_cmd = np.full((N, n, 4), np.nan)
        self.saturated = np.zeros((N, n), dtype=bool)
        self.thrust_scale = np.ones((N + 1, n, 4)) if self.faults.has_rotor_faults else None
        #: (N + 1, n, 6) each run's reference (angles [rad], rates [rad/s]) at every sample,
        #: evaluated once here; None when every run regulates to zero (no reference).
        self.ref: np.ndarray | None = None
        if tracking:
            self.ref = np.zeros((N + 1, n, 6))
            for i, sc in enumerate(self.scenarios):
                if not sc.reference.is_zero:
                    self.ref[:, i] = sc.reference.evaluate(self.t)
        #: (N, n, 3) 1 where the board's freeze guard reported its prediction for an angle
        #: (``keep="full"`` and some run guarded; a run's ``info["board_freeze_guard"]``)
        self.guard_flags: np.ndarray | None = None
        if self.keep_full and self.sensors.any_guard:
            self.guard_flags = np.zeros((N, n, 3))
        self.x_sensed = self.omega_sensed = self.omega_out = None
        if self.keep_full:
            self.x_sensed = np.full((N, n, 6), np.nan)
            self.omega_sensed = np.full((N, n, 4), np.nan)
            self.omega_out = np.full((N, n, 4), np.nan)

        # ---- progress
        self.k = 0
        self.active = np.ones(n, dtype=bool)
        self.n_done = self.n_steps.copy()
        self.status = [OK] * n
        self.message = [""] * n
        self._n_sat = np.zeros(n)
        self._ids = np.arange(n)
        self._last_xs, self._last_oms = x0, omega0
        self._all_active = True
        self._code = np.zeros(n, dtype=np.int64)
        self._bad = np.zeros(n, dtype=bool)
        self._has_faults = self.faults.any
        self._sat = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ stepping
    def _inputs(self) -> np.ndarray:
        """(N, 4) the inputs as they act now: the propellers' speeds [rad/s] on a
        rotor-speed rig, the ctrl the command wrote (the voltages held) on a voltage rig."""
        return self.ctrl[:, self.imotor] if self._voltage else self.qvel[:, self.iprop]

    def observe(self, fresh: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
        """Sample ``k``: apply the faults due, record the true state, return ``(t, x_sensed
        (N, 6), omega_sensed (N, 4))``. Rows of ended runs repeat their last values unless
        ``fresh`` (then they read the ended run's state: an environment's last observation)."""
        k = self.k
        t = k * self.period_s
        if self._has_faults:
            changed = self.faults.apply(k, t)
            if changed is not None:
                self.xfrc[changed, self.frame_body, 3:6] = self.faults.torque[changed]
                if self.thrust_scale is not None:
                    self.thrust_scale[k:, changed] = self.faults.thrust_scale[changed][None]
        if self._all_active:
            x, om = self.x[k], self.omega[k]
            x[:, :3] = self.qpos[:, self.iq]
            x[:, 3:] = self.qvel[:, self.iv]
            om[:] = self._inputs()
        else:
            x = np.concatenate([self.qpos[:, self.iq], self.qvel[:, self.iv]], axis=1)
            om = self._inputs()
            act = self.active
            self.x[k, act], self.omega[k, act] = x[act], om[act]
        was = self.sensors.guarded
        if self._enc_sign is None:
            xs, oms = self.sensors.measure(k, x, om, self.omega_sent, self.faults.frozen)
        else:
            xs, oms = self.sensors.measure(k, x * self._enc_sign, om, self.omega_sent,
                                           self.faults.frozen)
            xs = xs * self._enc_sign
        if self.sensors.any_guard:
            self._guard_events(k, t, was, self.sensors.guarded)
        if not (self._all_active or fresh):
            # ended runs: their controllers see their last (finite) inputs again
            act = self.active
            xs, oms = np.where(act[:, None], xs, self._last_xs), np.where(act[:, None], oms,
                                                                          self._last_oms)
        self._last_xs, self._last_oms = xs, oms
        if self.keep_full and k < len(self.x_sensed):
            self.x_sensed[k], self.omega_sensed[k] = xs, oms
        return t, xs, oms

    def _guard_events(self, k: int, t: float, was: np.ndarray, now: np.ndarray) -> None:
        if self.guard_flags is not None and k < len(self.guard_flags):
            self.guard_flags[k] = now
        if (was == now).all():
            return
        for i, j in zip(*np.nonzero((was != now) & self.active[:, None])):
            self.faults.events[i].append(
                (t, f"{ANGLES[j]} freeze guard on: the board reports its prediction" if now[i, j]
                 else f"{ANGLES[j]} freeze guard off: the board reports the reading"))

    def fail(self, rows: Sequence[int], status: str, message: str) -> None:
        """End the runs ``rows`` (indices) before command ``k`` is applied."""
        for i in rows:
            if self.active[i]:
                self._end(i, self.k, status, message)

    def command(self, omega: np.ndarray, saturated: np.ndarray) -> None:
        """Record commands (N, 4) [rad/s] for sample ``k`` with the controllers' saturation
        flags (N,) and pass them through the board to the motors (no physics yet)."""
        k = self.k
        w = np.ascontiguousarray(omega, dtype=float)
        bad = self._bad
        if kernels.commands_bad(w, bad):
            t = k * self.period_s
            for i in self._ids[bad & self.active]:
                self.fail([i], *kernels.bad_command(w[i], t))
            w = np.where(bad[:, None], self.omega_sent, w)
        applied, clipped = self.actuators.quantize(w)
        out = self.actuators.delay(k, applied)
        sat = np.asarray(saturated, dtype=bool) | clipped
        if self._all_active:
            self.omega_cmd[k], self.saturated[k] = applied, sat
            if self.keep_full:
                self.omega_out[k] = out
        else:
            act = self.active
            self.omega_cmd[k, act] = applied[act]
            self.saturated[k, act] = sat[act]
            if self.keep_full:
                self.omega_out[k, act] = out[act]
        self.omega_sent = out
        self._sat = sat
        self.engine.drive(out)

    def advance(self) -> None:
        """Run the physics of sample ``k`` (the rotor law before every physics step) and
        classify every active run's new state; then the loop is at sample ``k + 1``."""
        k = self.k
        ids = None if self._all_active else self._ids[self.active]
        self.k = k + 1
        if ids is not None and not len(ids):
            return
        scale = None if self.thrust_scale is None else self.faults.thrust_scale
        self.engine.sample(ids, scale)
        self._classify(k, self._sat)

    def act(self, omega: np.ndarray, saturated: np.ndarray) -> None:
        """:meth:`command` then :meth:`advance`."""
        self.command(omega, saturated)
        self.advance()

    def _classify(self, k: int, sat: np.ndarray) -> None:
        """Every active run's new state after step ``k`` (:func:`~quadrig_mj.sim.kernels.classify_row`):
        end the runs it ends, with their status and final state row."""
        t_next = (k + 1) * self.period_s
        q, v = self.qpos, self.qvel
        code = self._code
        if not kernels.classify_rows(k, np.asarray(self.engine.times(), dtype=float),
                                     self.period_s, self.eps_t, q, v, self.iq, self.lo, self.hi,
                                     self.hold, self._n_sat, np.asarray(sat, dtype=bool),
                                     self.sat_limit, self.n_steps, code):
            return
        for i in self._ids[self.active & (code != kernels.RUNNING)]:
            st, msg = kernels.end_status(int(code[i]), t_next, q[i, self.iq], self._n_sat[i],
                                 self.period_s, self.scenarios[i].max_saturation_s)
            self._end(i, k + 1, st, msg)
            # the final state row: NaN when the data is invalid or was reset
            if st == DIVERGED:
                self.x[k + 1, i] = np.nan
                self.omega[k + 1, i] = np.nan
            else:
                self.x[k + 1, i, :3] = q[i, self.iq]
                self.x[k + 1, i, 3:] = v[i, self.iv]
                self.omega[k + 1, i] = (self.ctrl[i, self.imotor] if self._voltage
                                        else v[i, self.iprop])

    def _end(self, i: int, n_done: int, status: str, message: str) -> None:
        self.active[i] = False
        self._all_active = False
        self.status[i], self.message[i] = status, message
        self.n_done[i] = n_done

    @property
    def done(self) -> bool:
        return not (self._all_active or self.active.any())

    def result(self, i: int, controller: str = "?",
               info: dict[str, np.ndarray] | None = None) -> Result:
        """The result of run ``i`` (copies of its rows)."""
        n = int(self.n_done[i])

        def rows(a: np.ndarray | None, m: int) -> np.ndarray | None:
            return None if a is None else a[:m, i].copy()

        return Result(scenario=self.scenarios[i], controller=controller,
                      t=self.t[:n + 1].copy(), x=rows(self.x, n + 1),
                      omega=rows(self.omega, n + 1), omega_cmd=rows(self.omega_cmd, n),
                      saturated=rows(self.saturated, n),
                      info={key: v[:n].copy() for key, v in self._info(i, info).items()},
                      status=self.status[i], message=self.message[i],
                      x_sensed=rows(self.x_sensed, n), omega_sensed=rows(self.omega_sensed, n),
                      omega_out=rows(self.omega_out, n), events=list(self.faults.events[i]),
                      ref=(np.zeros((n + 1, 6)) if self.ref is None else rows(self.ref, n + 1)),
                      input_kind=self.input_kind, input_names=tuple(self.rigs[i].input_names),
                      input_unit=self.rigs[i].input_unit,
                      angle_names=tuple(self.rigs[i].angle_names))


    def _info(self, i: int, info: dict[str, np.ndarray] | None) -> dict[str, np.ndarray]:
        """Run ``i``'s controller info, with the board's freeze-guard flags if it has any."""
        out = dict(info or {})
        if self.guard_flags is not None and self.scenarios[i].hardware.freeze_guard:
            out["board_freeze_guard"] = self.guard_flags[:, i]
        return out


class _Group:
    """The runs of a batch that share one controller object (one call per sample)."""

    def __init__(self, controller: Any, ids: list[int]) -> None:
        self.source = controller
        try:
            self.ctrl = as_batch(controller)
        except TypeError as e:
            raise QuadrigError(str(e)) from None
        self.ids = np.array(ids, dtype=int)
        self.name = getattr(controller, "name", type(controller).__name__)
        #: Whether ``update`` takes the reference (controllers written before it do not).
        self.takes_ref = accepts_ref(self.ctrl.update)
        self.info: dict[str, np.ndarray] = {}


def run_batch(scenarios: Sequence[Scenario], controllers: Sequence[Any], *,
              rigs: Sequence[Rig | None] | None = None,
              observers: Sequence[Sequence[Observer]] | None = None,
              nthread: int = 1, keep: str = "full",
              compiled: bool | None = None) -> list[Result]:
    """Run ``controllers[i]`` on ``scenarios[i]`` for every i, in lockstep; never raises on
    divergence.

    Runs the compiled whole-run loop covers (:func:`quadrig_mj.sim.wholerun.covers`) go
    through it, each run in one compiled call, unless ``compiled`` is False (then, and for
    everything else, through the per-sample loop); ``compiled=True`` requires it. Both
    paths give bit for bit the same results.

    Runs given the same controller object share it: it is reset for their number of runs
    and called once per sample with their rows stacked. When some run of the loop has a
    reference, controllers whose ``update`` accepts ``ref`` get it ((N, 6) rows, the
    scenarios' references at this sample); otherwise (regulation) they are called with
    ``update(t, x, omega)`` exactly as before references existed. A controller with the batch
    interface (:class:`quadrig_controllers.base.Controller`) is used as it is; any other
    object with ``update(t, x, omega) -> Command`` and ``reset()`` gets one copy per run.
    ``observers[i]`` watch run i. Runs whose plants differ in data layout (model file,
    motor lag, plant model) or whose timing differs go into separate loops, one after the
    other. See
    :class:`Loop` for the other parameters.
    """
    n = len(scenarios)
    if len(controllers) != n:
        raise QuadrigError(f"{n} scenarios but {len(controllers)} controllers")
    rigs_ = list(rigs) if rigs is not None else [None] * n
    obs = [list(o) for o in observers] if observers is not None else [[] for _ in range(n)]
    parts: dict[tuple, list[int]] = {}
    for i, sc in enumerate(scenarios):
        parts.setdefault(sc.layout_key + (sc.timestep_s, sc.control_period_s), []).append(i)
    out: list[Result | None] = [None] * n
    for ids in parts.values():
        res = _run_loop([scenarios[i] for i in ids], [controllers[i] for i in ids],
                        [rigs_[i] for i in ids], [obs[i] for i in ids], nthread, keep,
                        compiled)
        for i, r in zip(ids, res):
            out[i] = r
    return out  # type: ignore[return-value]


def _run_loop(scenarios: list[Scenario], controllers: list[Any], rigs: list[Rig | None],
              obs: list[list[Observer]], nthread: int, keep: str,
              compiled: bool | None) -> list[Result]:
    fast = compiled is not False and wholerun.covers(scenarios, controllers, any(obs))
    if compiled and not fast:
        raise QuadrigError("the compiled loop does not cover these runs (controllers: "
                           f"{sorted({type(c).__name__ for c in controllers})}; see "
                           "quadrig_mj.sim.wholerun)")
    loop = Loop(scenarios, rigs, nthread=nthread, keep=keep,
                engine="datas" if fast else "auto")
    shared: dict[int, list[int]] = {}  # controller object -> its runs, in order
    for i, c in enumerate(controllers):
        shared.setdefault(id(c), []).append(i)
    order = [_Group(controllers[ids[0]], ids) for ids in shared.values()]
    for g in order:
        g.ctrl.reset(len(g.ids))
    if fast:
        wholerun.run_compiled(loop, controllers, nthread)
        names = {id(g.source): g.name for g in order}
        return [loop.result(i, names[id(c)], loop.compiled_info[i] if loop.keep_full else {})
                for i, c in enumerate(controllers)]
    runs = [Run(loop, i, None) for i in range(loop.n)]
    for g in order:
        for i in g.ids:
            runs[i].controller = g.source
    for i, r in enumerate(runs):
        for o in obs[i]:
            o.start(r)
    N = int(loop.n_steps.max())
    w = np.empty((loop.n, 4))
    sat = np.zeros(loop.n, dtype=bool)
    watched = any(obs)
    whole = len(order) == 1  # one controller for every run: no row gathering
    ref = loop.ref  # None: every run regulates to zero, controllers get no reference
    while not loop.done:
        k = loop.k
        t, xs, oms = loop.observe()
        for g in order:
            live = loop.active[g.ids]
            if not live.any():
                continue
            try:
                if ref is None or not g.takes_ref:
                    cmd = g.ctrl.update(t, xs, oms) if whole else g.ctrl.update(t, xs[g.ids],
                                                                                oms[g.ids])
                else:
                    rk = ref[k]
                    cmd = (g.ctrl.update(t, xs, oms, rk) if whole
                           else g.ctrl.update(t, xs[g.ids], oms[g.ids], rk[g.ids]))
                gw = np.asarray(cmd.omega, dtype=float)
                if gw.shape != (len(g.ids), 4):
                    raise ValueError(f"command of shape {gw.shape}, expected "
                                     f"({len(g.ids)}, 4)")
            except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:
                loop.fail(g.ids[live], DIVERGED, f"controller raised {type(e).__name__} at "
                          f"t = {t:.4f} s: {e}")
                w[g.ids] = loop.omega_sent[g.ids]
                continue
            w[g.ids] = gw
            sat[g.ids] = np.asarray(cmd.saturated, dtype=bool).reshape(len(g.ids))
            if loop.keep_full:
                _store_info(g, cmd.info, k, N, runs)
        loop.command(w, sat)
        if watched:
            for i in np.flatnonzero(loop.active):
                for o in obs[i]:
                    o.step(runs[i], k)
        loop.advance()
    results: list[Result | None] = [None] * loop.n
    for g in order:
        for j, i in enumerate(g.ids):
            results[i] = loop.result(i, g.name, {key: v[:, j] for key, v in g.info.items()})
    for i, r in enumerate(results):
        for o in obs[i]:
            o.finish(runs[i], r)
    return results  # type: ignore[return-value]


def _store_info(g: _Group, info: dict[str, Any], k: int, n_max: int, runs: list[Run]) -> None:
    for key, val in info.items():
        arr = g.info.get(key)
        val = np.asarray(val, dtype=float)
        if arr is None:
            arr = g.info[key] = np.full((n_max, len(g.ids)) + val.shape[1:], np.nan)
            for j, i in enumerate(g.ids):
                runs[i].info[key] = arr[:, j]
        arr[k] = val


def simulate(scenario: Scenario, controller: Any, observers: Sequence[Observer] = (),
             rig: Rig | None = None, keep: str = "full",
             compiled: bool | None = None) -> Result:
    """Run ``controller`` on ``scenario``'s plant: a batch of one (see :func:`run_batch`)."""
    return run_batch([scenario], [controller], rigs=[rig], observers=[observers], keep=keep,
                     compiled=compiled)[0]
