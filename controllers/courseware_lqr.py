r"""The Quanser 3 DOF Hover courseware's LQR design, on a voltage rig's own linear model.

The design (Quanser's ``setup_hover``): the linear model of
:func:`quadrig_mj.plant.voltage.linear_model` built from the rig's read-back parameters
(at the Hover's defaults the courseware model), state ``x = (yaw, pitch, roll, their
rates)`` [rad, rad/s], input the four motor voltages [V] about the bias, and the weights

    Q = diag(500, 350, 350, 0, 20, 20),   R = 0.01 I_4,

``u = -K x`` with ``K = R^-1 B^T P`` and ``P`` the stabilizing solution of the continuous
algebraic Riccati equation (:func:`quadrig_controllers.lqr.lqr`). On the Hover the
closed-loop poles are -26.45 (twice), -4.24 (twice) and -2.70 +- 2.70j
(``tests/test_hover.py``, cross-checked with python-control).

The runtime controller :class:`CoursewareLQRController` (registered as
``courseware-lqr``) runs the design on a voltage rig: each sample the reference angles are
rate-limited (``rate_limit_deg_s``) and passed through a second-order low-pass filter
(natural frequency ``filter_hz``, damping ``filter_damping``), and

    u = clip(bias_v - K (x - (r_f, r_f_dot)), clip_lo_v, clip_hi_v)        [V]

with ``r_f`` the filtered reference and ``r_f_dot`` its rate. The law is one compiled row
kernel (:func:`courseware_row`). Its defaults are neutral (the courseware's weights, no
bias beyond the rig's operating voltage (``rig.toml`` ``model.collective_v``, 2 V on the
Hover), no rate limit, no filter, the rig's own ``ctrlrange``); the Quanser settings
(60 deg/s, 20 Hz with damping 0.6, [0, 24] V) are the Hover's gain set
(``models/hover/gains/robust.toml``). It imports no MuJoCo: it sees the rig only through
:class:`~quadrig_mj.plant.voltage.VoltageRigParams`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np

from quadrig_mj import jit  # noqa: F401  (kernel cache directory, compile notice)
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.voltage import VOLTAGE, VoltageRigParams, linear_model

from ._config import checked
from .base import BatchCommand, Controller, batch_inputs, batch_ref
from .lqr import lqr

__all__ = ["COURSEWARE_Q", "COURSEWARE_R", "STATE_ROLES", "CoursewareLQRController",
           "LQRDesign", "courseware_lqr", "courseware_row"]

#: The courseware's state weights on (yaw, pitch, roll, yaw rate, pitch rate, roll rate).
COURSEWARE_Q = (500.0, 350.0, 350.0, 0.0, 20.0, 20.0)
#: The courseware's input weight: R = r I [1/V^2].
COURSEWARE_R = 0.01
#: The state order the weights are written in.
STATE_ROLES = ("yaw", "pitch", "roll")


@dataclass(frozen=True)
class LQRDesign:
    """An LQR design: ``u = -K x``; ``A, B`` the model it was made on, ``poles`` the
    eigenvalues of ``A - B K`` sorted by real part, then imaginary part."""

    K: np.ndarray  # (n_u, 6) [V per rad, V per rad/s]
    P: np.ndarray  # (6, 6) Riccati solution
    A: np.ndarray
    B: np.ndarray
    poles: np.ndarray


def courseware_lqr(params: VoltageRigParams, q: tuple[float, ...] = COURSEWARE_Q,
                   r: float = COURSEWARE_R) -> LQRDesign:
    """The courseware LQR (module doc) on the rig ``params``, weights ``q`` (6) and ``r``.

    Raises :class:`QuadrigError` for a rig whose state order is not (yaw, pitch, roll),
    for weights that are not finite with ``q >= 0`` and ``r > 0``, and when the Riccati
    equation has no stabilizing solution.
    """
    if tuple(params.angles) != STATE_ROLES:
        raise QuadrigError(f"courseware LQR: rig {params.name} has the state order "
                           f"{', '.join(params.angles)}; the weights are on "
                           f"{', '.join(STATE_ROLES)}")
    q = tuple(q)
    if len(q) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
                              for v in q):
        raise QuadrigError(f"courseware LQR: q = {list(q)} must be 6 finite weights >= 0")
    if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
        raise QuadrigError(f"courseware LQR: r = {r!r} must be finite and > 0")
    A, B = linear_model(params)
    K, P = lqr(A, B, np.diag(q), r * np.eye(B.shape[1]))
    ev = np.linalg.eigvals(A - B @ K)
    poles = ev[np.lexsort((ev.imag, ev.real))]
    return LQRDesign(K=K, P=P, A=A, B=B, poles=poles)


@numba.njit(cache=True)
def courseware_row(K: np.ndarray, x: np.ndarray, r: np.ndarray, dt: float, rate_max: float,
                   wn: float, zeta: float, bias: float, lo: float, hi: float,
                   shape: np.ndarray, u: np.ndarray) -> bool:
    """One run's step (module doc). ``shape`` (9,) is the reference shaper's state, updated
    in place: the rate-limited angles (3), the filtered angles (3) and their rates (3).
    Over ``dt`` [s] the limited angles move toward ``r`` (3,) [rad] by at most
    ``rate_max dt`` (``rate_max`` = inf: no limit), then the filter ``f'' = wn^2 (l - f) -
    2 zeta wn f'`` takes one semi-implicit Euler step (``wn`` = 0: no filter, ``f = l``,
    ``f' = 0``). Writes ``u = clip(bias - K (x - (f, f')), lo, hi)`` (4,) [V]; returns
    whether the clip cut it (a NaN command counts as cut)."""
    for j in range(3):
        d = r[j] - shape[j]
        step = rate_max * dt
        if d > step:
            d = step
        elif d < -step:
            d = -step
        shape[j] += d
        if wn > 0.0:
            acc = wn * wn * (shape[j] - shape[3 + j]) - 2.0 * zeta * wn * shape[6 + j]
            shape[6 + j] += dt * acc
            shape[3 + j] += dt * shape[6 + j]
        else:
            shape[3 + j] = shape[j]
            shape[6 + j] = 0.0
    cut = False
    for i in range(K.shape[0]):
        acc = 0.0
        for j in range(3):
            acc += K[i, j] * (x[j] - shape[3 + j]) + K[i, 3 + j] * (x[3 + j] - shape[6 + j])
        wish = bias - acc
        v = wish
        if v < lo:
            v = lo
        if v > hi:
            v = hi
        if not v == wish:
            cut = True
        u[i] = v
    return cut


@numba.njit(cache=True)
def courseware_rows(K: np.ndarray, x: np.ndarray, r: np.ndarray, dt: float, rate_max: float,
                    wn: float, zeta: float, bias: float, lo: float, hi: float,
                    shape: np.ndarray, u: np.ndarray, cut: np.ndarray) -> None:
    """:func:`courseware_row` for every row of ``x`` (N, 6)."""
    for i in range(x.shape[0]):
        cut[i] = courseware_row(K, x[i], r[i], dt, rate_max, wn, zeta, bias, lo, hi, shape[i],
                                u[i])


class CoursewareLQRController(Controller):
    """The Quanser 3 DOF Hover courseware's LQR on a voltage rig (module doc).

    Input: the rig's state (yaw, pitch, roll, rates) [rad, rad/s] and reference; output
    (``BatchCommand.omega``) the motor voltages (N, 4) [V] in the rig's actuator order.
    Config: ``q`` (6 weights), ``r``, ``bias_v`` [V] (``"rig"``: ``rig.toml``
    ``model.collective_v``), ``rate_limit_deg_s`` (0: none),
    ``filter_hz`` (0: none), ``filter_damping``, ``clip_lo_v``/``clip_hi_v`` [V] (``"rig"``:
    the actuators' ctrlrange). ``info``: ``ref_f_yaw, ref_f_pitch, ref_f_roll`` [rad], the
    shaped reference the law tracks.
    """

    name = "courseware-lqr"
    input_kind: ClassVar[str] = VOLTAGE
    defaults: ClassVar[Mapping[str, Any]] = {
        "q": list(COURSEWARE_Q), "r": COURSEWARE_R, "bias_v": "rig", "rate_limit_deg_s": 0.0,
        "filter_hz": 0.0, "filter_damping": 1.0, "clip_lo_v": "rig", "clip_hi_v": "rig",
    }

    def __init__(self, model: VoltageRigParams, config: Mapping[str, Any] | None = None) -> None:
        if not isinstance(model, VoltageRigParams):
            raise QuadrigError(f"controller {self.name} runs on a {VOLTAGE} rig (its model is "
                               f"a VoltageRigParams), not on {type(model).__name__}")
        super().__init__(model, config)
        c = dict(self.config)
        q, lo, hi = c.pop("q"), c.pop("clip_lo_v"), c.pop("clip_hi_v")
        bias = c.pop("bias_v")
        plain = {k: v for k, v in self.defaults.items() if k in c}
        c = checked(self.name, plain, c, zero_ok=("rate_limit_deg_s", "filter_hz"))
        if bias == "rig":
            bias = model.collective_v
        if isinstance(bias, bool) or not isinstance(bias, (int, float)) \
                or not math.isfinite(bias):
            raise QuadrigError(f"controller {self.name}: bias_v = {bias!r} must be a finite "
                               "number or 'rig'")
        if not (isinstance(q, (list, tuple)) and len(q) == 6):
            raise QuadrigError(f"controller {self.name}: q = {q!r} must be 6 weights")
        lim = []
        for key, v, rig_v in (("clip_lo_v", lo, model.v_min), ("clip_hi_v", hi, model.v_max)):
            if v == "rig":
                v = rig_v
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise QuadrigError(f"controller {self.name}: {key} = {v!r} must be a finite "
                                   "number or 'rig'")
            lim.append(float(v))
        if not lim[0] < lim[1]:
            raise QuadrigError(f"controller {self.name}: clip_lo_v = {lim[0]} must be below "
                               f"clip_hi_v = {lim[1]}")
        self.config = {**c, "q": list(q), "bias_v": bias, "clip_lo_v": lo, "clip_hi_v": hi}
        self.design = courseware_lqr(model, tuple(q), c["r"])
        self.K = np.ascontiguousarray(self.design.K)
        self.bias = float(bias)
        self.lo, self.hi = lim
        rl = c["rate_limit_deg_s"]
        self.rate_max = math.radians(rl) if rl > 0 else math.inf
        self.wn = 2.0 * math.pi * c["filter_hz"]
        self.zeta = c["filter_damping"]
        CoursewareLQRController.reset(self, 1)

    def reset(self, n: int = 1) -> None:
        """Prepare ``n`` runs: the reference shapers start at rest at zero."""
        super().reset(n)
        self.shape = np.zeros((self.n, 9))
        self.t_prev: float | None = None

    def update(self, t: float, x: np.ndarray, omega: np.ndarray,
               ref: np.ndarray | None = None) -> BatchCommand:
        """Voltages (N, 4) [V] for the states ``x`` (N, 6) and the reference ``ref``."""
        x, omega = batch_inputs(x, omega)
        n = len(x)
        if n != self.n:
            raise ValueError(f"controller {self.name}: {n} rows but reset({self.n})")
        ref = batch_ref(ref, n)
        r = np.zeros((n, 3)) if ref is None else np.ascontiguousarray(ref[:, :3])
        dt = 0.0 if self.t_prev is None else float(t - self.t_prev)
        self.t_prev = float(t)
        u, cut = np.empty((n, self.K.shape[0])), np.empty(n, dtype=bool)
        courseware_rows(self.K, np.ascontiguousarray(x), r, dt, self.rate_max, self.wn,
                        self.zeta, self.bias, self.lo, self.hi, self.shape, u, cut)
        info = {f"ref_f_{a}": self.shape[:, 3 + j].copy()
                for j, a in enumerate(self.model.angles)}
        return BatchCommand(omega=u, saturated=cut, info=info)
