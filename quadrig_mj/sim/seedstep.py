"""The seed's eqs. 2.1-2.3 stepped in discrete time, for N runs at once (compiled).

Used by the seed-equations plant (:class:`quadrig_mj.sim.loop.SeedEngine`) and by the
board's freeze-guard predictor (:class:`quadrig_mj.sim.hardware.Sensors`). The step is a
kernel (:func:`seed_rk4_row`) on the model's own row kernel
(:func:`quadrig_mj.plant.analytic.seed_accel_row`); row i of a stacked call is run i's own
computation, bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numba
import numpy as np

from quadrig_mj.plant.analytic import LumpedParams, seed_accel_row, seed_params


def stack_params(lumps: Sequence[LumpedParams]) -> LumpedParams:
    """Each run's lumped parameters as one record of (N,) arrays."""
    return LumpedParams(**{f.name: np.array([getattr(p, f.name) for p in lumps])
                           for f in dataclasses.fields(LumpedParams)})


@numba.njit(cache=True)
def _rhs(p: np.ndarray, x: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    out[:3] = x[3:6]
    seed_accel_row(p, x, omega, out[3:])


@numba.njit(cache=True)
def seed_rk4_row(p: np.ndarray, x: np.ndarray, omega: np.ndarray, h: float, steps: int,
                 out: np.ndarray) -> None:
    """``steps`` classical RK4 steps of ``h`` [s] of the seed's model (parameter vector
    ``p``, :func:`~quadrig_mj.plant.analytic.seed_params`) from the state ``x`` (6,) with
    the rotor speeds ``omega`` (4,) held [rad/s]; the new state into ``out`` (6,)."""
    k1, k2, k3, k4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    y = np.empty(6)
    out[:] = x
    for _ in range(steps):
        _rhs(p, out, omega, k1)
        for j in range(6):
            y[j] = out[j] + (0.5 * h) * k1[j]
        _rhs(p, y, omega, k2)
        for j in range(6):
            y[j] = out[j] + (0.5 * h) * k2[j]
        _rhs(p, y, omega, k3)
        for j in range(6):
            y[j] = out[j] + h * k3[j]
        _rhs(p, y, omega, k4)
        for j in range(6):
            out[j] = out[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@numba.njit(cache=True)
def seed_rk4_rows(P: np.ndarray, x: np.ndarray, omega: np.ndarray, h: float, steps: int,
                  out: np.ndarray) -> None:
    """:func:`seed_rk4_row` for N runs (``P`` (N, k), ``x`` (N, 6), ``omega`` (N, 4))."""
    for i in range(x.shape[0]):
        seed_rk4_row(P[i], x[i], omega[i], h, steps, out[i])


def seed_rk4(p: LumpedParams | np.ndarray, x: np.ndarray, omega: np.ndarray, h: float,
             steps: int = 1) -> np.ndarray:
    """``steps`` classical RK4 steps of ``h`` [s] of the seed's model from states ``x``
    (N, 6) with rotor speeds ``omega`` (N, 4) held [rad/s]; returns the new states. ``p``:
    the runs' parameters (:func:`stack_params`, or their :func:`seed_params` rows)."""
    P = seed_params(p) if isinstance(p, LumpedParams) else p
    x = np.ascontiguousarray(x, dtype=float)
    n = x.shape[0]
    out = np.empty((n, 6))
    seed_rk4_rows(np.ascontiguousarray(np.broadcast_to(P, (n, P.shape[-1]))), x,
                  np.ascontiguousarray(np.broadcast_to(omega, (n, 4)), dtype=float),
                  float(h), int(steps), out)
    return out
