"""How wrong the seed's model (eqs. 2.1-2.3, corrected conventions) is across the rig's range.

Usage::

    python scripts/plot_model_error.py [--out FILE.png]   # default ./model_error.png
    python scripts/plot_model_error.py --out docs/figures/model_error.png   # the docs figure

Compares the seed's angular accelerations with the exact speed-locked ones
(``ExactModel.locked_accel``, which tests/test_analytic.py checks against MuJoCo's own
mass matrix and forces to 1e-9) and plots the relative error
``|a_seed - a_exact| / |a_exact|``:

(a) over the two tilt angles (+-40 deg) at zero rates, (b) against the magnitude of the
frame rates (0..5 rad/s) at three tilts, worst case over 64 rate directions.

Both use the rotor speeds hover + ``DELTA_OMEGA`` (a command that asks for torque about all
three axes), so the exact acceleration is never zero. Prints the figures that
docs/model.md quotes.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
from scipy.stats import qmc

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quadrig_mj.plant.analytic import ExactModel, LumpedParams, seed_accel  # noqa: E402
from quadrig_mj.plant.model import load_rig  # noqa: E402

#: Rotor-speed deviation from hover [rad/s]: torques about x, y (and a little about z).
DELTA_OMEGA = np.array([-10.0, -5.0, 10.0, 5.0])
#: Seeded rate directions (unit vectors), shared by every tilt and rate magnitude.
N_DIRECTIONS = 64


def relative_error(exact: ExactModel, lumped: LumpedParams, x: np.ndarray,
                   omega: np.ndarray) -> float:
    """|a_seed - a_exact| / |a_exact| at frame state ``x`` and rotor speeds ``omega``."""
    a_ex = exact.locked_accel(x, omega)
    a_seed = seed_accel(lumped, x, omega)
    return float(np.linalg.norm(a_seed - a_ex) / np.linalg.norm(a_ex))


def rate_directions(n: int = N_DIRECTIONS) -> np.ndarray:
    """``n`` deterministic unit vectors (scrambled Sobol, seeded, mapped to the sphere)."""
    u = qmc.Sobol(2, scramble=True, seed=3).random(n)
    z = 2 * u[:, 0] - 1
    a = 2 * np.pi * u[:, 1]
    r = np.sqrt(1 - z**2)
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


def compute(n_angles: int = 41, n_rates: int = 26) -> dict[str, np.ndarray]:
    rig = load_rig()
    p = rig.params
    exact, lumped = ExactModel(p), LumpedParams.from_rig(p)
    omega = p.omega_hover + DELTA_OMEGA
    lim = rig.joint_range("phi")[1]
    assert np.isclose(rig.joint_range("theta")[1], lim)
    ang = np.linspace(-lim, lim, n_angles)
    grid = np.array([[relative_error(exact, lumped, np.array([ph, th, 0, 0, 0, 0]), omega)
                      for ph in ang] for th in ang])
    rates = np.linspace(0, 5.0, n_rates)
    dirs = rate_directions()
    tilts = np.radians([0.0, 20.0, 40.0])
    worst = np.array([[max(relative_error(exact, lumped,
                                          np.concatenate([[t, t, 0], r * u]), omega)
                           for u in dirs) for r in rates] for t in tilts])
    seed_start = relative_error(exact, lumped, np.array([0.5, 0.3, -0.2, 0, 0, 0]), omega)
    return {"angles": ang, "grid": grid, "rates": rates, "tilts": tilts, "worst": worst,
            "seed_start": np.array(seed_start)}


def summary(r: dict[str, np.ndarray]) -> list[str]:
    ang, grid, rates, worst = r["angles"], r["grid"], r["rates"], r["worst"]
    inner = np.abs(ang) <= np.radians(10) + 1e-12
    out = [f"zero rates, |phi|,|theta| <= 10 deg: max {grid[np.ix_(inner, inner)].max():.1%}",
           f"zero rates, |phi|,|theta| <= 40 deg: max {grid.max():.1%}",
           f"zero rates at the seed's start (0.5, 0.3, -0.2) rad: {float(r['seed_start']):.1%}"]
    for i, t in enumerate(r["tilts"]):
        for rate in (1.0, 2.0, 5.0):
            k = int(np.argmin(np.abs(rates - rate)))
            out.append(f"tilt {np.degrees(t):4.0f} deg, rates {rates[k]:.0f} rad/s: worst "
                       f"{worst[i, k]:.0%}")
    return out


def plot(r: dict[str, np.ndarray], out: Path) -> None:
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    deg = np.degrees(r["angles"])
    im = ax0.pcolormesh(deg, deg, 100 * r["grid"], shading="nearest", cmap="viridis")
    cs = ax0.contour(deg, deg, 100 * r["grid"], levels=[1, 5, 10, 20, 40], colors="w",
                     linewidths=0.8)
    ax0.clabel(cs, fmt="%g %%", fontsize=8)
    fig.colorbar(im, ax=ax0, label="relative error [%]")
    ax0.set(xlabel="phi [deg]", ylabel="theta [deg]", aspect="equal",
            title="(a) zero rates, hover + dOmega")
    for i, t in enumerate(r["tilts"]):
        ax1.semilogy(r["rates"][1:], 100 * r["worst"][i, 1:],
                     label=f"phi = theta = {np.degrees(t):.0f} deg")
    ax1.set(xlabel="|frame rates| [rad/s]", ylabel="worst relative error [%]",
            title=f"(b) worst over {N_DIRECTIONS} rate directions")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend()
    fig.suptitle("Seed model (eqs. 2.1-2.3, corrected) vs exact speed-locked gimbal dynamics")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("model_error.png"),
                    help="figure (default ./model_error.png; the docs' figure is "
                    "docs/figures/model_error.png)")
    args = ap.parse_args(argv)
    r = compute()
    plot(r, args.out)
    print(f"wrote {args.out}")
    for line in summary(r):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
