"""TEST-ONLY, TEMPORARY: closed-loop Hover logs for tests/test_fit.py.

Until quadrig's own loop runs the Hover (`quadrig run --rig hover --controller
courseware-lqr --scenario hover_square --record`), this makes the logs the fit is tested
on: a rig with known perturbed parameters (plain MjSpec edits, written here, not through
the fit's own parameter code) under the courseware LQR gain (designed on the *nominal*
rig's model) at 500 Hz, with the 2 V bias, voltages clipped to [0, 24] V, square-wave
references, angles quantized by the 8192-count encoders (+ optional noise), rates from a
filtered difference of the quantized angles. It is not part of the package and not a
second closed-loop simulator of it: nothing outside tests/ imports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from quadrig_controllers.courseware_lqr import courseware_lqr
from quadrig_mj.fit.logs import Log, input_columns
from quadrig_mj.plant.rigdesc import ANGLE_ROLES, load_rig_folder


@dataclass(frozen=True)
class Truth:
    """Perturbations of the Hover (physical values, not relative unless named so)."""

    kf_factor: float = 1.0
    kt_factor: float = 1.0
    damping: tuple[float, float, float] = (0.0, 0.0, 0.0)  # yaw, pitch, roll [N m s/rad]
    friction: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N m]
    com_m: float = 0.0  # assembly moved down [m]
    lag_s: float = 0.0

    def edit(self, spec: mujoco.MjSpec) -> None:
        for a in spec.actuators:
            g = np.array(a.gear, dtype=float)
            g[2] *= self.kf_factor
            g[5] *= self.kt_factor
            a.gear = g
            if self.lag_s > 0:
                a.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                prm = np.array(a.dynprm, dtype=float)
                prm[0] = self.lag_s
                a.dynprm = prm
                a.actearly = True
        for name, c, f in zip(("yaw", "pitch", "roll"), self.damping, self.friction):
            j = spec.joint(name)
            d = np.array(j.damping, dtype=float)
            d[0] = c
            j.damping = d
            j.frictionloss = f
        spec.body("assembly").pos = np.array([0.0, 0.0, -self.com_m])


def square(t: np.ndarray, amp_deg: float, period_s: float, delay_s: float) -> np.ndarray:
    on = ((t - delay_s) % period_s) < period_s / 2
    return np.where(t < delay_s, 0.0, np.where(on, 1.0, -1.0)) * math.radians(amp_deg)


def closed_loop_log(truth: Truth, duration_s: float = 8.0, seed: int = 0,
                    noise_rad: float = 0.0, quantize: bool = True,
                    bias_v: float = 2.0) -> Log:
    """A closed-loop run of the perturbed Hover (module doc), as the fit reads it."""
    rig = load_rig_folder("hover", edit=truth.edit)
    nominal = load_rig_folder("hover")
    K = courseware_lqr(nominal.params).K
    m, d = rig.model, rig.make_data()
    rng = np.random.default_rng(seed)
    k = 2  # physics steps per 2 ms sample
    n = round(duration_s / (k * m.opt.timestep))
    T = k * m.opt.timestep
    t = np.arange(n) * T
    order = [ANGLE_ROLES.index(r) for r in rig.description.state]
    amp = {"yaw": (5.0, 8.0, 0.5), "pitch": (4.0, 5.0, 1.0), "roll": (4.0, 6.0, 1.5)}
    ref_raw = np.stack([square(t, *amp[r]) for r in ANGLE_ROLES], axis=1)
    # references rate-limited to 60 deg/s (the courseware's), then a 20 Hz first-order lag
    ref = np.zeros_like(ref_raw)
    step = math.radians(60.0) * T
    a = math.exp(-2 * math.pi * 20.0 * T)
    lim = np.zeros(3)
    for i in range(n):
        lim = lim + np.clip(ref_raw[i] - lim, -step, step)
        ref[i] = lim if i == 0 else a * ref[i - 1] + (1 - a) * lim
    cpr = np.array(rig.params.counts_per_rev, dtype=float)
    meas = np.zeros((n, 3))
    volts = np.zeros((n, m.nu))
    rate = np.zeros(3)
    wc = 50.0  # rate filter [rad/s]
    prev = None
    for i in range(n):
        q = d.qpos[rig.qpos].copy()
        if noise_rad:
            q = q + rng.normal(0.0, noise_rad, 3)
        if quantize:
            q = np.round(q * cpr / (2 * math.pi)) * (2 * math.pi) / cpr
        if prev is not None:  # filtered difference (the controller's, not the fit's)
            rate = rate + (wc * T) / (1 + wc * T) * ((q - prev) / T - rate)
        prev = q
        x = np.concatenate([q - ref[i][order], rate])
        u = np.clip(bias_v - K @ x, 0.0, 24.0)
        d.ctrl[rig.actuator] = u
        mujoco.mj_step(m, d, nstep=k)
        meas[i] = q[np.argsort(order)]  # back to ANGLE_ROLES order
        volts[i] = u
    return Log(source=f"synthetic(seed={seed})", t=t, angles=meas, inputs=volts,
               input_names=input_columns("voltage", rig.description.actuators),
               reference=ref)
