"""LQR with gain scheduling (seed section 2.4.2): re-linearize and re-solve the CARE every step.

Each control step linearizes the seed's model about the current state and the *measured*
rotor speeds (eqs. 2.5-2.6 of :func:`quadrig_mj.plant.analytic.seed_linearization`, corrected
conventions, evaluated fast by :class:`AffineLinearization`) and solves the Riccati equation of that ``(A(t), B(t))`` with the weights of
:class:`~quadrig_controllers.lqr.LQRController`. The control law is the seed's
``u = -K(t) x`` with ``u = Delta Omega`` about the hover speed ``Omega_ss`` (not about the
current operating point): the regulation target is hover, ``x`` is the deviation from it,
and only the gain follows the state (a frozen-time, state-dependent Riccati design). Taking
``u`` about the measured speeds instead would feed the command back into itself every step,
i.e. add an integrator of gain 1/period, which no linearization accounts for.

Solving the CARE fast: the previous step's ``P`` is an excellent guess because the state
moves little in one control period. One Newton-Kleinman step from it,

.. math::

    K_0 = R^{-1} B^T P_{prev}, \\quad
    (A - B K_0)^T P + P (A - B K_0) = -(Q + K_0^T R K_0), \\quad K_1 = R^{-1} B^T P,

costs a single Lyapunov solve (done as a 21x21 linear system on the unique entries of the
symmetric 6x6 ``P``; faster here than ``scipy.linalg.solve_continuous_lyapunov``, see
``scripts/bench_control.py``). Newton's residual is known for free: exactly
``Ric(P) = -(K_1 - K_0)^T R (K_1 - K_0)``, so ``r ||K_1 - K_0||_F^2`` bounds ``||Ric(P)||_F``.
Steps repeat until that bound is below ``riccati_tol * ||Q||_F`` or ``newton_max_iter``
is reached. Safety: with ``Q > 0`` a Lyapunov solution ``P > 0`` proves ``A - B K_0``
Hurwitz, so a failed Cholesky factorization (or a non-finite or singular solve) means the
iterate is not stabilizing; then -- and when Newton has not converged -- the step falls
back to ``scipy.linalg.solve_continuous_are`` (and if even that fails, keeps the previous
gain). ``info`` counts the fallbacks.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from quadrig_mj.plant.analytic import LumpedParams, seed_linearization
from quadrig_mj.errors import QuadrigError

from .base import Command
from .lqr import LQRController

#: ``info['fallback']`` codes.
NO_FALLBACK, CARE_FALLBACK, KEPT_PREVIOUS = 0, 1, 2


class AffineLinearization:
    """:func:`~quadrig_mj.plant.analytic.seed_linearization` evaluated as one matrix product.

    Eqs. 2.5-2.6 are affine in ``z = (phi_dot, theta_dot, psi_dot, Omega_1..Omega_4)`` (and
    independent of the angles), so ``[A | B] = C_0 + sum_j z_j C_j``. The ``C_j`` are sampled
    from ``seed_linearization`` itself at construction, and an off-grid probe checks that the
    affine form reproduces it (raises ``QuadrigError`` otherwise).
    """

    def __init__(self, model: LumpedParams) -> None:
        self.model = model

        def ab(z: np.ndarray) -> np.ndarray:
            x = np.concatenate([[0.3, -0.2, 0.1], z[:3]])  # angles must not matter
            A, B = seed_linearization(model, x, z[3:])
            return np.hstack([A, B]).ravel()

        c0 = ab(np.zeros(7))
        self.G = np.column_stack([c0] + [ab(e) - c0 for e in np.eye(7)])  # (60, 8)
        probe = np.array([0.7, -1.3, 2.1, 150.0, 260.0, 90.0, 310.0])
        x = np.concatenate([[-0.4, 0.25, 1.0], probe[:3]])
        want = np.hstack(seed_linearization(model, x, probe[3:]))
        got = self(x, probe[3:])
        if not np.allclose(np.hstack(got), want, rtol=1e-12, atol=1e-12 * np.abs(want).max()):
            raise QuadrigError("gain-scheduled: seed_linearization is not affine in the rates "
                               "and rotor speeds; the fast evaluation does not apply")

    def __call__(self, x: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A (6x6), B (6x4) at frame state ``x`` and rotor speeds ``omega``."""
        z = np.empty(8)
        z[0] = 1.0
        z[1:4] = x[3:6]
        z[4:] = omega
        AB = (self.G @ z).reshape(6, 10)
        return AB[:, :6], AB[:, 6:]


@functools.cache
def _lyapunov_map(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear map vec(Acl) -> matrix of P -> upper(Acl^T P + P Acl) on the unique entries.

    Returns ``(T, upper, full)``: ``M = (T @ Acl.ravel()).reshape(m, m)`` with
    ``m = n (n + 1) / 2``, ``upper`` the flat indices of the upper triangle and ``full`` the
    unique-entry index of each of the n^2 entries of P.
    """
    iu = np.triu_indices(n)
    m = len(iu[0])
    T = np.zeros((m, m, n * n))
    for e in range(n * n):
        E = np.zeros((n, n))
        E.flat[e] = 1.0
        for c in range(m):
            P = np.zeros((n, n))
            P[iu[0][c], iu[1][c]] = P[iu[1][c], iu[0][c]] = 1.0
            T[:, c, e] = (E.T @ P + P @ E)[iu]
    full = np.zeros((n, n), dtype=int)
    full[iu] = np.arange(m)
    full.T[iu] = np.arange(m)
    return T.reshape(m * m, n * n), np.ravel_multi_index(iu, (n, n)), full.ravel()


def solve_lyapunov_sym(Acl: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, int]:
    """Symmetric ``P`` with ``Acl^T P + P Acl + W = 0`` (W symmetric); returns ``(P, info)``.

    Solved as a linear system on the n(n+1)/2 unique entries (LAPACK ``gesv``); ``info``
    is LAPACK's (0 = success, > 0 = singular, i.e. Acl has eigenvalues summing to zero).
    """
    n = Acl.shape[0]
    T, upper, full = _lyapunov_map(n)
    m = len(upper)
    M = (T @ Acl.ravel()).reshape(m, m)
    _, _, p, info = lapack.dgesv(M, -W.take(upper), overwrite_a=True, overwrite_b=True)
    return p.take(full).reshape(n, n), int(info)


class GainScheduledController(LQRController):
    """LQR re-solved every step about the current state (see module doc).

    ``info`` (besides :class:`LQRController`'s): ``gain_norm`` (||K||_F), ``riccati_iterations``
    (Newton steps this control step), ``riccati_residual`` (bound on ||Ric(P)||_F / ||Q||_F),
    ``fallback`` (0 none, 1 full CARE solve, 2 previous gain kept) and ``fallbacks`` (count
    since reset). ``force_full_solve`` makes every step a full CARE solve (benchmark baseline).
    """

    name = "gain-scheduled"
    defaults: ClassVar[Mapping[str, Any]] = {
        **LQRController.defaults,
        "riccati_tol": 1.0e-8, "newton_max_iter": 3.0, "force_full_solve": False,
    }
    integer_keys: ClassVar[tuple[str, ...]] = ("newton_max_iter",)
    tunable: ClassVar[dict[str, tuple[float, float, str]]] = dict(LQRController.tunable)

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(model, config)
        c = self.config
        self.r = c["r"]
        self.q_norm = float(np.linalg.norm(self.Q))
        self.tol = c["riccati_tol"] * self.q_norm
        self.max_iter = int(c["newton_max_iter"])
        self.force_full = c["force_full_solve"]
        self.linearize = AffineLinearization(model)
        self.reset()

    def reset(self) -> None:
        self.P = self.P_hover.copy()
        self.K = self.K_hover.copy()
        self.fallbacks = 0

    @property
    def gain(self) -> np.ndarray:
        return self.K

    def _newton(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray | None, np.ndarray,
                                                             int, float]:
        """Warm-started Newton-Kleinman; ``(P or None if it failed, K, iterations, res)``."""
        r, Q = self.r, self.Q
        Bt_r = B.T * (1.0 / r)
        K = Bt_r @ self.P
        res = math.inf
        for it in range(1, self.max_iter + 1):
            W = Q + r * (K.T @ K)
            P, info = solve_lyapunov_sym(A - B @ K, W)
            if info != 0 or not math.isfinite(P.sum()) or lapack.dpotrf(P)[1] != 0:
                return None, K, it, math.inf
            K_new = Bt_r @ P
            dK = K_new - K
            res = r * float(np.vdot(dK, dK))  # >= ||Ric(P)||_F (Newton-Kleinman identity)
            K = K_new
            if res <= self.tol:
                return P, K, it, res
        return None, K, self.max_iter, res

    def _full_solve(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray | None, float]:
        try:
            P = scipy.linalg.solve_continuous_are(A, B, self.Q, self.R)
        except (np.linalg.LinAlgError, ValueError):
            return None, math.inf
        if not np.all(np.isfinite(P)):
            return None, math.inf
        PB = P @ B
        ric = A.T @ P + P @ A - PB @ PB.T / self.r + self.Q
        return P, float(np.linalg.norm(ric))

    def update(self, t: float, x: np.ndarray, omega: np.ndarray) -> Command:
        x = np.asarray(x, dtype=float)
        A, B = self.linearize(x, omega)
        fallback, iters = NO_FALLBACK, 0
        P = None
        if not self.force_full:
            P, K, iters, res = self._newton(A, B)
        if P is None:
            fallback = CARE_FALLBACK
            P, res = self._full_solve(A, B)
            if P is None:
                fallback, P, res = KEPT_PREVIOUS, self.P, math.nan
                K = self.K
            else:
                K = B.T @ P / self.r
            self.fallbacks += 1
        self.P, self.K = P, K
        info = {"gain_norm": math.sqrt(np.vdot(K, K)), "riccati_iterations": float(iters),
                "riccati_residual": res / self.q_norm,
                "fallback": float(fallback), "fallbacks": float(self.fallbacks)}
        return self._command(x, K, info)
