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

Batch evaluation (N runs at once, each row bit for bit what it would be alone): the
linearizations are one (60, 8) x (8, 1) product per row (stacked matmul); the 21x21
Lyapunov matrices of all rows are gathered from ``A - B K_0`` by fixed index tables (each
entry is at most two of its entries, with factor 1 or 2) and solved by one stacked
``np.linalg.solve`` (one LAPACK ``gesv`` per row); the small products ``B K``, ``K^T K``,
``B^T P`` are stacked matmuls with an explicit batch axis; positive definiteness is a
stacked Cholesky factorization (re-done row by row only when some row fails, to tell which).
Rows whose Newton iteration has converged stop; only the unconverged ones continue, and
the CARE fallback runs only for the rows that need it. ``fallback`` and ``fallbacks`` are
per run.

Integral action (``integral = true``, as :class:`~quadrig_controllers.lqr.LQRController`):
each step's linearization is augmented with the angle-error integrals
(:func:`~quadrig_controllers.lqr.lqi_model`, 9 states) and its CARE with
``Q_a = diag(Q, q_integral I_3)`` is solved the same way (the Lyapunov systems then have
9 * 10 / 2 = 45 unknowns; warm start from LQR's ``P_aug``, so at hover the gain is LQR's LQI
gain); ``u = -K(t) [e; z]``, with LQR's integrator and anti-windup.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from quadrig_mj.plant.analytic import LumpedParams, seed_linearization
from quadrig_mj.errors import QuadrigError

from .base import BatchCommand, batch_inputs, batch_ref, tracking_error
from .lqr import LQRController, lqi_model, row_norm, row_sum_squares

#: ``info['fallback']`` codes.
NO_FALLBACK, CARE_FALLBACK, KEPT_PREVIOUS = 0, 1, 2


class AffineLinearization:
    """:func:`~quadrig_mj.plant.analytic.seed_linearization` evaluated as an affine sum.

    Eqs. 2.5-2.6 are affine in ``z = (phi_dot, theta_dot, psi_dot, Omega_1..Omega_4)`` (and
    independent of the angles), so ``[A | B] = C_0 + sum_j z_j C_j``. The ``C_j`` are sampled
    from ``seed_linearization`` itself at construction, and an off-grid probe checks that the
    affine form reproduces it (raises ``QuadrigError`` otherwise). Stacked states are
    evaluated as one ``G z`` product per row (explicit batch axis), so rows do not change
    each other's rounding.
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
        """A (..., 6, 6) [1/s, 1/s^2], B (..., 6, 4) [rad/s^2 per rad/s] at frame states
        ``x`` (..., 6) [rad, rad/s] and rotor speeds ``omega`` (..., 4) [rad/s]."""
        x = np.asarray(x, dtype=float)
        omega = np.asarray(omega, dtype=float)
        z = np.empty(np.broadcast_shapes(x.shape[:-1], omega.shape[:-1]) + (8, 1))
        z[..., 0, 0] = 1.0
        z[..., 1:4, 0] = x[..., 3:6]
        z[..., 4:, 0] = omega
        AB = np.matmul(self.G, z)[..., 0]
        AB = AB.reshape(AB.shape[:-1] + (6, 10))
        return AB[..., :6], AB[..., 6:]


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


@functools.cache
def _lyapunov_gather(n: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The sparse form of :func:`_lyapunov_map`: index tables to gather and add.

    Every entry of ``M`` is a sum of a few entries of ``Acl`` times 1 or 2. Returns one
    ``(index, factor)`` pair per term slot: ``M.flat = sum_k factor_k * Acl_ext[index_k]``
    with ``Acl_ext`` the flattened ``Acl`` plus a trailing zero (the index of empty slots).
    """
    T = _lyapunov_map(n)[0]
    nnz = (T != 0).sum(axis=1)
    slots = []
    for k in range(int(nnz.max())):
        idx = np.full(T.shape[0], n * n)
        fac = np.zeros(T.shape[0])
        for r in range(T.shape[0]):
            cols = np.flatnonzero(T[r])
            if k < len(cols):
                idx[r], fac[r] = cols[k], T[r, cols[k]]
        slots.append((idx, fac))
    return tuple(slots)


def _solve_rows(M: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stacked ``M x = rhs`` for M (N, m, m), rhs (N, m); ``(x, info)`` with info (N,) 0/1.

    One LAPACK ``gesv`` per row; if some row is singular the rows are re-solved one at a
    time (same routine, same bits) to find which (their x is NaN, info 1).
    """
    try:
        return np.linalg.solve(M, rhs[..., None])[..., 0], np.zeros(len(M), dtype=int)
    except np.linalg.LinAlgError:
        pass
    x = np.full(rhs.shape, np.nan)
    info = np.zeros(len(M), dtype=int)
    for i in range(len(M)):
        try:
            x[i] = np.linalg.solve(M[i:i + 1], rhs[i:i + 1, :, None])[0, :, 0]
        except np.linalg.LinAlgError:
            info[i] = 1
    return x, info


def positive_definite(P: np.ndarray) -> np.ndarray:
    """(N,) bool: each symmetric P[i] (N, n, n) has a Cholesky factor (is positive definite).

    One stacked factorization; only if it fails somewhere is each row factorized alone.
    """
    try:
        np.linalg.cholesky(P)
        return np.ones(len(P), dtype=bool)
    except np.linalg.LinAlgError:
        pass
    ok = np.ones(len(P), dtype=bool)
    for i in range(len(P)):
        try:
            np.linalg.cholesky(P[i])
        except np.linalg.LinAlgError:
            ok[i] = False
    return ok


def solve_lyapunov_sym(Acl: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric ``P`` with ``Acl^T P + P Acl + W = 0`` (W symmetric); returns ``(P, info)``.

    ``Acl`` and ``W`` are (..., n, n) (a stack of problems or one). Solved as a linear
    system on the n(n+1)/2 unique entries, built by gathering entries of ``Acl`` (no product
    across rows) and solved by LAPACK ``gesv`` per problem; ``info`` (...) is 0 on success
    and 1 if the system is singular (Acl has eigenvalues summing to zero; P is then NaN).
    """
    Acl = np.asarray(Acl, dtype=float)
    W = np.asarray(W, dtype=float)
    lead, n = Acl.shape[:-2], Acl.shape[-1]
    _, upper, full = _lyapunov_map(n)
    m = len(upper)
    a = Acl.reshape(-1, n * n)
    a = np.concatenate([a, np.zeros((len(a), 1))], axis=1)
    (idx, fac), *rest = _lyapunov_gather(n)
    M = a[:, idx] * fac
    for idx, fac in rest:
        M = M + a[:, idx] * fac
    rhs = -W.reshape(-1, n * n)[:, upper]
    p, info = _solve_rows(M.reshape(-1, m, m), rhs)
    return p[:, full].reshape(lead + (n, n)), info.reshape(lead)


class GainScheduledController(LQRController):
    """LQR re-solved every step about the current state (see module doc).

    ``info`` (each (N,), besides :class:`LQRController`'s): ``gain_norm`` (||K||_F)
    [rad/s per state unit], ``riccati_iterations`` (Newton steps this control step),
    ``riccati_residual`` (bound on ||Ric(P)||_F / ||Q||_F) [-], ``fallback`` (0 none, 1 full
    CARE solve, 2 previous gain kept) and ``fallbacks`` (count since reset, per run).
    ``force_full_solve`` makes every step a full CARE solve (benchmark baseline).
    """

    name = "gain-scheduled"
    defaults: ClassVar[Mapping[str, Any]] = {
        **LQRController.defaults,
        "riccati_tol": 1.0e-8, "newton_max_iter": 10.0, "force_full_solve": False,
    }
    integer_keys: ClassVar[tuple[str, ...]] = ("newton_max_iter",)
    tunable: ClassVar[dict[str, tuple[float, float, str]]] = dict(LQRController.tunable)
    robust_tunable: ClassVar[dict[str, tuple[float, float, str]]] = dict(
        LQRController.robust_tunable)
    robust_options: ClassVar[dict[str, Any]] = dict(LQRController.robust_options)

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(model, config)
        c = self.config
        self.r = c["r"]
        #: The weights of the Riccati equation solved each step: ``Q`` (6x6), or with
        #: integral action ``Q_a`` (9x9) of the augmented linearization.
        self.Q_solve = self.Q_aug if self.integral else self.Q
        self.q_norm = float(np.linalg.norm(self.Q_solve))
        self.tol = c["riccati_tol"] * self.q_norm
        self.max_iter = int(c["newton_max_iter"])
        self.force_full = c["force_full_solve"]
        self.linearize = AffineLinearization(model)
        self.reset()

    def reset(self, n: int = 1) -> None:
        """Prepare ``n`` runs, each starting from the hover solution ``P_hover``, ``K_hover``
        (with integral action ``P_aug``, ``K_aug``; integrators zero)."""
        super().reset(n)
        #: (n, 6, 6) Riccati solution of each run's last step ((n, 9, 9) with integral action).
        self.P = np.tile(self.P_aug if self.integral else self.P_hover, (self.n, 1, 1))
        #: (n, 4, 6) gain of each run's last step [rad/s per state unit] ((n, 4, 9)).
        self.K = np.tile(self.gain_hover, (self.n, 1, 1))
        #: (n,) fallbacks since reset, per run.
        self.fallbacks = np.zeros(self.n, dtype=int)

    @property
    def gain(self) -> np.ndarray:
        """The gains K (N, 4, 6) used by the last step [rad/s per state unit] ((N, 4, 9)
        ``[K_x K_i]`` with integral action)."""
        return self.K

    @property
    def gain_hover(self) -> np.ndarray:
        """LQR's gain at hover (4x6, or the LQI gain 4x9 with integral action)."""
        return LQRController.gain.fget(self)

    def _newton(self, A: np.ndarray, B: np.ndarray, P_prev: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Warm-started Newton-Kleinman on stacked rows (A (N,n,n), B (N,n,4), P_prev (N,n,n);
        n = 6, or 9 with integral action).

        Returns ``(ok, P, K, iterations, res)``: ``ok`` (N,) True where it converged; P, K
        are meaningful there only; iterations (N,) int; res (N,) the residual bound.
        """
        n = len(A)
        r, Q = self.r, self.Q_solve
        Bt_r = B.transpose(0, 2, 1) * (1.0 / r)
        K = Bt_r @ P_prev
        P = np.full_like(P_prev, np.nan)
        res = np.full(n, math.inf)
        iters = np.zeros(n, dtype=int)
        ok = np.zeros(n, dtype=bool)
        rows = np.arange(n)  # the rows still iterating
        for it in range(1, self.max_iter + 1):
            if len(rows) == 0:
                break
            if len(rows) == n:  # every row (the usual case): no gathers
                Kr, Ar, Br, Btr = K, A, B, Bt_r
            else:
                Kr, Ar, Br, Btr = K[rows], A[rows], B[rows], Bt_r[rows]
            W = Q + r * (Kr.transpose(0, 2, 1) @ Kr)
            Pr, info = solve_lyapunov_sym(Ar - Br @ Kr, W)
            iters[rows] = it
            good = (info == 0) & np.isfinite(Pr).all(axis=(1, 2))
            if good.any():
                good[good] = positive_definite(Pr[good])
            if not good.all():  # not stabilizing: these rows stop and fall back
                rows, Kr, Pr, Btr = rows[good], Kr[good], Pr[good], Btr[good]
            K_new = Btr @ Pr
            dK = K_new - Kr
            # r ||dK||_F^2 >= ||Ric(P)||_F (Newton-Kleinman identity)
            res_r = r * row_sum_squares(dK.reshape(len(dK), K.shape[1] * K.shape[2]))
            res[rows] = res_r
            K[rows], P[rows] = K_new, Pr
            done = res_r <= self.tol
            ok[rows[done]] = True
            rows = rows[~done]
        return ok, P, K, iters, res

    def _full_solve(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray | None, float]:
        """One row's CARE by ``scipy.linalg.solve_continuous_are``; ``(P or None, ||Ric||_F)``."""
        try:
            P = scipy.linalg.solve_continuous_are(A, B, self.Q_solve, self.R)
        except (np.linalg.LinAlgError, ValueError):
            return None, math.inf
        if not np.all(np.isfinite(P)):
            return None, math.inf
        PB = P @ B
        ric = A.T @ P + P @ A - PB @ PB.T / self.r + self.Q_solve
        return P, float(np.linalg.norm(ric))

    def update(self, t: float, x: np.ndarray, omega: np.ndarray,
               ref: np.ndarray | None = None) -> BatchCommand:
        """Re-linearize and re-solve each run's CARE, then ``Omega = clip(Omega_ss - K e)``.

        The linearization is about the *measured* state and rotor speeds; the gain acts on
        the tracking error ``e = x - ref`` (``ref`` (N, 6) [rad, rad/s], None: zero).

        ``x`` (N, 6) [rad, rad/s], ``omega`` (N, 4) measured rotor speeds [rad/s]; N must be
        the ``n`` of the last :meth:`reset`.
        """
        x, omega = batch_inputs(x, omega)
        n = len(x)
        ref = batch_ref(ref, n)
        if n != self.n:
            raise ValueError(f"controller {self.name}: {n} rows but reset({self.n}) "
                             f"(call reset({n}) first)")
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            A, B = self.linearize(x, omega)
            if self.integral:
                A, B, _ = lqi_model(A, B)
            if self.force_full:
                ok = np.zeros(n, dtype=bool)
                P, K = np.full_like(self.P, np.nan), np.full_like(self.K, np.nan)
                iters, res = np.zeros(n, dtype=int), np.full(n, math.inf)
            else:
                ok, P, K, iters, res = self._newton(A, B, self.P)
        fallback = np.where(ok, NO_FALLBACK, CARE_FALLBACK)
        for i in np.flatnonzero(~ok):
            Pi, res[i] = self._full_solve(A[i], B[i])
            if Pi is None:
                fallback[i], P[i], K[i], res[i] = KEPT_PREVIOUS, self.P[i], self.K[i], math.nan
            else:
                P[i], K[i] = Pi, B[i].T @ Pi / self.r
        self.fallbacks = self.fallbacks + (~ok)
        self.P, self.K = P, K
        info = {"gain_norm": row_norm(K.reshape(n, -1)),
                "riccati_iterations": iters.astype(float),
                "riccati_residual": res / self.q_norm,
                "fallback": fallback.astype(float), "fallbacks": self.fallbacks.astype(float)}
        e = tracking_error(x, ref)
        if not self.integral:
            return self._command(e, K, info)
        e_aug, z_info = self._integrate(t, e)
        return self._finish_integral(t, e, self._command(e_aug, K, {**info, **z_info}))
