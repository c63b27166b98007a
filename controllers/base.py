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


# TEMPORARY (replaced by the batch interface of the controllers branch)
ScalarController = Controller

@dataclass
class BatchCommand:
    omega: np.ndarray
    saturated: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


class PerRun:
    """Batch interface from scalar controllers, one instance per run."""

    batch = True

    def __init__(self, make: Any) -> None:
        self.make = make
        self.ctrls: list[Any] = []

    def reset(self, n: int = 1) -> None:
        self.ctrls = [self.make() for _ in range(n)]
        for c in self.ctrls:
            c.reset()

    def update(self, t: float, x: np.ndarray, omega: np.ndarray) -> BatchCommand:
        n = len(self.ctrls)
        w = np.full((n, 4), np.nan)
        sat = np.zeros(n, dtype=bool)
        info: dict[str, Any] = {}
        for i, c in enumerate(self.ctrls):
            cmd = c.update(t, x[i], omega[i])
            wi = np.asarray(cmd.omega, dtype=float)
            if wi.shape != (4,):
                raise ValueError(f"command of shape {wi.shape}, expected (4,)")
            w[i] = wi
            sat[i] = bool(cmd.saturated)
            for k, v in cmd.info.items():
                v = np.asarray(v, dtype=float)
                if k not in info:
                    info[k] = np.full((n,) + v.shape, np.nan)
                info[k][i] = v
        return BatchCommand(w, sat, info)


def as_batch(obj: Any) -> Any:
    import copy
    if getattr(obj, "batch", False):
        return obj
    return PerRun(lambda: copy.deepcopy(obj))
