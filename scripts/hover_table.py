#!/usr/bin/env python3
"""Each controller on ``hover_square`` (the Quanser 3 DOF Hover): the table of docs/rigs.md.

Tracking error x - ref per axis (yaw, pitch, roll) over the whole run: RMS and final [deg],
the run's status and the share of samples a limit cut the command. Runs are deterministic.

    python scripts/hover_table.py
"""

from __future__ import annotations

import numpy as np

from quadrig_mj import api

CONTROLLERS = ("courseware-lqr", "lqr", "gain-scheduled", "feedback-linearization",
               "sliding-mode", "pid")


def main() -> None:
    spec = api.load_scenario("hover_square")
    print("| controller | status | RMS yaw / pitch / roll [°] | final yaw / pitch / roll [°] "
          "| saturated |")
    print("|---|---|---|---|---|")
    for name in CONTROLLERS:
        out = api.run(spec, name)
        r = out.result
        e = np.degrees(r.x[:, :3] - r.ref[:, :3])
        rms = np.sqrt(np.mean(e ** 2, axis=0))
        print(f"| `{name}` | {out.status} | {' / '.join(f'{v:.3f}' for v in rms)} | "
              f"{' / '.join(f'{v:.4f}' for v in e[-1])} | {np.mean(r.saturated):.0%} |")


if __name__ == "__main__":
    main()
