"""A hand-written PD attitude controller that drives recorder and renderer tests.

Not one of the project's controllers: it exists so the recording tests do not depend on
them. Torque demand tau = -kp * angle - kd * rate per axis, mapped to thrusts through the
rig's layout (tau_x = l (F4 - F2), tau_y = l (F3 - F1), yaw by the drag torques) about
hover and clipped to the rotor limits. ``Command.info`` carries a vector, a scalar and a
matrix so every shape of controller internals is exercised.

Run as a script it records one run (used by the subprocess tests)::

    python tests/pd_controller.py OUT.mcap DURATION_S [--flush S]

printing ``step K`` after every 100th control step.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from quadrig_controllers.base import Command, ScalarController


class PD(ScalarController):
    name = "pd-test"
    defaults = {"kp": 1.2, "kd": 0.5, "kp_yaw": 0.05, "kd_yaw": 0.05}

    def update(self, t: float, x: np.ndarray, omega: np.ndarray) -> Command:
        m, c = self.model, self.config
        tau = np.array([-c["kp"] * x[0] - c["kd"] * x[3], -c["kp"] * x[1] - c["kd"] * x[4],
                        -c["kp_yaw"] * x[2] - c["kd_yaw"] * x[5]])
        # Forces about hover: rows give (tau_x, tau_y, tau_z / (d/b), sum F - m g).
        A = np.array([[0.0, -m.l, 0.0, m.l], [-m.l, 0.0, m.l, 0.0],
                      [1.0, -1.0, 1.0, -1.0], [1.0, 1.0, 1.0, 1.0]])
        rhs = np.array([tau[0], tau[1], tau[2] * m.b / m.d, 0.0])
        F = m.mass_kg * m.gravity_m_s2 / 4.0 + np.linalg.solve(A, rhs)
        w = np.sqrt(np.clip(F, 0.0, None) / m.b)
        wc = np.clip(w, m.omega_min, m.omega_max)
        return Command(wc, bool(np.any(wc != w)),
                       {"tau_Nm": tau, "kp": c["kp"], "A": A})


class Progress:
    """Prints ``step K`` every ``every`` control steps (flushes stdout)."""

    def __init__(self, every: int = 100) -> None:
        self.every = every

    def start(self, run: Any) -> None:
        print("started", flush=True)

    def step(self, run: Any, k: int) -> None:
        if k % self.every == 0:
            print(f"step {k}", flush=True)

    def finish(self, run: Any, result: Any) -> None:
        print("finished", flush=True)


def make(duration_s: float, angles: tuple[float, float, float] = (0.5, 0.3, -0.2)):
    from quadrig_mj.plant.analytic import LumpedParams
    from quadrig_mj.sim.loop import Scenario

    sc = Scenario(name="test", initial_angles_rad=angles, duration_s=duration_s)
    rig = sc.build_rig()
    return sc, PD(LumpedParams.from_rig(rig.params))


def main(argv: list[str]) -> int:
    from quadrig_mj.recording.record import Recorder
    from quadrig_mj.sim.loop import simulate

    out, duration = argv[0], float(argv[1])
    flush = float(argv[argv.index("--flush") + 1]) if "--flush" in argv else 1.0
    sc, ctrl = make(duration)
    try:
        with Recorder(out, flush_interval_s=flush) as rec:
            simulate(sc, ctrl, observers=[rec, Progress()])
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
