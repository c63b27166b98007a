"""The loop's own laws as compiled kernels (numba): how a run's new state is classified.

Both paths of the closed loop call them (and :func:`end_status`, :func:`bad_command` word
what they found): the per-sample loop (:class:`quadrig_mj.sim.loop.Loop`,
over the rows of a batch) and the compiled whole-run loop (:mod:`quadrig_mj.sim.wholerun`,
once per physics sample of each run), so a run ends with the same status on both.
"""

from __future__ import annotations

import numba
import numpy as np

from quadrig_mj import jit  # noqa: F401  (kernel cache directory, compile notice)
from quadrig_mj.sim.scenario import DIVERGED, LIMIT_HIT, OK, SATURATED

#: MuJoCo's threshold for a huge value (``mjMAXVAL``): beyond it mj_step warns and resets.
MAX_VALUE = 1e10

# What :func:`classify_row` finds, in the order it tests (the first that holds wins).
RUNNING = 0     #: nothing: the run goes on
END = 1         #: the run reached its last control step (status ok)
RESET = 2       #: the clock jumped back: MuJoCo reset the data (diverged)
HUGE = 3        #: a non-finite or huge state (diverged)
STOP = 4        #: an angle reached its stop and the stops do not hold (limit-hit)
OVER = 5        #: the limits cut the command for longer than allowed (saturated)
BAD_COMMAND = 6  #: the controller returned a non-finite or huge command (diverged)


@numba.njit(cache=True)
def classify_row(k: int, time: float, period_s: float, eps_t: float, qpos: np.ndarray,
                 qvel: np.ndarray, iq: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 hold: bool, n_sat: float, sat: bool, sat_limit: float,
                 n_steps: int) -> tuple[int, float]:
    """A run's state after control step ``k``: its code (module constants) and the number of
    consecutive cut commands up to this one (``n_sat``: before it; ``sat``: whether this
    step's command was cut).

    ``time`` is the data's clock [s] (MuJoCo's reset puts it back to the keyframe's),
    ``qpos``, ``qvel`` the whole MuJoCo state, ``iq`` the three angles' qpos indices with
    their stops ``lo < angle < hi`` [rad] (``hold``: the stops hold the frame, the run goes
    on), ``sat_limit`` the most consecutive cut commands allowed, ``n_steps`` the run's
    control steps."""
    n_sat = n_sat + 1.0 if sat else 0.0
    t_next = (k + 1) * period_s
    if time < t_next - eps_t:
        return RESET, n_sat
    for v in qpos:
        if not abs(v) <= MAX_VALUE:
            return HUGE, n_sat
    for v in qvel:
        if not abs(v) <= MAX_VALUE:
            return HUGE, n_sat
    if not hold:
        for j in range(iq.shape[0]):
            a = qpos[iq[j]]
            if not (lo[j] < a and a < hi[j]):
                return STOP, n_sat
    if n_sat > sat_limit:
        return OVER, n_sat
    if n_steps <= k + 1:
        return END, n_sat
    return RUNNING, n_sat


@numba.njit(cache=True)
def classify_rows(k: int, time: np.ndarray, period_s: float, eps_t: float, qpos: np.ndarray,
                  qvel: np.ndarray, iq: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  hold: np.ndarray, n_sat: np.ndarray, sat: np.ndarray,
                  sat_limit: np.ndarray, n_steps: np.ndarray, code: np.ndarray) -> bool:
    """:func:`classify_row` for every row (N runs): codes into ``code`` (N,), ``n_sat``
    (N,) updated in place; returns whether some row's code is not ``RUNNING``."""
    ended = False
    for i in range(qpos.shape[0]):
        code[i], n_sat[i] = classify_row(k, time[i], period_s, eps_t, qpos[i], qvel[i], iq,
                                         lo[i], hi[i], hold[i], n_sat[i], sat[i],
                                         sat_limit[i], n_steps[i])
        ended |= code[i] != RUNNING
    return ended


@numba.njit(cache=True)
def command_ok(w: np.ndarray) -> bool:
    """Whether every rotor-speed command of a row is finite and within :data:`MAX_VALUE`."""
    for v in w:
        if not abs(v) <= MAX_VALUE:
            return False
    return True


@numba.njit(cache=True)
def commands_bad(w: np.ndarray, bad: np.ndarray) -> bool:
    """``bad[i]``: row i of the commands ``w`` (N, 4) fails :func:`command_ok`; returns
    whether any row does."""
    anybad = False
    for i in range(w.shape[0]):
        bad[i] = not command_ok(w[i])
        anybad |= bad[i]
    return anybad


def end_status(code: int, t_next: float, angles: np.ndarray, n_sat: float, period_s: float,
               max_saturation_s: float | None) -> tuple[str, str]:
    """Status and message of a run that :func:`~quadrig_mj.sim.classify_row` ended
    with ``code`` at ``t_next`` [s] (``angles``: its angles then [rad]; ``n_sat``: its
    consecutive cut commands)."""
    if code == RESET:
        return DIVERGED, (f"MuJoCo reset the data at t = {t_next:.4f} s (a bad "
                          "acceleration, position or velocity: unstable)")
    if code == HUGE:
        return DIVERGED, f"non-finite or huge state at t = {t_next:.4f} s"
    if code == STOP:
        a = angles
        return LIMIT_HIT, (f"an angle reached its stop at t = {t_next:.4f} s: "
                           f"phi = {a[0]:.4f}, theta = {a[1]:.4f}, psi = {a[2]:.4f} rad")
    if code == OVER:
        return SATURATED, (f"command cut by the rotor-speed limits for "
                           f"{n_sat * period_s:.4f} s > max_saturation_s = "
                           f"{max_saturation_s} s at t = {t_next:.4f} s")
    return OK, ""


def bad_command(w: np.ndarray, t: float) -> tuple[str, str]:
    """Status and message of a run whose controller returned the commands ``w`` (4,) that
    fail :func:`command_ok` at ``t`` [s]."""
    return DIVERGED, f"controller returned {w!r} at t = {t:.4f} s"
