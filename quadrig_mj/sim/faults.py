"""Faults injected into a run at stated times, and the test of whether a run recovered.

Each fault acts from the first control sample at or after its ``time_s`` (the loop's
resolution is the control period):

* :class:`RotorFault` -- rotor ``rotor`` keeps only ``1 - thrust_loss`` of its thrust (and
  of its drag torque) from then on (the rotor law's thrust share, :func:`quadrig_mj.plant.rotor.aero_ctrl`).
* :class:`SensorDropout` -- the encoder of one angle stops counting for ``duration_s``:
  its reading is frozen at the last value (an estimated rate then reads 0, an ideal
  rate keeps its last value), then counts again from the true angle.
* :class:`TorqueDisturbance` -- a torque [N m] in world axes on the quadrotor frame
  (``xfrc_applied``), a step held for ``duration_s`` (default: to the end of the run).

A run into the +/-40 deg stops is a scenario, not a fault: a disturbance or an initial
condition that drives the frame to a tilt stop with ``stops = "hold"`` (the joint limit
catches the frame and the run goes on) instead of ``"end"``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Union

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.sim.hardware import HardwareConfig
from quadrig_mj.sim.verdict import ENDED_EARLY, unmet

#: Joints whose encoders can drop out, in the state's order.
ANGLES = ("phi", "theta", "psi")


def guard_event(j: int, on: bool) -> str:
    """The event text of the board's freeze guard switching on (``on``) or off for angle
    ``j`` (index into :data:`ANGLES`)."""
    return (f"{ANGLES[j]} freeze guard on: the board reports its prediction" if on
            else f"{ANGLES[j]} freeze guard off: the board reports the reading")


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_time(kind: str, name: str, v: Any) -> None:
    if not (_finite(v) and v >= 0):
        raise QuadrigError(f"fault {kind}: {name} = {v!r} must be a finite time >= 0 s")


class _Timed:
    """Start and end of a fault [s]; without ``duration_s`` it is a single event."""

    @property
    def start_s(self) -> float:
        return float(self.time_s)  # type: ignore[attr-defined]

    @property
    def end_s(self) -> float:
        return float(self.time_s + getattr(self, "duration_s", 0.0))  # type: ignore[attr-defined]


@dataclass(frozen=True)
class RotorFault(_Timed):
    """Rotor ``rotor`` (1..4) loses ``thrust_loss`` (0 < share <= 1) of its thrust at ``time_s``."""

    rotor: int
    time_s: float
    thrust_loss: float

    def __post_init__(self) -> None:
        if not _is_int(self.rotor) or self.rotor not in (1, 2, 3, 4):
            raise QuadrigError(f"fault rotor: rotor = {self.rotor!r} must be 1, 2, 3 or 4")
        _check_time("rotor", "time_s", self.time_s)
        if not (_finite(self.thrust_loss) and 0 < self.thrust_loss <= 1):
            raise QuadrigError(f"fault rotor: thrust_loss = {self.thrust_loss!r} must be a "
                               "share in (0, 1]")


@dataclass(frozen=True)
class SensorDropout(_Timed):
    """The encoder of ``joint`` reads a frozen value from ``time_s`` for ``duration_s``."""

    joint: str
    time_s: float
    duration_s: float

    def __post_init__(self) -> None:
        if self.joint not in ANGLES:
            raise QuadrigError(f"fault dropout: joint = {self.joint!r} must be one of "
                               f"{', '.join(ANGLES)}")
        _check_time("dropout", "time_s", self.time_s)
        if not (_finite(self.duration_s) and self.duration_s > 0):
            raise QuadrigError(f"fault dropout: duration_s = {self.duration_s!r} must be a "
                               "finite time > 0 s")

    @property
    def index(self) -> int:
        return ANGLES.index(self.joint)


@dataclass(frozen=True)
class TorqueDisturbance(_Timed):
    """A torque ``torque_Nm`` (world x, y, z) on the frame from ``time_s`` for ``duration_s``."""

    time_s: float
    torque_Nm: tuple[float, float, float]
    duration_s: float = math.inf

    def __post_init__(self) -> None:
        _check_time("torque", "time_s", self.time_s)
        tq = self.torque_Nm
        if not (isinstance(tq, (tuple, list)) and len(tq) == 3 and all(_finite(v) for v in tq)):
            raise QuadrigError(f"fault torque: torque_Nm = {tq!r} needs three finite numbers "
                               "[N m]")
        if not (isinstance(self.duration_s, (int, float)) and not isinstance(self.duration_s, bool)
                and self.duration_s > 0 and not math.isnan(self.duration_s)):
            raise QuadrigError(f"fault torque: duration_s = {self.duration_s!r} must be a time "
                               "> 0 s (inf: to the end of the run)")


Fault = Union[RotorFault, SensorDropout, TorqueDisturbance]

#: Fault kinds by the name scenario files use (``kind = "rotor"`` etc.).
KINDS: dict[str, type] = {"rotor": RotorFault, "dropout": SensorDropout,
                          "torque": TorqueDisturbance}


def from_table(cls: type, table: Any, where: str) -> Any:
    """Build the frozen dataclass ``cls`` from a scenario-file table, checking its keys.

    Lists become tuples; the dataclass's own checks then name any bad value.
    """
    if not isinstance(table, dict):
        raise QuadrigError(f"{where}: {table!r} must be a table")
    fields = cls.__dataclass_fields__
    for k in table:
        if k not in fields:
            raise QuadrigError(f"{where}: unknown key '{k}' (known: {', '.join(fields)})")
    missing = [k for k, f in fields.items() if k not in table
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise QuadrigError(f"{where}: missing key {', '.join(repr(k) for k in missing)}")
    try:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})
    except QuadrigError as e:
        raise QuadrigError(f"{where}: {e}") from None


def fault_from_dict(d: Any, where: str = "fault") -> Fault:
    """Build a fault from a scenario-file table ``{kind = ..., <fields>}``."""
    if not isinstance(d, dict):
        raise QuadrigError(f"{where}: {d!r} must be a table with a 'kind'")
    d = dict(d)
    kind = d.pop("kind", None)
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise QuadrigError(f"{where}: kind = {kind!r} must be one of {', '.join(KINDS)}")
    return from_table(cls, d, f"{where} (kind {kind})")


class FaultPlan:
    """A batch's faults, applied at control samples: thrust shares, frozen encoders, torques.

    Each fault of run i acts from the first sample ``k`` with ``k * period >= time_s - eps``
    (and ends likewise at ``time_s + duration_s``), so the plan is a table of events by
    sample, worked through in O(1) per sample without events.

    Attributes
    ----------
    thrust_scale:
        (N, 4) each rotor's remaining share of thrust and drag (1 = intact).
    frozen:
        (N, 3) bool, angles whose encoder has dropped out; ``None`` while no run ever has one.
    torque:
        (N, 3) torque [N m] (world axes) on each run's frame.
    events:
        Per run, (time [s], text) of faults starting and ending.
    """

    def __init__(self, faults: Sequence[tuple[Fault, ...]], period_s: float, eps_s: float,
                 n_samples: Sequence[int]) -> None:
        n = len(faults)
        self.thrust_scale = np.ones((n, 4))
        self._dropouts = np.zeros((n, 3), dtype=int)
        self.frozen: np.ndarray | None = None
        self.torque = np.zeros((n, 3))
        self.events: list[list[tuple[float, str]]] = [[] for _ in range(n)]
        self.has_rotor_faults = any(isinstance(f, RotorFault) for fs in faults for f in fs)
        self.has_dropouts = any(isinstance(f, SensorDropout) for fs in faults for f in fs)
        if self.has_dropouts:
            self.frozen = np.zeros((n, 3), dtype=bool)
        self._due: dict[int, list[tuple[int, Fault, bool]]] = {}

        def first_sample(t_s: float) -> int:
            k = max(0, math.ceil((t_s - eps_s) / period_s) - 1)
            while k * period_s < t_s - eps_s:
                k += 1
            return k

        for i, fs in enumerate(faults):
            for f in fs:
                k = first_sample(f.start_s)
                if k < n_samples[i]:
                    self._due.setdefault(k, []).append((i, f, True))
                if not isinstance(f, RotorFault) and math.isfinite(f.end_s):
                    k = first_sample(f.end_s)
                    if k < n_samples[i]:
                        self._due.setdefault(k, []).append((i, f, False))
        for lst in self._due.values():  # starts before ends at one sample, as listed
            lst.sort(key=lambda e: (not e[2], e[0]))

    @property
    def any(self) -> bool:
        return bool(self._due)

    def apply(self, k: int, t: float) -> np.ndarray | None:
        """Start and stop the faults due at sample ``k`` (time ``t`` [s]); returns the runs
        whose faults changed (or None)."""
        due = self._due.get(k)
        if not due:
            return None
        for i, f, start in due:
            if isinstance(f, RotorFault):
                self.thrust_scale[i, f.rotor - 1] = 1.0 - f.thrust_loss
                self.events[i].append((t, f"rotor {f.rotor} loses {f.thrust_loss:g} of its "
                                          "thrust"))
            elif isinstance(f, SensorDropout):
                self._dropouts[i, f.index] += 1 if start else -1
                self.frozen[i, f.index] = self._dropouts[i, f.index] > 0  # type: ignore[index]
                self.events[i].append((t, f"{f.joint} encoder drops out" if start
                                       else f"{f.joint} encoder counts again"))
            elif isinstance(f, TorqueDisturbance):
                tq = np.asarray(f.torque_Nm, dtype=float)
                self.torque[i] = self.torque[i] + tq if start else self.torque[i] - tq
                self.events[i].append((t, f"torque {list(f.torque_Nm)} N m on the frame"
                                       if start else "torque removed"))
        return np.unique([i for i, _, _ in due])


@dataclass(frozen=True)
class Recovery:
    """A run *recovered* when it ran to the end (it did not end early: not ``diverged``,
    ``limit-hit`` or ``saturated``) and, over its last ``window_s``, every attitude angle
    stayed within ``tol_rad`` of its reference.

    It is the pass test of :mod:`quadrig_mj.sim.verdict` with the band ``tol_rad`` from
    ``duration - window_s`` on (:func:`~quadrig_mj.sim.verdict.unmet`), and a scenario with
    faults must meet it to pass (else its status is ``not-regulated``), besides its
    ``[criteria]``: a run of a fault scenario that ends ``ok`` has recovered.

    The default tolerance, 0.05 rad (2.9 deg), is 16 encoder counts of the modelled
    HEDS-5700 (3.07e-3 rad each): far above what quantization alone leaves, far below
    the 0.2-0.5 rad the scoring scenario starts from.
    """

    window_s: float = 1.0
    tol_rad: float = 0.05

    def __post_init__(self) -> None:
        for name in ("window_s", "tol_rad"):
            v = getattr(self, name)
            if not (_finite(v) and v > 0):
                raise QuadrigError(f"recovery {name} = {v!r} must be a finite number > 0")

    def unmet(self, result: Any) -> str:
        """Why ``result`` (a :class:`quadrig_mj.sim.loop.Result`) did not recover; ``""``
        if it did."""
        if result.status in ENDED_EARLY:
            return f"ended early ({result.status})"
        t = np.asarray(result.t, dtype=float)
        why = unmet(t, result.error, self.tol_rad, max(0.0, float(t[-1]) - self.window_s))
        return why and f"{why} (window {self.window_s:g} s)"

    def __call__(self, result: Any) -> bool:
        """Did ``result`` (a :class:`quadrig_mj.sim.loop.Result`) recover?"""
        return not self.unmet(result)


#: Scenario-file keys of hardware realism and faults (schema: docs/hardware.md).
REALISM_KEYS = frozenset({"hardware", "faults", "stops", "max_saturation_s", "seed", "recovery"})


def realism_from_tables(data: dict[str, Any], where: str) -> dict[str, Any]:
    """:class:`~quadrig_mj.sim.loop.Scenario` keyword arguments from a scenario file's
    ``[hardware]``, ``[[faults]]``, ``[recovery]``, ``stops``, ``max_saturation_s`` and
    ``seed``; keys left out keep the ideal defaults. Bad values raise one-line errors."""
    out: dict[str, Any] = {}
    if "hardware" in data:
        out["hardware"] = from_table(HardwareConfig, data["hardware"], f"{where}: [hardware]")
    if "recovery" in data:
        out["recovery"] = from_table(Recovery, data["recovery"], f"{where}: [recovery]")
    if "faults" in data:
        faults = data["faults"]
        if not isinstance(faults, list):
            raise QuadrigError(f"{where}: faults = {faults!r} must be an array of tables "
                               "([[faults]])")
        out["faults"] = tuple(fault_from_dict(f, f"{where}: faults[{i}]")
                              for i, f in enumerate(faults))
    if "stops" in data:
        out["stops"] = data["stops"]  # checked by Scenario against STOP_MODES
    if "max_saturation_s" in data:
        out["max_saturation_s"] = data["max_saturation_s"]
    if "seed" in data:
        out["seed"] = data["seed"]
    return out
