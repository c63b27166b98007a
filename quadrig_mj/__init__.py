"""quadrig: MuJoCo simulation of the 3-DOF quadrotor gimbal rig.

Parameters live in ``models/rig.xml``; this package reads them back, drives the rotors,
provides the analytic models and runs the controllers.

Importing the package is light: ``mujoco`` is imported only when something that needs it
is first used (``Rig``, ``load_rig``, ``Perturbation``, ``api``; PEP 562 lazy attributes),
so the controllers (``quadrig_controllers``), which import only
:mod:`quadrig_mj.plant.params`, :mod:`quadrig_mj.plant.analytic` and
:mod:`quadrig_mj.errors`, run without MuJoCo.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

# Headless rendering: MuJoCo picks its OpenGL backend when it is first imported. Every
# module that imports mujoco lives inside this package, so this runs before any of them:
# choose EGL now unless the user chose something else.
if sys.platform.startswith("linux") and "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "egl"

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("quadrig")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"

from quadrig_mj.errors import QuadrigError  # noqa: E402

#: Lazy attribute -> module that defines it (imported on first access).
_LAZY = {
    "Perturbation": "quadrig_mj.plant.model",
    "Rig": "quadrig_mj.plant.model",
    "load_rig": "quadrig_mj.plant.model",
    "RigParams": "quadrig_mj.plant.params",
}
#: Lazy submodules (``quadrig_mj.api``: scripted runs: load_scenario, make_controller, run).
_LAZY_MODULES = ("api",)

__all__ = ["QuadrigError", "Perturbation", "Rig", "RigParams", "api", "load_rig",
           "__version__"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _LAZY_MODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # cache: later accesses skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
