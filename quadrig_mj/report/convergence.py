"""The convergence plot of a robust tuning (from the gains-file entries alone)."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from quadrig_mj.outputs import AtomicOutput


def plot_convergence(entries: Mapping[str, Mapping[str, Any]], path: str | Path,
                     force: bool = False) -> None:
    """Per controller, the best score of each CMA-ES generation and the best so far
    (log scale; a score of ``n * 1e6 + p90`` means ``n`` failed design runs), and the
    number of candidates without a failure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadrig_mj.studies.robust import FAILURE_PENALTY

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    for name, e in entries.items():
        best = e.get("history_best", [])
        so_far = e.get("history_best_so_far", [])
        gens = range(1, len(best) + 1)
        line, = ax.semilogy(gens, so_far, "-", label=f"{name} (best so far)")
        ax.semilogy(gens, best, ".", color=line.get_color())
        ax2.plot(gens, e.get("history_feasible", []), "-o", ms=3, color=line.get_color())
    ax.axhline(FAILURE_PENALTY, color="0.5", lw=0.8, ls="--")
    ax.text(1, FAILURE_PENALTY * 1.2, "above: design runs failed (1e6 each)", fontsize=8,
            color="0.4")
    ax.set_ylabel("score: failures x 1e6 + p90 ITSE [rad² s²]")
    ax.set_title("robust tuning (CMA-ES): best candidate per generation")
    ax.legend(fontsize=8)
    ax2.set_ylabel("candidates\nwithout failure")
    ax2.set_xlabel("generation")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    with AtomicOutput(Path(path), force=force) as out:
        out.file.write(buf.getvalue())
