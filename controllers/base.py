"""The one interface every quadrig controller implements.

A controller sees only what a controller on the real rig would: time, the frame state and
the measured rotor speeds. It knows the plant only through the :class:`LumpedParams` it
was built with (the controllers' model), never through the simulator.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.errors import QuadrigError


@dataclass
class Command:
    """What a controller returns each control step.

    Attributes
    ----------
    omega:
        Rotor-speed command Omega_1..Omega_4 [rad/s], already inside the rotor limits.
    saturated:
        True when the limits cut the controller's wish this step.
    info:
        Internals worth logging (floats or small arrays), e.g. sliding variables or gains.
    """

    omega: np.ndarray
    saturated: bool = False
    info: dict[str, Any] = field(default_factory=dict)


class Controller(abc.ABC):
    """Base class: ``update(t, x, omega) -> Command``.

    Parameters
    ----------
    model:
        The plant as the controller believes it to be.
    config:
        Controller parameters (gains); unknown keys raise :class:`QuadrigError`.
    """

    #: CLI name, e.g. ``"lqr"``.
    name: ClassVar[str]
    #: Default configuration; every accepted key appears here.
    defaults: ClassVar[Mapping[str, Any]] = {}

    def __init__(self, model: LumpedParams, config: Mapping[str, Any] | None = None) -> None:
        self.model = model
        cfg = dict(self.defaults)
        for k, v in (config or {}).items():
            if k not in self.defaults:
                raise QuadrigError(f"controller {self.name}: unknown parameter '{k}' "
                                   f"(known: {', '.join(sorted(self.defaults))})")
            cfg[k] = v
        self.config = cfg

    def reset(self) -> None:
        """Forget any internal state (called before each run)."""

    @abc.abstractmethod
    def update(self, t: float, x: np.ndarray, omega: np.ndarray) -> Command:
        """One control step.

        Parameters
        ----------
        t:
            Time since the start of the run [s].
        x:
            Frame state (phi, theta, psi, phi_dot, theta_dot, psi_dot) [rad, rad/s].
        omega:
            Measured rotor speeds Omega_1..Omega_4 [rad/s].
        """
