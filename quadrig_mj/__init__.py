"""quadrig: MuJoCo simulation of the 3-DOF quadrotor gimbal rig.

Parameters live in ``models/rig.xml``; this package reads them back, drives the rotors,
provides the analytic models and runs the controllers.
"""

from __future__ import annotations

import os
import sys

# Headless rendering: MuJoCo picks its OpenGL backend when it is first imported, which
# happens just below (model.py), so choose EGL now unless the user chose something else.
if sys.platform.startswith("linux") and "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "egl"

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("quadrig")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"

from quadrig_mj.errors import QuadrigError  # noqa: E402
from quadrig_mj.plant.model import Perturbation, Rig, RigParams, load_rig  # noqa: E402
from quadrig_mj import api  # noqa: E402  (scripted runs: load_scenario, make_controller, run)

__all__ = ["QuadrigError", "Perturbation", "Rig", "RigParams", "api", "load_rig",
           "__version__"]
