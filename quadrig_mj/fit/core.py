r"""Fit a rig's free parameters to a log, and check a rig's prediction error.

The method (``docs/fit.md``): the log's span is cut into short segments (0.3 s by
default). Each segment is simulated by MuJoCo (``mujoco.sysid``'s rollout) from the
state measured at its start, with the logged commands held over each sample period
(clipped to the actuators' ``ctrlrange``, as MuJoCo applies them), so an open-loop
unstable plant never runs long enough to diverge: multiple shooting, never one long
open-loop replay. The angles at a segment's start are quantized and its rates are not
measured, so neither is differenced: a cubic fitted to the angles within
:data:`STATE_FIT_HALF_WINDOW_S` of the start gives the initial angle and rate, and the
small error left in them -- an offset and a drift in each angle, to first order -- is
projected out of each segment's residual (variable projection: the residual keeps only
what no initial angle and rate could explain). A motor lag's filter state at a segment's
start is the logged commands filtered with the candidate time constant. A rotor-speed
rig's segments (the seed's) are stepped with the rotor law instead, one logged sample at a
time by the compiled control-period kernel (:func:`rotor_rollout`).

``mujoco.sysid`` does the rest: the candidate parameters are :class:`mujoco.sysid.Parameter`
objects that edit the rig's ``MjSpec``, ``ModelSequences`` holds the segments,
``model_residual`` compiles and rolls them out for each candidate (its ``custom_rollout``
sets the filter states, its ``modify_residual`` the projection), ``optimize`` runs
MuJoCo's Levenberg-Marquardt and ``calculate_intervals`` gives 95 % confidence intervals
from the Jacobian at the optimum and the residual's variance. Parameters are fitted in
units of a reference size each (:attr:`FreeParam.ref`), so the problem is well scaled.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.fit import (CHECK_HORIZON_S, DEFAULT_PARAMS, DEFAULT_PARAMS_ROTOR, FIT_HORIZON_S,
                            PARAM_KEYS)
from quadrig_mj.fit.logs import Log
from quadrig_mj.plant.rigdesc import (ANGLE_ROLES, ROTOR_SPEED, RigDescription, VoltageRig,
                                      encoders_in_state_order, load_rig_folder,
                                      read_description)

__all__ = ["CATALOGUE", "DEFAULT_PARAMS", "FitResult", "FreeParam", "Prediction",
           "Segments", "fit", "make_segments", "parse_params", "predict", "require_sysid"]

#: Half-width of the cubic fitted to the angles about a segment's start [s].
STATE_FIT_HALF_WINDOW_S = 0.03
#: The past a prediction estimates a segment's start state from [s] (:func:`predict`).
ESTIMATE_WINDOW_S = 0.1
#: A segment that comes within this of a joint's range (the stops) is left out [rad].
STOP_MARGIN_RAD = math.radians(1.0)
#: Confidence level of the intervals.
CONFIDENCE = 0.95


def require_sysid() -> Any:
    """``mujoco.sysid``, or a one-line error saying how to install it."""
    import mujoco.sysid as sysid

    if not hasattr(sysid, "optimize"):
        raise QuadrigError("quadrig fit needs mujoco's system-identification extra: "
                           "pip install 'mujoco[sysid]'")
    import logging

    from absl import logging as absl_logging

    absl_logging.set_verbosity(absl_logging.ERROR)  # sysid's tables and warnings
    logging.getLogger("absl").setLevel(logging.ERROR)
    return sysid


# ------------------------------------------------------------------------ free parameters

@dataclass(frozen=True)
class FreeParam:
    """A parameter ``quadrig fit`` can free: how to read it from the rig, where to write it
    in the ``MjSpec``, its bounds and the reference size it is fitted in units of.

    ``per_angle``: one value per angle joint (state order), else one value."""

    key: str
    doc: str
    unit: str
    per_angle: bool
    nominal: Callable[[VoltageRig], np.ndarray]
    bounds: Callable[[VoltageRig], tuple[np.ndarray, np.ndarray]]
    ref: Callable[[VoltageRig], np.ndarray]
    apply: Callable[[mujoco.MjSpec, VoltageRig, np.ndarray], None]
    #: Relative width of a Gaussian prior about the nominal value (None: no prior).
    prior: float | None = None
    #: Where to start when the nominal value sits on a bound the fit cannot leave from.
    start: Callable[[VoltageRig], np.ndarray] | None = None
    #: The input kinds of rig it applies to.
    kinds: tuple[str, ...] = ("voltage",)

    @property
    def size(self) -> int:
        return 3 if self.per_angle else 1

    def labels(self, rig: VoltageRig) -> list[str]:
        if not self.per_angle:
            return [self.key]
        return [f"{self.key}[{r}]" for r in rig.description.state]


def _arr(*v: float) -> np.ndarray:
    return np.array(v, dtype=float)


def _set_gear(spec: mujoco.MjSpec, rig: VoltageRig, z: float | None, rz: float | None) -> None:
    for name, a in zip(rig.description.actuators, rig.actuator):
        act = spec.actuator(name)
        g0 = rig.model.actuator_gear[a]
        g = np.array(act.gear, dtype=float)
        if z is not None:
            g[2] = z
        if rz is not None:
            g[5] = math.copysign(rz, g0[5])
        act.gear = g


def _set_aero(spec: mujoco.MjSpec, rig: "RotorFitRig", col: int, v: float) -> None:
    # a rotor-speed rig's aero actuators: gear z = b (thrust), |gear rz| = d (drag, sign kept)
    for a in rig.rig.aero:
        name = mujoco.mj_id2name(rig.model, mujoco.mjtObj.mjOBJ_ACTUATOR, int(a))
        act = spec.actuator(name)
        g = np.array(act.gear, dtype=float)
        g[col] = math.copysign(v, rig.model.actuator_gear[a, col])
        act.gear = g


def _set_lag(spec: mujoco.MjSpec, rig: VoltageRig, tau: float) -> None:
    for name in rig.description.actuators:
        act = spec.actuator(name)
        act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
        prm = np.array(act.dynprm, dtype=float)
        prm[0] = tau
        act.dynprm = prm
        act.actearly = True


def _set_joint(attr: str, index: int | None) -> Callable[[mujoco.MjSpec, VoltageRig,
                                                          np.ndarray], None]:
    def apply(spec: mujoco.MjSpec, rig: VoltageRig, v: np.ndarray) -> None:
        for name, x in zip(rig.params.joints, v):
            j = spec.joint(name)
            if index is None:
                setattr(j, attr, float(x))
            else:
                arr = np.array(getattr(j, attr), dtype=float)
                arr[index] = float(x)
                setattr(j, attr, arr)
    return apply


def com_bodies(rig: VoltageRig) -> list[str]:
    """The bodies the centre-of-mass offset moves: the children of the innermost angle
    joint's body (the Hover: ``assembly``), found from the compiled model."""
    m = rig.model
    inner = int(m.jnt_bodyid[rig.joint[rig.description.state.index("roll")]])
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)
             if b != inner and int(m.body_parentid[b]) == inner]
    if not names or any(n is None for n in names):
        raise QuadrigError(f"rig {rig.description.name}: the centre-of-mass offset moves the "
                           "named child bodies of the roll joint's body; it has none")
    return [str(n) for n in names]


def _set_com(spec: mujoco.MjSpec, rig: VoltageRig, v: np.ndarray) -> None:
    # Down along the world vertical at the keyframe (level: the body frames' z).
    m = rig.model
    for name in com_bodies(rig):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        pos = np.array(m.body_pos[b], dtype=float)
        pos[2] -= float(v[0])
        spec.body(name).pos = pos


def _aero_param(key: str, doc: str, unit: str, col: int) -> FreeParam:
    """A rotor-speed rig's aero coefficient ``key`` (``b`` or ``d`` of its read-back
    parameters), gear column ``col`` of every aero actuator, within 0.2-5 times the rig's."""
    def value(r: Any) -> np.ndarray:
        return _arr(getattr(r.rig.params, key))
    return FreeParam(key, "rotor-speed rig: " + doc, unit, False, nominal=value,
                     bounds=lambda r: (0.2 * value(r), 5.0 * value(r)), ref=value,
                     apply=lambda s, r, v: _set_aero(s, r, col, float(v[0])),
                     kinds=(ROTOR_SPEED,))


def _inertia(rig: VoltageRig) -> np.ndarray:
    return np.asarray(rig.params.inertia, dtype=float)


#: The parameters a fit can free, by ``--params`` key (``docs/fit.md``).
CATALOGUE: dict[str, FreeParam] = {p.key: p for p in (
    FreeParam("Kf", "thrust constant (actuator gear z of every motor)", "N/V", False,
              nominal=lambda r: _arr(r.params.Kf),
              bounds=lambda r: (_arr(0.2 * r.params.Kf), _arr(5.0 * r.params.Kf)),
              ref=lambda r: _arr(r.params.Kf),
              apply=lambda s, r, v: _set_gear(s, r, float(v[0]), None)),
    FreeParam("Kt", "reaction-torque constant (|gear rz| of every motor, sign kept)", "N m/V",
              False, nominal=lambda r: _arr(r.params.Kt),
              bounds=lambda r: (_arr(0.2 * r.params.Kt), _arr(5.0 * r.params.Kt)),
              ref=lambda r: _arr(r.params.Kt),
              apply=lambda s, r, v: _set_gear(s, r, None, float(v[0]))),
    FreeParam("lag", "motor lag: first-order filter time constant of every motor "
              "(dyntype filterexact, actearly)", "s", False,
              nominal=lambda r: _arr(r.params.motor_lag_s),
              bounds=lambda r: (_arr(1e-4), _arr(0.5)), ref=lambda r: _arr(0.01),
              apply=lambda s, r, v: _set_lag(s, r, float(v[0])),
              start=lambda r: _arr(max(r.params.motor_lag_s, 0.005))),
    FreeParam("damping", "viscous joint damping (joint damping, its linear term)",
              "N m s/rad", True, nominal=lambda r: np.asarray(r.params.damping, float),
              bounds=lambda r: (np.zeros(3), np.full(3, 1.0)), ref=lambda r: np.full(3, 0.01),
              apply=_set_joint("damping", 0), kinds=("voltage", ROTOR_SPEED)),
    FreeParam("friction", "dry joint friction (joint frictionloss)", "N m", True,
              nominal=lambda r: np.asarray(r.params.frictionloss, float),
              bounds=lambda r: (np.zeros(3), np.full(3, 1.0)), ref=lambda r: np.full(3, 0.01),
              apply=_set_joint("frictionloss", None), kinds=("voltage", ROTOR_SPEED)),
    FreeParam("com", "centre-of-mass offset: the roll joint's child bodies moved down "
              "(the Hover: body assembly pos z = -offset)", "m", False,
              nominal=lambda r: _arr(0.0), bounds=lambda r: (_arr(-0.05), _arr(0.05)),
              ref=lambda r: _arr(0.01), apply=_set_com),
    FreeParam("inertia", "joint inertia change (joint armature), with a Gaussian prior of "
              "10 % of the read-back inertia (its ref: fitted in units of the prior's width)",
              "kg m^2", True,
              nominal=lambda r: np.zeros(3),
              bounds=lambda r: (-0.5 * _inertia(r), _inertia(r)),
              ref=lambda r: 0.1 * _inertia(r), apply=_set_joint("armature", None), prior=0.1,
              kinds=("voltage", ROTOR_SPEED)),
    _aero_param("b", "thrust coefficient b (gear z of every aero actuator: thrust "
                "b Omega^2)", "N s^2", 2),
    _aero_param("d", "drag coefficient d (|gear rz| of every aero actuator, sign kept: "
                "drag torque d Omega^2)", "N m s^2", 5),
)}

assert tuple(CATALOGUE) == PARAM_KEYS and set(DEFAULT_PARAMS) <= set(PARAM_KEYS)


def parse_params(text: str | None, kind: str = "voltage") -> tuple[str, ...]:
    """``--params`` (comma-separated keys of :data:`CATALOGUE`) as keys, checked against a
    rig of input ``kind``."""
    if text is None:
        return DEFAULT_PARAMS if kind != ROTOR_SPEED else DEFAULT_PARAMS_ROTOR
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise QuadrigError(f"--params {text!r} names no parameter (known: "
                           f"{', '.join(CATALOGUE)})")
    for k in keys:
        if k not in CATALOGUE:
            raise QuadrigError(f"--params: unknown parameter {k!r} (known: "
                               f"{', '.join(CATALOGUE)})")
        if keys.count(k) > 1:
            raise QuadrigError(f"--params names {k!r} twice")
        if kind not in CATALOGUE[k].kinds:
            raise QuadrigError(f"--params: {k!r} is not a parameter of a {kind} rig (its "
                               f"parameters: {', '.join(p.key for p in CATALOGUE.values() if kind in p.kinds)})")
    return tuple(keys)


# ------------------------------------------------------------------------ the segments

@dataclass
class Segments:
    """Equal segments of a log, ready to roll out on a rig of this timestep.

    ``n`` log samples per segment after its start sample, ``k`` physics steps per log
    sample; ``start`` the log index of each segment's start; ``q0, v0`` (S, 3) the
    estimated initial angles and rates in the rig's state order; ``ctrl`` (S, n k + 1, n_u)
    the commands per physics step (one extra row: sysid drops the last); ``measured``
    (S, n, 3) the measured angles at the segment's samples 1..n (state order)."""

    log: Log
    n: int
    k: int
    dt: float
    start: np.ndarray
    q0: np.ndarray
    v0: np.ndarray
    ctrl: np.ndarray
    measured: np.ndarray
    inputs: np.ndarray  # the log's commands, clipped (n_log, n_u)
    skipped_stops: int
    clipped_fraction: float
    #: Share of the logged commands at 0 (motors off, e.g. the courseware's 0 V clip).
    zero_fraction: float
    #: Samples of each segment before its predicted span (its state estimate's past).
    lead: int = 0

    def __len__(self) -> int:
        return len(self.start)

    @property
    def horizon_s(self) -> float:
        """The predicted span of each segment [s] (after its lead)."""
        return (self.n - self.lead) * self.k * self.dt

    @property
    def times(self) -> np.ndarray:
        """(S, n) the log times of the measured samples."""
        return self.log.t[self.start[:, None] + np.arange(1, self.n + 1)[None, :]]


def _state_order(rig: VoltageRig) -> list[int]:
    return [ANGLE_ROLES.index(r) for r in rig.description.state]


def initial_states(log: Log, index: np.ndarray, rig: VoltageRig,
                   half_window_s: float = STATE_FIT_HALF_WINDOW_S
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Angle and rate at the log samples ``index`` (state order): a cubic least-squares
    fit to the angles within ``half_window_s`` (no differencing of quantized angles)."""
    a = log.angles[:, _state_order(rig)]
    q0 = np.empty((len(index), 3))
    v0 = np.empty((len(index), 3))
    for s, i in enumerate(index):
        near = np.flatnonzero(np.abs(log.t - log.t[i]) <= half_window_s + 1e-12)
        tau = (log.t[near] - log.t[i]) / half_window_s
        deg = min(3, len(near) - 1)
        V = np.vander(tau, deg + 1, increasing=True)
        coef, *_ = np.linalg.lstsq(V, a[near], rcond=None)
        q0[s] = coef[0]
        v0[s] = coef[1] / half_window_s if deg >= 1 else 0.0
    return q0, v0


def make_segments(log: Log, rig: VoltageRig, horizon_s: float, lead_s: float = 0.0
                  ) -> Segments:
    """Cut ``log`` into consecutive segments of ``horizon_s`` for ``rig`` (module doc).

    ``lead_s``: each segment starts that long (whole samples) before its span, the lead
    being the past a prediction estimates its start state from (:func:`predict`)."""
    dt = float(rig.model.opt.timestep)
    T = log.period_s
    steps = np.diff(log.t)
    if np.abs(steps - T).max() > 0.01 * T:
        i = int(np.argmax(np.abs(steps - T)))
        raise QuadrigError(f"{log.source}: the samples are not evenly spaced (a step of "
                           f"{steps[i]:.6g} s at t = {log.t[i]:g} s; most are {T:.6g} s)")
    k = round(T / dt)
    if k < 1 or abs(k * dt - T) > 1e-3 * T:
        raise QuadrigError(f"{log.source}: the sample period {T:.6g} s is not a whole "
                           f"multiple of rig {rig.description.name}'s timestep {dt:g} s")
    if not (math.isfinite(horizon_s) and horizon_s > 0):
        raise QuadrigError(f"--horizon {horizon_s!r} must be a finite number > 0 [s]")
    n = round(horizon_s / T)
    if n < 4:
        raise QuadrigError(f"--horizon {horizon_s:g} s is under four samples of the log "
                           f"({T:g} s each)")
    lo = rig.model.actuator_ctrlrange[rig.actuator, 0]
    hi = rig.model.actuator_ctrlrange[rig.actuator, 1]
    inputs = np.clip(log.inputs, lo, hi)
    clipped = float(np.mean(inputs != log.inputs))
    order = _state_order(rig)
    angles = log.angles[:, order]
    starts, skipped = [], 0
    ranges = rig.params.ranges
    lead = round(lead_s / T)
    for i0 in range(0, len(log) - n - lead, n):
        seg = angles[i0:i0 + lead + n + 1]
        near_stop = any(r is not None and (seg[:, j].min() < r[0] + STOP_MARGIN_RAD
                                           or seg[:, j].max() > r[1] - STOP_MARGIN_RAD)
                        for j, r in enumerate(ranges))
        if near_stop:
            skipped += 1
            continue
        starts.append(i0)
    if not starts:
        raise QuadrigError(f"{log.source}: no segment of {n * T:g} s fits in the span "
                           f"{log.t[0]:g} to {log.t[-1]:g} s"
                           + (f" after the {lead * T:g} s its start state is estimated from"
                              if lead else "")
                           + (f" away from the stops ({skipped} touch them)" if skipped
                              else ""))
    start = np.array(starts)
    q0, v0 = initial_states(log, start, rig)
    n_all = lead + n
    ctrl = np.empty((len(start), n_all * k + 1, inputs.shape[1]))
    for s, i0 in enumerate(start):
        ctrl[s, :-1] = np.repeat(inputs[i0:i0 + n_all], k, axis=0)
        ctrl[s, -1] = inputs[i0 + n_all]
    measured = angles[start[:, None] + np.arange(1, n_all + 1)[None, :]]
    return Segments(log=log, n=n_all, k=k, dt=dt, start=start, q0=q0, v0=v0, ctrl=ctrl,
                    measured=measured, inputs=inputs, skipped_stops=skipped,
                    clipped_fraction=clipped, zero_fraction=float(np.mean(inputs == 0)),
                    lead=lead)


def projection_bases(model: mujoco.MjModel, rig: VoltageRig, n: int, k: int
                     ) -> list["_Complement"]:
    """For each angle (state order), ``Q`` (applied as ``Q.T @ r``, see
    :class:`_Complement`): an orthonormal basis of what no change
    of its initial angle and rate can explain at the samples 1..n of a segment (``k``
    physics steps each) -- the variable projection of the module doc. The sensitivities
    are ``model``'s own, linearized at the rig's keyframe (MuJoCo's ``mjd_transitionFD``;
    joint friction left out, it has no linear part), so a pendulum's stiffness or a
    damping bends them as it bends the segment."""
    m = copy.copy(model)
    m.dof_frictionloss[:] = 0.0
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, rig.key)
    mujoco.mj_forward(m, d)
    nx = 2 * m.nv + m.na
    A = np.zeros((nx, nx))
    mujoco.mjd_transitionFD(m, d, 1e-6, True, A, None, None, None)
    Ak = np.linalg.matrix_power(A, k)
    X = np.eye(nx)
    sens = np.empty((3, n, 2))
    for j in range(n):
        X = Ak @ X
        for a, dof in enumerate(rig.dof):
            sens[a, j] = X[dof, [dof, m.nv + dof]]
    return [_Complement(sens[a]) for a in range(3)]


class _Complement:
    """Apply ``Q^T`` for ``Q`` an orthonormal basis of the complement of the columns of ``S``
    (n, 2), without forming it: the two Householder reflections of ``S``'s QR factorization
    turn ``S`` into ``[R; 0]``; reflect ``r`` the same way and drop its first two entries."""

    def __init__(self, S: np.ndarray) -> None:
        h, self.tau = np.linalg.qr(S, mode="raw")  # h: the reflectors, row by row
        n = S.shape[0]
        self.v = np.zeros((2, n))
        for i in range(2):
            self.v[i, i] = 1.0
            self.v[i, i + 1:] = h[i, i + 1:]

    @property
    def T(self) -> "_Complement":  # Q.T @ r reads as in the math
        return self

    def __matmul__(self, r: np.ndarray) -> np.ndarray:
        for v, tau in zip(self.v, self.tau):
            r = r - tau * v * (v @ r)
        return r[2:]


def filter_states(segs: Segments, tau: float) -> np.ndarray:
    """(S, n_u) the motor-lag filter's state at each segment's start: the clipped logged
    commands through MuJoCo's exact first-order filter with time constant ``tau`` [s]
    (exact over a sample period, the command being held), starting settled."""
    from scipy.signal import lfilter

    T = segs.k * segs.dt
    a = math.exp(-T / tau) if tau > 0 else 0.0
    u = segs.inputs
    # act[0] = u[0], act[i] = a act[i - 1] + (1 - a) u[i - 1]
    act = u[0] + lfilter([0.0, 1.0 - a], [1.0, -a], u - u[0], axis=0)
    return act[segs.start]


# ------------------------------------------------------------------------ rotor-speed rigs

@dataclass(frozen=True)
class _RotorParams:
    """What the fit reads of a rotor-speed rig, in the names of a voltage rig's params."""

    joints: tuple[str, ...]
    damping: tuple[float, ...]
    frictionloss: tuple[float, ...]
    inertia: tuple[float, ...]
    ranges: list[tuple[float, float] | None]
    counts_per_rev: tuple[int, ...]
    motor_lag_s: float = 0.0


class RotorFitRig:
    """A rotor-speed rig (:class:`quadrig_mj.plant.model.Rig`, ``rig``) seen by the fit with a
    voltage rig's names: angle addresses in state order, the motors as its actuators, the
    keyframe, and :class:`_RotorParams` read back from the compiled model. Its segments are
    rolled out with the rotor law (:func:`rotor_rollout`)."""

    def __init__(self, desc: RigDescription, rig: Any) -> None:
        if rig.motor_lag:
            raise QuadrigError(f"rig {desc.name}: the fit does not model a rotor-speed rig's "
                               "motor lag")
        m = rig.model
        self.description, self.rig, self.model = desc, rig, m
        self.joint = np.array([rig.angle_joint[desc.joints[r]] for r in desc.state])
        self.qpos, self.dof = rig.angle_qpos, rig.angle_dof
        self.actuator = rig.motor
        self.key = _key_id(m, desc)
        lim = m.jnt_limited[self.joint]
        self.params = _RotorParams(
            joints=tuple(desc.joints[r] for r in desc.state),
            damping=tuple(float(x) for x in m.dof_damping[self.dof]),
            frictionloss=tuple(float(x) for x in m.dof_frictionloss[self.dof]),
            inertia=(rig.params.Ix_eff, rig.params.Iy_eff, rig.params.Iz_eff),
            ranges=[(float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])) if lim[i] else None
                    for i, j in enumerate(self.joint)],
            counts_per_rev=tuple(c for c, _ in encoders_in_state_order(desc)))


def _key_id(m: mujoco.MjModel, desc: RigDescription) -> int:
    k = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, desc.keyframe)
    if k < 0:
        raise QuadrigError(f"rig {desc.name}: no keyframe {desc.keyframe!r}")
    return k


def load_fit_rig(rig_ref: str | os.PathLike[str],
                 edit: Callable[[mujoco.MjSpec], None] | None = None) -> Any:
    """The rig folder ``rig_ref`` as the fit sees it: a :class:`VoltageRig`, or a
    :class:`RotorFitRig` of a rotor-speed rig."""
    desc = read_description(rig_ref)
    rig = load_rig_folder(rig_ref, edit=edit)
    return RotorFitRig(desc, rig) if desc.kind == ROTOR_SPEED else rig


def rotor_rollout(model: mujoco.MjModel, rig: RotorFitRig, segs: "Segments",
                  q0: np.ndarray, v0: np.ndarray, data: mujoco.MjData) -> np.ndarray:
    """(S, n k, n_state) the full-physics states of ``model`` over every segment from
    ``q0, v0`` (S, 3), stepped by the rotor law one logged sample at a time: the speed
    servos get the clipped logged command with the drag feed-forward of ``model``'s own d
    (:func:`quadrig_mj.plant.rotor.motor_ctrl`), then the compiled control-period kernel
    (:func:`quadrig_mj.sim.wholerun.physics_sample`: aero ctrl Omega^2 of the actual
    propeller speeds, then ``mj_step``, ``k`` times). The propellers start at the command of
    the sample before the segment (the servo follows a command within a physics step).
    Only the rows after each sample's last physics step are filled in (the others repeat
    them): that is all the fit reads."""
    from quadrig_mj.plant.model import Rig
    from quadrig_mj.plant.rotor import motor_ctrl
    from quadrig_mj.sim import wholerun

    r = Rig(model, rig.rig.path, rig.rig.xml)  # model's own b, d, kv, read back
    ff = r.params.d / r.params.kv
    iprop = np.ascontiguousarray(r.prop_dof, dtype=np.int64)
    iaero = np.ascontiguousarray(r.aero, dtype=np.int64)
    intact = np.ones(len(iaero))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(model, spec)
    out = np.empty((len(segs), segs.n * segs.k, nstate))
    row = np.empty(nstate)
    d = data
    for s, i0 in enumerate(segs.start):
        mujoco.mj_resetDataKeyframe(model, d, rig.key)
        d.qpos[rig.qpos] = q0[s]
        d.qvel[rig.dof] = v0[s]
        d.qvel[r.prop_dof] = segs.inputs[max(int(i0) - 1, 0)]
        d.time = float(segs.log.t[i0])
        servo = motor_ctrl(segs.inputs[i0:i0 + segs.n], ff)
        for j in range(segs.n):
            d.ctrl[r.motor] = servo[j]
            wholerun.physics_sample(model._address, d._address, d.qvel, d.ctrl, iprop, iaero,
                                    intact, segs.k)
            mujoco.mj_getState(model, d, row, spec)
            out[s, j * segs.k:(j + 1) * segs.k] = row
    return out


# ------------------------------------------------------------------------ rollouts

def _full_state(model: mujoco.MjModel, rig: VoltageRig, q: np.ndarray, v: np.ndarray,
                act: np.ndarray | None) -> np.ndarray:
    d = mujoco.MjData(model)
    d.qpos[rig.qpos] = q
    d.qvel[rig.dof] = v
    if act is not None and model.na:
        d.act[model.actuator_actadr[rig.actuator]] = act
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    out = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d, out, spec)
    return out


def _angles_at_samples(state: np.ndarray, segs: Segments, qpos_cols: np.ndarray
                       ) -> np.ndarray:
    """(n, 3) the rolled-out angles at the segment's log samples 1..n (state rows are
    after each physics step; column 0 is time)."""
    rows = np.arange(1, segs.n + 1) * segs.k - 1
    return state[rows][:, 1 + qpos_cols]


def _threads() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def rollout(model: mujoco.MjModel, rig: VoltageRig, segs: Segments, tau: float
            ) -> np.ndarray:
    """(S, n, 3) the angles simulated on ``model`` over every segment from its estimated
    initial state (motor-lag filter at ``tau``)."""
    import mujoco.rollout as mj_rollout

    rows = np.arange(1, segs.n + 1) * segs.k - 1
    if isinstance(rig, RotorFitRig):
        state = rotor_rollout(model, rig, segs, segs.q0, segs.v0, mujoco.MjData(model))
        return state[:, rows][:, :, 1 + rig.qpos]
    acts = filter_states(segs, tau) if model.na else None
    x0 = np.stack([_full_state(model, rig, segs.q0[s], segs.v0[s],
                               None if acts is None else acts[s]) for s in range(len(segs))])
    datas = [mujoco.MjData(model) for _ in range(_threads())]
    state, _ = mj_rollout.rollout(model, datas, x0, segs.ctrl[:, :-1])
    return state[:, rows][:, :, 1 + rig.qpos]


def refine_states(rig: VoltageRig, segs: Segments, tau: float, m: int, passes: int = 3
                  ) -> Segments:
    """``segs`` with each start state corrected by the rig itself: simulated from its
    estimate, the offset and drift of each angle's residual over the segment's first ``m``
    samples (least squares) are added to the initial angle and rate; ``passes`` times."""
    T = segs.k * segs.dt
    A = np.stack([np.ones(m), T * np.arange(1, m + 1)], axis=1)
    q0, v0 = segs.q0.copy(), segs.v0.copy()
    for _ in range(passes):
        sim = rollout(rig.model, rig, replace(segs, q0=q0, v0=v0), tau)
        r = (segs.measured[:, :m] - sim[:, :m]).transpose(1, 0, 2).reshape(m, -1)
        coef, *_ = np.linalg.lstsq(A, r, rcond=None)
        q0 = q0 + coef[0].reshape(len(segs), 3)
        v0 = v0 + coef[1].reshape(len(segs), 3)
    return replace(segs, q0=q0, v0=v0)


@dataclass(frozen=True)
class Prediction:
    """Prediction error of a rig on a log: each segment simulated for ``horizon_s`` from
    its measured (estimated) start state; ``error_rad`` (S, 3) the angle errors at the
    horizon (state order), ``rms_rad`` their RMS per angle and ``rms_all_rad`` over all."""

    horizon_s: float
    segments: int
    t0: float
    t1: float
    error_rad: np.ndarray
    angles: tuple[str, ...]

    @property
    def rms_rad(self) -> np.ndarray:
        return np.sqrt(np.mean(self.error_rad ** 2, axis=0))

    @property
    def rms_all_rad(self) -> float:
        return float(np.sqrt(np.mean(self.error_rad ** 2)))

    def line(self) -> str:
        per = ", ".join(f"{a} {math.degrees(v):.4g}" for a, v in zip(self.angles, self.rms_rad))
        return (f"RMS angle error after {self.horizon_s:g} s over {self.segments} segments "
                f"(t = {self.t0:g} to {self.t1:g} s): {math.degrees(self.rms_all_rad):.4g} deg "
                f"({per} deg)")


def predicted_segments(rig: VoltageRig, log: Log, horizon_s: float
                       ) -> tuple[Segments, np.ndarray]:
    """Segments of ``log`` with a lead of :data:`ESTIMATE_WINDOW_S`, each start state
    estimated from that past (:func:`refine_states`), and the rig's simulation of them
    (S, lead + n, 3): what :func:`predict` measures and the fit's figures show."""
    segs = make_segments(log, rig, horizon_s, lead_s=ESTIMATE_WINDOW_S)
    tau = rig.params.motor_lag_s
    segs = refine_states(rig, segs, tau, segs.lead)
    return segs, rollout(rig.model, rig, segs, tau)


def predict(rig: VoltageRig, log: Log, horizon_s: float = CHECK_HORIZON_S) -> Prediction:
    """The prediction error of ``rig`` on ``log`` (``quadrig fit --check``).

    Each segment's start state is estimated from the past only: the rig is simulated over
    the :data:`ESTIMATE_WINDOW_S` before the start from a cubic's estimate there, and the
    offset and drift of each angle's residual over that past (least squares) correct the
    initial angle and rate; three passes. Then the rig predicts ``horizon_s`` ahead.
    """
    segs, sim = predicted_segments(rig, log, horizon_s)
    err = sim[:, -1] - segs.measured[:, -1]
    t = log.t
    return Prediction(horizon_s=segs.horizon_s, segments=len(segs), t0=float(t[0]),
                      t1=float(t[-1]), error_rad=err, angles=rig.description.state)


# ------------------------------------------------------------------------ the fit

@dataclass
class Estimate:
    """One fitted parameter (physical units): value, nominal (the unfitted rig's),
    half-width of its confidence interval (``inf``: not identifiable from the log)."""

    label: str
    key: str
    unit: str
    value: float
    nominal: float
    start: float
    half_width: float
    at_bound: bool


@dataclass
class FitResult:
    """What :func:`fit` found (``docs/fit.md``)."""

    rig: VoltageRig  # the fitted rig, compiled through the loader
    nominal_rig: VoltageRig
    spec: mujoco.MjSpec  # the fitted MjSpec (written as the fitted rig's MJCF)
    estimates: list[Estimate]
    correlation: np.ndarray
    keys: tuple[str, ...]
    segments: Segments
    residual_rms_before_rad: float
    residual_rms_after_rad: float
    iterations: int
    evaluations: int
    #: The figures' segments (a lead of ESTIMATE_WINDOW_S each) and their simulations
    #: (S, lead + n, 3) by the unfitted and the fitted rig (:func:`predicted_segments`).
    sim_before: np.ndarray
    sim_after: np.ndarray
    plot_segments: Segments | None = None
    trace: str = ""
    #: sysid's white-noise interval half-widths (physical units, estimate order), for
    #: comparison with the segment-robust ones used; the projected residual's RMS [rad].
    white_half_widths: np.ndarray | None = None
    projected_rms_rad: float = 0.0
    predictions: dict[str, tuple[Prediction, Prediction]] = field(default_factory=dict)


def _edit_all(params_phys: dict[str, np.ndarray], rig: VoltageRig
              ) -> Callable[[mujoco.MjSpec], None]:
    def edit(spec: mujoco.MjSpec) -> None:
        for key, v in params_phys.items():
            CATALOGUE[key].apply(spec, rig, v)
    return edit


def fit(rig_ref: str | os.PathLike[str], log: Log, keys: Sequence[str] = DEFAULT_PARAMS,
        horizon_s: float = FIT_HORIZON_S, max_iter: int = 50,
        holdout: dict[str, Log] | None = None, rounds: int = 2,
        _states: tuple[np.ndarray, np.ndarray] | None = None,
        _from: dict[str, np.ndarray] | None = None) -> FitResult:
    """Fit the parameters ``keys`` of rig ``rig_ref`` to ``log`` (each key a parameter of
    the rig's input kind, :attr:`FreeParam.kinds`).

    ``holdout``: further logs (by label) on which the prediction error before and after
    is measured as well (:attr:`FitResult.predictions`; ``"fit span"`` is always there).
    ``rounds``: after a round, each segment's start state is re-estimated with the rig of
    that round (:func:`refine_states` over the whole segment) and the next round fits
    from those: the projection then has only a small initial-state error to remove.
    """
    if rounds > 1:
        first = fit(rig_ref, log, keys, horizon_s, max_iter, None, rounds - 1, _states)
        s0 = make_segments(log, first.nominal_rig, horizon_s)
        if _states is not None:
            s0 = replace(s0, q0=_states[0], v0=_states[1])
        s1 = refine_states(first.rig, s0, first.rig.params.motor_lag_s, s0.n)
        values: dict[str, list[float]] = {}
        for e in first.estimates:
            values.setdefault(e.key, []).append(e.value)
        return fit(rig_ref, log, keys, horizon_s, max_iter, holdout, 1, (s1.q0, s1.v0),
                   {k: np.array(v) for k, v in values.items()})
    sysid = require_sysid()
    desc = read_description(rig_ref)
    rig0 = load_fit_rig(rig_ref)
    keys = tuple(keys)
    for k in keys:
        if desc.kind not in CATALOGUE[k].kinds:
            raise QuadrigError(f"quadrig fit: {k!r} is not a parameter of rig {desc.name} "
                               f"(a {desc.kind} rig)")
    free = [CATALOGUE[k] for k in keys]
    rotor = isinstance(rig0, RotorFitRig)
    segs = make_segments(log, rig0, horizon_s)
    if _states is not None:
        segs = replace(segs, q0=_states[0], v0=_states[1])

    # Starting values and the sysid parameters (in units of ref).
    start = {p.key: (p.start(rig0) if p.start else p.nominal(rig0)) for p in free}
    if _from is not None:  # a later round: from the earlier round's values, kept in bounds
        for p in free:
            lo, hi = p.bounds(rig0)
            start[p.key] = np.clip(_from[p.key], lo, hi)
    pdict = sysid.ParameterDict()
    for p in free:
        ref = p.ref(rig0)
        lo, hi = p.bounds(rig0)
        pdict.add(sysid.Parameter(
            p.key, nominal=start[p.key] / ref, min_value=lo / ref, max_value=hi / ref,
            modifier=lambda spec, par, p=p, ref=ref: p.apply(spec, rig0, par.value * ref)))

    # The spec the candidates edit: the rig's, with the lag's structure when it is free.
    base = mujoco.MjSpec.from_file(str(desc.mjcf))
    _edit_all(start, rig0)(base)
    model0 = base.compile()
    lag_fixed = rig0.params.motor_lag_s

    def tau_of(par: Any) -> float:
        return float(par["lag"].value[0] * 0.01) if "lag" in keys else lag_fixed

    names = {"angles": (sysid.SignalType.CustomObs, np.arange(3))}
    t_sim = segs.log.t[segs.start][:, None] + segs.dt * np.arange(segs.n * segs.k + 1)[None]
    acts0 = filter_states(segs, tau_of(pdict)) if model0.na else None
    initial = [_full_state(model0, rig0, segs.q0[s], segs.v0[s],
                           None if acts0 is None else acts0[s]) for s in range(len(segs))]
    ctrl = segs.ctrl
    if model0.nu != ctrl.shape[2]:  # a rotor-speed rig: its aero actuators (rotor_rollout)
        ctrl = np.zeros(ctrl.shape[:2] + (model0.nu,))
        ctrl[:, :, rig0.actuator] = segs.ctrl
    ms = sysid.ModelSequences(
        desc.name, base, [f"segment {s}" for s in range(len(segs))], initial,
        [sysid.TimeSeries(t_sim[s], ctrl[s]) for s in range(len(segs))],
        [sysid.TimeSeries(segs.times[s], segs.measured[s], names) for s in range(len(segs))],
        allow_missing_sensors=True)
    cols = rig0.qpos
    bases: dict[int, Any] = {}  # per candidate model (cleared for each evaluation)

    def custom_rollout(*, models: Sequence[mujoco.MjModel], datas: Any, control_signal: Any,
                       initial_states: Sequence[np.ndarray], param_dicts: Sequence[Any],
                       **mappings: Any) -> Any:
        n_chunks = len(segs)
        if rotor:  # the rotor law, per logged sample (rotor_rollout), each candidate's model
            from mujoco.sysid._src.trajectory import arrays2traj, timeseries2array

            control, control_times = timeseries2array(control_signal)
            x0 = np.stack([np.asarray(s) for s in initial_states])
            state = np.concatenate([rotor_rollout(
                models[c * n_chunks], rig0, segs, x0[c * n_chunks:(c + 1) * n_chunks,
                                                     1 + rig0.qpos],
                x0[c * n_chunks:(c + 1) * n_chunks, 1 + models[0].nq + rig0.dof], datas[0])
                for c in range(len(param_dicts))])
            sensordata = np.zeros(state.shape[:2] + (models[0].nsensordata,))
            return arrays2traj(models, x0, control, control_times, state, sensordata,
                               mappings["rollout_signal_mapping"],
                               mappings["rollout_state_mapping"], mappings["ctrl_mapping"])
        states = [np.array(s) for s in initial_states]
        if models[0].na:
            for c, pd in enumerate(param_dicts):
                acts = filter_states(segs, tau_of(pd))
                for s in range(n_chunks):
                    m = models[c * n_chunks + s]
                    adr = 1 + m.nq + m.nv + m.actuator_actadr[rig0.actuator]
                    states[c * n_chunks + s][adr] = acts[s]
        return sysid.sysid_rollout(models=models, datas=datas, control_signal=control_signal,
                                   initial_states=states, **mappings)

    def modify_residual(params: Any, pred: Any, measured: Any, model: Any,
                        return_pred_all: bool, state: np.ndarray, **_: Any) -> Any:
        if id(model) not in bases:
            bases[id(model)] = projection_bases(model, rig0, segs.n, segs.k)
        Q = bases[id(model)]
        sim = state[np.arange(1, segs.n + 1) * segs.k - 1][:, 1 + cols]
        r = measured.data - sim
        res = np.concatenate([Q[a].T @ r[:, a] for a in range(3)])
        return res, sysid.TimeSeries(measured.times, sim, measured.signal_mapping), measured

    # Priors (the inertias): a parameter with a prior is fitted in units of its prior
    # width (ref), so its prior row is (x - x_nominal) times the measurement noise -- taken
    # as the encoders' quantization noise, step / sqrt(12) -- a MAP estimate.
    noise = min(2 * math.pi / c for c in rig0.params.counts_per_rev) / math.sqrt(12)
    prior_rows = [i for i, p in enumerate(free) if p.prior is not None]
    offsets = np.cumsum([0] + [p.size for p in free])
    # a prior is about the unfitted rig's value, whatever a round starts from
    x_prior = np.concatenate([p.nominal(rig0) / p.ref(rig0) for p in free])
    datas = [mujoco.MjData(model0) for _ in range(_threads())]
    evaluations = [0]

    def residual_vec(x: np.ndarray) -> np.ndarray:
        x2 = x.reshape(len(x), -1)
        evaluations[0] += x2.shape[1]
        bases.clear()
        res, _, _ = sysid.model_residual(
            x2, pdict, lambda par: sysid.apply_param_modifiers(par, base),
            ms.measured_rollout, modify_residual=modify_residual,
            custom_rollout=custom_rollout, n_threads=len(datas), resample_true=False)
        # model_residual stacks (candidate, segment) rows; one column per candidate
        # (residual, candidate x segment) -> (segment x residual, candidate)
        r = np.asarray(res).T.reshape(x2.shape[1], -1).T
        extra = []
        for i in prior_rows:
            sl = slice(offsets[i], offsets[i + 1])
            extra.append((x2[sl] - x_prior[sl, None]) * noise)
        r = np.concatenate([r] + extra, axis=0) if extra else r
        return r if x.ndim > 1 else r[:, 0]

    def residual_fn(x: np.ndarray, params: Any) -> Any:
        return [residual_vec(x)], None, None

    import io

    trace = io.StringIO()  # the optimizer's iteration log (it prints unless given a file)
    opt, res = sysid.optimize(pdict, residual_fn, optimizer="mujoco", verbose=False,
                              max_iters=max_iter, output=trace)
    x_opt = opt.as_vector()
    r_opt = residual_vec(x_opt)
    lo, hi = pdict.get_bounds()
    from mujoco import minimize

    J, _ = minimize.jacobian_fd(residual_vec, x_opt.reshape(-1, 1), r_opt.reshape(-1, 1),
                                np.finfo(float).eps ** 0.5, 0,
                                [lo.reshape(-1, 1), hi.reshape(-1, 1)])
    # sysid's interval takes the residual as white noise. Quantized angles of a slow motion
    # are not (a sawtooth), and the controller feeds them back, so the intervals used are
    # the segment-robust ("sandwich", clustered by segment) ones: no assumption on the
    # noise within a segment, segments independent. Never narrower than sysid's.
    _, white = sysid.calculate_intervals([r_opt], J, alpha=1 - CONFIDENCE)
    n_seg = len(segs) * (segs.n - 2) * 3
    Sigma, half = _cluster_intervals(J, r_opt, len(segs), n_seg, CONFIDENCE)
    half = np.where(np.isfinite(white), np.maximum(half, white), np.inf)
    sd = np.sqrt(np.clip(np.diag(Sigma), 0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = Sigma / np.outer(sd, sd)

    fitted_phys: dict[str, np.ndarray] = {}
    estimates: list[Estimate] = []
    for i, p in enumerate(free):
        sl = slice(offsets[i], offsets[i + 1])
        ref = p.ref(rig0)
        v = x_opt[sl] * ref
        fitted_phys[p.key] = v
        nom = p.nominal(rig0)
        for j, label in enumerate(p.labels(rig0)):
            xi = offsets[i] + j
            span = hi[xi] - lo[xi]
            estimates.append(Estimate(
                label=label, key=p.key, unit=p.unit, value=float(v[j]), nominal=float(nom[j]),
                start=float(start[p.key][j]), half_width=float(half[xi] * ref[j]),
                at_bound=bool(min(x_opt[xi] - lo[xi], hi[xi] - x_opt[xi]) <= 1e-6 * span)))

    captured: list[mujoco.MjSpec] = []

    def edit(spec: mujoco.MjSpec) -> None:
        _edit_all(fitted_phys, rig0)(spec)
        captured.append(spec)

    fitted = load_fit_rig(rig_ref, edit=edit)
    # The figures: segments of the fit's length, each predicted from its past (--check's
    # method), by the unfitted and the fitted rig.
    plot_segs, sim_before = predicted_segments(rig0, log, horizon_s)
    _, sim_after = predicted_segments(fitted, log, horizon_s)
    out = FitResult(
        rig=fitted, nominal_rig=rig0, spec=captured[-1], estimates=estimates,
        correlation=corr, keys=keys, segments=segs,
        residual_rms_before_rad=_rms((plot_segs.measured - sim_before)[:, plot_segs.lead:]),
        residual_rms_after_rad=_rms((plot_segs.measured - sim_after)[:, plot_segs.lead:]),
        plot_segments=plot_segs,
        iterations=len(res.extras.get("objective", [])), evaluations=evaluations[0],
        trace=trace.getvalue(), sim_before=sim_before, sim_after=sim_after,
        white_half_widths=white * np.concatenate([p.ref(rig0) for p in free]),
        projected_rms_rad=_rms(r_opt[:n_seg]))
    out.predictions["fit span"] = (predict(rig0, log), predict(fitted, log))
    for label, other in (holdout or {}).items():
        out.predictions[label] = (predict(rig0, other), predict(fitted, other))
    return out


def _cluster_intervals(J: np.ndarray, r: np.ndarray, n_clusters: int, n_data: int,
                       confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Covariance and interval half-widths of a least-squares fit from the Jacobian ``J``
    and residual ``r`` at the optimum, clustered: rows ``[:n_data]`` are ``n_clusters``
    equal blocks (segments) with any correlation inside a block; further rows (priors)
    count with the residual's variance. Student t with ``n_clusters - p`` degrees."""
    import scipy.special

    p = J.shape[1]
    bread = np.linalg.pinv(J.T @ J)
    L = n_data // n_clusters
    Jd = J[:n_data].reshape(n_clusters, L, p)
    rd = r[:n_data].reshape(n_clusters, L)
    g = np.einsum("slp,sl->sp", Jd, rd)
    s2 = float(rd.ravel() @ rd.ravel()) / max(1, n_data - p)
    Jp = J[n_data:]
    meat = g.T @ g + s2 * (Jp.T @ Jp)
    dof = max(1, n_clusters - p)
    cov = bread @ meat @ bread * (n_clusters / dof)
    t = float(scipy.special.stdtrit(dof, 1 - (1 - confidence) / 2))
    return cov, t * np.sqrt(np.clip(np.diag(cov), 0, None))


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def rig_path_text(rig_ref: str | os.PathLike[str]) -> str:
    """How to name a rig in the report: a built-in's name, else its folder."""
    s = os.fspath(rig_ref)
    return s if not Path(s).exists() else str(Path(s))
