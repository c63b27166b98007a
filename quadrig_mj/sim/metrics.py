"""Performance metrics of one run (seed section 2.5), with units and horizon stated.

The run's arrays (:class:`quadrig_mj.sim.loop.Result`) are sampled at the control period: the
frame state ``x = (phi, theta, psi, phi_dot, theta_dot, psi_dot)`` [rad, rad/s] at
``t = 0, dt, ..., T`` (T = the horizon, the scenario's ``duration_s``, unless the run
stopped early) and the rotor-speed command ``Omega_cmd`` [rad/s], held constant over each
control period (zero-order hold). The attitude error is the tracking error
``e = (phi, theta, psi) - (phi_ref, theta_ref, psi_ref)`` [rad] with the run's reference
(``Result.ref``, docs/references.md); for regulation the reference is zero and ``e`` is the
attitude itself.

Definitions
-----------
itse [rad^2 s^2]
    ``integral_0^T t e(t)^T e(t) dt`` (trapezoidal rule over the samples).
effort [rad]
    ``integral_0^T sum_i |Omega_cmd,i(t)| dt``: the seed's total control effort
    ``Sigma |u(t)|`` read as the integral of the four rotor speeds, i.e. the total angle
    the rotors turn. Like the seed's it is dominated by hover (4 Omega_ss T).
effort_about_hover [rad]
    ``integral_0^T sum_i |Omega_cmd,i(t) - Omega_ss| dt``: the part spent on attitude
    control, with Omega_ss the hover speed of the controllers' model.
settling_time_s [s]
    Earliest sample time after which ``max_i |e_i| <= settle_tol_rad`` (0.01 rad) for the
    rest of the run; ``inf`` if the run ends outside the band.
overshoot_pct [%]
    Largest excursion of an angle's error past zero (to the side opposite its initial
    error), relative to that initial error's magnitude; axes starting at zero error are left
    out. With a reference, each step of an angle's reference (its
    :class:`~quadrig_mj.sim.reference.Step` start times) starts a new segment measured the
    same way from the error at the step; the largest over segments and axes counts. For a
    step from rest this is the step response's overshoot.
peak_rotor_speed_rad_s [rad/s]
    Largest measured rotor speed.
saturation_time_s [s]
    Total time of the control periods in which a rotor limit cut the command.
saturated_share [1]
    Share of the control samples (0..1) whose command a limit cut (the controller's own or
    the rig's): ``mean(saturated)`` over the run's command rows (0 for a run of no steps).
    A run that reached its horizon (``ok`` or ``not-regulated``) with ``saturated_share >
    SATURATED_SHARE_WARN`` (0.2) gets a warning (:func:`status_warnings`): it stayed up,
    but spent much of its time on the rotor limits, where the controller's law no longer
    acts as designed (a run may pass on the limits).
max_final_error_rad [rad]
    ``max_i |e_i(T)|``, the largest angle error at the end of the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: Band of the settling time and the default of the pass criterion [rad]
#: (:class:`quadrig_mj.sim.verdict.Criteria`).
SETTLE_TOL_RAD = 0.01

#: Share of saturated control samples above which a run that reached its horizon is reported
#: with a warning (``saturated_share``): more than a fifth of its time on the rotor limits.
SATURATED_SHARE_WARN = 0.2

#: Unit of every metric, for reports and JSON.
UNITS = {
    "itse": "rad^2 s^2", "effort": "rad", "effort_about_hover": "rad",
    "settling_time_s": "s", "overshoot_pct": "%", "peak_rotor_speed_rad_s": "rad/s",
    "saturation_time_s": "s", "max_final_error_rad": "rad", "horizon_s": "s",
    "saturated_share": "1",
}


#: The metrics measured in the rig's input (the command), whose unit follows the input's.
_IN_INPUT_UNIT = ("peak_rotor_speed_rad_s",)
#: The metrics that integrate the input over time [input unit times s].
_INPUT_INTEGRALS = ("effort", "effort_about_hover")


def units_for(input_unit: str = "rad/s") -> dict[str, str]:
    """:data:`UNITS` on a rig whose input (``Result.input_unit``) is in ``input_unit``: the
    peak in that unit, the efforts in it times seconds (``rad/s`` s = ``rad``, ``V`` s).
    On a rotor-speed rig this is :data:`UNITS` itself (equal, in the same key order)."""
    integral = input_unit[:-2] if input_unit.endswith("/s") else f"{input_unit} s"
    return {k: (input_unit if k in _IN_INPUT_UNIT else integral if k in _INPUT_INTEGRALS
                else u) for k, u in UNITS.items()}


def labels_for(input_kind: str = "rotor-speed") -> dict[str, str]:
    """The printed name of each metric (key of :data:`UNITS`) on a rig of ``input_kind``
    (``Result.input_kind``): the key itself, except that the peak input of a rig whose input
    is not a rotor speed is ``peak_<kind>`` (``peak_voltage``). ``--json`` keys stay the
    field names on every rig; only ``units`` follows the rig (:func:`units_for`)."""
    from quadrig_mj.plant.params import ROTOR_SPEED

    if input_kind == ROTOR_SPEED:
        return {k: k for k in UNITS}
    return {k: (f"peak_{input_kind.replace('-', '_')}" if k in _IN_INPUT_UNIT else k)
            for k in UNITS}


def limits_name(input_kind: str = "rotor-speed") -> str:
    """What the warnings call the input's limits: ``rotor limits`` on a rotor-speed rig,
    else ``<kind> limits`` (``voltage limits``)."""
    from quadrig_mj.plant.params import ROTOR_SPEED

    return "rotor limits" if input_kind == ROTOR_SPEED else f"{input_kind} limits"


@dataclass(frozen=True)
class Metrics:
    """Metrics of one run; see the module docstring for definitions and units."""

    itse: float
    effort: float
    effort_about_hover: float
    settling_time_s: float
    overshoot_pct: float
    peak_rotor_speed_rad_s: float
    saturation_time_s: float
    max_final_error_rad: float
    horizon_s: float
    status: str
    #: Last, with a default, so tables written before it existed still load (NaN: unknown).
    saturated_share: float = math.nan

    def as_dict(self) -> dict[str, float | str]:
        return asdict(self)

    def json_dict(self) -> dict[str, float | str | None]:
        """As :meth:`as_dict`, with non-finite numbers as None (JSON has no inf)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in self.as_dict().items()}

    @property
    def warnings(self) -> list[str]:
        """See :func:`status_warnings`."""
        return status_warnings(self)


def status_warnings(m: Metrics, share: float = SATURATED_SHARE_WARN,
                    input_kind: str = "rotor-speed") -> list[str]:
    """Warnings a status alone would hide: one line if the run reached its horizon (``ok``
    or ``not-regulated``) with more than ``share`` of its control samples saturated; else
    none. ``input_kind`` (the rig's) names the limits (:func:`limits_name`)."""
    return warnings_from(m.status, m.as_dict(), share, input_kind)


def warnings_from(status: str, metrics: Mapping[str, Any],
                  share: float = SATURATED_SHARE_WARN,
                  input_kind: str = "rotor-speed") -> list[str]:
    """:func:`status_warnings` from a status and a metrics mapping (e.g. a recording's
    ``quadrig.result`` numbers); a mapping without ``saturated_share`` gives none."""
    s = metrics.get("saturated_share")
    if status not in ("ok", "not-regulated") or not isinstance(s, (int, float)) or not s > share:
        return []
    sat, horizon = metrics.get("saturation_time_s"), metrics.get("horizon_s")
    of = (f" ({sat:.3g} s of {horizon:.3g} s)"
          if isinstance(sat, (int, float)) and isinstance(horizon, (int, float)) else "")
    return [f"saturated {s:.0%} of the run{of}, more than {share:.0%}: status {status}, but "
            f"the {limits_name(input_kind)}, not the control law, shaped this run"]


def itse(t: np.ndarray, e: np.ndarray) -> float:
    """``integral t e^T e dt`` by the trapezoidal rule [rad^2 s^2].

    Parameters
    ----------
    t:
        Sample times [s], shape (n,).
    e:
        Attitude error [rad], shape (n, k).
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float).reshape(len(t), -1)
    return float(np.trapezoid(t * np.einsum("ij,ij->i", e, e), t))


def held_integral(t: np.ndarray, u: np.ndarray) -> float:
    """Integral of a zero-order-held signal: ``sum_k u[k] (t[k+1] - t[k])``.

    ``u`` has one row per hold interval (``len(t) - 1`` rows); rows are summed over the
    last axis first (four rotors).
    """
    u = np.asarray(u, dtype=float)
    dt = np.diff(np.asarray(t, dtype=float))
    per_step = u.reshape(len(dt), -1).sum(axis=1)
    return float(per_step @ dt)


def settling_time(t: np.ndarray, e: np.ndarray, tol: float = SETTLE_TOL_RAD) -> float:
    """Earliest ``t[k]`` with ``max|e| <= tol`` from sample k to the end [s]; inf if none."""
    m = np.max(np.abs(np.asarray(e, dtype=float).reshape(len(t), -1)), axis=1)
    outside = np.nonzero(m > tol)[0]
    if len(outside) == 0:
        return float(t[0])
    k = int(outside[-1]) + 1
    return float(t[k]) if k < len(t) else math.inf


def overshoot_pct(e: np.ndarray, starts: list[list[int]] | None = None) -> float:
    """Largest excursion past zero relative to the error at a segment's start [%] (see
    module doc); ``starts[i]`` are the sample indices where axis i's segments start (besides
    0), e.g. the steps of its reference."""
    e = np.asarray(e, dtype=float)
    worst = 0.0
    for i in range(e.shape[1]):
        bounds = sorted({0, *(k for k in (starts[i] if starts else ()) if 0 < k < len(e))})
        for a, b in zip(bounds, bounds[1:] + [len(e)]):
            e0 = e[a, i]
            if e0 == 0.0:
                continue
            past = np.max(-np.sign(e0) * e[a:b, i])
            worst = max(worst, float(past) / abs(float(e0)) * 100.0)
    return worst


def step_samples(result) -> list[list[int]] | None:
    """Per axis, the first sample index at or after each start of a step of the run's
    reference (None for regulation)."""
    from quadrig_mj.sim.reference import ANGLES, Step

    reference = getattr(result.scenario, "reference", None)
    if reference is None or reference.is_zero:
        return None
    t = np.asarray(result.t, dtype=float)
    eps = 1e-9 * max(1.0, float(t[-1]) if len(t) else 1.0)
    return [[int(np.searchsorted(t, c.start_s - eps)) for c in getattr(reference, a)
             if isinstance(c, Step)] for a in ANGLES]


def compute(result, omega_hover_rad_s: float, settle_tol_rad: float = SETTLE_TOL_RAD
            ) -> Metrics:
    """Metrics of a :class:`quadrig_mj.sim.loop.Result`.

    ``omega_hover_rad_s`` is the hover speed of the controllers' model (the reference of
    ``effort_about_hover``).
    """
    t, x = result.t, result.x
    ref = getattr(result, "ref", None)
    e = x[:, :3] if ref is None else x[:, :3] - ref[:, :3]
    n = len(result.omega_cmd)
    dt = np.diff(t[:n + 1])
    return Metrics(
        itse=itse(t, e),
        effort=held_integral(t[:n + 1], np.abs(result.omega_cmd)),
        effort_about_hover=held_integral(t[:n + 1],
                                         np.abs(result.omega_cmd - omega_hover_rad_s)),
        settling_time_s=settling_time(t, e, settle_tol_rad),
        overshoot_pct=overshoot_pct(e, step_samples(result)),
        peak_rotor_speed_rad_s=float(np.max(result.omega)),
        saturation_time_s=float(dt @ result.saturated.astype(float)) if n else 0.0,
        max_final_error_rad=float(np.max(np.abs(e[-1]))),
        horizon_s=float(t[-1]),
        status=result.status,
        saturated_share=float(np.mean(result.saturated)) if n else 0.0,
    )
