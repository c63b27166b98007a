"""quadrig's controllers, one module each behind :class:`~quadrig_controllers.base.Controller`.

Every shipped controller is a batch controller (``update(t, x (N, 6), omega (N, 4)) ->
BatchCommand``; a single run is N = 1). Users' scalar controllers
(:class:`~quadrig_controllers.base.ScalarController`) get the batch interface from
:func:`~quadrig_controllers.base.as_batch`. Use :func:`make` to build one by its CLI name.

Importing this package does not import MuJoCo: it needs only
:mod:`quadrig_mj.plant.params`, :mod:`quadrig_mj.plant.analytic` and :mod:`quadrig_mj.errors`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.errors import QuadrigError

from .base import BatchCommand, Command, Controller, PerRun, ScalarController, as_batch
from .feedback_linearization import FeedbackLinearizationController
from .gain_scheduled import GainScheduledController
from .lqr import LQRController
from .sliding_mode import SlidingModeController

#: CLI names, in the order the seed's tables list the controllers.
NAMES = ("lqr", "gain-scheduled", "feedback-linearization", "sliding-mode")
#: name -> controller class.
CLASSES: dict[str, type[Controller]] = {
    c.name: c for c in (LQRController, GainScheduledController,
                        FeedbackLinearizationController, SlidingModeController)
}

__all__ = ["CLASSES", "NAMES", "BatchCommand", "Command", "Controller", "PerRun",
           "ScalarController", "as_batch", "make"]


def make(name: str, model: LumpedParams, config: Mapping[str, Any] | None = None) -> Controller:
    """The controller called ``name`` for the plant model ``model`` with ``config`` gains.

    Raises :class:`QuadrigError` for an unknown name or a bad configuration.
    """
    cls = CLASSES.get(name)
    if cls is None:
        raise QuadrigError(f"unknown controller '{name}' (known: {', '.join(NAMES)})")
    return cls(model, config)
