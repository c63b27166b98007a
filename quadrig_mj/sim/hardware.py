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
    * **Motor lag**: first-order, time constant from the MJCF's custom numeric
      ``motor_time_constant_s`` (:func:`quadrig_mj.plant.model.load_rig` ``motor_lag=True``);
      a scenario switches it on with ``motor_lag``.

MuJoCo 4 actuators also have a ``delay`` attribute (a delay in physics time applied to
``ctrl``); the delay here is kept in Python so that it counts control samples, as the
board's does, whatever the physics timestep.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import Rig
from quadrig_mj.plant.rotor import RotorDrive

#: Accepted values of :attr:`HardwareConfig.rates`.
RATE_SOURCES = ("ideal", "estimated")
#: Accepted values of :attr:`HardwareConfig.rotor_speed_feedback`.
ROTOR_FEEDBACKS = ("measured", "commanded")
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
        return (self.encoder_cpr is None and self.angle_noise_std_rad == 0
                and self.rates == "ideal" and self.rotor_speed_feedback == "measured"
                and self.rotor_speed_noise_std_rad_s == 0)

    @property
    def ideal_actuation(self) -> bool:
        return self.command_levels is None and self.command_delay_samples == 0

    @property
    def is_ideal(self) -> bool:
        """True when this config changes nothing (the paper's ideal rig)."""
        return self.ideal_sensing and self.ideal_actuation


class Sensors:
    """What the board reads each control sample: angles, rate estimates, rotor speeds.

    Parameters
    ----------
    config:
        The sensor models.
    period_s:
        Control (sampling) period T [s].
    rng:
        The run's own seeded generator (noise).
    """

    def __init__(self, config: HardwareConfig, period_s: float,
                 rng: np.random.Generator) -> None:
        self.config = config
        self.period_s = period_s
        self.rng = rng
        self.q = config.angle_resolution_rad
        tau = config.rate_filter_time_constant_s
        self.alpha = 1.0 if tau == 0 else -math.expm1(-period_s / tau)
        self._angles: np.ndarray | None = None  # last sensed angles (rad)
        self._rates = np.zeros(3)

    def reset(self, x0: np.ndarray) -> None:
        """Start the estimator as if it had been running at state ``x0`` before t = 0."""
        self._angles = self._read_angles(np.asarray(x0[:3], dtype=float))
        self._rates = np.array(x0[3:6], dtype=float)

    def _read_angles(self, angles: np.ndarray) -> np.ndarray:
        c = self.config
        a = angles
        if c.angle_noise_std_rad > 0:
            a = a + self.rng.normal(0.0, c.angle_noise_std_rad, 3)
        if self.q > 0:
            a = np.floor(a / self.q) * self.q
        return a

    def measure(self, x: np.ndarray, omega: np.ndarray, omega_sent: np.ndarray,
                frozen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One sample: true state ``x`` and rotor speeds -> what the controller sees.

        ``omega_sent`` is the command the motors are getting [rad/s]; ``frozen`` marks
        angles whose encoder signal has dropped out (the reading keeps its last value).
        """
        c = self.config
        if self._angles is None:
            self.reset(x)
        prev = self._angles
        angles = self._read_angles(x[:3])
        if frozen is not None and frozen.any():
            angles = np.where(frozen, prev, angles)
        if c.rates == "estimated":
            raw = (angles - prev) / self.period_s
            self._rates = self._rates + self.alpha * (raw - self._rates)
            rates = self._rates
        else:
            rates = np.asarray(x[3:6], dtype=float)
            if frozen is not None and frozen.any():
                rates = np.where(frozen, self._rates, rates)
            self._rates = rates
        self._angles = angles
        if c.rotor_speed_feedback == "commanded":
            om = np.array(omega_sent, dtype=float)
        else:
            om = np.array(omega, dtype=float)
            if c.rotor_speed_noise_std_rad_s > 0:
                om = om + self.rng.normal(0.0, c.rotor_speed_noise_std_rad_s, 4)
        return np.concatenate([angles, rates]), om


class Actuators:
    """From the controller's rotor-speed command to what the motors get this sample."""

    def __init__(self, config: HardwareConfig, omega_min: float, omega_max: float,
                 omega_initial: np.ndarray) -> None:
        self.config = config
        self.omega_min, self.omega_max = omega_min, omega_max
        n = config.command_levels
        self.step = None if n is None else (omega_max - omega_min) / n
        self._queue: deque[np.ndarray] = deque(
            [np.array(omega_initial, dtype=float)] * config.command_delay_samples)

    def quantize(self, omega: np.ndarray) -> np.ndarray:
        """Clip to the rig's limits, then round to the nearest command level [rad/s]."""
        w = np.clip(np.asarray(omega, dtype=float), self.omega_min, self.omega_max)
        if self.step is not None:
            w = self.omega_min + np.round((w - self.omega_min) / self.step) * self.step
            w = np.clip(w, self.omega_min, self.omega_max)
        return w

    def delay(self, omega: np.ndarray) -> np.ndarray:
        """Queue this sample's command; return the one due now."""
        if not self._queue:
            return omega
        self._queue.append(omega)
        return self._queue.popleft()


class FaultableDrive(RotorDrive):
    """:class:`RotorDrive` whose rotors can lose a share of their thrust (and drag).

    ``thrust_scale[i]`` multiplies rotor i's aerodynamic ctrl ``Omega_i^2``, so its thrust
    ``b Omega^2`` and drag torque ``d Omega^2`` both scale: a damaged propeller sheds lift
    and drag together (blade-element theory makes both proportional to the blade area).
    The compiled model is not touched, so a rig shared between runs stays intact.
    """

    def __init__(self, rig: Rig, data: Any) -> None:
        super().__init__(rig, data)
        self.thrust_scale = np.ones(4)
        self._scaled = False

    def set_thrust_scale(self, rotor: int, scale: float) -> None:
        """Scale rotor ``rotor`` (1..4)'s thrust and drag from now on."""
        self.thrust_scale[rotor - 1] = scale
        self._scaled = not np.all(self.thrust_scale == 1.0)

    def apply_aero(self) -> None:
        if not self._scaled:
            return super().apply_aero()
        self.data.ctrl[self.rig.aero] = self.thrust_scale * self.data.qvel[self.rig.prop_dof] ** 2

    def step(self, nstep: int = 1) -> None:
        if not self._scaled:
            return super().step(nstep)
        for _ in range(nstep):
            self.apply_aero()
            mujoco.mj_step(self.model, self.data)

    def thrusts(self) -> np.ndarray:
        return super().thrusts() * self.thrust_scale
