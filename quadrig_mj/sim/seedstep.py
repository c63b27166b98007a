"""The seed's eqs. 2.1-2.3 stepped in discrete time, for N runs at once.

Used by the seed-equations plant (:class:`quadrig_mj.sim.loop.SeedEngine`) and by the
board's freeze-guard predictor (:class:`quadrig_mj.sim.hardware.Sensors`). Every operation
is elementwise, so row i of a stacked call is run i's own computation, bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams, seed_rhs


def stack_params(lumps: Sequence[LumpedParams]) -> LumpedParams:
    """Each run's lumped parameters as one record of (N,) arrays."""
    return LumpedParams(**{f.name: np.array([getattr(p, f.name) for p in lumps])
                           for f in dataclasses.fields(LumpedParams)})


def seed_rk4(p: LumpedParams, x: np.ndarray, omega: np.ndarray, h: float,
             steps: int = 1) -> np.ndarray:
    """``steps`` classical RK4 steps of ``h`` [s] of the seed's model from states ``x``
    (N, 6) with rotor speeds ``omega`` (N, 4) held [rad/s]; returns the new states."""
    for _ in range(steps):
        k1 = seed_rhs(p, x, omega)
        k2 = seed_rhs(p, x + (0.5 * h) * k1, omega)
        k3 = seed_rhs(p, x + (0.5 * h) * k2, omega)
        k4 = seed_rhs(p, x + h * k3, omega)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
