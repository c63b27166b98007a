"""The convergence plot of a robust tuning (from the gains-file entries alone)."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from quadrig_mj.outputs import AtomicOutput


def plot_convergence(entries: Mapping[str, Mapping[str, Any]], path: str | Path,
                     force: bool = False) -> None:
    """Per controller and CMA-ES generation: the fewest failed design runs of any
    candidate, the 90th-percentile ITSE of the best candidate without failures so far,
    and how many candidates had no failure (all read from the entries' ``history_*``:
    a score is ``failures * FAILURE_PENALTY + p90``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadrig_mj.studies.robust import FAILURE_PENALTY

    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True,
                                        gridspec_kw={"height_ratios": [1, 2, 1]})
    for name, e in entries.items():
        best = [float(v) for v in e.get("history_best", [])]
        so_far = [float(v) for v in e.get("history_best_so_far", [])]
        gens = list(range(1, len(best) + 1))
        fails = [int(v // FAILURE_PENALTY) for v in best]
        line, = ax0.plot(gens, fails, "-o", ms=3, label=name)
        feas = [(g, v) for g, v in zip(gens, so_far) if v < FAILURE_PENALTY]
        if feas:
            ax1.plot(*zip(*feas), "-o", ms=3, color=line.get_color())
        ax2.plot(gens, e.get("history_feasible", []), "-o", ms=3, color=line.get_color())
    ax0.set_ylabel("fewest failed\ndesign runs")
    ax0.set_title("robust tuning (CMA-ES), per generation")
    ax0.legend(fontsize=8, ncol=2)
    ax1.set_yscale("log")
    ax1.set_ylabel("p90 ITSE [rad² s²]\nbest without failure so far")
    ax2.set_ylabel("candidates\nwithout failure")
    ax2.set_xlabel("generation")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    with AtomicOutput(Path(path), force=force) as out:
        out.file.write(buf.getvalue())
