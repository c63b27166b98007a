"""Hardware realism between the simulated rig and a controller (off unless a scenario asks).

The numbers quoted here are those of the built-in ``realistic`` scenario
(``scenarios/realistic.toml``, the one place they are set); docs/hardware.md tabulates them.

The seed's rig (section 2.3) measures the three angles with HP HEDS-5700 optical
incremental encoders read by a dSpace DS1104 board, which also closes the loop and drives
the motors by PWM. What that adds to the ideal loop of :mod:`quadrig_mj.sim.loop`:

Sensing (:class:`Sensors`)
    * **Encoder quantization**: ``counts = floor((angle + noise) / q)`` with
      ``q = 2 pi / (cpr * decoding)``; the board reports ``counts * q``. The HEDS-5700
      family goes up to 512 cycles per revolution (HP data sheet 5965-5871E), the DS1104
      decodes quadrature fourfold (x4): 2048 counts/rev, q = 3.07e-3 rad = 0.176 deg.
      The counts are referenced to the level pose (the rig is homed before a run), so the
      reading is the absolute angle truncated to a count (error in [0, q)).
    * **Sensor noise**: optional white Gaussian noise added to the angle *before*
      quantization (vibration of the frame against the encoder disc, which makes the
      count dither), drawn from the run's own seeded generator.
    * **Rates from encoder counts**: backward difference of the quantized angles over the
      control period T, then a first-order low-pass filter with time constant tau,
      discretized exactly: ``r_k = r_{k-1} + a (raw_k - r_{k-1})``, ``a = 1 - exp(-T/tau)``.
      Lag: for a rate changing at a constant slope the estimate trails it by
      ``T/2 + T / (exp(T/tau) - 1)`` = tau + T^2/(12 tau) + ... (T/2 from the backward
      difference, the rest from the filter): 10.0 ms for T = 1 ms, tau = 10 ms. The raw
      difference moves in steps of ``q / T`` (3.07 rad/s at 1 kHz); the filter divides
      the white part of that quantization noise by about ``sqrt(2 tau / T)``.
    * **Rotor speeds**: the DS1104's two encoder inputs and the digital port are taken
      by the three angle encoders (seed), so the rig cannot measure rotor speeds; with
      ``rotor_speed_feedback = "commanded"`` the controller gets the speeds the board
      last sent to the motors instead of the propellers' true speeds.

Actuation (:class:`Actuators`)
    * **Command resolution**: PWM duty cycles have ``command_levels`` steps over the
      rotor-speed range [omega_min, omega_max] (the motor ctrlrange), and the steady
      speed is taken proportional to duty. The DS1104's slave DSP (TI TMS320F240,
      50 ns cycle = 20 MHz timer clock, data sheet SGUS029C) counts a 20 kHz PWM period
      (assumed: the seed gives no PWM frequency) in 20e6 / 20e3 = 1000 steps: 1000
      levels, 0.4 rad/s for 0..400 rad/s.
    * **One-sample delay**: the command computed from sample k reaches the motors at
      sample k + 1 (computation and I/O time of the board); before the first computed
      command the motors hold the hover speed the run starts at. The sampled loop
      itself (zero-order hold over the control period) is :mod:`quadrig_mj.sim.loop`'s.

Both models work on N runs at once (:class:`Sensors`, :class:`Actuators`), each run with
its own configuration and its own seeded noise; a run's numbers never depend on the
others, and a model a run switches off costs it nothing but a masked copy.
    * **Motor lag**: first-order, time constant from the MJCF's custom numeric
      ``motor_time_constant_s`` (:func:`quadrig_mj.plant.model.load_rig` ``motor_lag=True``);
      a scenario switches it on with ``motor_lag``.

MuJoCo 4 actuators also have a ``delay`` attribute (a delay in physics time applied to
``ctrl``); the delay here is kept in Python so that it counts control samples, as the
board's does, whatever the physics timestep.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from quadrig_mj import jit  # noqa: F401  (kernel cache directory, compile notice)
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.analytic import LumpedParams, seed_params
from quadrig_mj.sim.seedstep import seed_rk4_row, stack_params

#: Accepted values of :attr:`HardwareConfig.rates`.
RATE_SOURCES = ("ideal", "estimated")
#: Accepted values of :attr:`HardwareConfig.rotor_speed_feedback`.
ROTOR_FEEDBACKS = ("measured", "commanded")

# ---- the freeze guard (HardwareConfig.freeze_guard; Sensors documents the test)
#: K: samples a reading must stay unchanged before the guard may call it frozen.
GUARD_MIN_SAMPLES = 5
#: Counts the prediction must leave the frozen reading by (beyond the margins below).
GUARD_COUNTS = 2
#: Rate margin, in the estimate's own steps ``a q / T`` (one count change moves it by one).
GUARD_RATE_STEPS = 2
#: Acceleration the controllers' model may miss [rad/s^2]: above what the built-in faults
#: leave unmodelled (rotor_loss: 0.3 b Omega_hover^2 l / Ix = 14; torque_step: 0.1 / Ix = 13).
GUARD_ACCEL_MARGIN_RAD_S2 = 20.0
def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class HardwareConfig:
    """Sensor and actuator models; the defaults are the ideal rig (nothing added).

    Attributes
    ----------
    encoder_cpr:
        Encoder cycles per revolution; ``None`` gives exact angles.
    encoder_decoding:
        Quadrature decoding factor (1, 2 or 4 counts per cycle).
    angle_noise_std_rad:
        Standard deviation of white noise added to each angle before quantization [rad].
    rates:
        ``"ideal"`` (the simulator's joint velocities) or ``"estimated"`` (backward
        difference of the sensed angles, low-pass filtered).
    rate_filter_time_constant_s:
        Time constant tau of the rate estimator's first-order filter [s]; 0 = raw
        backward difference.
    rotor_speed_feedback:
        ``"measured"`` (the propellers' speeds, plus noise) or ``"commanded"`` (the last
        command sent to the motors).
    rotor_speed_noise_std_rad_s:
        Standard deviation of white noise on measured rotor speeds [rad/s].
    command_levels:
        Steps of the rotor-speed command over [omega_min, omega_max]; ``None`` = exact.
    command_delay_samples:
        Control samples between computing a command and applying it.
    freeze_guard:
        Detect an encoder reading that stays frozen while the board's own prediction says
        the angle moved, and report the prediction instead while it lasts (see
        :class:`Sensors`); needs encoders (``encoder_cpr``).
    rig_encoders:
        Quantize the angles with the encoders the rig's description names (counts per
        revolution after decoding and sign, per angle: ``rig.toml`` ``[encoders]``) instead
        of ``encoder_cpr``/``encoder_decoding`` (which must then be left unset); the loop
        substitutes them (:meth:`quadrig_mj.sim.scenario.Scenario.sensing`).
    """

    encoder_cpr: int | None = None
    encoder_decoding: int = 4
    angle_noise_std_rad: float = 0.0
    rates: str = "ideal"
    rate_filter_time_constant_s: float = 0.01
    rotor_speed_feedback: str = "measured"
    rotor_speed_noise_std_rad_s: float = 0.0
    command_levels: int | None = None
    command_delay_samples: int = 0
    freeze_guard: bool = False
    rig_encoders: bool = False

    def __post_init__(self) -> None:
        def pos_int(name: str, v: Any, allow_none: bool, minimum: int) -> None:
            if v is None and allow_none:
                return
            if not (_is_int(v) and v >= minimum):
                raise QuadrigError(f"hardware {name} = {v!r} must be an integer >= {minimum}")

        def nonneg(name: str, v: Any) -> None:
            if not (_is_num(v) and math.isfinite(v) and v >= 0):
                raise QuadrigError(f"hardware {name} = {v!r} must be a finite number >= 0")

        pos_int("encoder_cpr", self.encoder_cpr, True, 1)
        if not _is_int(self.encoder_decoding) or self.encoder_decoding not in (1, 2, 4):
            raise QuadrigError(f"hardware encoder_decoding = {self.encoder_decoding!r} must be "
                               "1, 2 or 4")
        nonneg("angle_noise_std_rad", self.angle_noise_std_rad)
        nonneg("rate_filter_time_constant_s", self.rate_filter_time_constant_s)
        nonneg("rotor_speed_noise_std_rad_s", self.rotor_speed_noise_std_rad_s)
        if self.rates not in RATE_SOURCES:
            raise QuadrigError(f"hardware rates = {self.rates!r} must be one of "
                               f"{', '.join(RATE_SOURCES)}")
        if self.rotor_speed_feedback not in ROTOR_FEEDBACKS:
            raise QuadrigError(f"hardware rotor_speed_feedback = {self.rotor_speed_feedback!r} "
                               f"must be one of {', '.join(ROTOR_FEEDBACKS)}")
        pos_int("command_levels", self.command_levels, True, 1)
        pos_int("command_delay_samples", self.command_delay_samples, False, 0)
        if not isinstance(self.freeze_guard, bool):
            raise QuadrigError(f"hardware freeze_guard = {self.freeze_guard!r} must be true or "
                               "false")
        if not isinstance(self.rig_encoders, bool):
            raise QuadrigError(f"hardware rig_encoders = {self.rig_encoders!r} must be true or "
                               "false")
        if self.rig_encoders and (self.encoder_cpr is not None or self.encoder_decoding != 4):
            raise QuadrigError("hardware rig_encoders = true takes the rig's encoders: leave "
                               "encoder_cpr and encoder_decoding unset")
        if self.freeze_guard and self.encoder_cpr is None and not self.rig_encoders:
            raise QuadrigError("hardware freeze_guard = true needs encoders (set encoder_cpr): "
                               "it tells a frozen count from a still rig")

    @property
    def counts_per_rev(self) -> int | None:
        """Encoder counts per revolution after decoding (``None``: exact angles)."""
        return None if self.encoder_cpr is None else self.encoder_cpr * self.encoder_decoding

    @property
    def angle_resolution_rad(self) -> float:
        """One encoder count [rad] (0 for exact angles)."""
        n = self.counts_per_rev
        return 0.0 if n is None else 2.0 * math.pi / n

    @property
    def ideal_sensing(self) -> bool:
        return (self.encoder_cpr is None and not self.rig_encoders
                and self.angle_noise_std_rad == 0
                and self.rates == "ideal" and self.rotor_speed_feedback == "measured"
                and self.rotor_speed_noise_std_rad_s == 0 and not self.freeze_guard)

    @property
    def ideal_actuation(self) -> bool:
        return self.command_levels is None and self.command_delay_samples == 0

    @property
    def is_ideal(self) -> bool:
        """True when this config changes nothing (the paper's ideal rig)."""
        return self.ideal_sensing and self.ideal_actuation


# ---- the laws, compiled (numba): :class:`Sensors` and :class:`Actuators` call these row
# kernels over their runs, and the compiled whole-run loop (quadrig_mj.sim.wholerun) calls
# them once per sample of its run.

@numba.njit(cache=True)
def read_angles_row(angles: np.ndarray, noise: np.ndarray, has_noise: bool, q: float,
                    out: np.ndarray) -> None:
    """The encoder reading of three angles [rad] into ``out``: plus ``noise`` (if
    ``has_noise``), then truncated to a count of ``q`` [rad] (``q = 0``: no encoder)."""
    for j in range(3):
        a = angles[j] + noise[j] if has_noise else angles[j]
        if q > 0:
            a = math.floor(a / q) * q
        out[j] = a


@numba.njit(cache=True)
def sense_row(x: np.ndarray, omega: np.ndarray, omega_sent: np.ndarray, frozen: np.ndarray,
              has_frozen: bool, prev: np.ndarray, rates: np.ndarray, angle_noise: np.ndarray,
              has_angle_noise: bool, q: float, alpha: float, estimated: bool,
              rotor_noise: np.ndarray, has_rotor_noise: bool, commanded: bool,
              period_s: float, xs: np.ndarray, oms: np.ndarray) -> None:
    """One run's sample of the sensors (class :class:`Sensors`; the freeze guard follows,
    :func:`guard_row`):
    what the board reads for the true state ``x`` (6,) and rotor speeds ``omega`` (4,) --
    angles and rates into ``xs`` (6,), rotor speeds into ``oms`` (4,) -- given the last
    reading ``prev`` (3,) and rate estimates ``rates`` (3,) (not updated here), the
    commands the motors get ``omega_sent`` and the angles whose encoder dropped out
    (``frozen``, if ``has_frozen``)."""
    read_angles_row(x[:3], angle_noise, has_angle_noise, q, xs[:3])
    for j in range(3):
        stuck = has_frozen and frozen[j]
        if stuck:
            xs[j] = prev[j]
        raw = (xs[j] - prev[j]) / period_s
        if estimated:
            xs[3 + j] = rates[j] + alpha * (raw - rates[j])
        else:
            xs[3 + j] = rates[j] if stuck else x[3 + j]
    for j in range(4):
        if commanded:
            oms[j] = omega_sent[j]
        else:
            oms[j] = omega[j] + rotor_noise[j] if has_rotor_noise else omega[j]


@numba.njit(cache=True)
def sense_rows(x: np.ndarray, omega: np.ndarray, omega_sent: np.ndarray, frozen: np.ndarray,
               has_frozen: bool, prev: np.ndarray, rates: np.ndarray,
               angle_noise: np.ndarray, has_angle_noise: bool, q: np.ndarray,
               alpha: np.ndarray, estimated: np.ndarray, rotor_noise: np.ndarray,
               has_rotor_noise: bool, commanded: np.ndarray, period_s: float,
               xs: np.ndarray, oms: np.ndarray) -> None:
    """:func:`sense_row` for N runs (every array with a leading N axis)."""
    for i in range(x.shape[0]):
        sense_row(x[i], omega[i], omega_sent[i], frozen[i], has_frozen, prev[i], rates[i],
                  angle_noise[i], has_angle_noise, q[i], alpha[i], estimated[i],
                  rotor_noise[i], has_rotor_noise, commanded[i], period_s, xs[i], oms[i])


@numba.njit(cache=True)
def quantize_row(w: np.ndarray, lo: float, hi: float, leveled: bool, step: float,
                 out: np.ndarray) -> bool:
    """One run's commands (4,) [rad/s] clipped to the rig's limits ``[lo, hi]``, then (if
    ``leveled``) rounded to the nearest of the board's command levels ``lo + n step``, into
    ``out``; returns whether the limits cut a command."""
    clipped = False
    for j in range(w.shape[0]):
        v = min(max(w[j], lo), hi)
        if v != w[j]:
            clipped = True
        if leveled:
            v = min(max(lo + np.rint((v - lo) / step) * step, lo), hi)
        out[j] = v
    return clipped


@numba.njit(cache=True)
def quantize_rows(w: np.ndarray, lo: np.ndarray, hi: np.ndarray, leveled: np.ndarray,
                  step: np.ndarray, out: np.ndarray, clipped: np.ndarray) -> None:
    """:func:`quantize_row` for N runs."""
    for i in range(w.shape[0]):
        clipped[i] = quantize_row(w[i], lo[i], hi[i], leveled[i], step[i], out[i])


@numba.njit(cache=True)
def delay_row(k: int, applied: np.ndarray, sent: np.ndarray, delay: int,
              initial: np.ndarray, out: np.ndarray) -> None:
    """The board's delay for one run: record sample ``k``'s commands in ``sent[k]`` and
    write into ``out`` those due at the motors now (``delay`` samples old, or ``initial``
    before the first is due)."""
    sent[k] = applied
    src = k - delay
    if src >= 0:
        out[:] = sent[src]
    else:
        out[:] = initial


@numba.njit(cache=True)
def delay_rows(k: int, applied: np.ndarray, sent: np.ndarray, delay: np.ndarray,
               initial: np.ndarray, out: np.ndarray) -> None:
    """:func:`delay_row` for N runs (``sent``: (samples, N, 4))."""
    for i in range(applied.shape[0]):
        delay_row(k, applied[i], sent[:, i], delay[i], initial[i], out[i])


@numba.njit(cache=True)
def guard_row(p: np.ndarray, motor_a: float, margin_counts: float, margin_rate: float,
              lag: float, lo: np.ndarray, hi: np.ndarray, guard: bool, period_s: float,
              first: bool, w_pred: np.ndarray, coast: np.ndarray, same: np.ndarray,
              guarded: np.ndarray, prev: np.ndarray, reading: np.ndarray, rates: np.ndarray,
              omega_sent: np.ndarray, out: np.ndarray) -> None:
    """The freeze guard of one run for one sample (:class:`Sensors` documents the test):
    from the last reading ``prev`` (3,), this sample's ``reading`` (3,) and rate estimates
    ``rates`` (3,), and the commands the motors get ``omega_sent`` (4,), what the board
    reports into ``out`` (6,: angles, rates). State, updated in place: the predicted rotor
    speeds ``w_pred`` (4,; ``first``: none yet, they start at ``omega_sent``), the coast
    ``coast`` (6,), the samples each reading stayed unchanged ``same`` (3,), the guard's
    flags ``guarded`` (3,) and ``rates``, which becomes the estimator's state (the filter
    restarted at the predicted rate where a freeze ended). Constants: the controllers' model
    ``p`` (:func:`~quadrig_mj.plant.analytic.seed_params`), the motors' lag factor
    ``motor_a``, the margins ``margin_counts`` [rad] and ``margin_rate`` [rad/s], the rate
    estimate's lag ``lag`` [s], the stops ``lo``, ``hi`` (3,) [rad], whether the run has
    the guard ``guard``, the sampling period ``period_s`` [s]."""
    for j in range(4):
        w_pred[j] = omega_sent[j] if first else w_pred[j] + motor_a * (omega_sent[j] - w_pred[j])
    pred = np.empty(6)
    seed_rk4_row(p, coast, w_pred, period_s, 1, pred)
    for j in range(3):
        changed = reading[j] != prev[j]
        same[j] = 0 if changed else same[j] + 1
        t = same[j] * period_s
        margin = margin_counts + margin_rate * t + (0.5 * GUARD_ACCEL_MARGIN_RAD_S2) * t * t
        off = abs(pred[j] - reading[j]) > margin
        on = (guard and not changed and same[j] >= GUARD_MIN_SAMPLES and lo[j] < reading[j]
              and reading[j] < hi[j] and (guarded[j] or off))
        if guarded[j] and changed:  # counting again after a freeze: the predicted rate
            rates[j] = pred[3 + j]
        # a fresh count restarts the coast at the reading and at the rate estimate advanced
        # by its lag along the model's acceleration (the estimate trails the rate by it)
        accel = (pred[3 + j] - coast[3 + j]) / period_s
        coast[j] = reading[j] if changed else pred[j]
        coast[3 + j] = rates[j] + lag * accel if changed else pred[3 + j]
        guarded[j] = on
        out[j] = pred[j] if on else reading[j]
        out[3 + j] = pred[3 + j] if on else rates[j]


@numba.njit(cache=True)
def guard_rows(p: np.ndarray, motor_a: np.ndarray, margin_counts: np.ndarray,
               margin_rate: np.ndarray, lag: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               guard: np.ndarray, period_s: float, first: bool, w_pred: np.ndarray,
               coast: np.ndarray, same: np.ndarray, guarded: np.ndarray, prev: np.ndarray,
               reading: np.ndarray, rates: np.ndarray, omega_sent: np.ndarray,
               out: np.ndarray) -> None:
    """:func:`guard_row` for N runs (every array with a leading N axis)."""
    for i in range(reading.shape[0]):
        guard_row(p[i], motor_a[i], margin_counts[i], margin_rate[i], lag[i], lo[i], hi[i],
                  guard[i], period_s, first, w_pred[i], coast[i], same[i], guarded[i],
                  prev[i], reading[i], rates[i], omega_sent[i], out[i])


class Sensors:
    """What the board reads each control sample, for N runs: angles, rates, rotor speeds.

    Parameters
    ----------
    configs:
        One sensor model per run.
    period_s:
        Control (sampling) period T [s], common to the runs.
    rngs:
        One seeded generator per run (noise), or ``None`` for runs without noise.
    n_samples:
        Control samples each run will take (noise is drawn up front, run by run, so that a
        run's noise is the same alone as beside any other runs).
    models:
        Per run, the controllers' lumped model the freeze guard predicts with
        (:func:`quadrig_mj.sim.scenarios.controllers_model`); needed for the runs with
        ``freeze_guard``, ignored for the others.
    motor_lags_s:
        Per run, the motors' nominal time constant [s] (0: no lag), which the guard's
        prediction puts between the commands sent and the rotor speeds.
    stops_rad:
        (low, high), each (N, 3): the joint stops [rad]; a reading at or beyond a stop is
        never called frozen (the stop holds the frame, which the model does not know).

    Freeze guard
    ------------
    With ``freeze_guard`` the board predicts each angle from the last sample at which its
    reading changed: the seed's eqs. 2.1-2.3 (:func:`~quadrig_mj.plant.analytic.seed_rhs`,
    the controllers' model, never the true plant) driven by the rotor speeds the board
    sent, one classical RK4 step per control period. A changed reading resets that
    channel of the prediction to the measurement (reading and rate estimate); an unchanged
    one carries no news within its count, so the channel coasts. A channel is called
    *frozen* when its reading has stayed unchanged for at least ``K =``
    :data:`GUARD_MIN_SAMPLES` (5) samples and the prediction has left the reading by more
    than ``2 q + r_m t + a_m t^2 / 2`` (t: time since the last change):

    * 2 counts (:data:`GUARD_COUNTS`): the reading truncates (error in [0, q)) and its noise
      is a sixth of a count on ``realistic``, so a rig that really moved more than one count
      changes the reading; the second count is margin for the noise (6 sigma) and the
      prediction's own error;
    * ``r_m = 2 a q / T`` (:data:`GUARD_RATE_STEPS`; 0.58 rad/s on ``realistic``): a single
      count change moves the rate estimate by ``a q / T``, so a rig at rest with dithering
      counts shows rate estimates of that size, which the coast would integrate;
    * ``a_m`` = :data:`GUARD_ACCEL_MARGIN_RAD_S2`: the acceleration the controllers' model
      can miss (an unmodelled torque or rotor loss), which the coast integrates twice.

    A rig at rest or settling never trips it (``tests/test_freeze_guard.py`` counts the
    triggers on ``realistic``, ``torque_step``, ``rotor_loss`` and ``stops``); the
    ``sensor_dropout`` run (phi_dot = 1.26 rad/s when the count freezes) trips it about
    10 ms after the freeze. While a channel is frozen the board reports its predicted
    angle and rate; when the reading changes again it reports the reading, and the rate
    filter restarts at the predicted rate (the jump of the reading is not differenced, so
    there is no kick). :attr:`guarded` (N, 3) holds the flags of the last sample.
    """

    def __init__(self, configs: Sequence[HardwareConfig], period_s: float,
                 rngs: Sequence[np.random.Generator | None], n_samples: int,
                 models: Sequence[LumpedParams | None] | None = None,
                 motor_lags_s: Sequence[float] | None = None,
                 stops_rad: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        n = len(configs)
        self.n = n
        self.period_s = period_s
        self.q = np.array([c.angle_resolution_rad for c in configs])
        self.quantized = self.q > 0
        self._q_safe = np.where(self.quantized, self.q, 1.0)
        taus = [c.rate_filter_time_constant_s for c in configs]
        self.alpha = np.array([1.0 if tau == 0 else -math.expm1(-period_s / tau) for tau in taus])
        self.estimated = np.array([c.rates == "estimated" for c in configs])
        self.commanded = np.array([c.rotor_speed_feedback == "commanded" for c in configs])
        #: whether any run needs the models at all (else the state passes through untouched)
        self.ideal = all(c.ideal_sensing for c in configs)
        self.angle_noise = self.rotor_noise = None
        if any(c.angle_noise_std_rad > 0 for c in configs):
            # row 0: the reading before the run (reset); row k + 1: sample k
            self.angle_noise = np.zeros((n_samples + 1, n, 3))
        if any(c.rotor_speed_noise_std_rad_s > 0 and c.rotor_speed_feedback == "measured"
               for c in configs):
            self.rotor_noise = np.zeros((n_samples, n, 4))
        for i, (c, rng) in enumerate(zip(configs, rngs)):
            if c.angle_noise_std_rad > 0:
                self.angle_noise[:, i] = rng.normal(0.0, c.angle_noise_std_rad,
                                                    (n_samples + 1, 3))
            if self.rotor_noise is not None and c.rotor_speed_feedback == "measured" \
                    and c.rotor_speed_noise_std_rad_s > 0:
                self.rotor_noise[:, i] = rng.normal(0.0, c.rotor_speed_noise_std_rad_s,
                                                    (n_samples, 4))
        self._no_noise3, self._no_noise4 = np.zeros((n, 3)), np.zeros((n, 4))
        self._no_frozen = np.zeros((n, 3), dtype=bool)
        self._angles = np.zeros((n, 3))  # last sensed angles [rad]
        self._rates = np.zeros((n, 3))   # last sensed (or estimated) rates [rad/s]
        self.guard = np.array([c.freeze_guard for c in configs])
        self.any_guard = bool(self.guard.any())
        #: (N, 3) whether the freeze guard reported the prediction at the last sample
        self.guarded = np.zeros((n, 3), dtype=bool)
        if self.any_guard:
            ms = list(models) if models is not None else [None] * n
            if len(ms) != n or any(m is None for m, g in zip(ms, self.guard) if g):
                raise QuadrigError("internal error: the freeze guard needs the controllers' "
                                   "model of every guarded run")
            known = next(m for m in ms if m is not None)
            self.model = stack_params([m if m is not None else known for m in ms])
            self._P = seed_params(self.model)  # (N, k) its parameter vectors
            self._margin_counts = GUARD_COUNTS * self.q
            self._margin_rate = GUARD_RATE_STEPS * self.alpha * self.q / period_s
            # the rate estimate's lag (module docstring), which the coast's start undoes
            self._lag = np.array([0.0 if c.rates == "ideal" else
                                  0.5 * period_s + (period_s / math.expm1(period_s / tau)
                                                    if tau > 0 else 0.0)
                                  for c, tau in zip(configs, taus)])
            lags = list(motor_lags_s) if motor_lags_s is not None else [0.0] * n
            self._motor_a = np.array([1.0 if m <= 0 else -math.expm1(-period_s / m)
                                      for m in lags])
            self._w_pred: np.ndarray | None = None  # the predicted rotor speeds [rad/s]
            stops = stops_rad if stops_rad is not None else (np.full((n, 3), -np.inf),
                                                             np.full((n, 3), np.inf))
            self._stops = tuple(np.ascontiguousarray(a, dtype=float) for a in stops)
            self._coast = np.zeros((n, 6))
            self._same = np.zeros((n, 3), dtype=np.int64)

    def _read_angles(self, angles: np.ndarray, row: int) -> np.ndarray:
        """:func:`read_angles_row` of every run's angles (N, 3) with noise row ``row``."""
        out = np.empty((self.n, 3))
        noise = self.angle_noise[row] if self.angle_noise is not None else self._no_noise3
        for i in range(self.n):
            read_angles_row(angles[i], noise[i], self.angle_noise is not None,
                            float(self.q[i]), out[i])
        return out

    def reset(self, x0: np.ndarray) -> None:
        """Start the estimators as if they had been running at states ``x0`` (N, 6)."""
        self._angles = self._read_angles(np.asarray(x0[:, :3], dtype=float), 0)
        self._rates = np.array(x0[:, 3:6], dtype=float)
        if self.any_guard:
            self._coast = np.concatenate([self._angles, self._rates], axis=1)
            self._same[:] = 0
            self._w_pred = None
            self.guarded[:] = False

    def measure(self, k: int, x: np.ndarray, omega: np.ndarray, omega_sent: np.ndarray,
                frozen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Sample ``k``: true states ``x`` (N, 6) and rotor speeds (N, 4) -> what the
        controllers see.

        ``omega_sent`` (N, 4) is the command the motors are getting [rad/s]; ``frozen``
        (N, 3) marks angles whose encoder signal has dropped out (the reading keeps its
        last value).
        """
        if self.ideal and frozen is None:
            return x, omega
        n = self.n
        prev = self._angles
        xs, oms = np.empty((n, 6)), np.empty((n, 4))
        an = self.angle_noise[k + 1] if self.angle_noise is not None else self._no_noise3
        rn = self.rotor_noise[k] if self.rotor_noise is not None else self._no_noise4
        sense_rows(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(omega, dtype=float),
                   np.ascontiguousarray(omega_sent, dtype=float),
                   self._no_frozen if frozen is None else np.ascontiguousarray(frozen),
                   frozen is not None, prev, self._rates, an, self.angle_noise is not None,
                   self.q, self.alpha, self.estimated, rn, self.rotor_noise is not None,
                   self.commanded, self.period_s, xs, oms)
        angles, rates = xs[:, :3], xs[:, 3:]
        if self.any_guard:
            angles, rates = self._guard(prev, angles, rates, omega_sent)
            return np.concatenate([angles, rates], axis=1), oms
        self._rates, self._angles = rates.copy(), angles.copy()
        return xs, oms

    def _guard(self, prev: np.ndarray, reading: np.ndarray, rates: np.ndarray,
               omega_sent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The freeze guard (class docstring, :func:`guard_rows`) on this sample's readings
        and rate estimates; keeps the estimator's state and returns what the board
        reports."""
        n = self.n
        first = self._w_pred is None
        if first:
            self._w_pred = np.empty((n, 4))
        rates = np.array(rates, dtype=float)  # becomes the estimator's state
        guarded = self.guarded.copy()  # a new array: the loop compares it with the last one
        out = np.empty((n, 6))
        lo, hi = self._stops
        guard_rows(self._P, self._motor_a, self._margin_counts, self._margin_rate, self._lag,
                   lo, hi, self.guard, self.period_s, first, self._w_pred, self._coast,
                   self._same, guarded, prev, reading, rates,
                   np.ascontiguousarray(omega_sent, dtype=float), out)
        self._rates, self._angles = rates, reading
        self.guarded = guarded
        return out[:, :3], out[:, 3:]


class Actuators:
    """From the controllers' rotor-speed commands to what the motors get, for N runs.

    Parameters
    ----------
    configs:
        One board model per run.
    omega_min, omega_max:
        Rotor-speed limits per run (N,) [rad/s] (the motors' ctrlrange).
    omega_initial:
        What the motors hold before the first computed command (N, 4) [rad/s].
    n_samples:
        Control samples the runs will take.
    """

    def __init__(self, configs: Sequence[HardwareConfig], omega_min: np.ndarray,
                 omega_max: np.ndarray, omega_initial: np.ndarray, n_samples: int) -> None:
        n = len(configs)
        self.lo = np.asarray(omega_min, dtype=float).reshape(n, 1)
        self.hi = np.asarray(omega_max, dtype=float).reshape(n, 1)
        levels = [c.command_levels for c in configs]
        self.leveled = np.array([v is not None for v in levels])
        self.any_leveled = bool(self.leveled.any())
        self.step = np.array([(hi - lo) / v if v is not None else 1.0
                              for v, lo, hi in zip(levels, self.lo[:, 0], self.hi[:, 0])])[:, None]
        self.delay_samples = np.array([c.command_delay_samples for c in configs])
        self.omega_initial = np.array(omega_initial, dtype=float)
        self._rows = np.arange(n)
        # commands as quantized, by sample: what a delayed run's motors get later
        self._sent = (np.zeros((n_samples, n, 4)) if self.delay_samples.any() else None)

    def quantize(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip commands (N, 4) to the rig's limits, then round each to the nearest command
        level [rad/s]; returns them and (N,) whether the limits cut a command."""
        n = len(self.lo)
        w, clipped = np.empty((n, 4)), np.empty(n, dtype=bool)
        quantize_rows(np.ascontiguousarray(omega, dtype=float), self.lo[:, 0], self.hi[:, 0],
                      self.leveled, self.step[:, 0], w, clipped)
        return w, clipped

    def delay(self, k: int, omega: np.ndarray) -> np.ndarray:
        """Record sample ``k``'s commands (N, 4); return those due at the motors now."""
        if self._sent is None:
            return omega
        out = np.empty_like(self.omega_initial)
        delay_rows(k, np.ascontiguousarray(omega, dtype=float), self._sent,
                   self.delay_samples, self.omega_initial, out)
        return out
