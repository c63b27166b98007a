"""An open-loop controller for physics tests: constant rotor speeds, exact expectations.

Holding the rotors at fixed speeds makes the torques on the rig known in closed form, so
tests of faults and hardware models can compare the simulation with a derivation. It
logs what it was given (``info``) and can fail on purpose at ``fail_at`` [s]: return NaN,
or raise a linear-algebra error.
Also the fixture ``lumped``, the controllers' model of the default rig (import it into a
test module; ``rig`` comes from conftest.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadrig_controllers.base import Command, ScalarController
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.plant.model import Rig


class OpenLoop(ScalarController):
    name = "open-loop"
    defaults = {"omega": None, "fail_at": math.inf, "failure": "nan"}

    def update(self, t: float, x: np.ndarray, omega: np.ndarray) -> Command:
        if t >= self.config["fail_at"] - 1e-12:
            if self.config["failure"] == "linalg":
                raise np.linalg.LinAlgError("Singular matrix")
            return Command(np.full(4, np.nan))
        w = self.config["omega"]
        w = np.full(4, self.model.omega_hover) if w is None else np.asarray(w, dtype=float)
        return Command(w, info={"x_seen": x, "omega_seen": omega})


@pytest.fixture(scope="module")
def lumped(rig: Rig) -> LumpedParams:
    return LumpedParams.from_rig(rig.params)
