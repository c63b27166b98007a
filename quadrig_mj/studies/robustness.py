"""What counts as a failure, and the summary of a set of runs (one definition for the
robust tuner, the robustness tables of the report and the goal checks).

A run *fails* when it does not end with status ``ok`` (a stop, a MuJoCo reset, a NaN, a
controller error, or ``saturated``: commands cut by the rotor limits for longer than the
scenario allows) or when it ends farther than :data:`~quadrig_mj.sim.metrics.SETTLE_TOL_RAD`
(0.01 rad) from the reference on any angle (``max_final_error_rad``, the largest angle
error over the last second).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from quadrig_mj.sim.metrics import SETTLE_TOL_RAD


def failure_reason(row: Mapping[str, Any], tol_rad: float = SETTLE_TOL_RAD) -> str:
    """Why a run (a sweep-table row or a metrics mapping) failed: its status when not
    ``ok``, ``"not regulated"`` when its final error exceeds ``tol_rad``; ``""`` if it
    did not fail."""
    status = str(row.get("status", ""))
    if status != "ok":
        return status or "no status"
    err = row.get("max_final_error_rad")
    if not (isinstance(err, (int, float)) and err <= tol_rad):
        return "not regulated"
    itse = row.get("itse")
    if not (isinstance(itse, (int, float)) and math.isfinite(itse)):
        return "no ITSE"
    return ""


def is_failure(row: Mapping[str, Any], tol_rad: float = SETTLE_TOL_RAD) -> bool:
    """True when :func:`failure_reason` gives a reason."""
    return failure_reason(row, tol_rad) != ""


@dataclass(frozen=True)
class SetSummary:
    """Summary of a set of runs of one controller and gains.

    ``itse_*`` are over the runs that did not fail [rad^2 s^2] (NaN when none);
    ``worst_final_error_rad`` over all runs (inf when a run has none); ``reasons`` counts
    the failures by reason.
    """

    runs: int
    failures: int
    itse_median: float
    itse_p90: float
    itse_p95: float
    itse_max: float
    worst_final_error_rad: float
    reasons: tuple[tuple[str, int], ...]

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["reasons"] = dict(self.reasons)
        return d


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q``-th percentile (linear interpolation, numpy's default) or NaN if empty."""
    v = np.asarray(list(values), dtype=float)
    return float(np.percentile(v, q)) if v.size else math.nan


def summarize(rows: Iterable[Mapping[str, Any]], tol_rad: float = SETTLE_TOL_RAD) -> SetSummary:
    """:class:`SetSummary` of ``rows`` (sweep-table rows or metrics mappings)."""
    rows = list(rows)
    reasons: dict[str, int] = {}
    itse = []
    worst = 0.0
    for r in rows:
        why = failure_reason(r, tol_rad)
        if why:
            reasons[why] = reasons.get(why, 0) + 1
        else:
            itse.append(float(r["itse"]))
        err = r.get("max_final_error_rad")
        err = float(err) if isinstance(err, (int, float)) and not math.isnan(err) else math.inf
        worst = max(worst, err)
    return SetSummary(runs=len(rows), failures=sum(reasons.values()),
                      itse_median=percentile(itse, 50), itse_p90=percentile(itse, 90),
                      itse_p95=percentile(itse, 95),
                      itse_max=max(itse) if itse else math.nan,
                      worst_final_error_rad=worst if rows else math.nan,
                      reasons=tuple(sorted(reasons.items())))
