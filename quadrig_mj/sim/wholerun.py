"""The closed loop compiled: a whole run in one compiled call, on its own ``MjData``.

:func:`run_compiled` runs every run of a :class:`~quadrig_mj.sim.loop.Loop` from its first
sample to its end in :func:`run_one` (numba, ``nogil``): per control sample it reads the
state, evaluates the controller's law, passes the command through the rig's limits, writes
the speed servos (:func:`~quadrig_mj.plant.rotor.motor_ctrl_value`), then, before every
physics step, the aerodynamic ctrl (:func:`~quadrig_mj.plant.rotor.aero_ctrl_value`) and
calls MuJoCo's ``mj_step`` through its C symbol (:mod:`quadrig_mj.sim.mjc`), and classifies
the new state (:func:`~quadrig_mj.sim.kernels.classify_row`). These are the same kernels the
per-sample loop calls, in the same order on the same numbers, so a run gives bit for bit
the same status, trajectory and metrics on both paths (``tests/test_wholerun.py``).

What it covers (:func:`covers`): the MuJoCo plant (with or without motor lag, stops that
end the run or hold the frame, any reference) and the seed-equations plant (the arrays of
:class:`~quadrig_mj.sim.loop.SeedEngine`, stepped by :func:`seed_sample` with the seed
model's own compiled RK4), the sensors and board of
:mod:`quadrig_mj.sim.hardware` (encoder quantization, angle and rotor-speed noise, rate
estimation, commanded-speed feedback, command levels, command delay, the freeze guard:
:func:`~quadrig_mj.sim.hardware.guard_row`), the faults of :mod:`quadrig_mj.sim.faults` (their table by sample is worked out
ahead by the run's own :class:`~quadrig_mj.sim.faults.FaultPlan`), no observers, and
controllers of a kind in :data:`KINDS`: the LQR and LQI of
:class:`quadrig_controllers.lqr.LQRController` (kind :data:`LQR`), gain scheduling,
:class:`quadrig_controllers.gain_scheduled.GainScheduledController` (kind
:data:`GAIN_SCHEDULED`), and the torque controllers (kind :data:`TORQUE`):
:class:`~quadrig_controllers.feedback_linearization.FeedbackLinearizationController`,
:class:`~quadrig_controllers.sliding_mode.SlidingModeController` (every variant, the
integral surface, the spin-up feed-forward) and :class:`~quadrig_controllers.pid.PIDController`,
whose whole step is :func:`~quadrig_controllers.torque_step.torque_step_row`, the kernel their
per-sample ``update`` calls too. A kind is an integer
that :func:`control_row` dispatches on, with the controller's numbers packed by its entry in
:data:`KINDS` (gain matrix, torque map, float parameters, state and info columns), so
further controllers' row kernels are added as further kinds. Everything else (plug-in
controllers, subclasses of these classes) runs through the per-sample loop.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import numba
import numpy as np

from quadrig_controllers.gain_scheduled import (NO_FALLBACK, GainScheduledController,
                                                gain_scheduled_gain)
from quadrig_controllers.feedback_linearization import FeedbackLinearizationController
from quadrig_controllers.integral import integrate_row
from quadrig_controllers.lqr import LQRController, lqr_row
from quadrig_controllers.pid import PIDController
from quadrig_controllers.sliding_mode import SlidingModeController
from quadrig_controllers.torque_step import step_columns, step_setup, torque_step_row
from quadrig_mj.plant.rotor import aero_ctrl_value, motor_ctrl_value
from quadrig_mj.sim.seedstep import seed_rk4_row
from quadrig_mj.sim import hardware, kernels, mjc
from quadrig_mj.plant.params import ROTOR_SPEED
from quadrig_mj.sim.faults import guard_event
from quadrig_mj.sim.scenario import SEED_EQUATIONS, Scenario

#: Controller kind: :class:`~quadrig_controllers.lqr.LQRController` (LQR, or LQI with
#: ``integral = true``).
LQR = 0
#: Controller kind: :class:`~quadrig_controllers.gain_scheduled.GainScheduledController`
#: (its CARE gain each step by :func:`~quadrig_controllers.gain_scheduled.gain_scheduled_gain`,
#: then the LQR / LQI law with that gain).
GAIN_SCHEDULED = 1
#: Controller kind: the torque controllers -- feedback linearization, sliding mode (every
#: variant and option) and PID -- whose whole step (integrators, law, spin-up feed-forward,
#: allocation, hold flags) is :func:`~quadrig_controllers.torque_step.torque_step_row`, the
#: kernel their per-sample ``update`` calls too.
TORQUE = 2


@dataclass(frozen=True)
class Packed:
    """A controller's numbers for :func:`control_row`: its ``kind``, gain matrix ``K``,
    torque map ``T`` (3, 4), two more matrices ``M1``, ``M2``, float parameters ``fp``,
    initial state (1-D ``state`` and matrices ``S1``, ``S2``, copied per run) and the
    names of its info columns (the keys of its ``BatchCommand.info``)."""

    kind: int
    K: np.ndarray
    T: np.ndarray
    fp: np.ndarray
    state: np.ndarray
    info: tuple[str, ...]
    M1: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((1, 1)))
    M2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((1, 1)))
    S1: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((1, 1)))
    S2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((1, 1)))


def _pack_lqr(c: LQRController) -> Packed:
    # state: z (3), u_prev (3), hold (1), t_prev (1; NaN before the first record),
    # fallbacks (1; gain scheduling)
    state = np.zeros(9)
    state[7] = math.nan
    info = (("z_phi", "z_theta", "z_psi", "integrating") if c.integral else ()) + (
        "u_norm", "tau_x", "tau_y", "tau_z")
    return Packed(LQR, np.ascontiguousarray(c.gain, dtype=float),
                  np.ascontiguousarray(c.torque_of_omega2, dtype=float),
                  np.array([c.omega_ss, c.omega_lo, c.omega_hi, float(c.integral)]), state,
                  info)


def _pack_gain_scheduled(c: GainScheduledController) -> Packed:
    p = _pack_lqr(c)
    G, Q, r, tol, max_iter, force = c.kernel_params
    P0 = c.P_aug if c.integral else c.P_hover
    return dataclasses.replace(
        p, kind=GAIN_SCHEDULED, K=np.ascontiguousarray(c.gain_hover, dtype=float),
        fp=np.concatenate([p.fp, [r, tol, float(max_iter), float(force), c.q_norm]]),
        info=("gain_norm", "riccati_iterations", "riccati_residual", "fallback",
              "fallbacks") + p.info,
        M1=np.ascontiguousarray(G, dtype=float), M2=np.ascontiguousarray(Q, dtype=float),
        S1=np.array(P0, dtype=float, order="C"),
        S2=np.array(c.gain_hover, dtype=float, order="C"))


def _pack_torque(c: Any) -> Packed:
    # K: the allocator's parameters, M1: the law's, M2: the spin-up's (one row each);
    # S1 rows: z, its integrand, w, its integrand, (t_prev (NaN before the first step),
    # the net rotor speed last commanded, -); S2 rows: the hold flags of z and w (0/1)
    p, sp, pa, fp = step_setup(c)
    S1 = np.zeros((5, 3))
    S1[4, 0] = math.nan
    return Packed(TORQUE, pa[None, :].copy(), np.zeros((3, 4)), fp, np.zeros(1),
                  step_columns(fp), M1=p[None, :].copy(), M2=sp[None, :].copy(), S1=S1,
                  S2=np.zeros((2, 3)))


#: Controller class -> how its numbers are packed (exact classes: a subclass may change
#: the law, so it runs through the per-sample loop until it has its own kind).
KINDS: dict[type, Callable[[Any], Packed]] = {
    LQRController: _pack_lqr, GainScheduledController: _pack_gain_scheduled,
    FeedbackLinearizationController: _pack_torque, SlidingModeController: _pack_torque,
    PIDController: _pack_torque}


@numba.njit(cache=True)
def control_row(kind: int, K: np.ndarray, T: np.ndarray, M1: np.ndarray, M2: np.ndarray,
                fp: np.ndarray, state: np.ndarray, S1: np.ndarray, S2: np.ndarray, t: float,
                x: np.ndarray, r: np.ndarray, e: np.ndarray, omega: np.ndarray, w: np.ndarray,
                info: np.ndarray) -> bool:
    """One controller step of one run: rotor-speed commands into ``w`` (4,), info columns
    into ``info``, state (``state``, ``S1``, ``S2``) updated in place; returns whether the
    controller's own limits cut the command. ``x`` (6,) is the state the controller sees,
    ``r`` (6,) the reference (zeros: regulation), ``e`` (6,) its tracking error, ``omega``
    (4,) the rotor speeds it sees."""
    if kind == TORQUE:
        zh, wh = np.empty(3, dtype=np.bool_), np.empty(3, dtype=np.bool_)
        zg, wg = np.empty(3, dtype=np.bool_), np.empty(3, dtype=np.bool_)
        for a in range(3):
            zh[a] = S2[0, a] != 0.0
            wh[a] = S2[1, a] != 0.0
        cut = torque_step_row(M1[0], M2[0], K[0], fp, t, S1[4, 0], x, omega, r, S1[0], S1[1],
                              zh, zg, S1[2], S1[3], wh, wg, S1[4, 1:2], w, info)
        S1[4, 0] = t
        for a in range(3):
            S2[0, a] = 1.0 if zh[a] else 0.0
            S2[1, a] = 1.0 if wh[a] else 0.0
        return cut
    tau = np.empty(3)
    j = 0
    gain = K
    if kind == GAIN_SCHEDULED:
        fb, iters, res = gain_scheduled_gain(M1, x, omega, M2, fp[4], fp[5], int(fp[6]),
                                             fp[7] != 0.0, S1, S2)
        if fb != NO_FALLBACK:
            state[8] += 1.0
        ss = 0.0
        for a in range(S2.shape[0]):
            for b in range(S2.shape[1]):
                ss += S2[a, b] * S2[a, b]
        info[0], info[1], info[2] = math.sqrt(ss), float(iters), res / fp[8]
        info[3], info[4] = float(fb), state[8]
        gain = S2
        j = 5
    elif kind != LQR:
        return True
    if fp[3] == 0.0:  # LQR
        u_norm, cut = lqr_row(gain, e, fp[0], fp[1], fp[2], T, w, tau)
    else:  # LQI: integrate to t (held after a cut command), then [K_x K_i] [e; z]
        z, u_prev = state[0:3], state[3:6]
        hold = np.empty(3, dtype=np.bool_)
        hold[:] = state[6] != 0.0
        grew = np.empty(3, dtype=np.bool_)
        integrate_row(z, u_prev, hold, t - state[7], math.inf, grew)
        e_aug = np.empty(9)
        e_aug[:6] = e
        e_aug[6:] = z
        u_norm, cut = lqr_row(gain, e_aug, fp[0], fp[1], fp[2], T, w, tau)
        info[j], info[j + 1], info[j + 2] = z[0], z[1], z[2]
        info[j + 3] = 1.0 if grew[0] else 0.0
        u_prev[:] = e[:3]
        state[6] = 1.0 if cut else 0.0
        state[7] = t
        j += 4
    info[j] = u_norm
    info[j + 1], info[j + 2], info[j + 3] = tau[0], tau[1], tau[2]
    return cut


@numba.njit(cache=True, nogil=True)
def physics_sample(m_addr: int, d_addr: int, qvel: np.ndarray, ctrl: np.ndarray,
                   iprop: np.ndarray, iaero: np.ndarray, scale: np.ndarray,
                   substeps: int) -> None:
    """One control period of the ``MjData`` at ``d_addr`` (``qvel``, ``ctrl``: its arrays):
    ``substeps`` times the rotor law's aero ctrl from the actual propeller speeds (thrust
    shares ``scale`` (4,)), then ``mj_step``."""
    for _ in range(substeps):
        for j in range(iprop.shape[0]):
            ctrl[iaero[j]] = aero_ctrl_value(qvel[iprop[j]], scale[j])
        mjc.mj_step(m_addr, d_addr)


@numba.njit(cache=True, nogil=True)
def sample_scratch() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                              np.ndarray]:
    """Work arrays of :func:`sample_in` and :func:`sample_out`: the true state (6,) and
    rotor speeds (4,), what was sensed (6,), (4,), the command (4,) and the command after
    the board (4,)."""
    return np.empty(6), np.empty(4), np.empty(6), np.empty(4), np.empty(4), np.empty(4)


@numba.njit(cache=True, nogil=True)
def seed_sample(p: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, iq: np.ndarray,
                iv: np.ndarray, iprop: np.ndarray, iprop_q: np.ndarray, omega: np.ndarray,
                h: float, substeps: int, time: np.ndarray) -> None:
    """One control period of the seed-equations plant
    (:class:`~quadrig_mj.sim.loop.SeedEngine`) in its MuJoCo-layout arrays: ``substeps``
    RK4 steps of ``h`` [s] of the seed's model (parameter vector ``p``,
    :func:`~quadrig_mj.sim.seedstep.seed_rk4_row`) with the rotors turning at ``omega``
    (4,) [rad/s] (ideal speed control), the propellers' angles and speeds, the clock
    ``time`` (1,)."""
    x = np.empty(6)
    for j in range(3):
        x[j] = qpos[iq[j]]
        x[3 + j] = qvel[iv[j]]
    out = np.empty(6)
    seed_rk4_row(p, x, omega, h, substeps, out)
    for j in range(3):
        qpos[iq[j]] = out[j]
        qvel[iv[j]] = out[3 + j]
    dt = substeps * h
    for j in range(4):
        qpos[iprop_q[j]] += omega[j] * dt
        qvel[iprop[j]] = omega[j]
    time[0] += dt


@numba.njit(cache=True, nogil=True)
def sample_in(k: int, period_s: float, qpos: np.ndarray, qvel: np.ndarray, iq: np.ndarray,
              iv: np.ndarray, iprop: np.ndarray, c: int, fault_k: np.ndarray,
              fault_scale: np.ndarray, fault_frozen: np.ndarray, fault_torque: np.ndarray,
              scale: np.ndarray, frozen: np.ndarray, xfrc: np.ndarray, frame_body: int,
              record: bool, x_out: np.ndarray, om_out: np.ndarray, ideal_sensing: bool,
              has_frozen: bool, sent: np.ndarray, prev: np.ndarray, rates: np.ndarray,
              angle_noise: np.ndarray, has_angle_noise: bool, q: float, alpha: float,
              estimated: bool, rotor_noise: np.ndarray, has_rotor_noise: bool,
              commanded: bool, x: np.ndarray, om: np.ndarray, xs: np.ndarray,
              oms: np.ndarray, has_guard: bool, gp: np.ndarray, gc: np.ndarray,
              g_lo: np.ndarray, g_hi: np.ndarray, g_w: np.ndarray, g_coast: np.ndarray,
              g_same: np.ndarray, g_flags: np.ndarray, g_hist: np.ndarray) -> int:
    """The first half of sample ``k`` of one run, as :meth:`~quadrig_mj.sim.loop.Loop.observe`
    does it: the faults due (from the table's entry ``c`` on: thrust shares into ``scale``,
    frozen encoders into ``frozen``, frame torque into ``xfrc``), the true state into ``x``
    (6,), ``om`` (4,) (and, if ``record``, into row k of ``x_out``, ``om_out``), then what the
    sensors give (:func:`~quadrig_mj.sim.hardware.sense_row`; estimator state ``prev``,
    ``rates`` updated) into ``xs``, ``oms``; with ``has_guard``, through the board's freeze
    guard (:func:`~quadrig_mj.sim.hardware.guard_row`: the controllers' model ``gp``, its
    constants ``gc`` = motor lag factor, count and rate margins, rate lag, the stops
    ``g_lo``, ``g_hi``, its state ``g_w``, ``g_coast``, ``g_same``, ``g_flags``; the flags
    into row k of ``g_hist`` if ``record``). Returns the next entry of the fault table."""
    while c < fault_k.shape[0] and fault_k[c] == k:
        scale[:] = fault_scale[c]
        frozen[:] = fault_frozen[c]
        for j in range(3):
            xfrc[frame_body, 3 + j] = fault_torque[c, j]
        c += 1
    for j in range(3):
        x[j] = qpos[iq[j]]
        x[3 + j] = qvel[iv[j]]
    for j in range(4):
        om[j] = qvel[iprop[j]]
    if record:
        x_out[k] = x
        om_out[k] = om
    if ideal_sensing:
        xs[:] = x
        oms[:] = om
    else:
        hardware.sense_row(x, om, sent, frozen, has_frozen, prev, rates,
                           angle_noise[k + 1 if has_angle_noise else 0], has_angle_noise,
                           q, alpha, estimated,
                           rotor_noise[k if has_rotor_noise else 0], has_rotor_noise,
                           commanded, period_s, xs, oms)
        if has_guard:
            r = xs[3:].copy()  # the rate estimates: the estimator's state after the guard
            reported = np.empty(6)
            hardware.guard_row(gp, gc[0], gc[1], gc[2], gc[3], g_lo, g_hi, True, period_s,
                               k == 0, g_w, g_coast, g_same, g_flags, prev, xs[:3], r, sent,
                               reported)
            prev[:] = xs[:3]
            rates[:] = r
            xs[:] = reported
            if record and k < g_hist.shape[0]:
                for j in range(3):
                    g_hist[k, j] = 1.0 if g_flags[j] else 0.0
        else:
            prev[:] = xs[:3]
            rates[:] = xs[3:]
    return c


@numba.njit(cache=True, nogil=True)
def sample_out(k: int, w: np.ndarray, cut: bool, m_addr: int, d_addr: int,
               time: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray, iq: np.ndarray,
               iv: np.ndarray, iprop: np.ndarray, imotor: np.ndarray, iaero: np.ndarray,
               substeps: int, period_s: float, n_steps: int, eps_t: float, lo: np.ndarray,
               hi: np.ndarray, hold: bool, sat_limit: float, ff: float, w_lo: float,
               w_hi: float, leveled: bool, level_step: float, delay: int,
               sent_hist: np.ndarray, omega0: np.ndarray, sent: np.ndarray,
               applied: np.ndarray, scale: np.ndarray, n_sat: float, cmd_out: np.ndarray,
               sat_out: np.ndarray, keep_full: bool, sent_out: np.ndarray,
               x_out: np.ndarray, om_out: np.ndarray, bad_w: np.ndarray, seed: bool,
               seed_p: np.ndarray, iprop_q: np.ndarray, h: float) -> tuple[int, float]:
    """The second half of sample ``k`` of one run, as :meth:`~quadrig_mj.sim.loop.Loop.act`
    does it, from the rotor-speed commands ``w`` (4,) (``cut``: the controller's own limits
    cut them): the command check, the board (:func:`~quadrig_mj.sim.hardware.quantize_row`,
    :func:`~quadrig_mj.sim.hardware.delay_row`; what the motors get into ``sent``), the
    speed servos, the rotor law and physics (:func:`physics_sample`, thrust shares
    ``scale``; with ``seed``, the seed-equations plant instead, :func:`seed_sample`) and the
    classification of the new state (``time`` (1,): the plant's clock)
    (:func:`~quadrig_mj.sim.kernels.classify_row`; a run that ends gets its final row in
    ``x_out``, ``om_out``, NaN when diverged). Returns the code (a bad command: copied into
    ``bad_w``, code :data:`~quadrig_mj.sim.kernels.BAD_COMMAND`) and the consecutive cut
    commands."""
    if not kernels.command_ok(w):
        bad_w[:] = w
        return kernels.BAD_COMMAND, n_sat
    clipped = hardware.quantize_row(w, w_lo, w_hi, leveled, level_step, applied)
    hardware.delay_row(k, applied, sent_hist, delay, omega0, sent)
    cmd_out[k] = applied
    sat = cut or clipped
    sat_out[k] = sat
    if keep_full:
        sent_out[k] = sent
    if seed:
        seed_sample(seed_p, qpos, qvel, iq, iv, iprop, iprop_q, sent, h, substeps, time)
    else:
        for j in range(4):
            ctrl[imotor[j]] = motor_ctrl_value(sent[j], ff)
        physics_sample(m_addr, d_addr, qvel, ctrl, iprop, iaero, scale, substeps)
    code, n_sat = kernels.classify_row(k, time[0], period_s, eps_t, qpos, qvel, iq, lo, hi,
                                       hold, n_sat, sat, sat_limit, n_steps)
    if code != kernels.RUNNING:
        if code == kernels.RESET or code == kernels.HUGE:
            x_out[k + 1] = np.nan
            om_out[k + 1] = np.nan
        else:
            for j in range(3):
                x_out[k + 1, j] = qpos[iq[j]]
                x_out[k + 1, 3 + j] = qvel[iv[j]]
            for j in range(4):
                om_out[k + 1, j] = qvel[iprop[j]]
    return code, n_sat


@numba.njit(cache=True, nogil=True)
def run_one(i: int, m_addr: int, d_addr: int, time: np.ndarray, qpos: np.ndarray,
            qvel: np.ndarray,
            ctrl: np.ndarray, iq: np.ndarray, iv: np.ndarray, iprop: np.ndarray,
            imotor: np.ndarray, iaero: np.ndarray, substeps: int, period_s: float,
            n_steps: int, eps_t: float, lo: np.ndarray, hi: np.ndarray, hold: bool,
            sat_limit: float, ff: float, ref: np.ndarray, use_ref: bool,
            ideal_sensing: bool, prev: np.ndarray, rates: np.ndarray, q: float, alpha: float,
            estimated: bool, commanded: bool, angle_noise: np.ndarray, has_angle_noise: bool,
            rotor_noise: np.ndarray, has_rotor_noise: bool,
            w_lo: float, w_hi: float, leveled: bool, level_step: float, delay: int,
            sent_hist: np.ndarray, omega0: np.ndarray,
            fault_k: np.ndarray, fault_scale: np.ndarray, fault_frozen: np.ndarray,
            fault_torque: np.ndarray, has_frozen: bool, xfrc: np.ndarray, frame_body: int,
            kind: int, K: np.ndarray, T: np.ndarray, M1: np.ndarray, M2: np.ndarray,
            fp: np.ndarray, state: np.ndarray, S1: np.ndarray, S2: np.ndarray,
            x_out: np.ndarray, om_out: np.ndarray, cmd_out: np.ndarray, sat_out: np.ndarray,
            info_out: np.ndarray, keep_full: bool, xs_out: np.ndarray, oms_out: np.ndarray,
            sent_out: np.ndarray, bad_w: np.ndarray, seed: bool, seed_p: np.ndarray,
            iprop_q: np.ndarray, h: float, has_guard: bool, gp: np.ndarray, gc: np.ndarray,
            g_lo: np.ndarray, g_hi: np.ndarray, g_w: np.ndarray, g_coast: np.ndarray,
            g_same: np.ndarray, g_flags: np.ndarray,
            g_hist: np.ndarray) -> tuple[int, int, float]:
    """Run ``i`` of a loop from sample 0 to its end on the ``MjData`` at ``d_addr`` (``qpos``, ``qvel``,
    ``ctrl``: its arrays; ``time`` (1,) its clock) -- with ``seed``, on the seed-equations
    plant's arrays instead (parameters ``seed_p``, physics step ``h``) -- in the per-sample
    loop's order: :func:`sample_in` (faults, state,
    sensors; estimator state ``prev``, ``rates``), the controller (:func:`control_row`),
    :func:`sample_out` (board, rotor law and physics, classification). Histories into
    ``x_out`` (N + 1, 6), ``om_out`` (N + 1, 4), ``cmd_out`` (N, 4), ``sat_out`` (N,),
    ``info_out`` (N, columns) and, with ``keep_full``, ``xs_out``, ``oms_out`` (what was
    sensed), ``sent_out`` (what the motors got), and the freeze guard's flags into
    ``g_hist`` (N, 3) (``has_guard``: :func:`sample_in`). Faults: from sample ``fault_k[c]`` on, the
    thrust shares ``fault_scale[c]``, frozen encoders ``fault_frozen[c]`` and frame torque
    ``fault_torque[c]`` [N m] (into ``xfrc``, the data's ``xfrc_applied``, of body
    ``frame_body``), the table :class:`~quadrig_mj.sim.faults.FaultPlan` gives. Returns the
    :func:`~quadrig_mj.sim.kernels.classify_row` code that ended the run, the control steps
    run and the consecutive cut commands at the end (a bad command is copied into
    ``bad_w``). The histories, the reference ``ref`` and the noise ``angle_noise``,
    ``rotor_noise`` are the whole loop's arrays with the runs on their second axis (or a
    placeholder of one row per run where there is none), of which the kernel takes column
    ``i``: so that the kernel has one signature, compiled once, for a single run and for a
    batch (a single run's column is contiguous, a batch's is not; numba compiles each
    layout anew, and each compilation of this kernel takes seconds).

    Every array argument is first rebound to a view that holds no reference
    (:func:`~quadrig_mj.sim.mjc.borrow`; the Python caller holds the arrays for the call),
    so that the per-sample calls below pass them without atomic reference counting."""
    b = mjc.borrow
    time, qpos, qvel, ctrl, iq, iv = b(time), b(qpos), b(qvel), b(ctrl), b(iq), b(iv)
    iprop, imotor, iaero, lo, hi, ref = b(iprop), b(imotor), b(iaero), b(lo), b(hi), b(ref)
    prev, rates, angle_noise, rotor_noise = b(prev), b(rates), b(angle_noise), b(rotor_noise)
    sent_hist, omega0, fault_k, fault_scale = b(sent_hist), b(omega0), b(fault_k), b(fault_scale)
    fault_frozen, fault_torque, xfrc = b(fault_frozen), b(fault_torque), b(xfrc)
    K, T, M1, M2, fp, state, S1, S2 = b(K), b(T), b(M1), b(M2), b(fp), b(state), b(S1), b(S2)
    x_out, om_out, cmd_out, sat_out = b(x_out), b(om_out), b(cmd_out), b(sat_out)
    info_out, xs_out, oms_out, sent_out = b(info_out), b(xs_out), b(oms_out), b(sent_out)
    bad_w, seed_p, iprop_q, gp, gc, g_lo = b(bad_w), b(seed_p), b(iprop_q), b(gp), b(gc), b(g_lo)
    g_hi, g_w, g_coast, g_same = b(g_hi), b(g_w), b(g_coast), b(g_same)
    g_flags, g_hist = b(g_flags), b(g_hist)
    x_out, om_out, cmd_out, sat_out = x_out[:, i], om_out[:, i], cmd_out[:, i], sat_out[:, i]
    xs_out, oms_out, sent_out = xs_out[:, i], oms_out[:, i], sent_out[:, i]
    ref, angle_noise, rotor_noise = ref[:, i], angle_noise[:, i], rotor_noise[:, i]
    x, om, xs, oms, w, applied = sample_scratch()
    e = np.empty(6)
    r = np.zeros(6)
    sent = omega0.copy()
    frozen = np.zeros(3, dtype=np.bool_)
    scale = np.ones(4)
    n_sat = 0.0
    c = 0
    for k in range(n_steps):
        t = k * period_s
        c = sample_in(k, period_s, qpos, qvel, iq, iv, iprop, c, fault_k, fault_scale,
                      fault_frozen, fault_torque, scale, frozen, xfrc, frame_body, True,
                      x_out, om_out, ideal_sensing, has_frozen, sent, prev, rates,
                      angle_noise, has_angle_noise, q, alpha, estimated, rotor_noise,
                      has_rotor_noise, commanded, x, om, xs, oms, has_guard, gp, gc, g_lo,
                      g_hi, g_w, g_coast, g_same, g_flags, g_hist)
        if keep_full:
            xs_out[k] = xs
            oms_out[k] = oms
        if use_ref:
            for j in range(6):
                r[j] = ref[k, j]
                e[j] = xs[j] - r[j]
        else:
            e[:] = xs
        cut = control_row(kind, K, T, M1, M2, fp, state, S1, S2, t, xs, r, e, oms, w,
                          info_out[k])
        code, n_sat = sample_out(k, w, cut, m_addr, d_addr, time, qpos, qvel, ctrl, iq, iv,
                                 iprop, imotor, iaero, substeps, period_s, n_steps, eps_t,
                                 lo, hi, hold, sat_limit, ff, w_lo, w_hi, leveled,
                                 level_step, delay, sent_hist, omega0, sent, applied, scale,
                                 n_sat, cmd_out, sat_out, keep_full, sent_out, x_out, om_out,
                                 bad_w, seed, seed_p, iprop_q, h)
        if code == kernels.BAD_COMMAND:
            return code, k, n_sat
        if code != kernels.RUNNING:
            return code, k + 1, n_sat
    return kernels.END, n_steps, n_sat


def fault_table(loop: Any) -> list[tuple[np.ndarray, ...]]:
    """Per run: the samples at which its faults change and, from each on, its thrust
    shares, frozen encoders, frame torque and number of fault events -- the loop's own
    :class:`~quadrig_mj.sim.faults.FaultPlan` applied ahead, sample by sample, as the
    per-sample loop applies it (it also fills the loop's thrust-share history)."""
    plan = loop.faults
    rows: list[list[tuple]] = [[] for _ in range(loop.n)]
    for k in sorted(plan._due):
        changed = plan.apply(k, k * loop.period_s)
        for i in changed if changed is not None else ():
            frozen = plan.frozen[i].copy() if plan.frozen is not None else np.zeros(3, bool)
            rows[i].append((k, plan.thrust_scale[i].copy(), frozen, plan.torque[i].copy(),
                            len(plan.events[i])))
            if loop.thrust_scale is not None:
                loop.thrust_scale[k:, i] = plan.thrust_scale[i]
    out = []
    for r in rows:
        out.append((np.array([e[0] for e in r], dtype=np.int64),
                    np.array([e[1] for e in r]).reshape(len(r), 4),
                    np.array([e[2] for e in r], dtype=bool).reshape(len(r), 3),
                    np.array([e[3] for e in r]).reshape(len(r), 3),
                    np.array([e[4] for e in r], dtype=np.int64)))
    return out


class DatasEngine:
    """N simulations, each on its own ``MjData`` (the compiled loop's engine), seen through
    (N, ...) arrays for the loop's setup; :meth:`forward` copies them into the data."""

    def __init__(self, models: Sequence[mujoco.MjModel]) -> None:
        self.models = list(models)
        self.datas = [mujoco.MjData(m) for m in self.models]
        m0 = self.models[0]
        n = len(self.models)
        self.qpos, self.qvel = np.zeros((n, m0.nq)), np.zeros((n, m0.nv))
        self.ctrl, self.act = np.zeros((n, m0.nu)), np.zeros((n, m0.na))
        self.xfrc = np.zeros((n, m0.nbody, 6))

    def _bind_rotors(self, rig: Any, ff: np.ndarray, substeps: int) -> None:
        self.ff, self.substeps = ff, substeps

    def reset(self, keyframe: int) -> None:
        for i, (m, d) in enumerate(zip(self.models, self.datas)):
            mujoco.mj_resetDataKeyframe(m, d, keyframe)
            self.qpos[i], self.qvel[i], self.ctrl[i] = d.qpos, d.qvel, d.ctrl
            self.act[i], self.xfrc[i] = d.act, d.xfrc_applied

    def forward(self) -> None:
        for i, (m, d) in enumerate(zip(self.models, self.datas)):
            d.qpos[:], d.qvel[:], d.ctrl[:] = self.qpos[i], self.qvel[i], self.ctrl[i]
            d.act[:], d.xfrc_applied[:] = self.act[i], self.xfrc[i]
            mujoco.mj_forward(m, d)

    def times(self) -> np.ndarray:
        return np.array([d.time for d in self.datas])


def covers(scenarios: Sequence[Scenario], controllers: Sequence[Any],
           observed: bool) -> bool:
    """Whether the compiled loop runs these runs (module doc); ``observed``: some run has
    observers (they need every sample). Rotor-speed rigs only: a voltage rig's runs take
    the per-sample loop (:mod:`quadrig_mj.sim.loop`), as do encoders counting negative."""
    if observed:
        return False
    return all(covers_scenario(sc) and type(c) in KINDS
               for sc, c in zip(scenarios, controllers))


def covers_scenario(sc: Scenario) -> bool:
    """Whether the compiled kernels step this scenario's plant, sensors and board: the
    MuJoCo plant of a rotor-speed rig or the seed's equations, every sensor and board model
    (the freeze guard too), every fault; not a voltage rig, nor encoders counting negative."""
    return sc.input_kind == ROTOR_SPEED and sc.sensing()[1] is None


def end_run(loop: Any, i: int, code: int, n_done: int, n_sat: float,
            bad: np.ndarray) -> None:
    """End run ``i`` of ``loop`` (its histories filled up to ``n_done`` control steps) as
    the compiled kernels ended it: with ``code`` after ``n_done`` steps and ``n_sat``
    consecutive cut commands (a bad command ``bad``)."""
    if code == kernels.BAD_COMMAND:
        st, msg = kernels.bad_command(bad, n_done * loop.period_s)
    else:
        st, msg = kernels.end_status(code, n_done * loop.period_s, loop.x[n_done, i, :3],
                                     n_sat, loop.period_s, loop.scenarios[i].max_saturation_s)
    loop._end(i, n_done, st, msg)


def run_compiled(loop: Any, controllers: Sequence[Any], nthread: int = 1) -> None:
    """Run every run of ``loop`` (built with ``engine="datas"``) to its end in the compiled
    loop, filling its histories and statuses as the per-sample loop would; each distinct
    controller object is packed once. Threads: ``nthread`` runs at a time (GIL released)."""
    eng = loop.engine
    packs: dict[int, Packed] = {}
    for c in controllers:
        if id(c) not in packs:
            packs[id(c)] = KINDS[type(c)](c)
    seed = loop.scenarios[0].plant_model == SEED_EQUATIONS  # SeedEngine: its own arrays
    N = loop.x.shape[0] - 1
    n = loop.n
    infos: list[dict[str, np.ndarray]] = [{} for _ in range(n)]
    use_ref = loop.ref is not None
    # one-row placeholders per run where there is nothing (run_one takes column i)
    ref = loop.ref if use_ref else np.zeros((1, n, 6))

    sens, act = loop.sensors, loop.actuators
    full = loop.keep_full
    table = fault_table(loop)
    # with a dropout the sensors always run (an ideal rate keeps its last value)
    ideal = bool(sens.ideal) and loop.faults.frozen is None
    z4 = np.zeros((1, 4))
    z4n, z6n = np.zeros((1, n, 4)), np.zeros((1, n, 6))
    an = sens.angle_noise if sens.angle_noise is not None else np.zeros((1, n, 3))
    rn = sens.rotor_noise if sens.rotor_noise is not None else z4n
    g_hist: list[np.ndarray | None] = [None] * n

    def one(i: int) -> tuple[int, int, float, np.ndarray]:
        p = packs[id(controllers[i])]
        guard = guard_args(sens, i, N)
        g_hist[i] = guard[-1] if guard[0] else None
        if seed:
            m_addr = d_addr = 0
            time, qpos, qvel, ctrl = eng._time[i:i + 1], eng.qpos[i], eng.qvel[i], eng.ctrl[i]
            xfrc, sp, iprop_q, h = eng.xfrc[i], eng._P[i], eng.iprop_q, eng.h
        else:
            m, d = eng.models[i], eng.datas[i]
            m_addr, d_addr, time = m._address, d._address, mjc.time_view(d)
            qpos, qvel, ctrl, xfrc = d.qpos, d.qvel, d.ctrl, d.xfrc_applied
            sp, iprop_q, h = z4[0], loop.iprop, 0.0
        info = np.full((N, len(p.info)), np.nan)
        infos[i] = {name: info[:, j] for j, name in enumerate(p.info)}
        bad = np.zeros(4)
        code, n_done, n_sat = run_one(
            i, m_addr, d_addr, time, qpos, qvel, ctrl, loop.iq, loop.iv,
            loop.iprop, loop.imotor, loop.iaero, loop.substeps, loop.period_s,
            int(loop.n_steps[i]), loop.eps_t, loop.lo[i], loop.hi[i], bool(loop.hold[i]),
            float(loop.sat_limit[i]), float(loop.ff[i, 0]),
            ref, use_ref,
            ideal, sens._angles[i].copy(), sens._rates[i].copy(),
            float(sens.q[i]), float(sens.alpha[i]), bool(sens.estimated[i]),
            bool(sens.commanded[i]), an, sens.angle_noise is not None, rn,
            sens.rotor_noise is not None,
            float(act.lo[i, 0]), float(act.hi[i, 0]), bool(act.leveled[i]),
            float(act.step[i, 0]), int(act.delay_samples[i]), np.empty((N, 4)),
            act.omega_initial[i].copy(), *table[i][:4], loop.faults.frozen is not None,
            xfrc, int(loop.frame_body),
            p.kind, p.K, p.T, p.M1, p.M2, p.fp, p.state.copy(), p.S1.copy(), p.S2.copy(),
            loop.x, loop.omega, loop.omega_cmd, loop.saturated, info, full,
            loop.x_sensed if full else z6n, loop.omega_sensed if full else z4n,
            loop.omega_out if full else z4n, bad, seed, sp, iprop_q, h, *guard)
        return code, n_done, n_sat, bad

    ids = range(n)
    if nthread > 1 and n > 1:
        with ThreadPoolExecutor(max_workers=nthread) as pool:
            outs = list(pool.map(one, ids))
    else:
        outs = [one(i) for i in ids]
    for i, (code, n_done, n_sat, bad) in enumerate(outs):
        end_run(loop, i, code, n_done, n_sat, bad)
        # the events of the samples the run observed (the last one too if its command failed)
        seen = n_done if code == kernels.BAD_COMMAND else n_done - 1
        ks, counts = table[i][0], table[i][4]
        kept = int(counts[ks <= seen][-1]) if (ks <= seen).any() else 0
        del loop.faults.events[i][kept:]
        flags = g_hist[i]
        if flags is not None:
            guard_history(loop, i, flags[:seen + 1])
    loop.compiled_info = infos


def guard_args(sens: Any, i: int, n_samples: int) -> tuple:
    """The freeze-guard arguments of :func:`run_one` for run ``i`` of the loop's sensors
    ``sens`` (:class:`~quadrig_mj.sim.hardware.Sensors`, at its reset state): ``(has_guard,
    gp, gc, g_lo, g_hi, g_w, g_coast, g_same, g_flags, g_hist)``, placeholders for a run
    without the guard; ``g_hist`` (``n_samples``, 3) receives the flags."""
    if not (sens.any_guard and sens.guard[i]):
        z = np.zeros(1)
        return (False, z, np.zeros(4), np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(6),
                np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.bool_), np.zeros((1, 3)))
    gc = np.array([sens._motor_a[i], sens._margin_counts[i], sens._margin_rate[i],
                   sens._lag[i]], dtype=float)
    w = sens._w_pred[i].copy() if sens._w_pred is not None else np.zeros(4)
    return (True, sens._P[i].copy(), gc, sens._stops[0][i].copy(), sens._stops[1][i].copy(),
            w, sens._coast[i].copy(), sens._same[i].copy(), sens.guarded[i].copy(),
            np.zeros((n_samples, 3)))


def guard_history(loop: Any, i: int, flags: np.ndarray) -> None:
    """Run ``i``'s freeze-guard flags of the samples it observed (``flags`` (n, 3), 1 where
    the board reported its prediction) into the loop, as the per-sample loop records them:
    the ``board_freeze_guard`` history (``keep="full"``) and an event at each change, after
    the fault events of its sample."""
    if loop.guard_flags is not None:
        loop.guard_flags[:len(flags), i] = flags
    on = flags != 0
    was = np.vstack([np.zeros((1, 3), dtype=bool), on[:-1]])
    events = loop.faults.events[i]
    for k, j in zip(*np.nonzero(was != on)):
        events.append((k * loop.period_s, guard_event(int(j), bool(on[k, j]))))
    events.sort(key=lambda e: e[0])  # stable: a sample's fault events stay first
