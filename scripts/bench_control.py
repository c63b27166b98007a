"""Per-control-step cost of fixed LQR, warm-started gain scheduling and a full CARE per step.

All three run the same closed-loop scenario (``Scenario()``: the seed's initial state on
the MuJoCo rig) through :func:`quadrig_mj.sim.loop.simulate`; only the time spent inside
``controller.update`` (the batch interface with N = 1) is counted. The full-solve baseline is the gain-scheduled controller
with ``force_full_solve`` (``scipy.linalg.solve_continuous_are`` every step), so both
variants share the linearization and the control law. Also times the two ways of solving
the 6x6 Lyapunov equation of a Newton-Kleinman step.

Targets (issue 3): gain scheduling >= 15x faster per step than the full solve, with ITSE
within 0.1 % of the full-solve run. ITSE = int t |(phi, theta, psi)|^2 dt by the trapezoid
rule over the run's samples [rad^2 s^2].

Usage: ``python scripts/bench_control.py [--duration S]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# Single-threaded BLAS: 6x6 problems gain nothing from threads, and on a loaded machine
# waking BLAS threads inside solve_continuous_are costs up to tens of ms per call.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402  (after the thread settings)
import scipy.linalg  # noqa: E402

from quadrig_controllers import make
from quadrig_controllers.gain_scheduled import solve_lyapunov_sym
from quadrig_mj.plant.analytic import LumpedParams, seed_linearization
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.model import load_rig
from quadrig_mj.sim.loop import Scenario, simulate

SPEEDUP_TARGET = 15.0
ITSE_TOLERANCE = 1e-3


class Timed:
    """Wraps a batch controller and records the wall time of every ``update`` call [s].

    Itself a batch controller (``batch = True``), so the simulator does not wrap it.
    """

    batch = True

    def __init__(self, controller) -> None:
        self.controller = controller
        self.name = controller.name
        self.model = controller.model
        self.config = controller.config
        self.times: list[float] = []

    def reset(self, n: int = 1) -> None:
        self.times.clear()
        self.controller.reset(n)

    def update(self, t, x, omega):
        t0 = time.perf_counter()
        cmd = self.controller.update(t, x, omega)
        self.times.append(time.perf_counter() - t0)
        return cmd


def itse(result) -> float:
    e2 = np.sum(result.x[:, :3] ** 2, axis=1)
    return float(np.trapezoid(result.t * e2, result.t))


def time_calls(fn, n: int) -> float:
    """Median wall time of ``fn()`` over n calls [s]."""
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts))


def replay(model: LumpedParams, result, block: int = 250) -> tuple[np.ndarray, np.ndarray]:
    """Per-call times [s] of warm-started and full-solve gain scheduling on the same inputs.

    The two variants take turns every ``block`` steps (call-by-call alternation would let
    the large CARE solve evict the small one's working set and slow it down).
    """
    ctrls = (make("gain-scheduled", model), make("gain-scheduled", model,
                                                 {"force_full_solve": True}))
    times = (np.empty(result.n), np.empty(result.n))
    clock = time.perf_counter
    xs, oms = result.x[:, None, :], result.omega[:, None, :]  # one run: rows of N = 1
    for ctrl in ctrls:
        ctrl.reset(1)
    for k0 in range(0, result.n, block):
        for ctrl, ts in zip(ctrls, times):
            for k in range(k0, min(k0 + block, result.n)):
                t0 = clock()
                ctrl.update(result.t[k], xs[k], oms[k])
                ts[k] = clock() - t0
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=Scenario().duration_s,
                    help="simulated time per run [s]")
    args = ap.parse_args(argv)
    try:
        scenario = Scenario(duration_s=args.duration)
        model = LumpedParams.from_rig(load_rig().params)
        runs = {
            "lqr (fixed gain)": make("lqr", model),
            "gain-scheduled (warm Newton-Kleinman)": make("gain-scheduled", model),
            "gain-scheduled (full CARE every step)": make("gain-scheduled", model,
                                                          {"force_full_solve": True}),
        }
    except QuadrigError as e:
        print(f"bench_control: {e}", file=sys.stderr)
        return 2
    print(f"scenario: initial angles {scenario.initial_angles_rad} rad, "
          f"{scenario.duration_s:g} s, control period {scenario.control_period_s * 1e3:g} ms")
    print(f"{'controller':40s} {'mean us/step':>12s} {'median us/step':>14s} {'ITSE':>12s} "
          f"{'status':>8s}")
    out = {}
    for label, ctrl in runs.items():
        timed = Timed(ctrl)
        res = simulate(scenario, timed)
        ts = np.array(timed.times) * 1e6
        out[label] = (ts.mean(), np.median(ts), itse(res), res)
        print(f"{label:40s} {ts.mean():12.1f} {np.median(ts):14.1f} {out[label][2]:12.6g} "
              f"{res.status:>8s}")
    (lq, warm, full) = out.values()
    gs = warm[3].info
    iters = gs["riccati_iterations"].astype(int)
    print(f"warm-started run: Newton steps per control step {np.bincount(iters).tolist()} "
          f"(counts for 0, 1, 2, ... steps), fallbacks to the full solve "
          f"{int(gs['fallbacks'][-1])}, max CARE residual / ||Q|| "
          f"{np.nanmax(gs['riccati_residual']):.2e}")
    print(f"closed-loop runs: full solve / warm start = {full[0] / warm[0]:.1f}x (means), "
          f"{full[1] / warm[1]:.1f}x (medians); warm start / fixed LQR = "
          f"{warm[1] / lq[1]:.1f}x (medians)")
    # The runs above are seconds apart on a shared machine; for the ratio, replay the warm
    # run's measured inputs to fresh copies of both variants, taking turns, so that both
    # see the same machine load.
    tw, tf = replay(model, warm[3])
    speed_mean, speed_median = tf.mean() / tw.mean(), np.median(tf) / np.median(tw)
    print(f"interleaved replay: warm {tw.mean() * 1e6:.1f} us mean / {np.median(tw) * 1e6:.1f} us "
          f"median, full {tf.mean() * 1e6:.1f} / {np.median(tf) * 1e6:.1f} us")
    print(f"speed-up of warm start over full solve: {speed_mean:.1f}x (means), "
          f"{speed_median:.1f}x (medians); target >= {SPEEDUP_TARGET:g}x: "
          f"{'met' if min(speed_mean, speed_median) >= SPEEDUP_TARGET else 'NOT met'}")
    itse_rel = abs(warm[2] - full[2]) / full[2]
    print(f"ITSE difference warm vs full: {itse_rel:.2e} relative; target <= "
          f"{ITSE_TOLERANCE:g}: {'met' if itse_rel <= ITSE_TOLERANCE else 'NOT met'}")

    # The Lyapunov solve inside one Newton-Kleinman step, two ways.
    ctrl = runs["gain-scheduled (warm Newton-Kleinman)"]
    k = len(warm[3].t) // 10
    A, B = seed_linearization(model, warm[3].x[k], warm[3].omega[k])
    K = B.T @ ctrl.P_hover / ctrl.r
    Acl, W = A - B @ K, ctrl.Q + ctrl.r * K.T @ K
    t21 = time_calls(lambda: solve_lyapunov_sym(Acl, W), 2000)
    tsp = time_calls(lambda: scipy.linalg.solve_continuous_lyapunov(Acl.T, -W), 2000)
    tcare = time_calls(lambda: scipy.linalg.solve_continuous_are(A, B, ctrl.Q, ctrl.R), 300)
    print(f"6x6 Lyapunov solve: 21-unknown linear system {t21 * 1e6:.1f} us, "
          f"scipy solve_continuous_lyapunov {tsp * 1e6:.1f} us ({tsp / t21:.1f}x slower); "
          f"scipy solve_continuous_are {tcare * 1e6:.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
