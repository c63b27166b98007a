"""quadrig's controllers, one module each behind :class:`~quadrig_controllers.base.Controller`.

Every shipped controller is a batch controller (``update(t, x (N, 6), omega (N, 4)) ->
BatchCommand``; a single run is N = 1). Users' scalar controllers
(:class:`~quadrig_controllers.base.ScalarController`) get the batch interface from
:func:`~quadrig_controllers.base.as_batch`. Use :func:`make` to build one by its name.

The registry (:func:`names`, :func:`resolve`) holds three kinds of names:

- the built-ins (:data:`NAMES`, classes in :data:`CLASSES`);
- entry points of the group ``quadrig.controllers`` (:data:`ENTRY_POINT_GROUP`) of any
  installed distribution, e.g. ``mypid = "my_package.pid:PID"`` in its ``pyproject.toml``
  under ``[project.entry-points."quadrig.controllers"]``;
- a class given by where it lives: ``package.module:Class`` (importable from
  ``sys.path``) or ``path/to/file.py:Class``.

See ``docs/adding-a-controller.md``. Importing this package does not import MuJoCo: it needs
only :mod:`quadrig_mj.plant.params`, :mod:`quadrig_mj.plant.analytic` and
:mod:`quadrig_mj.errors`.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from collections.abc import Mapping
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from quadrig_mj.errors import QuadrigError

#: The input kinds of the built-ins (quadrig_mj.plant.params.ROTOR_SPEED and
#: quadrig_mj.plant.voltage.VOLTAGE, checked equal by tests/test_rigs.py; not imported
#: here, so listing names imports no numpy).
ROTOR_SPEED_KIND, VOLTAGE_KIND = "rotor-speed", "voltage"

if TYPE_CHECKING:
    from quadrig_mj.plant.analytic import LumpedParams

#: Built-in name -> ``module:Class``; the seed's four in the order its tables list them,
#: then the PID, then the Quanser Hover courseware's LQR (voltage rigs only). Listing
#: names imports nothing (``quadrig --help`` stays fast).
BUILTIN = {
    "lqr": "quadrig_controllers.lqr:LQRController",
    "gain-scheduled": "quadrig_controllers.gain_scheduled:GainScheduledController",
    "feedback-linearization":
        "quadrig_controllers.feedback_linearization:FeedbackLinearizationController",
    "sliding-mode": "quadrig_controllers.sliding_mode:SlidingModeController",
    "pid": "quadrig_controllers.pid:PIDController",
    "courseware-lqr": "quadrig_controllers.courseware_lqr:CoursewareLQRController",
}
#: Built-ins written for voltage-input rigs only (docs/rigs.md): registered in
#: :data:`BUILTIN`, listed by :func:`names`, but not in :data:`NAMES`.
VOLTAGE_NAMES = ("courseware-lqr",)
#: The built-in names of the seed's rig (its four and the PID; ``quadrig compare`` runs
#: these).
NAMES = tuple(n for n in BUILTIN if n not in VOLTAGE_NAMES)
#: Entry-point group that plug-in distributions register their controllers under.
ENTRY_POINT_GROUP = "quadrig.controllers"

#: Lazy attributes (PEP 562): name -> module that defines it.
_LAZY = {"BatchCommand": ".base", "Command": ".base", "Controller": ".base",
         "PerRun": ".base", "ScalarController": ".base", "as_batch": ".base"}

__all__ = ["BUILTIN", "CLASSES", "ENTRY_POINT_GROUP", "NAMES", "VOLTAGE_NAMES", "all_names", "names_for",
           "BatchCommand", "Command",
           "Controller", "PerRun", "ScalarController", "as_batch", "describe", "gains_key",
           "is_spec", "make", "names", "plugin_names", "resolve"]


def __getattr__(name: str) -> Any:
    if name == "CLASSES":  # built-in name -> class (imports every built-in)
        value: Any = {n: _builtin(n) for n in NAMES}
    elif name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def _builtin(name: str) -> type:
    mod, _, cls = BUILTIN[name].partition(":")
    return getattr(importlib.import_module(mod), cls)


def plugin_names() -> tuple[str, ...]:
    """Names of the installed entry points (group ``quadrig.controllers``), sorted; a name
    that shadows a built-in is left out. Nothing is imported."""
    seen = {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}
    return tuple(sorted(seen - set(BUILTIN)))


def names() -> tuple[str, ...]:
    """The registered names for the seed's (rotor-speed) rigs: the built-ins of
    :data:`NAMES`, then the entry points (:func:`all_names` adds the voltage built-ins)."""
    return NAMES + plugin_names()


def all_names() -> tuple[str, ...]:
    """Every registered name: every built-in, then the entry points."""
    return tuple(BUILTIN) + plugin_names()


def names_for(kind: str = ROTOR_SPEED_KIND) -> tuple[str, ...]:
    """The registered names that run on a rig of input kind ``kind`` (``"all"`` of
    ``quadrig sweep``): on a rotor-speed rig :func:`names`; on a voltage rig every
    built-in (the seed's run there through :mod:`quadrig_controllers.on_voltage`)."""
    if kind == ROTOR_SPEED_KIND:
        return names()
    return tuple(BUILTIN)


def is_spec(name: str) -> bool:
    """Whether ``name`` is a ``module:Class`` or ``file.py:Class`` reference."""
    return isinstance(name, str) and ":" in name and name not in BUILTIN


def _load_spec(spec: str) -> Any:
    where, _, attr = spec.rpartition(":")
    if not where or not attr:
        raise QuadrigError(f"controller {spec!r}: expected module:Class or file.py:Class")
    if where.endswith(".py"):
        path = Path(where).expanduser().resolve()
        if not path.is_file():
            raise QuadrigError(f"controller {spec!r}: no file {path}")
        mod_name = "quadrig_plugin_" + re.sub(r"\W", "_", str(path))
        mod = sys.modules.get(mod_name)
        if mod is None:
            loader_spec = importlib.util.spec_from_file_location(mod_name, path)
            if loader_spec is None or loader_spec.loader is None:
                raise QuadrigError(f"controller {spec!r}: cannot import {path}")
            mod = importlib.util.module_from_spec(loader_spec)
            sys.modules[mod_name] = mod  # before exec: dataclasses and pickling look it up
            try:
                loader_spec.loader.exec_module(mod)
            except Exception as e:
                del sys.modules[mod_name]
                raise QuadrigError(f"controller {spec!r}: importing {path} failed: "
                                   f"{type(e).__name__}: {e}") from None
    else:
        try:
            mod = importlib.import_module(where)
        except ImportError as e:
            raise QuadrigError(f"controller {spec!r}: cannot import {where} ({e}; is it on "
                               "PYTHONPATH?)") from None
    obj = mod
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise QuadrigError(f"controller {spec!r}: {where} has no {attr}")
    return obj


def _checked_class(name: str, obj: Any) -> type:
    if not isinstance(obj, type) or not callable(getattr(obj, "update", None)) \
            or not callable(getattr(obj, "reset", None)):
        raise QuadrigError(f"controller {name!r}: {obj!r} is not a controller class (needs "
                           "update(t, x, omega) and reset(); see docs/adding-a-controller.md)")
    return obj


def resolve(name: str) -> type:
    """The controller class registered as ``name`` (built-in, entry point or reference).

    Raises :class:`QuadrigError` naming the known controllers if there is none.
    """
    if not isinstance(name, str) or not name:
        raise QuadrigError(f"controller name {name!r} must be a non-empty string (known: "
                           f"{', '.join(all_names())})")
    if name in BUILTIN:
        return _builtin(name)
    if is_spec(name):
        return _checked_class(name, _load_spec(name))
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                obj = ep.load()
            except Exception as e:
                raise QuadrigError(f"controller {name!r}: loading entry point {ep.value} "
                                   f"failed: {type(e).__name__}: {e}") from None
            return _checked_class(name, obj)
    raise QuadrigError(f"unknown controller '{name}' (known: {', '.join(all_names())}; or "
                       "module:Class, file.py:Class)")


def gains_key(name: str) -> str:
    """The key of ``name``'s entry in a gains file: its registered name.

    A built-in or entry point is its own key. A class given by reference
    (``path/to/file.py:Class``, ``module:Class``) is keyed by the ``name`` attribute it
    defines itself (a plug-in's name, whatever path loaded it), else by the reference as
    written; a plug-in that declares a built-in's name is a one-line error (its gains would
    mix with the built-in's).
    """
    if not is_spec(name):
        return name
    own = resolve(name).__dict__.get("name")
    if not isinstance(own, str) or not own or is_spec(own):
        return name
    if own in BUILTIN:
        raise QuadrigError(f"controller {name!r} declares name = {own!r}, the name of a "
                           "built-in: give it a name of its own")
    return own


def describe(name: str) -> str:
    """Where ``name`` comes from: ``built-in``, ``entry point (module:Class)`` or
    ``module:Class``."""
    if name in BUILTIN:
        return "built-in"
    if is_spec(name):
        return "by reference"
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return f"entry point {ep.value}"
    return "unknown"


def make(name: str, model: "LumpedParams", config: Mapping[str, Any] | None = None) -> Any:
    """The controller called ``name`` for the plant model ``model`` with ``config`` gains.

    A rotor-speed controller on a voltage rig's model runs through
    :class:`~quadrig_controllers.on_voltage.OnVoltageRig`; a voltage controller on a
    rotor-speed model is refused.

    Raises :class:`QuadrigError` for an unknown name or a bad configuration.
    """
    cls = resolve(name)
    want = getattr(cls, "input_kind", ROTOR_SPEED_KIND)
    have = getattr(model, "input_kind", ROTOR_SPEED_KIND)
    if (want, have) == (ROTOR_SPEED_KIND, VOLTAGE_KIND):
        # the seed's controllers on a voltage rig, built from its equivalent model
        from .on_voltage import OnVoltageRig
        return OnVoltageRig(cls, model, config)  # type: ignore[arg-type]
    if want != have:
        raise QuadrigError(f"controller {name} is written for {want} rigs; this rig's input is "
                           f"{have} (docs/rigs.md)")
    try:
        return cls(model, config)
    except QuadrigError:
        raise
    except TypeError as e:
        if name in BUILTIN:
            raise
        raise QuadrigError(f"controller {name!r}: {cls.__name__}(model, config) failed: "
                           f"{e}") from None
