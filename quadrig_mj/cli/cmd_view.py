"""``quadrig view``: run a controller closed-loop in MuJoCo's interactive viewer.

The run is the one closed loop of ``quadrig run`` (same scenario, controller and gains);
an observer copies each step's ``qpos`` into the viewer (``mujoco.viewer.launch_passive``)
about 60 times a second, paced at ``--speed`` x real time. Closing the window ends the
run. Needs a display (``DISPLAY`` or ``WAYLAND_DISPLAY``); without one it says so in one
line and exits with status 2 (``quadrig run --live`` streams to Foxglove instead).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    from quadrig_controllers import all_names

    p = sub.add_parser("view", help="run a controller in MuJoCo's interactive viewer",
                       description=__doc__)
    p.add_argument("--controller", choices=all_names(), default=None,
                   help="controller (default: the one the scenario file names)")
    p.add_argument("--scenario", default="nominal",
                   help="built-in scenario name or a scenario .toml file (default nominal)")
    from quadrig_mj.cli.names import add_rig_argument
    add_rig_argument(p)
    from quadrig_mj.cli.gains import add_gains_argument
    add_gains_argument(p)
    from quadrig_mj.cli.overrides import add_set_argument
    add_set_argument(p)
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall-clock second (default 1)")
    p.set_defaults(func=run)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class _Closed(Exception):
    """The user closed the viewer window."""


class ViewerObserver:
    """Shows a run in a passive viewer: ``qpos`` at ~60 Hz, paced at ``speed``."""

    def __init__(self, viewer: Any, data: Any, speed: float) -> None:
        self.viewer, self.data, self.speed = viewer, data, speed

    def start(self, run: Any) -> None:
        self._every = max(1, round(1 / (60 * run.period_s) * self.speed))
        self._dt = run.period_s
        self._wall0 = time.perf_counter()

    def step(self, run: Any, k: int) -> None:
        if k % self._every:
            return
        import mujoco

        if not self.viewer.is_running():
            raise _Closed
        with self.viewer.lock():
            self.data.qpos[:] = run.qpos
            self.data.time = k * self._dt
            mujoco.mj_forward(run.rig.model, self.data)
        self.viewer.sync()
        ahead = self._wall0 + k * self._dt / self.speed - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)

    def finish(self, run: Any, result: Any) -> None:
        pass


def run(args: argparse.Namespace) -> int:
    if not has_display():
        raise QuadrigError("view: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
                           "use quadrig run --live to watch in Foxglove")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise QuadrigError(f"view: --speed {args.speed!r} must be a finite number > 0")
    from quadrig_mj import api

    spec = api.load_scenario(args.scenario, rig=args.rig)
    name = args.controller or spec.controller
    if name is None:
        raise QuadrigError(f"view: scenario {spec.name} names no controller: give --controller")
    gains = api.gain_set(args.gains)  # a bad --gains fails before the window opens
    from quadrig_mj.cli import overrides

    sets = overrides.overrides(args.set, [name])[name]
    overrides.check(name, api.controllers_model(spec.scenario),
                    api.controller_config(name, spec, sets, gains=gains), sets)
    print(f"gains: {gains.source(name, spec)}"
          + (f" + --set {overrides.describe(sets)}" if sets else ""))
    import mujoco
    import mujoco.viewer

    rig = spec.scenario.build_rig()
    data = mujoco.MjData(rig.model)
    with mujoco.viewer.launch_passive(rig.model, data) as viewer:
        try:
            out = api.run(spec, name, config=sets, gains=gains,
                          observers=[ViewerObserver(viewer, data, args.speed)])
        except _Closed:
            print("viewer closed")
            return 0
        print(f"status {out.metrics.status}" + (f": {out.result.message}"
                                                if out.result.message else ""))
        while viewer.is_running():  # keep the last pose on screen until closed
            time.sleep(0.05)
    return 0
