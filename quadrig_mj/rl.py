"""The rig as a reinforcement-learning task: the one core both environments wrap.

:class:`RigTask` drives a :class:`~quadrig_mj.sim.loop.Loop` of one run (the loop ``quadrig
run`` uses; the agent is its controller) and holds everything the dm_env environment
(:mod:`quadrig_mj.env`) and the gymnasium environment (:mod:`quadrig_mj.gym_env`) share:
the action mapping, the observation and its bounds, the reward, the termination rule and
the input checks. The wrappers only translate to their libraries' types.

* **Actions**: four numbers ``a_i`` in [-1, 1], one per rotor, about hover (asymmetric
  span, so that both limits are reachable and 0 is hover)::

      Omega_i = Omega_hover + a_i * (Omega_max - Omega_hover)   for a_i >= 0
      Omega_i = Omega_hover + a_i * (Omega_hover - Omega_min)   for a_i <  0

  With the rig's model (``models/rig.xml``): Omega_hover = 225.68 rad/s, Omega_min = 0,
  Omega_max = 400 rad/s, so +1 adds 174.32 rad/s and -1 removes 225.68 rad/s. Values
  outside [-1, 1] are clipped; a non-finite action or one of another shape than (4,) is
  refused with :class:`~quadrig_mj.errors.QuadrigError`. The speeds then pass through the
  board's command resolution and delay (:class:`quadrig_mj.sim.hardware.Actuators`) and are
  held (zero-order hold) over the control timestep, which may span many physics steps
  (the rotor law refreshes thrust and drag before every one).
* **Observation**: 10 float64 values, what the rig's sensors give
  (:class:`quadrig_mj.sim.hardware.Sensors`; ideal with ``nominal``, the HEDS-5700/DS1104
  models with ``realistic``), in this order and these bounds:

  ===========  ============================  ======================================
  index        quantity                      bounds
  ===========  ============================  ======================================
  0, 1, 2      phi, theta, psi [rad]         each joint's range (+/-40 deg, +/-40
                                             deg, +/-180 deg)
  3, 4, 5      their rates [rad/s]           +/- :data:`RATE_BOUND_RAD_S` = 50 rad/s
  6 .. 9       rotor speeds Omega_1..4       [Omega_min, Omega_max] = [0, 400] rad/s
               [rad/s]
  ===========  ============================  ======================================

  Readings are clipped into these bounds. The rate bound is physical: the largest torque
  the rotors can put on a tilt axis, arm * b * Omega_max^2 = 1.15 N m on an inertia of
  0.0075 kg m^2, accelerating across the whole 80 deg range, reaches 21 rad/s; on yaw the
  rotors' drag torque (0.24 N m over 2 pi on 0.013 kg m^2) gives 15 rad/s plus 7.4 rad/s
  from the propellers' own angular momentum; 50 rad/s leaves twice that as margin for the
  rate estimate's noise, so the clip only acts on a diverged state.
* **On a voltage rig** (``rig="hover"``, docs/rigs.md): the action is the four inputs
  themselves in the rig's unit, volts in the rig's input order (``rig.input_names``: front,
  back, right, left on the Hover), bounded by the actuators' ``ctrlrange`` (the rig's
  ``input_limits``, +/-24 V) and clipped into it (:attr:`RigTask.action_low`,
  ``action_high``); the observation is the angles and rates in the rig's state order
  (yaw, pitch, roll on the Hover; an unlimited yaw is unbounded) and the four voltages
  held, within the same limits (dm_env key ``voltages``). Episodes start from the rig's
  keyframe inputs (0 V). The vector environment steps a voltage rig on the per-sample path
  (its compiled kernel is the rotor-speed rig's).
* **Reward**: ``-|(phi, theta, psi) - reference|`` [rad] of the true state: regulation to
  level, or tracking of the scenario's ``[reference]`` (``docs/references.md``). With a
  reference, observations 0..5 are the sensed tracking errors (sensed angles and rates
  minus the reference's), their angle bounds widened to +/- each joint range's width.
* **Episode**: starts at hover speed at angles drawn uniformly within
  ``+/-max_initial_angle_rad`` (rates zero), each episode with a fresh sensor-noise seed,
  both from the generator the wrapper passes to :meth:`RigTask.reset`; it is *truncated*
  at the time limit and *terminated* when the run ends otherwise (an angle at its joint
  stop, a diverged simulation). At the end :attr:`RigTask.status` and ``message`` are the
  run's verdict, as in ``quadrig run`` (:mod:`quadrig_mj.sim.verdict`): ``ok`` when it
  ends within the scenario's ``[criteria]``, ``not-regulated`` when it reached the time
  limit outside them, else why it ended early.
* **Baseline** (optional, ``baseline="lqr"`` or any controller name, with ``gains=``:
  ``"robust"`` by default, ``"paper"``, ``"defaults"`` or a gains file): a controller
  built as ``quadrig run`` builds it (the scenario's nominal model, the gain set's entry,
  else its defaults: :attr:`RigTask.baseline_gains` says which) that sees every sample the
  loop's sensed state exactly as it would in ``quadrig run``; :attr:`RigTask.baseline_action`
  is the normalized action it commands at the current observation (for imitation,
  residual policies or a reference return). Stepping with it reproduces that controller's
  run on the same plant and start.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np

from quadrig_controllers.base import accepts_ref, as_batch
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import ROTOR_SPEED, Rig
from quadrig_mj.sim.envstep import (all_finite, observation_row, omega_of_action_row,
                                     reward_row)
from quadrig_mj.sim.hardware import HardwareConfig
from quadrig_mj.sim.loop import Loop
from quadrig_mj.sim.scenario import Scenario
from quadrig_mj.sim.verdict import ENDED_EARLY
from quadrig_mj.sim.scenarios import load_scenario
from quadrig_mj.studies.tuning import Gains, gain_set, make_controller

#: Bound of the observed angular rates [rad/s] (see the module docstring for why).
RATE_BOUND_RAD_S = 50.0
#: Names of the observation's parts and their slices of the 10-vector.
OBS_PARTS = {"angles": slice(0, 3), "rates": slice(3, 6), "rotor_speeds": slice(6, 10)}


class RigTask:
    """Regulate the rig's attitude to zero from the sensors' readings (module docstring).

    Parameters
    ----------
    scenario:
        The plant, sensors, board and faults; its initial state and duration are replaced
        per episode.
    rig:
        The compiled plant of ``scenario``.
    control_timestep_s:
        Agent step = the sensors' and board's sampling period [s].
    time_limit_s:
        Episode length [s].
    max_initial_angle_rad:
        Initial angles are uniform in +/- this [rad] (inside the joint ranges).
    baseline:
        A batch controller (:class:`quadrig_controllers.base.Controller`) stepped on the
        sensed state every sample (:attr:`baseline_action`), or None.
    baseline_gains:
        Which gains ``baseline`` was built with, in words (recorded as given).
    """

    def __init__(self, scenario: Scenario, rig: Rig, control_timestep_s: float,
                 time_limit_s: float, max_initial_angle_rad: float = 0.5,
                 baseline: Any = None, baseline_gains: str = "") -> None:
        lims = np.array(rig.state_ranges(), dtype=float)  # state order; yaw may be unlimited
        if not (isinstance(max_initial_angle_rad, (int, float))
                and not isinstance(max_initial_angle_rad, bool)
                and math.isfinite(max_initial_angle_rad) and max_initial_angle_rad >= 0
                and np.all(lims[:, 0] < -max_initial_angle_rad)
                and np.all(max_initial_angle_rad < lims[:, 1])):
            raise QuadrigError(f"max_initial_angle_rad = {max_initial_angle_rad!r} must be >= 0 "
                               "and inside every joint range")
        self.rig = rig
        self.max_initial_angle_rad = float(max_initial_angle_rad)
        self.scenario = dataclasses.replace(scenario, control_period_s=control_timestep_s,
                                            duration_s=time_limit_s, stops="end")
        self.scenario.substeps(rig.model.opt.timestep)  # one-line error if not a multiple
        self.scenario.control_steps()
        p = rig.params
        #: The rig's input kind: rotor speeds (normalized actions) or another input whose
        #: action is the input itself in its unit (volts: module docstring).
        self.input_kind, self.input_unit = rig.input_kind, rig.input_unit
        self._normalized = rig.input_kind == ROTOR_SPEED
        # the inputs' limits (rad/s, or the actuators' ctrlrange [V]): the observation's
        # bounds of the inputs, and of a voltage rig's actions
        self.omega_min, self.omega_max = (float(v) for v in rig.input_limits)
        self.omega_hover = float(p.omega_hover) if self._normalized else math.nan
        #: The action's bounds (4,): [-1, 1] about hover (rotor speeds), else the limits.
        self.action_low = np.full(4, -1.0 if self._normalized else self.omega_min)
        self.action_high = np.full(4, 1.0 if self._normalized else self.omega_max)
        #: The observation's parts (dm_env's keys): :data:`OBS_PARTS`, the inputs named
        #: by the input kind on another rig (``voltages``).
        self.obs_parts = OBS_PARTS if self._normalized else {
            "angles": OBS_PARTS["angles"], "rates": OBS_PARTS["rates"],
            f"{rig.input_kind.replace('-', '_')}s": OBS_PARTS["rotor_speeds"]}
        # Angles are tracking errors when the scenario has a reference: any angle minus any
        # reference inside the joint range lies within twice the range's half-widths.
        span = (lims[:, 1] - lims[:, 0]) if not self.scenario.reference.is_zero else None
        a_lo, a_hi = (lims[:, 0], lims[:, 1]) if span is None else (-span, span)
        self.obs_low = np.concatenate([a_lo, np.full(3, -RATE_BOUND_RAD_S),
                                       np.full(4, self.omega_min)])
        self.obs_high = np.concatenate([a_hi, np.full(3, RATE_BOUND_RAD_S),
                                        np.full(4, self.omega_max)])
        self.loop: Loop | None = None
        self.status: str | None = None
        self.message = ""
        self.baseline, self.baseline_gains = baseline, baseline_gains
        #: The baseline's normalized action at the current observation (None without one).
        self.baseline_action: np.ndarray | None = None
        self._baseline_k = -1  # the sample the baseline last saw (one update per sample)
        self._no_ref = np.zeros(6)
        self._action_sat = np.zeros(1, dtype=bool)  # the agent's commands: never cut by it

    @property
    def control_timestep_s(self) -> float:
        return self.scenario.control_period_s

    # ------------------------------------------------------------------ actions
    def check_action(self, action: Any) -> np.ndarray:
        """The action as a (4,) float array, or :class:`QuadrigError` (non-finite, shape)."""
        if type(action) is np.ndarray and action.dtype == np.float64:
            a = action  # the usual case, without a copy
        else:
            try:
                a = np.asarray(action, dtype=float)
            except (TypeError, ValueError):
                a = None
        if a is None or a.shape != (4,) or not all_finite(a):
            raise QuadrigError(f"action {action!r} must be 4 finite numbers in "
                               + self.action_text)
        return a

    @property
    def action_text(self) -> str:
        """What an action holds, for messages."""
        if self._normalized:
            return "[-1, 1] (one per rotor; 0 = hover)"
        return (f"[{self.omega_min:g}, {self.omega_max:g}] {self.input_unit} (one per "
                f"input: {', '.join(self.rig.input_names)})")

    def omega(self, action: Any) -> np.ndarray:
        """Rotor speeds [rad/s] of a normalized action (clipped to [-1, 1] first;
        :func:`~quadrig_mj.sim.envstep.omega_of_action_row`)."""
        if not self._normalized:  # the action is the input itself: clipped to its limits
            return np.clip(self.check_action(action), self.omega_min, self.omega_max)
        out = np.empty(4)
        omega_of_action_row(self.check_action(action), self.omega_hover, self.omega_min,
                            self.omega_max, out)
        return out

    def action(self, omega: Any) -> np.ndarray:
        """The normalized action of rotor speeds [rad/s] (the inverse of :meth:`omega`)."""
        w = np.clip(np.asarray(omega, dtype=float), self.omega_min, self.omega_max)
        if not self._normalized:
            return w
        h = self.omega_hover
        return np.where(w >= h, (w - h) / (self.omega_max - h), (w - h) / (h - self.omega_min))

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """A new episode from ``rng`` (initial angles, noise seed); the first observation."""
        a = self.max_initial_angle_rad
        angles = tuple(float(v) for v in rng.uniform(-a, a, 3))
        sc = dataclasses.replace(self.scenario, initial_angles_rad=angles,
                                 initial_rates_rad_s=(0.0, 0.0, 0.0),
                                 seed=int(rng.integers(2**63)))
        self.loop = Loop([sc], [self.rig], keep="metrics")
        self.status, self.message = None, ""
        if self.baseline is not None:
            self.baseline.reset(1)
            self._baseline_k = -1
        return self.observe()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool]:
        """Apply ``action`` for one control timestep: ``(observation, reward, terminated,
        truncated)``. Refuses a bad action (:meth:`check_action`) and a step after the end
        or before the first :meth:`reset`."""
        w = self.omega(action)
        loop = self.loop
        if loop is None or loop.done:
            raise QuadrigError("the episode has ended (or never started): call reset()")
        loop.act(w[None, :], self._action_sat)
        obs = self.observe()
        reward = reward_row(loop.qpos[0], self.rig.angle_qpos, self._ref_now())
        if not loop.done:
            return obs, reward, False, False
        return (obs, reward) + self.finish()

    def finish(self) -> tuple[bool, bool]:
        """The episode's end, once its loop is done: :attr:`status` and :attr:`message`
        become the run's verdict (:mod:`quadrig_mj.sim.verdict`); returns ``(terminated,
        truncated)``: terminated when the run ended early (an angle at its stop, a diverged
        simulation), else truncated at the time limit."""
        assert self.loop is not None and self.loop.done
        early = self.loop.status[0] in ENDED_EARLY
        r = self.loop.result(0)
        self.status, self.message = r.status, r.message
        return early, not early

    def observe(self) -> np.ndarray:
        """What the sensors give now, clipped into :attr:`obs_low`, :attr:`obs_high`."""
        assert self.loop is not None
        t, xs, om = self.loop.observe(fresh=True)
        if self.baseline is not None and self._baseline_k != self.loop.k:
            self._baseline_k = self.loop.k
            self.baseline_action = (None if self.loop.done
                                    else self.action(self._baseline_omega(t, xs, om)))
        obs = np.empty(10)
        observation_row(xs[0], om[0], self._ref_now(), self.obs_low, self.obs_high, obs)
        return obs

    def _baseline_omega(self, t: float, xs: np.ndarray, om: np.ndarray) -> np.ndarray:
        """The baseline's rotor-speed command [rad/s] at sample ``t``, called as the loop
        calls a controller (with the reference only when there is one and it takes it)."""
        ref = self.loop.ref if self.loop is not None else None
        if ref is None or not accepts_ref(self.baseline.update):
            cmd = self.baseline.update(t, xs, om)
        else:
            cmd = self.baseline.update(t, xs, om, ref[min(self.loop.k, len(ref) - 1)])
        return np.asarray(cmd.omega, dtype=float)[0]

    def _ref_now(self) -> np.ndarray:
        """The scenario's reference at the loop's current sample (angles, rates): zeros
        for regulation."""
        ref = self.loop.ref if self.loop is not None else None
        return self._no_ref if ref is None else ref[min(self.loop.k, len(ref) - 1), 0]


def make_task(scenario: str | os.PathLike[str] = "nominal", *,
              hardware: HardwareConfig | None = None, control_timestep_s: float = 0.01,
              time_limit_s: float = 5.0, max_initial_angle_rad: float = 0.5,
              baseline: str | None = None, gains: Gains = None,
              rig: str | os.PathLike[str] | None = None) -> RigTask:
    """The task on a scenario (built-in name such as ``nominal`` or ``realistic``, or a
    TOML path) whose plant (model, perturbation, motor lag, physics step), ``[hardware]``
    and faults it uses (its initial state and duration are not). ``hardware`` overrides
    the scenario's sensors and board. ``control_timestep_s``: agent step [s], a whole
    multiple of the physics step; ``time_limit_s``: episode length [s]. ``baseline``: a
    controller name whose action the task computes every step (module docstring), built
    with the gain set ``gains`` (None: ``robust``; ``paper``, ``defaults`` or a gains
    file's path), which is checked even without a baseline. ``rig``: ``"seed"`` or a
    rig folder (docs/rigs.md; None: the scenario's); on a voltage rig the actions are
    the volts themselves and the observation is in the rig's state order (module
    docstring)."""
    for name, v in (("control_timestep_s", control_timestep_s), ("time_limit_s", time_limit_s)):
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                       and v > 0):
            raise QuadrigError(f"{name} = {v!r} must be a finite number > 0")
    gset = gain_set(gains)  # a bad name or file: one line, baseline or not
    spec = load_scenario(scenario).with_rig(rig)
    sc = spec.scenario
    if hardware is not None:
        sc = dataclasses.replace(sc, hardware=hardware)
    rig = sc.build_rig()
    dt = rig.model.opt.timestep
    n = control_timestep_s / dt
    if round(n) < 1 or abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise QuadrigError(f"control_timestep_s = {control_timestep_s} is not a whole multiple "
                           f"of the physics timestep {dt}")
    ctl = None if baseline is None else as_batch(make_controller(baseline, spec, gains=gset))
    return RigTask(sc, rig, control_timestep_s, time_limit_s, max_initial_angle_rad,
                   baseline=ctl,
                   baseline_gains="" if baseline is None else gset.source(baseline, spec))
