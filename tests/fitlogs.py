"""Closed-loop Hover logs for tests/test_fit.py and docs/fit.md, made by quadrig itself.

A rig folder with known perturbed parameters (plain MjSpec edits written here, not the
fit's own parameter code) is run by quadrig's loop (``quadrig_mj.api.run``, what ``quadrig
run --rig FOLDER --controller courseware-lqr`` does) on the built-in scenario
``hover_square`` at 500 Hz, with the rig's 8192-count encoders (``rig_encoders``) and
optional angle noise; the log holds what the controller saw (the loop's sensed angles,
quantized) and the voltages it commanded after the limits (2 V bias, clipped to [0, 24] V
by courseware-lqr): what a board's log holds.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from quadrig_mj import api
from quadrig_mj.fit.logs import Log, input_columns
from quadrig_mj.fit.write import rig_folder_files, write_files
from quadrig_mj.plant.rigdesc import ANGLE_ROLES, read_description
from quadrig_mj.sim.scenarios import builtin_path


@dataclass(frozen=True)
class Truth:
    """Perturbations of the Hover (physical values, not relative unless named so)."""

    kf_factor: float = 1.0
    kt_factor: float = 1.0
    damping: tuple[float, float, float] = (0.0, 0.0, 0.0)  # yaw, pitch, roll [N m s/rad]
    friction: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N m]
    com_m: float = 0.0  # assembly moved down [m]
    lag_s: float = 0.0

    def edit(self, spec: mujoco.MjSpec) -> None:
        for a in spec.actuators:
            g = np.array(a.gear, dtype=float)
            g[2] *= self.kf_factor
            g[5] *= self.kt_factor
            a.gear = g
            if self.lag_s > 0:
                a.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
                prm = np.array(a.dynprm, dtype=float)
                prm[0] = self.lag_s
                a.dynprm = prm
                a.actearly = True
        for name, c, f in zip(("yaw", "pitch", "roll"), self.damping, self.friction):
            j = spec.joint(name)
            d = np.array(j.damping, dtype=float)
            d[0] = c
            j.damping = d
            j.frictionloss = f
        spec.body("assembly").pos = np.array([0.0, 0.0, -self.com_m])


def truth_folder(truth: Truth, where: str | Path) -> Path:
    """Write the perturbed Hover as a rig folder (its gain sets too) into ``where``."""
    desc = read_description("hover")
    spec = mujoco.MjSpec.from_file(str(desc.mjcf))
    truth.edit(spec)
    write_files(where, rig_folder_files(desc, spec, f"test truth {truth}", "a test's truth"),
                force=True)
    return Path(where)


def closed_loop_log(truth: Truth, duration_s: float = 8.0, seed: int = 0,
                    noise_rad: float = 0.0, quantize: bool = True,
                    period_s: float = 0.002) -> Log:
    """A closed-loop run of the perturbed Hover (module doc), as the fit reads it."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = truth_folder(truth, Path(tmp) / "truth")
        scenario = Path(tmp) / "square.toml"
        scenario.write_text(
            f'extends = "{builtin_path("hover_square")}"\nname = "fit_square"\n'
            f'rig = "{folder}"\n'
            f"duration_s = {duration_s!r}\ncontrol_period_s = {period_s!r}\nseed = {seed}\n"
            "[hardware]\n"
            f"rig_encoders = {'true' if quantize else 'false'}\n"
            f"angle_noise_std_rad = {noise_rad!r}\n")
        out = api.run(scenario, "courseware-lqr")
    r = out.result
    n = len(r.omega_cmd)
    state = read_description("hover").state
    order = [state.index(role) for role in ANGLE_ROLES]  # state order -> ANGLE_ROLES
    sensed = r.x_sensed[:n, :3][:, order]
    ref = None if r.ref is None else r.ref[:n, :3][:, order]
    # what the motors got during each sample (the command, delayed by the board if any)
    volts = r.omega_cmd if r.omega_out is None else r.omega_out[:n]
    return Log(source=f"quadrig run (seed={seed})", t=np.asarray(r.t[:n], dtype=float),
               angles=np.asarray(sensed, dtype=float),
               inputs=np.asarray(volts, dtype=float),
               input_names=input_columns("voltage", read_description("hover").actuators),
               reference=None if ref is None else np.asarray(ref, dtype=float))
