"""quadrig: MuJoCo simulation of the 3-DOF quadrotor gimbal rig.

Parameters live in ``models/rig.xml``; this package reads them back, drives the rotors,
provides the analytic models and runs the controllers.
"""

from __future__ import annotations

import os
import sys

# Headless rendering: MuJoCo picks its OpenGL backend when it is first imported, which
# happens just below (model.py), so choose EGL now unless the user chose something else.
# MuJoCo refuses to import at all with a MUJOCO_GL it does not know, which would break
# every command: such a value is set aside here (MuJoCo gets "disable") and only
# rendering reports it (quadrig_mj.recording.render.gl_problem).
#: MuJoCo's MUJOCO_GL values on this platform (besides the "disable" ones).
GL_BACKENDS = (("egl", "osmesa", "glx", "glfw") if sys.platform.startswith("linux") else
               ("wgl", "glfw") if sys.platform == "win32" else
               ("cgl", "glfw") if sys.platform == "darwin" else ("glfw",))
_GL_ON = ("", "enable", "enabled", "on", "true", "1")
_GL_OFF = ("disable", "disabled", "off", "false", "0")
#: Why rendering cannot work with the user's MUJOCO_GL (None: it may).
GL_PROBLEM: str | None = None
if sys.platform.startswith("linux") and "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "egl"
elif "mujoco" not in sys.modules:
    _gl = os.environ.get("MUJOCO_GL", "")
    if _gl.lower().strip() in _GL_OFF:
        GL_PROBLEM = f"rendering is disabled (MUJOCO_GL={_gl!r})"
    elif _gl.lower().strip() not in GL_BACKENDS + _GL_ON:
        GL_PROBLEM = (f"MUJOCO_GL={_gl!r} is not an OpenGL backend; this platform has "
                      f"{', '.join(GL_BACKENDS)} (egl for headless rendering)")
        os.environ["MUJOCO_GL"] = "disable"

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("quadrig")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"

from quadrig_mj.errors import QuadrigError  # noqa: E402
from quadrig_mj.plant.model import Perturbation, Rig, RigParams, load_rig  # noqa: E402
from quadrig_mj import api  # noqa: E402  (scripted runs: load_scenario, make_controller, run)

__all__ = ["QuadrigError", "Perturbation", "Rig", "RigParams", "api", "load_rig",
           "__version__", "GL_BACKENDS", "GL_PROBLEM"]
