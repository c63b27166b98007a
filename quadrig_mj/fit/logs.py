"""Logged runs for ``quadrig fit``: quadrig's MCAP recordings and CSV files, as arrays.

A :class:`Log` holds the measured angles (yaw, pitch, roll) [rad], the commands applied
from each sample to the next, in the rig's input order, and the references when the log
has them. The command columns of a CSV follow from the rig's input kind and actuators:

* ``voltage``: ``v_<actuator>`` [V], e.g. ``v_front, v_back, v_right, v_left`` (Hover);
* ``rotor-speed``: ``omega1`` ... ``omega<n>`` [rad/s] in the rig's actuator order.

Every CSV value is checked: a missing or unknown column, a value that is not a finite
number, times that do not increase are one-line :class:`QuadrigError` naming them.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.limits import MAX_LOG_CSV_BYTES
from quadrig_mj.outputs import open_regular, read_text
from quadrig_mj.plant.rigdesc import ANGLE_ROLES, RigDescription

__all__ = ["Log", "csv_columns", "input_columns", "parse_window", "read_log", "write_csv"]

#: The CSV's time column [s].
TIME_COLUMN = "t_s"


@dataclass(frozen=True)
class Log:
    """One logged run. ``angles`` and ``reference`` (or None) are (n, 3) [rad] in
    :data:`~quadrig_mj.plant.rigdesc.ANGLE_ROLES` order (yaw, pitch, roll); ``inputs``
    (n, n_u) the command applied from ``t[i]`` to ``t[i + 1]``, columns ``input_names``."""

    source: str
    t: np.ndarray
    angles: np.ndarray
    inputs: np.ndarray
    input_names: tuple[str, ...]
    reference: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def period_s(self) -> float:
        """The median sample period [s]."""
        return float(np.median(np.diff(self.t)))

    def window(self, t0: float, t1: float, what: str = "--window") -> "Log":
        """The samples with ``t0 <= t <= t1`` (one-line error if fewer than two)."""
        keep = (self.t >= t0 - 1e-9) & (self.t <= t1 + 1e-9)
        if keep.sum() < 2:
            raise QuadrigError(f"{what} {t0:g}:{t1:g}: the log {self.source} has "
                               f"{int(keep.sum())} samples there (it spans "
                               f"{self.t[0]:g} to {self.t[-1]:g} s)")
        return replace(self, t=self.t[keep], angles=self.angles[keep],
                       inputs=self.inputs[keep],
                       reference=None if self.reference is None else self.reference[keep])


def input_columns(kind: str, actuators: tuple[str, ...]) -> tuple[str, ...]:
    """The CSV command columns of a rig of input ``kind`` with ``actuators`` (module doc)."""
    if kind == "voltage":
        return tuple(f"v_{a}" for a in actuators)
    if kind == "rotor-speed":
        return tuple(f"omega{i + 1}" for i in range(len(actuators)))
    raise QuadrigError(f"input kind {kind!r}: a log's command columns are known for the "
                       "kinds voltage and rotor-speed")


def csv_columns(kind: str, actuators: tuple[str, ...]) -> tuple[tuple[str, ...],
                                                               tuple[str, ...]]:
    """(required, optional) CSV columns for a rig (module doc)."""
    required = (TIME_COLUMN,) + tuple(f"{r}_rad" for r in ANGLE_ROLES) \
        + input_columns(kind, actuators)
    return required, tuple(f"{r}_ref_rad" for r in ANGLE_ROLES)


def parse_window(text: str | None, what: str = "--window") -> tuple[float, float] | None:
    """``"T0:T1"`` [s] as (t0, t1), either side may be empty (the log's start or end)."""
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        t0 = float(a) if a.strip() else -math.inf
        t1 = float(b) if b.strip() else math.inf
    except ValueError:
        t0 = t1 = math.nan
    if not sep or math.isnan(t0) or math.isnan(t1) or not t0 < t1:
        raise QuadrigError(f"{what} {text!r} must be T0:T1 in seconds with T0 < T1 "
                           "(either may be left out)")
    return t0, t1


def read_log(path: str | os.PathLike[str], rig: RigDescription) -> Log:
    """Read a CSV or MCAP log (by content: MCAP's magic bytes, else CSV) for ``rig``."""
    p = Path(path)
    with open_regular(p, "a log (CSV or MCAP)") as f:
        head = f.read(8)
    from quadrig_mj.recording.mcapio import MAGIC

    if head.startswith(MAGIC[:len(head)]) and len(head) >= len(MAGIC):
        return _read_mcap(p, rig)
    return _read_csv(p, rig.kind, rig.actuators)


def _read_csv(p: Path, kind: str, actuators: tuple[str, ...]) -> Log:
    text = read_text(p, "a CSV log", MAX_LOG_CSV_BYTES, utf8="a UTF-8 CSV file")
    rows = csv.reader(io.StringIO(text))
    header = next(rows, None)
    if not header:
        raise QuadrigError(f"{p}: empty file (a CSV log starts with a header line)")
    header = [h.strip() for h in header]
    required, optional = csv_columns(kind, actuators)
    for h in header:
        if h not in required and h not in optional:
            raise QuadrigError(f"{p}: unknown column {h!r} (this rig's columns: "
                               f"{', '.join(required + optional)})")
        if header.count(h) > 1:
            raise QuadrigError(f"{p}: column {h!r} appears twice")
    for r in required:
        if r not in header:
            raise QuadrigError(f"{p}: missing column {r!r} (a {kind} rig's log has "
                               f"{', '.join(required)})")
    data = []
    for lineno, row in enumerate(rows, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise QuadrigError(f"{p} line {lineno}: {len(row)} values, the header has "
                               f"{len(header)}")
        vals = []
        for name, cell in zip(header, row):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise QuadrigError(f"{p} line {lineno}: {name} = {cell.strip()!r} is not a "
                                   "finite number")
            vals.append(v)
        data.append(vals)
    if len(data) < 2:
        raise QuadrigError(f"{p}: {len(data)} data rows; a log needs at least two")
    a = np.array(data)
    col = {h: a[:, i] for i, h in enumerate(header)}
    t = col[TIME_COLUMN]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise QuadrigError(f"{p} line {i + 3}: t_s = {float(t[i + 1])!r} does not increase "
                           f"(the line before has {float(t[i])!r})")
    refs = [f"{r}_ref_rad" for r in ANGLE_ROLES]
    have = [r in col for r in refs]
    if any(have) and not all(have):
        missing = [r for r, h in zip(refs, have) if not h]
        raise QuadrigError(f"{p}: the references need all three columns (missing "
                           f"{', '.join(missing)})")
    ref = np.stack([col[r] for r in refs], axis=1) if all(have) else None
    names = input_columns(kind, actuators)
    return Log(source=str(p), t=t, angles=np.stack([col[f"{r}_rad"] for r in ANGLE_ROLES],
                                                  axis=1),
               inputs=np.stack([col[n] for n in names], axis=1), input_names=names,
               reference=ref)


def _read_mcap(p: Path, rig: RigDescription) -> Log:
    """A quadrig recording of a run on ``rig``'s kind of rig: its recorded angles (the
    plant's, not quantized) and references at the control steps, in the rig's state
    order, and the inputs: on a voltage rig the voltages the motors got during each
    sample (after the board's delay, if any), on a rotor-speed rig the commands."""
    from quadrig_mj.recording.reader import load_recording

    rec = load_recording(p)
    n = len(rec.t_cmd)
    if n < 2:
        raise QuadrigError(f"{p}: the recording has {n} control steps; a log needs two")
    if rec.input_kind != rig.kind or tuple(rec.input_names) != tuple(rig.actuators):
        raise QuadrigError(f"{p}: a recording of a {rec.input_kind} rig with inputs "
                           f"{', '.join(rec.input_names)}; rig {rig.name} is a {rig.kind} "
                           f"rig with inputs {', '.join(rig.actuators)}")
    order = [rig.state.index(r) for r in ANGLE_ROLES]  # the recording's state order -> roles
    angles = rec.angles[:n][:, order]
    ref = rec.angles_ref[:n][:, order]
    inputs = rec.u[1:n + 1] if rig.kind == "voltage" else rec.u_cmd
    return Log(source=str(p), t=rec.t_cmd.copy(), angles=angles.copy(),
               inputs=np.array(inputs, dtype=float), input_names=input_columns(
                   rig.kind, tuple(rig.actuators)), reference=ref.copy())


def write_csv(log: Log, digits: int | None = None) -> str:
    """A log as CSV text in the column layout :func:`read_log` reads: floats exact, or
    to ``digits`` significant digits."""
    cols = [TIME_COLUMN] + [f"{r}_rad" for r in ANGLE_ROLES]
    mats = [log.t[:, None], log.angles]
    if log.reference is not None:
        cols += [f"{r}_ref_rad" for r in ANGLE_ROLES]
        mats.append(log.reference)
    cols += list(log.input_names)
    mats.append(log.inputs)
    a = np.concatenate(mats, axis=1)
    lines = [",".join(cols)]
    fmt = repr if digits is None else (lambda v: f"{v:.{digits}g}")
    lines += [",".join(fmt(float(v)) for v in row) for row in a]
    return "\n".join(lines) + "\n"
