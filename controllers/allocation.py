"""Control allocation (eq. 2.10 with the weight as fourth row): frame torques -> rotor speeds.

The map from rotor thrusts F = (F1..F4) [N] to ``(tau_x, tau_y, tau_z, sum F)`` is linear,
``v = A F``; with the corrected conventions (``quadrig_mj.plant.analytic.CORRECTED``)

.. math::

    \\tau_x = l (F_4 - F_2), \\quad \\tau_y = l (F_3 - F_1), \\quad
    \\tau_z = -\\frac{d}{b} (F_2 + F_4 - F_1 - F_3), \\quad \\textstyle\\sum F = m g .

``A`` is built column by column from :func:`quadrig_mj.plant.analytic.seed_torques` (one unit
thrust per rotor), so allocation and plant model share one source. It is square and
invertible (det = 16 l^2 d/b), so the seed's "pseudo-inversion" is an exact inverse. In the
seed's variables (eq. 2.10): ``U1 = tau_x / l``, ``U2 = tau_y / l`` and
``U3 = (d/b)(F2 + F4 - F1 - F3) = -tau_z``.

Saturation policy (thrusts must stay in ``[b omega_min^2, b omega_max^2]``): the total
thrust is always kept at ``m g`` (the fourth row; feasible because hover lies inside the
limits), the tilt torques come next and the yaw torque last. Rotors 1, 3 make ``tau_y`` and
rotors 2, 4 make ``tau_x``, while ``tau_z`` only moves thrust between the pairs, so with pair
sums ``S13 = F1 + F3``, ``S24 = m g - S13`` and differences ``D13 = tau_y / l``,
``D24 = tau_x / l`` every thrust is inside its limits iff ``S13`` lies in an interval that
shrinks as ``|D13| + |D24|`` grows. If that interval is empty the tilt torques are scaled down
by one common factor (keeping their direction; the largest feasible factor, in closed form);
then the yaw torque is clipped to what the interval leaves. Plain clipping of each thrust,
the alternative, would change the total thrust and leak tilt demand into yaw and the other
tilt axis; the priority order reflects that the tilt axes carry the large initial errors and
the yaw axis has ~5x less torque authority anyway.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams, seed_torques

from .base import BatchCommand, Controller, accepts_ref, batch_inputs, batch_ref


def rowwise_matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` for each row ``v[..., :]``: ``M`` (m, k) fixed, ``v`` (..., k) -> (..., m).

    Computed as a stacked matmul with an explicit batch axis (one (m, k) x (k, 1) product
    per row, the same shape for every number of rows), never as one BLAS ``gemm`` across
    the rows, whose rounding could change with the number of rows.
    """
    return np.matmul(M, np.asarray(v)[..., None])[..., 0]


@dataclass(frozen=True)
class Allocation:
    """Result of one allocation, for torque requests of shape (..., 3) (e.g. (N, 3)).

    Attributes
    ----------
    omega:
        (..., 4) rotor speeds Omega_1..Omega_4 [rad/s], inside the rotor limits.
    thrust:
        (..., 4) rotor thrusts F_1..F_4 [N].
    torque:
        (..., 3) torques (tau_x, tau_y, tau_z) the thrusts produce [N m] (= the request if
        unsaturated).
    tilt_scale:
        (...) factor in (0, 1] applied to the requested tilt torques (1 = not cut).
    yaw_clipped:
        (...) bool, True where the yaw torque had to be cut.
    """

    omega: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    tilt_scale: np.ndarray
    yaw_clipped: np.ndarray

    @property
    def saturated(self) -> np.ndarray:
        """(...) bool: the limits cut the request (tilt scaled or yaw clipped)."""
        return (self.tilt_scale < 1.0) | self.yaw_clipped


class Allocator:
    """Frame torques -> rotor thrusts -> rotor speeds for one lumped model (see module doc).

    Works on stacked requests: every array operation is elementwise (``np.where``,
    ``np.minimum``, ...), no loop over rows, and a row's result never depends on the others.
    """

    def __init__(self, model: LumpedParams) -> None:
        p = model
        self.model = p
        A = np.ones((4, 4))
        for i in range(4):
            unit = np.zeros(4)
            unit[i] = math.sqrt(1.0 / p.b)  # Omega giving F_i = b Omega^2 = 1 N
            A[:3, i] = seed_torques(p, unit)
        #: v = A F with v = (tau_x, tau_y, tau_z, sum F).
        self.matrix = A
        self.inverse = np.linalg.inv(A)
        self.total_thrust = p.mass_kg * p.gravity_m_s2
        self.f_min = p.b * p.omega_min ** 2
        self.f_max = p.b * p.omega_max ** 2
        self.l = p.l
        self.d_over_b = p.d / p.b

    def s13_interval(self, d13: np.ndarray, d24: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``: the pair sums ``S13 = F1 + F3`` that keep all four thrusts inside
        their limits for the differences ``d13 = F3 - F1``, ``d24 = F4 - F2`` [N] (empty
        where lo > hi) and the total thrust ``m g``."""
        a, c = np.abs(d13), np.abs(d24)
        T, fmin, fmax = self.total_thrust, self.f_min, self.f_max
        return (np.maximum(2 * fmin + a, T - 2 * fmax + c),
                np.minimum(2 * fmax - a, T - 2 * fmin - c))

    def thrusts(self, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Thrusts [N] for ``torque`` (..., 3) = (tau_x, tau_y, tau_z) [N m], with the policy.

        Returns ``(F (..., 4), tilt_scale (...), yaw_clipped (...) bool)``.
        """
        torque = np.asarray(torque, dtype=float)
        tx, ty, tz = torque[..., 0], torque[..., 1], torque[..., 2]
        T, fmin, fmax = self.total_thrust, self.f_min, self.f_max
        v = np.stack([tx, ty, tz, np.full_like(tx, T)], axis=-1)
        F_free = rowwise_matvec(self.inverse, v)
        free = (F_free.min(axis=-1) >= fmin) & (F_free.max(axis=-1) <= fmax)
        d13, d24 = ty / self.l, tx / self.l  # F3 - F1, F4 - F2
        a, c = np.abs(d13), np.abs(d24)
        # Largest common tilt factor for which some S13 keeps all four thrusts feasible
        # (a bound with a zero denominator is +inf, i.e. does not bind).
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.minimum(1.0, np.minimum((fmax - fmin) / a, (fmax - fmin) / c))
            lam = np.minimum(lam, np.minimum((T - 4 * fmin) / (a + c), (4 * fmax - T) / (a + c)))
        d13, d24 = lam * d13, lam * d24
        lo, hi = self.s13_interval(d13, d24)
        s13_wish = 0.5 * (T + tz / self.d_over_b)  # S13 - S24 = tau_z b / d
        s13 = np.minimum(np.maximum(s13_wish, lo), hi)
        s24 = T - s13
        F_sat = np.stack([0.5 * (s13 - d13), 0.5 * (s24 - d24), 0.5 * (s13 + d13),
                          0.5 * (s24 + d24)], axis=-1)
        np.clip(F_sat, fmin, fmax, out=F_sat)  # rounding only: the interval keeps F feasible
        F = np.where(free[..., None], F_free, F_sat)
        return F, np.where(free, 1.0, lam), ~free & (s13 != s13_wish)

    def __call__(self, torque: np.ndarray) -> Allocation:
        """Allocate ``torque`` (..., 3) = (tau_x, tau_y, tau_z) [N m] to rotor speeds."""
        F, lam, yaw_cut = self.thrusts(torque)
        p = self.model
        omega = np.clip(np.sqrt(F / p.b), p.omega_min, p.omega_max)
        return Allocation(omega=omega, thrust=F, torque=rowwise_matvec(self.matrix[:3], F),
                          tilt_scale=lam, yaw_clipped=yaw_cut)


class TorqueController(Controller):
    """A controller that decides frame torques; the :class:`Allocator` turns them into speeds.

    Subclasses implement :meth:`torques` over N rows; a ``torques`` with a ``ref``
    parameter gets the reference (N, 6) or None, one without it (written before references)
    is called with three arguments; :meth:`adjust_torques` may then change them. ``info``
    gets the torques handed to the allocator ``tau_x, tau_y, tau_z`` [N m], the
    allocator's ``tilt_scale`` [-] and ``yaw_clipped`` (0/1), each (N,), plus the
    subclass's own entries.
    """

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(model, config)
        self.allocator = Allocator(model)
        self.inertia = np.array([model.Ix, model.Iy, model.Iz])
        self._torques_take_ref = accepts_ref(self.torques)

    def torques(self, t: float, x: np.ndarray, omega: np.ndarray,
                ref: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Desired torques and extra info entries.

        Parameters
        ----------
        t:
            Time [s].
        x:
            (N, 6) frame states [rad, rad/s].
        omega:
            (N, 4) measured rotor speeds [rad/s].
        ref:
            (N, 6) reference [rad, rad/s] or None (zero: regulation).

        Returns
        -------
        tau, info
            (N, 3) torques (tau_x, tau_y, tau_z) [N m] and a dict of (N,) arrays.
        """
        raise NotImplementedError

    def adjust_torques(self, t: float, tau: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The torques (N, 3) [N m] handed to the allocator, from those :meth:`torques`
        asked for (``tau`` itself here; the yaw feed-forward of
        :mod:`~quadrig_controllers.spinup` replaces the yaw entry)."""
        return tau

    def update(self, t: float, x: np.ndarray, omega: np.ndarray,
               ref: np.ndarray | None = None) -> BatchCommand:
        x, omega = batch_inputs(x, omega)
        ref = batch_ref(ref, len(x))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if ref is not None and self._torques_take_ref:
                tau, info = self.torques(t, x, omega, ref)
            else:
                tau, info = self.torques(t, x, omega)
            tau = self.adjust_torques(t, tau, omega)
            alloc = self.allocator(tau)
        info.update(tau_x=tau[:, 0].copy(), tau_y=tau[:, 1].copy(), tau_z=tau[:, 2].copy(),
                    tilt_scale=np.asarray(alloc.tilt_scale, dtype=float),
                    yaw_clipped=alloc.yaw_clipped.astype(float))
        return BatchCommand(omega=alloc.omega, saturated=alloc.saturated, info=info)
