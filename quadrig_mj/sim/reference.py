"""Attitude references: what each angle should follow, as a sum of simple signals.

A :class:`Reference` holds, for each angle (phi, theta, psi), a tuple of components whose
values add up; no component means zero (regulation to level, the paper's task). The
components, each starting at ``start_s`` [s] (zero before it):

:class:`Step`
    ``size_rad`` from ``start_s`` on (rate 0: the step's impulse is not a reference rate).
:class:`Ramp`
    slope ``rate_rad_s`` from ``start_s`` to ``end_s`` (``None``: the end of the run), then
    held at the value reached.
:class:`Sine`
    ``amplitude_rad * sin(2 pi frequency_hz (t - start_s) + phase_rad)`` from ``start_s``
    on, minus its value at ``start_s`` (so it starts from zero without a jump); add a
    :class:`Step` for an offset.
:class:`Square`
    ``+amplitude_rad`` for the first half of each period ``1 / frequency_hz`` from
    ``start_s`` (shifted by ``phase_rad``: the square of ``sin(2 pi f (t - start_s) +
    phase_rad)``, + where it is >= 0), ``-amplitude_rad`` for the second half; rate 0 (its
    jumps carry no reference rate, as a step's). The courseware's square-wave references.
:class:`Table`
    piecewise-linear through the points ``(start_s + times_s[j], values_rad[j])``, held at
    the last value after the last point and zero before ``start_s``; the first value is
    reached at ``start_s + times_s[0]`` by holding it from ``start_s`` (so a table whose
    first value is not zero jumps there). Its rate is the slope of the segment a time falls
    in (right-continuous at the points).

:meth:`Reference.evaluate` returns, for sample times ``t`` (M,), the (M, 6) array
(phi, theta, psi, phi_dot, theta_dot, psi_dot) [rad, rad/s] -- the same layout as the
frame state, so the tracking error is ``x - ref``. The loop evaluates each run's reference
once over all its sample times.

The TOML schema (``[reference]`` in a scenario file) is in docs/references.md and parsed by
:func:`quadrig_mj.sim.scenarios.parse_scenario`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import numpy as np

from quadrig_mj.errors import QuadrigError

ANGLES = ("phi", "theta", "psi")
#: Most points of one reference table (and the largest table file [bytes]).
MAX_TABLE_POINTS = 100_000
MAX_TABLE_BYTES = 4 << 20


def _finite(where: str, name: str, v: object, *, positive: bool = False,
            nonneg: bool = False) -> float:
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and (v > 0 or not positive) and (v >= 0 or not nonneg)):
        what = " > 0" if positive else (" >= 0" if nonneg else "")
        raise QuadrigError(f"{where}: {name} = {v!r} must be a finite number{what}")
    return float(v)


@dataclass(frozen=True)
class Step:
    """``size_rad`` [rad] from ``start_s`` [s] on."""

    size_rad: float
    start_s: float = 0.0

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        on = t >= self.start_s
        return np.where(on, self.size_rad, 0.0), np.zeros_like(t)


@dataclass(frozen=True)
class Ramp:
    """Slope ``rate_rad_s`` [rad/s] from ``start_s`` to ``end_s`` [s] (None: forever)."""

    rate_rad_s: float
    start_s: float = 0.0
    end_s: float | None = None

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        end = math.inf if self.end_s is None else self.end_s
        tau = np.clip(t, self.start_s, end) - self.start_s
        on = (t >= self.start_s) & (t < end)
        return self.rate_rad_s * tau, np.where(on, self.rate_rad_s, 0.0)


@dataclass(frozen=True)
class Sine:
    """``A (sin(w (t - start_s) + phase) - sin(phase))`` from ``start_s`` on, w = 2 pi f."""

    amplitude_rad: float
    frequency_hz: float
    start_s: float = 0.0
    phase_rad: float = 0.0

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * math.pi * self.frequency_hz
        on = t >= self.start_s
        arg = w * (t - self.start_s) + self.phase_rad
        v = self.amplitude_rad * (np.sin(arg) - math.sin(self.phase_rad))
        r = self.amplitude_rad * w * np.cos(arg)
        return np.where(on, v, 0.0), np.where(on, r, 0.0)


@dataclass(frozen=True)
class Square:
    """``+-amplitude_rad`` square wave of ``frequency_hz`` from ``start_s`` (module doc)."""

    amplitude_rad: float
    frequency_hz: float
    start_s: float = 0.0
    phase_rad: float = 0.0

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        on = t >= self.start_s
        cycles = self.frequency_hz * (t - self.start_s) + self.phase_rad / (2.0 * math.pi)
        first = (cycles - np.floor(cycles)) < 0.5
        v = np.where(first, self.amplitude_rad, -self.amplitude_rad)
        return np.where(on, v, 0.0), np.zeros_like(t)


@dataclass(frozen=True)
class Table:
    """Piecewise-linear through ``(start_s + times_s[j], values_rad[j])`` (module doc).

    ``times_s`` strictly increasing and >= 0, at least two points; ``source`` names the
    file it came from (for messages).
    """

    times_s: tuple[float, ...]
    values_rad: tuple[float, ...]
    start_s: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        where = f"reference table {self.source or '<table>'}"
        if len(self.times_s) != len(self.values_rad) or len(self.times_s) < 2:
            raise QuadrigError(f"{where}: needs at least two (time, value) points, got "
                               f"{len(self.times_s)} times and {len(self.values_rad)} values")
        if len(self.times_s) > MAX_TABLE_POINTS:
            raise QuadrigError(f"{where}: {len(self.times_s)} points, more than the limit of "
                               f"{MAX_TABLE_POINTS}")
        t = np.asarray(self.times_s, dtype=float)
        if not (np.isfinite(t).all() and np.isfinite(self.values_rad).all()):
            raise QuadrigError(f"{where}: times and values must be finite numbers")
        if t[0] < 0:
            raise QuadrigError(f"{where}: first time {t[0]!r} s must be >= 0")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            j = int(bad[0]) + 1
            raise QuadrigError(f"{where}: times must increase strictly; time {t[j]!r} s (row "
                               f"{j + 1}) follows {t[j - 1]!r} s")

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tt = np.asarray(self.times_s, dtype=float)
        vv = np.asarray(self.values_rad, dtype=float)
        tau = t - self.start_s
        on = tau >= 0
        v = np.interp(tau, tt, vv)
        slope = np.diff(vv) / np.diff(tt)
        j = np.searchsorted(tt, tau, side="right") - 1  # segment index, right-continuous
        inside = (j >= 0) & (j < len(slope))
        r = np.where(inside, slope[np.clip(j, 0, len(slope) - 1)], 0.0)
        return np.where(on, v, 0.0), np.where(on, r, 0.0)


Component = Union[Step, Ramp, Sine, Square, Table]


@dataclass(frozen=True)
class Reference:
    """Per-angle sums of components (module doc); no components anywhere = regulation."""

    phi: tuple[Component, ...] = ()
    theta: tuple[Component, ...] = ()
    psi: tuple[Component, ...] = ()

    def __post_init__(self) -> None:
        for name in ANGLES:
            comps = getattr(self, name)
            if not isinstance(comps, tuple) or not all(
                    isinstance(c, (Step, Ramp, Sine, Square, Table)) for c in comps):
                raise QuadrigError(f"reference {name} = {comps!r} must be a tuple of Step, "
                                   "Ramp, Sine, Square or Table")

    @property
    def is_zero(self) -> bool:
        """True for regulation (no component on any angle)."""
        return not (self.phi or self.theta or self.psi)

    def describe(self, names: tuple[str, ...] = ANGLES) -> str:
        """One line, e.g. ``psi: step 0.5 rad at 1 s`` (``regulation to zero`` if none);
        ``names``: what to call the three angles (the rig's state names)."""
        if self.is_zero:
            return "regulation to zero"
        kinds = {Step: "step", Ramp: "ramp", Sine: "sine", Square: "square", Table: "table"}
        parts = []
        for a, shown in zip(ANGLES, names):
            for c in getattr(self, a):
                what = (f"step {c.size_rad:g} rad" if isinstance(c, Step)
                        else f"square +-{c.amplitude_rad:g} rad, {c.frequency_hz:g} Hz"
                        if isinstance(c, Square) else kinds[type(c)])
                parts.append(f"{shown}: {what} at {c.start_s:g} s")
        return ", ".join(parts)

    def evaluate(self, t: np.ndarray | float) -> np.ndarray:
        """(M, 6) angles and rates [rad, rad/s] at times ``t`` (M,) [s] (a float: (1, 6))."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((len(t), 6))
        for i, name in enumerate(ANGLES):
            for c in getattr(self, name):
                v, r = c.values(t)
                out[:, i] += v
                out[:, 3 + i] += r
        return out

    def check_inside(self, where: str, times: np.ndarray,
                     ranges: dict[str, tuple[float, float]]) -> None:
        """Every angle of the reference strictly inside its joint range at ``times``."""
        if self.is_zero:
            return
        ref = self.evaluate(times)
        for i, name in enumerate(ANGLES):
            lo, hi = ranges[name]
            bad = np.flatnonzero(~((ref[:, i] > lo) & (ref[:, i] < hi)))
            if len(bad):
                k = int(bad[0])
                raise QuadrigError(f"{where}: reference {name} = {ref[k, i]:.6g} rad at t = "
                                   f"{times[k]:.6g} s is outside the joint range "
                                   f"({lo:.4f}, {hi:.4f}) rad")


# ------------------------------------------------------------------------ the TOML table

#: Keys of each component kind in a scenario's ``[reference]`` (required ones first).
KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "step": (("size_rad",), ("start_s",)),
    "ramp": (("rate_rad_s",), ("start_s", "end_s")),
    "sine": (("amplitude_rad", "frequency_hz"), ("start_s", "phase_rad")),
    "square": (("amplitude_rad", "frequency_hz"), ("start_s", "phase_rad")),
    "table": (("file",), ("start_s", "time_column", "column")),
}


def parse_reference(table: object, where: str, base_dir=None,
                    roles: tuple[str, ...] | None = None) -> Reference:
    """A scenario's ``[reference]`` table (docs/references.md) as a :class:`Reference`.

    Each of ``phi``, ``theta``, ``psi`` (the state's first, second, third angle) is one
    component table or an array of them (``[[reference.psi]]``); on a rig whose state
    angles are named by ``roles`` (e.g. ``yaw, pitch, roll``: ``rig.toml`` ``model.state``)
    those names are the keys instead. Every key is checked, unknown keys are refused.
    """
    from pathlib import Path

    if not isinstance(table, dict):
        raise QuadrigError(f"{where}: reference = {table!r} must be a table")
    keys = tuple(roles) if roles is not None else ANGLES
    for k in table:
        if k not in keys:
            raise QuadrigError(f"{where}: unknown key 'reference.{k}' (known: "
                               f"{', '.join('reference.' + a for a in keys)})")
    out: dict[str, tuple[Component, ...]] = {}
    for name, spec in table.items():
        items = spec if isinstance(spec, list) else [spec]
        comps = []
        for j, item in enumerate(items):
            key = f"reference.{name}" + (f"[{j}]" if isinstance(spec, list) else "")
            comps.append(_component(item, where, key, name, base_dir, Path))
        out[ANGLES[keys.index(name)]] = tuple(comps)
    return Reference(**out)


def _component(item: object, where: str, key: str, angle: str, base_dir, Path) -> Component:
    if not isinstance(item, dict):
        raise QuadrigError(f"{where}: {key} = {item!r} must be a table with a 'kind'")
    kind = item.get("kind")
    if kind not in KINDS:
        raise QuadrigError(f"{where}: {key}.kind = {kind!r} must be one of "
                           f"{', '.join(KINDS)}")
    required, optional = KINDS[kind]
    known = {"kind", *required, *optional}
    for k in item:
        if k not in known:
            raise QuadrigError(f"{where}: unknown key '{key}.{k}' for kind {kind!r} (known: "
                               f"{', '.join(sorted(known))})")
    for k in required:
        if k not in item:
            raise QuadrigError(f"{where}: {key} (kind {kind!r}) needs '{k}'")
    start = _finite(where, f"{key}.start_s", item.get("start_s", 0.0), nonneg=True)
    if kind == "step":
        return Step(size_rad=_finite(where, f"{key}.size_rad", item["size_rad"]),
                    start_s=start)
    if kind == "ramp":
        end = item.get("end_s")
        if end is not None:
            end = _finite(where, f"{key}.end_s", end)
            if end <= start:
                raise QuadrigError(f"{where}: {key}.end_s = {end!r} must be after start_s = "
                                   f"{start!r}")
        return Ramp(rate_rad_s=_finite(where, f"{key}.rate_rad_s", item["rate_rad_s"]),
                    start_s=start, end_s=end)
    if kind == "square":
        return Square(amplitude_rad=_finite(where, f"{key}.amplitude_rad",
                                            item["amplitude_rad"]),
                      frequency_hz=_finite(where, f"{key}.frequency_hz", item["frequency_hz"],
                                           positive=True),
                      start_s=start,
                      phase_rad=_finite(where, f"{key}.phase_rad", item.get("phase_rad", 0.0)))
    if kind == "sine":
        return Sine(amplitude_rad=_finite(where, f"{key}.amplitude_rad", item["amplitude_rad"]),
                    frequency_hz=_finite(where, f"{key}.frequency_hz", item["frequency_hz"],
                                         positive=True),
                    start_s=start,
                    phase_rad=_finite(where, f"{key}.phase_rad", item.get("phase_rad", 0.0)))
    # table
    f = item["file"]
    if not isinstance(f, str) or not f.strip():
        raise QuadrigError(f"{where}: {key}.file = {f!r} must be a non-empty string")
    tcol = item.get("time_column", "t_s")
    col = item.get("column", f"{angle}_rad")
    for k, v in (("time_column", tcol), ("column", col)):
        if not isinstance(v, str) or not v.strip():
            raise QuadrigError(f"{where}: {key}.{k} = {v!r} must be a non-empty string")
    p = Path(f)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    times, values = read_table(p, tcol, col, f"{where}: {key}.file = {f!r}")
    return Table(times_s=times, values_rad=values, start_s=start, source=str(p))


def read_table(path, time_column: str, column: str,
               where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Columns ``time_column`` [s] and ``column`` [rad] of a CSV file with a header row
    (at most :data:`MAX_TABLE_BYTES` bytes and :data:`MAX_TABLE_POINTS` rows)."""
    import csv
    import io
    import os
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise QuadrigError(f"{where}: cannot read {path}: {e.strerror or e}") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise QuadrigError(f"{where}: {path} is not a regular file")
        if st.st_size > MAX_TABLE_BYTES:
            raise QuadrigError(f"{where}: {path} has {st.st_size} bytes, more than the limit "
                               f"of {MAX_TABLE_BYTES}")
        os.set_blocking(fd, True)
        raw = fh.read(MAX_TABLE_BYTES + 1)
    if len(raw) > MAX_TABLE_BYTES:
        raise QuadrigError(f"{where}: {path} is longer than the limit of {MAX_TABLE_BYTES} "
                           "bytes")
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise QuadrigError(f"{where}: {path} is not UTF-8 text") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise QuadrigError(f"{where}: {path} is empty (needs a header row)")
    header = [h.strip() for h in rows[0]]
    for c in (time_column, column):
        if c not in header:
            raise QuadrigError(f"{where}: {path} has no column {c!r} (columns: "
                               f"{', '.join(header)})")
    it, iv = header.index(time_column), header.index(column)
    if len(rows) - 1 > MAX_TABLE_POINTS:
        raise QuadrigError(f"{where}: {path} has {len(rows) - 1} rows, more than the limit of "
                           f"{MAX_TABLE_POINTS}")
    times, values = [], []
    for n, r in enumerate(rows[1:], start=2):
        try:
            tv, vv = float(r[it]), float(r[iv])
        except (IndexError, ValueError):
            raise QuadrigError(f"{where}: {path} line {n}: {r!r} lacks a number in column "
                               f"{time_column!r} or {column!r}") from None
        if not (math.isfinite(tv) and math.isfinite(vv)):
            raise QuadrigError(f"{where}: {path} line {n}: {r!r} is not finite")
        times.append(tv)
        values.append(vv)
    return tuple(times), tuple(values)


# ------------------------------------------------------------- the command-line shortcut

#: What ``quadrig run --reference`` takes, for messages and the help.
STEP_SYNTAX = "ANGLE=SIZE_RAD[@START_S], ANGLE one of phi, theta, psi (e.g. psi=0.5@1)"


def parse_steps(items: list[str] | tuple[str, ...]) -> Reference:
    """The :class:`Reference` of ``quadrig run --reference`` items: each
    ``ANGLE=SIZE_RAD[@START_S]`` is a :class:`Step` of ``SIZE_RAD`` [rad] on that angle from
    ``START_S`` [s] (default 0); at most one item per angle; angles not named have
    reference zero. A malformed item is a one-line error naming it."""
    out: dict[str, tuple[Component, ...]] = {}
    for text in items:
        where = f"--reference {text!r}"
        angle, eq, rest = text.partition("=")
        angle = angle.strip()
        if not eq:
            raise QuadrigError(f"{where}: expected {STEP_SYNTAX}")
        if angle not in ANGLES:
            from quadrig_mj.plant.params import SEED_ANGLE_NAMES

            words = ", ".join(f"{w} = {a}" for a, w in SEED_ANGLE_NAMES.items())
            raise QuadrigError(f"{where}: angle {angle!r} must be one of {', '.join(ANGLES)} "
                               f"(the seed's words: {words})")
        if angle in out:
            raise QuadrigError(f"{where}: {angle} has a step already (one --reference per "
                               "angle; a scenario file's [reference] adds several)")
        size, at, start = rest.partition("@")
        values = []
        for what, v in (("SIZE_RAD", size), ("START_S", start if at else "0")):
            try:
                values.append(float(v))
            except ValueError:
                raise QuadrigError(f"{where}: {what} {v.strip()!r} is not a number (expected "
                                   f"{STEP_SYNTAX})") from None
        size_rad = _finite(where, "SIZE_RAD", values[0])
        start_s = _finite(where, "START_S", values[1], nonneg=True)
        out[angle] = (Step(size_rad=size_rad, start_s=start_s),)
    return Reference(**out)
