"""Watch and drive the rig in MuJoCo's passive viewer, with the rotor model stepping.

Usage::

    python scripts/view.py [--model models/scene.xml] [--lag] [--step RAD_S]

Keys (commands are rotor-speed offsets about hover, mixed into the four rotors):

    Up / Down         phi torque +/- (rotor 4 faster than rotor 2, or the reverse)
    Right / Left      theta torque +/- (rotor 3 faster than rotor 1, or the reverse)
    Page Up / Down    yaw torque +/- (rotors 1, 3 faster than 2, 4, or the reverse)
    = / -             collective speed +/-
    End               back to hover (all offsets zero)

Without the rotor model, MuJoCo's own viewer drives the rig too:
``python -m mujoco.viewer --mjcf models/scene.xml`` and, in the Control panel, set the
motor<i> sliders (commanded rotor speeds) and the aero<i> sliders (Omega_i^2; nothing
updates them there, so set them to the square of the speeds you command).

The logic (:class:`Session`) runs without a display; only :func:`main` opens a window.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from quadrig_mj.errors import QuadrigError  # noqa: E402
from quadrig_mj.plant.model import SPIN, load_rig  # noqa: E402
from quadrig_mj.plant.rotor import RotorDrive  # noqa: E402

DEFAULT_SCENE = ROOT / "models" / "scene.xml"

#: GLFW key codes the viewer passes to the key callback.
KEYS = {"phi+": 265, "phi-": 264, "theta+": 262, "theta-": 263, "yaw+": 266, "yaw-": 267,
        "collective+": 61, "collective-": 45, "hover": 269}

#: Offset each key changes: index into (collective, phi, theta, yaw) and its sign.
_ACTIONS = {"collective+": (0, 1.0), "collective-": (0, -1.0), "phi+": (1, 1.0),
            "phi-": (1, -1.0), "theta+": (2, 1.0), "theta-": (2, -1.0), "yaw+": (3, 1.0),
            "yaw-": (3, -1.0)}


class Session:
    """A rig, its data and rotor drive, and the keyboard's rotor-speed offsets.

    Parameters
    ----------
    model_path
        MJCF scene or rig file.
    motor_lag
        Enable the first-order motor lag of the model.
    step_rad_s
        Rotor-speed offset one key press adds [rad/s].
    """

    def __init__(self, model_path: str | Path = DEFAULT_SCENE, *, motor_lag: bool = False,
                 step_rad_s: float = 2.0) -> None:
        if not (np.isfinite(step_rad_s) and step_rad_s > 0):
            raise QuadrigError(f"--step {step_rad_s!r} must be a finite number > 0 rad/s")
        self.rig = load_rig(model_path, motor_lag=motor_lag)
        self.data = self.rig.make_data("hover")
        self.drive = RotorDrive(self.rig, self.data)
        self.step_rad_s = step_rad_s
        self.offsets = np.zeros(4)  # collective, phi, theta, yaw [rad/s]
        self.drive.command(self.command())

    def command(self) -> np.ndarray:
        """Rotor-speed command [rad/s] for the current offsets (before the rig's limits).

        phi torque l b (O4^2 - O2^2), theta torque l b (O3^2 - O1^2), yaw torque
        -d sum(s_i O_i^2) with spin s = (-1, 1, -1, 1).
        """
        c, ax, ay, az = self.offsets
        w = np.full(4, self.rig.params.omega_hover + c)
        w[3] += ax
        w[1] -= ax
        w[2] += ay
        w[0] -= ay
        return w - az * SPIN

    def key(self, keycode: int) -> bool:
        """Apply one key press; returns False for keys this session does not handle."""
        if keycode == KEYS["hover"]:
            self.offsets[:] = 0.0
        else:
            for name, (i, sign) in _ACTIONS.items():
                if keycode == KEYS[name]:
                    self.offsets[i] += sign * self.step_rad_s
                    break
            else:
                return False
        self.drive.command(self.command())
        return True

    def advance(self, seconds: float) -> None:
        """Step the physics (rotor model included) by ``seconds`` of simulated time."""
        self.drive.command(self.command())
        self.drive.step(max(0, round(seconds / self.rig.model.opt.timestep)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=str(DEFAULT_SCENE), help="MJCF file")
    ap.add_argument("--lag", action="store_true", help="enable the first-order motor lag")
    ap.add_argument("--step", type=float, default=2.0, help="rad/s per key press")
    args = ap.parse_args(argv)
    try:
        session = Session(args.model, motor_lag=args.lag, step_rad_s=args.step)
    except QuadrigError as e:
        print(f"view: {e}", file=sys.stderr)
        return 2
    import mujoco.viewer  # needs a display; imported only here

    frame_s = 1.0 / 60.0
    with mujoco.viewer.launch_passive(session.rig.model, session.data,
                                      key_callback=session.key) as viewer:
        wall0, sim0 = time.perf_counter(), session.data.time
        while viewer.is_running():
            with viewer.lock():
                lag = (time.perf_counter() - wall0) - (session.data.time - sim0)
                session.advance(min(max(lag, 0.0), 0.1))  # real time, catch up <= 0.1 s
            viewer.sync()
            time.sleep(frame_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
