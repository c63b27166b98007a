"""Cost of the rotor model per physics step, against bare ``mj_step`` in the same run.

Usage::

    python scripts/bench_step.py [--steps 20000] [--repeats 7]

Both loops run the same model from the same hover state for the same number of steps, one
Python-level call per step (as the closed-loop simulation does):

* baseline: ``mujoco.mj_step(model, data)`` with the aero controls held fixed;
* rotor model: ``RotorDrive.step(n)``, which writes ``ctrl = Omega^2`` before every step.

Each figure is the best of ``--repeats`` runs (the least disturbed by other processes).
The ratio is the number that matters; the target is at most 1.30.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mujoco

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from quadrig_mj.plant.model import load_rig  # noqa: E402
from quadrig_mj.plant.rotor import RotorDrive  # noqa: E402

TARGET_RATIO = 1.30


def _bare(model: mujoco.MjModel, data: mujoco.MjData, n: int) -> None:
    step = mujoco.mj_step
    for _ in range(n):
        step(model, data)


def best_us_per_step(run, reset, n: int, repeats: int) -> float:
    """Best wall time per step [us] of ``run(n)`` over ``repeats`` runs, each after reset."""
    best = float("inf")
    for _ in range(repeats):
        reset()
        t0 = time.perf_counter()
        run(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20000, help="physics steps per run")
    ap.add_argument("--repeats", type=int, default=7, help="runs per figure (best is kept)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        print("bench_step: --steps and --repeats must be >= 1", file=sys.stderr)
        return 2
    rig = load_rig()
    m = rig.model
    d = rig.make_data("hover")
    drive = RotorDrive(rig, d)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "hover")

    def reset() -> None:
        mujoco.mj_resetDataKeyframe(m, d, key)
        mujoco.mj_forward(m, d)

    _bare(m, d, 1000)  # warm-up (caches, lazy allocations)
    drive.step(1000)
    # Interleave the two measurements so slow drifts of the machine hit both alike.
    bare, rotor = float("inf"), float("inf")
    for _ in range(args.repeats):
        bare = min(bare, best_us_per_step(lambda n: _bare(m, d, n), reset, args.steps, 1))
        rotor = min(rotor, best_us_per_step(drive.step, reset, args.steps, 1))
    c_loop = best_us_per_step(lambda n: mujoco.mj_step(m, d, nstep=n), reset, args.steps,
                              args.repeats)
    ratio = rotor / bare
    print(f"model {rig.path.name}: {m.nv} dof, timestep {m.opt.timestep * 1e3:g} ms, "
          f"{args.steps} steps x best of {args.repeats}")
    print(f"bare mj_step (Python loop)      {bare:8.3f} us/step")
    print(f"RotorDrive.step (rotor model)   {rotor:8.3f} us/step")
    print(f"ratio rotor / bare              {ratio:8.3f}   (target <= {TARGET_RATIO:.2f}: "
          f"{'met' if ratio <= TARGET_RATIO else 'MISSED'})")
    print(f"for reference: mj_step(nstep) C loop {c_loop:8.3f} us/step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
