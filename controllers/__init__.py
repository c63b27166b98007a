"""quadrig's controllers, one module each behind :class:`~quadrig_controllers.base.Controller`.

Use :func:`make` to build one by its CLI name.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.errors import QuadrigError

from .base import Command, Controller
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

__all__ = ["CLASSES", "NAMES", "Command", "Controller", "make"]


def make(name: str, model: LumpedParams, config: Mapping[str, Any] | None = None) -> Controller:
    """The controller called ``name`` for the plant model ``model`` with ``config`` gains.

    Raises :class:`QuadrigError` for an unknown name or a bad configuration.
    """
    cls = CLASSES.get(name)
    if cls is None:
        raise QuadrigError(f"unknown controller '{name}' (known: {', '.join(NAMES)})")
    return cls(model, config)
