"""Metrics against closed-form answers (quadrig_mj.sim.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadrig_mj.sim import metrics
from quadrig_mj.sim.loop import Result, Scenario


def _decay(T: float = 10.0, dt: float = 1e-3, a: float = 2.0,
           e0: tuple[float, float, float] = (0.5, 0.3, -0.2)) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(T / dt) + 1) * dt
    return t, np.outer(np.exp(-a * t), e0)


def test_itse_of_exponential_decay_equals_its_integral() -> None:
    # e(t) = e0 exp(-a t):  int_0^T t |e0|^2 exp(-2at) dt
    #   = |e0|^2 [1 - exp(-2aT)(1 + 2aT)] / (4 a^2).
    T, dt, a = 10.0, 1e-3, 2.0
    t, e = _decay(T, dt, a)
    s = float(np.sum(np.square(e[0])))
    exact = s * (1.0 - math.exp(-2 * a * T) * (1 + 2 * a * T)) / (4 * a * a)
    # Euler-Maclaurin: trapezoid - integral = (dt^2 / 12) [f'(T) - f'(0)] + O(dt^4) with
    # f = s t exp(-2at), f'(0) = s, f'(T) ~ 0: the rule falls short by s dt^2 / 12. The
    # next term, dt^4/720 f'''(0) = dt^4/720 * 12 a^2 s, is 1e-7 of it: rel 1e-3 is loose.
    got = metrics.itse(t, e)
    assert got - exact == pytest.approx(-s * dt * dt / 12, rel=1e-3)
    # Relative to the integral s / (4 a^2) that shortfall is a^2 dt^2 / 3 = 1.3e-6.
    assert got == pytest.approx(exact, rel=2e-6)


def test_itse_weights_late_error_by_time() -> None:
    # A constant error c over [0, T] gives c^2 T^2 / 2 (the trapezoid is exact for t c^2).
    t = np.linspace(0.0, 4.0, 401)
    e = np.full((len(t), 3), 0.1)
    assert metrics.itse(t, e) == pytest.approx(3 * 0.01 * 16 / 2, rel=1e-12)


def test_effort_of_held_command_is_its_exact_integral() -> None:
    # Zero-order hold: the integral is sum u_k dt exactly; a constant hover command over
    # T gives 4 Omega_ss T, and its deviation about hover is 0.
    t = np.arange(1001) * 1e-3
    w = np.full((1000, 4), 225.0)
    assert metrics.held_integral(t, w) == pytest.approx(4 * 225.0 * 1.0, rel=1e-12)
    assert metrics.held_integral(t, np.abs(w - 225.0)) == 0.0


def test_settling_time_of_exponential_decay() -> None:
    # max|e| = 0.5 exp(-a t) enters 0.01 rad at t* = ln(50)/a; the first sample at or
    # after t* is the settling time (within one sample).
    t, e = _decay(a=2.0)
    ts = metrics.settling_time(t, e, 0.01)
    assert math.log(50.0) / 2.0 <= ts < math.log(50.0) / 2.0 + 1e-3 + 1e-12
    # Ending outside the band: never settled.
    assert metrics.settling_time(t, e + 0.02, 0.01) == math.inf


def test_overshoot_of_damped_oscillation() -> None:
    # e = e0 exp(-z w t) cos(w_d t) has its first opposite peak at t = pi / w_d with
    # relative height exp(-pi z / sqrt(1 - z^2)) (the classic second-order overshoot).
    z, w = 0.3, 5.0
    wd = w * math.sqrt(1 - z * z)
    t = np.arange(20001) * 1e-4
    env = np.exp(-z * w * t)
    # cos + (z w / w_d) sin: zero initial rate, so the peak formula is exact.
    shape = env * (np.cos(wd * t) + z * w / wd * np.sin(wd * t))
    e = np.column_stack([0.5 * shape, -0.2 * shape, 0.0 * shape])
    want = 100 * math.exp(-math.pi * z / math.sqrt(1 - z * z))
    # Sampling at 0.1 ms misses the peak by at most (w_d dt)^2 / 2 relative: < 1e-6.
    assert metrics.overshoot_pct(e) == pytest.approx(want, rel=1e-5)
    # No overshoot for a monotone decay.
    assert metrics.overshoot_pct(_decay()[1]) == 0.0


def test_compute_on_a_result() -> None:
    t, e = _decay(T=2.0, a=3.0)
    n = len(t) - 1
    x = np.column_stack([e, np.zeros_like(e)])
    cmd = np.full((n, 4), 230.0)
    cmd[:100, 0] = 400.0  # 0.1 s at the upper limit
    sat = np.zeros(n, dtype=bool)
    sat[:100] = True
    omega = np.vstack([cmd, cmd[-1]])
    r = Result(scenario=Scenario(duration_s=2.0), controller="test", t=t, x=x, omega=omega,
               omega_cmd=cmd, saturated=sat, info={}, status="ok")
    m = metrics.compute(r, omega_hover_rad_s=225.0)
    assert m.itse == metrics.itse(t, e)
    # effort = 4 * 230 * 2 s + 0.1 s * (400 - 230); about hover = 4 * 5 * 2 + 0.1 * 170
    assert m.effort == pytest.approx(4 * 230 * 2 + 0.1 * 170, rel=1e-12)
    assert m.effort_about_hover == pytest.approx(4 * 5 * 2 + 0.1 * 170, rel=1e-12)
    assert m.saturation_time_s == pytest.approx(0.1, rel=1e-12)
    assert m.peak_rotor_speed_rad_s == 400.0
    assert m.max_final_error_rad == pytest.approx(0.5 * math.exp(-6.0), rel=1e-12)
    assert m.horizon_s == pytest.approx(2.0)
    assert m.status == "ok"
    j = m.json_dict()
    assert set(j) >= {"itse", "effort", "max_final_error_rad", "status"}


def test_saturated_share_and_its_warning() -> None:
    """saturated_share is the share of saturated command samples; a run ending ok with more
    than SATURATED_SHARE_WARN of them gets one warning line, others none."""
    t, e = _decode_for_share()
    n = len(t) - 1
    x = np.column_stack([e, np.zeros_like(e)])
    cmd = np.full((n, 4), 230.0)
    omega = np.vstack([cmd, cmd[-1]])
    for k_sat, warned in ((0, False), (n // 5, False), (n // 5 + 1, True), (n, True)):
        sat = np.zeros(n, dtype=bool)
        sat[:k_sat] = True
        r = Result(scenario=Scenario(duration_s=2.0), controller="test", t=t, x=x,
                   omega=omega, omega_cmd=cmd, saturated=sat, info={}, status="ok")
        m = metrics.compute(r, omega_hover_rad_s=225.0)
        assert m.saturated_share == k_sat / n
        assert 0.0 <= m.saturated_share <= 1.0
        assert len(m.warnings) == int(warned)
        if warned:
            assert "saturated" in m.warnings[0] and "20%" in m.warnings[0]
    assert metrics.SATURATED_SHARE_WARN == 0.2
    assert metrics.UNITS["saturated_share"] == "1"
    # a run that did not end ok says so in its status: no extra warning
    assert metrics.warnings_from("saturated", {"saturated_share": 0.9}) == []
    assert metrics.warnings_from("ok", {"saturated_share": 0.9})
    assert metrics.warnings_from("ok", {}) == []  # older tables: unknown, no warning


def _decode_for_share():
    t = np.linspace(0.0, 2.0, 2001)
    e = 0.5 * np.exp(-3.0 * t)[:, None] * np.ones((1, 3))
    return t, e
