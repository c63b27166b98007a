"""The reinforcement-learning task's laws compiled, and N environments' step in one call.

The row kernels here are the task's laws (:mod:`quadrig_mj.rl` documents them): the
normalized action to rotor speeds (:func:`omega_of_action_row`), the observation
(:func:`observation_row`) and the reward (:func:`reward_row`). The single environments
(:class:`quadrig_mj.rl.RigTask`, stepping the per-sample :class:`~quadrig_mj.sim.loop.Loop`)
and the vector environment (:mod:`quadrig_mj.vec_env`) both call them.

:func:`vec_step` advances N environments by one control period each in one compiled call
(GIL released): per environment, the action's rotor speeds, then the second half of the
sample (:func:`~quadrig_mj.sim.wholerun.sample_out`: board, rotor law, ``mj_step``,
classification) and the first half of the next (:func:`~quadrig_mj.sim.wholerun.sample_in`:
faults, state, sensors), the kernels the compiled whole-run loop is made of, in the
per-sample loop's order, on each environment's own ``MjData`` (addressed by its buffers,
:func:`~quadrig_mj.sim.mjc.f64_vector`). So an environment of the vector gives bit for bit
the numbers of a single environment with the same seed and actions (``tests/test_vec_env.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadrig_mj.sim import kernels, mjc
from quadrig_mj.sim.wholerun import sample_in, sample_out, sample_scratch


@numba.njit(cache=True)
def all_finite(a: np.ndarray) -> bool:
    """Whether every value of the 1-D array ``a`` is finite (an action's check)."""
    for v in a:
        if not math.isfinite(v):
            return False
    return True


@numba.njit(cache=True)
def omega_of_action_row(a: np.ndarray, hover: float, lo: float, hi: float,
                        out: np.ndarray) -> None:
    """Rotor speeds [rad/s] of one normalized action ``a`` (4,) into ``out``: each value
    clipped to [-1, 1], then ``hover + a (hi - hover)`` for ``a >= 0`` and ``hover + a (hover
    - lo)`` below (the rotor-speed limits ``lo``, ``hi``; 0 is hover)."""
    for j in range(a.shape[0]):
        v = min(max(a[j], -1.0), 1.0)
        out[j] = hover + v * (hi - hover) if v >= 0 else hover + v * (hover - lo)


@numba.njit(cache=True)
def omega_of_action_rows(a: np.ndarray, hover: float, lo: float, hi: float,
                         out: np.ndarray) -> None:
    """:func:`omega_of_action_row` of N actions (N, 4)."""
    for i in range(a.shape[0]):
        omega_of_action_row(a[i], hover, lo, hi, out[i])


@numba.njit(cache=True)
def observation_row(xs: np.ndarray, oms: np.ndarray, r: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray, out: np.ndarray) -> None:
    """The observation (10,) into ``out``: the sensed angles and rates ``xs`` (6,) minus the
    reference ``r`` (6,), then the sensed rotor speeds ``oms`` (4,), each clipped into
    ``[lo, hi]`` (a NaN stays NaN, as with ``np.clip``)."""
    for j in range(10):
        v = xs[j] - r[j] if j < 6 else oms[j - 6]
        if v < lo[j]:
            v = lo[j]
        if v > hi[j]:
            v = hi[j]
        out[j] = v


@numba.njit(cache=True)
def reward_row(qpos: np.ndarray, iq: np.ndarray, r: np.ndarray) -> float:
    """The reward: minus the Euclidean norm [rad] of the true angles ``qpos[iq]`` minus the
    reference angles ``r[:3]``."""
    s = 0.0
    for j in range(3):
        e = qpos[iq[j]] - r[j]
        s += e * e
    return -math.sqrt(s)


@numba.njit(cache=True, nogil=True)
def vec_step(i0: int, i1: int, live: np.ndarray, actions: np.ndarray, a_hover: float,
             a_lo: float, a_hi: float, m_addr: int, addrs: np.ndarray, seed: bool,
             seed_p: np.ndarray, iprop_q: np.ndarray, h: float, nq: int,
             nv: int, nu: int, nbody: int, iq: np.ndarray, iv: np.ndarray, iprop: np.ndarray,
             imotor: np.ndarray, iaero: np.ndarray, substeps: int, period_s: float,
             n_steps: int, eps_t: float, lo: np.ndarray, hi: np.ndarray, hold: bool,
             sat_limit: float, ff: float, ideal: bool, has_frozen: bool, q: float,
             alpha: float, estimated: bool, commanded: bool, angle_noise: np.ndarray,
             has_angle_noise: bool, rotor_noise: np.ndarray, has_rotor_noise: bool,
             w_lo: float, w_hi: float, leveled: bool, level_step: float, delay: int,
             omega0: np.ndarray, fault_k: np.ndarray, fault_scale: np.ndarray,
             fault_frozen: np.ndarray, fault_torque: np.ndarray, frame_body: int,
             ref: np.ndarray, obs_lo: np.ndarray, obs_hi: np.ndarray, ks: np.ndarray,
             cs: np.ndarray, n_sat: np.ndarray, prev: np.ndarray, rates: np.ndarray,
             sent: np.ndarray, sent_hist: np.ndarray, scale: np.ndarray, frozen: np.ndarray,
             x_out: np.ndarray, om_out: np.ndarray, cmd_out: np.ndarray,
             sat_out: np.ndarray, obs: np.ndarray, reward: np.ndarray, code: np.ndarray,
             has_guard: bool, gp: np.ndarray, gc: np.ndarray, g_lo: np.ndarray,
             g_hi: np.ndarray, g_w: np.ndarray, g_coast: np.ndarray, g_same: np.ndarray,
             g_flags: np.ndarray) -> None:
    """One control period of the environments ``i0 <= i < i1`` with ``live[i]``: the
    normalized actions ``actions[i]`` (4,) applied at each one's sample ``ks[i]``, then its
    next observation into ``obs[i]``, reward into ``reward[i]`` and the
    :func:`~quadrig_mj.sim.kernels.classify_row` code into ``code[i]`` (``RUNNING`` while
    the episode goes on). ``addrs[i]``: environment i's ``MjData`` address and those of its
    ``qpos``, ``qvel``, ``ctrl``, ``xfrc_applied`` buffers and its clock (with ``seed``: the
    seed-equations plant's arrays of that layout, no ``MjData``; its parameters ``seed_p``,
    the propellers' qpos ``iprop_q``, the physics step ``h``). Per environment (leading
    axis): its sample ``ks``, fault-table entry ``cs``, consecutive cut commands ``n_sat``,
    estimator state ``prev``, ``rates``, what its motors get ``sent`` (with the board's
    command history ``sent_hist``), thrust shares ``scale``, frozen encoders ``frozen``, its
    noise, its histories ``x_out``, ``om_out``, ``cmd_out``, ``sat_out`` (the run's
    verdict is taken from them at the end) and its freeze guard's state ``g_w``,
    ``g_coast``, ``g_same``, ``g_flags`` (with ``has_guard``). The other arguments are the task's, common to
    every environment (:func:`~quadrig_mj.sim.wholerun.run_one` names them). The array
    arguments are rebound to views without a reference (:func:`~quadrig_mj.sim.mjc.borrow`,
    as :func:`~quadrig_mj.sim.wholerun.run_one` does)."""
    b = mjc.borrow
    live, actions, addrs, seed_p, iprop_q = b(live), b(actions), b(addrs), b(seed_p), b(iprop_q)
    iq, iv, iprop, imotor, iaero, lo, hi = b(iq), b(iv), b(iprop), b(imotor), b(iaero), b(lo), b(hi)
    angle_noise, rotor_noise, omega0 = b(angle_noise), b(rotor_noise), b(omega0)
    fault_k, fault_scale, fault_frozen = b(fault_k), b(fault_scale), b(fault_frozen)
    fault_torque, ref, obs_lo, obs_hi = b(fault_torque), b(ref), b(obs_lo), b(obs_hi)
    ks, cs, n_sat, prev, rates, sent = b(ks), b(cs), b(n_sat), b(prev), b(rates), b(sent)
    sent_hist, scale, frozen, x_out, om_out = b(sent_hist), b(scale), b(frozen), b(x_out), b(om_out)
    cmd_out, sat_out, obs, reward, code = b(cmd_out), b(sat_out), b(obs), b(reward), b(code)
    gp, gc, g_lo, g_hi, g_w, g_coast = b(gp), b(gc), b(g_lo), b(g_hi), b(g_w), b(g_coast)
    g_same, g_flags = b(g_same), b(g_flags)
    x, om, xs, oms, w, applied = sample_scratch()
    bad = np.empty(4)
    no_sent = np.empty((1, 4))
    no_hist = np.empty((0, 3))
    last = ref.shape[0] - 1
    for i in range(i0, i1):
        if not live[i]:
            continue
        d_addr = addrs[i, 0]
        qpos = mjc.f64_vector(addrs[i, 1], nq)
        qvel = mjc.f64_vector(addrs[i, 2], nv)
        ctrl = mjc.f64_vector(addrs[i, 3], nu)
        xfrc = mjc.f64_matrix(addrs[i, 4], nbody, 6)
        time = mjc.f64_vector(addrs[i, 5], 1)
        k = ks[i]
        omega_of_action_row(actions[i], a_hover, a_lo, a_hi, w)
        c, n_sat[i] = sample_out(k, w, False, m_addr, d_addr, time, qpos, qvel, ctrl, iq,
                                 iv, iprop, imotor, iaero, substeps, period_s, n_steps, eps_t,
                                 lo, hi, hold, sat_limit, ff, w_lo, w_hi, leveled, level_step,
                                 delay, sent_hist[i], omega0, sent[i], applied, scale[i],
                                 n_sat[i], cmd_out[i], sat_out[i], False, no_sent, x_out[i],
                                 om_out[i], bad, seed, seed_p, iprop_q, h)
        k += 1
        ks[i] = k
        cs[i] = sample_in(k, period_s, qpos, qvel, iq, iv, iprop, cs[i], fault_k, fault_scale,
                          fault_frozen, fault_torque, scale[i], frozen[i], xfrc, frame_body,
                          c == kernels.RUNNING, x_out[i], om_out[i], ideal, has_frozen,
                          sent[i], prev[i], rates[i], angle_noise[i], has_angle_noise, q,
                          alpha, estimated, rotor_noise[i], has_rotor_noise, commanded, x, om,
                          xs, oms, has_guard, gp, gc, g_lo, g_hi, g_w[i], g_coast[i],
                          g_same[i], g_flags[i], no_hist)
        r = ref[min(k, last)]
        observation_row(xs, oms, r, obs_lo, obs_hi, obs[i])
        reward[i] = reward_row(qpos, iq, r)
        code[i] = c
