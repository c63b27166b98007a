"""``quadrig hover``: the open-loop rig at hover rotor speed, started with a small tilt.

With all four rotors at Omega_ss the torques cancel and gravity exerts none (the centre of
mass is the centre of rotation), so the frame keeps its initial attitude: a quick check
that the model is balanced.
"""

from __future__ import annotations

import argparse
import math


from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hover", help="simulate the rig at hover with a small tilt, print "
                       "the attitude", description=__doc__)
    p.add_argument("--model", default=None, help="MJCF file (default models/rig.xml)")
    p.add_argument("--initial", nargs=3, type=float, metavar=("PHI", "THETA", "PSI"),
                   default=(0.05, -0.03, 0.0), help="initial angles [rad]")
    p.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    p.add_argument("--every", type=float, default=0.25, help="print interval [s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from quadrig_mj.plant.model import load_rig
    from quadrig_mj.plant.rotor import RotorDrive

    for name, v in (("--duration", args.duration), ("--every", args.every)):
        if not (math.isfinite(v) and v > 0):
            raise QuadrigError(f"{name} {v!r} must be a finite number > 0")
    rig = load_rig(args.model)
    for name, a in zip(("phi", "theta", "psi"), args.initial):
        lo, hi = rig.joint_range(name)
        if not (math.isfinite(a) and lo < a < hi):
            raise QuadrigError(f"--initial {name} = {a} rad is outside the joint range "
                               f"({lo:.4f}, {hi:.4f})")
    d = rig.make_data("hover")
    rig.set_state(d, np.concatenate([args.initial, np.zeros(3)]))
    drive = RotorDrive(rig, d)
    drive.command(np.full(4, rig.params.omega_hover))
    dt = rig.model.opt.timestep
    every = max(1, round(args.every / dt))
    n = round(args.duration / dt)
    print(f"rig {rig.path.name}: hover Omega_ss = {rig.params.omega_hover:.4f} rad/s, "
          f"timestep {dt * 1e3:g} ms")
    print(f"{'t [s]':>8} {'phi [rad]':>12} {'theta [rad]':>12} {'psi [rad]':>12}")
    for k in range(n + 1):
        if k % every == 0:
            x = rig.state(d)
            print(f"{d.time:8.3f} {x[0]:12.6f} {x[1]:12.6f} {x[2]:12.6f}")
        if k < n:
            drive.step()
    return 0
