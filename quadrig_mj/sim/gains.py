"""Gain sets and controller configuration: which parameters a run of a named controller uses.

A *gain set* (:class:`GainSet`, resolved by :func:`gain_set`) is ``paper``, ``robust``
(files shipped per rig: ``controllers/gains/NAME.toml`` for the default rig, a rig folder's
``gains/NAME.toml`` for any other; docs/rigs.md), ``defaults`` or a gains file's path (the
format ``quadrig tune --out FILE`` writes). :func:`controller_config` merges a controller's
parameters (defaults < gain set < the scenario file's ``[controller.config]`` < explicit
overrides) and :func:`make_controller` builds the controller on the scenario's rig.

Below the studies layer (``quadrig_mj.studies.tuning`` re-exports every name), so a single
``quadrig run`` does not import the studies.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError
from quadrig_mj.resources import CONTROLLERS, resource_path
from quadrig_mj.sim.scenarios import ScenarioSpec, controllers_model, load_scenario

__all__ = ["DEFAULT_GAINS", "GAIN_SETS", "GAINS", "PAPER_GAINS", "PAPER_PATH", "GainSet",
           "Gains", "controller_config", "gain_set", "gain_set_path", "gains_source",
           "make_controller", "read_gains", "read_rigs", "read_tuned_raw", "tuned_params"]



#: The gain sets shipped as package data, ``controllers/gains/NAME.toml``: ``paper``
#: (minimum ITSE on ``nominal``, as the seed tunes; the reproduction of its tables) and
#: ``robust`` (written by ``quadrig tune CONTROLLER --objective robust``).
GAIN_SETS = ("paper", "robust")
#: The names ``gains`` takes; any other value is the path of a gains file in the format
#: ``quadrig tune --out FILE`` writes.
GAINS = GAIN_SETS + ("defaults",)
#: The gains of every run unless told otherwise.
DEFAULT_GAINS = "robust"
#: The gains of the reproduction of the seed's Tables 2.1-2.2 (``quadrig compare``).
PAPER_GAINS = "paper"

def gain_set_path(name: str) -> Path:
    """The shipped file of the gain set ``name`` (one of :data:`GAIN_SETS`)."""
    return resource_path(CONTROLLERS, f"gains/{name}.toml")


#: The ``paper`` set's file: what ``quadrig tune`` reproduces with its default settings.
PAPER_PATH = gain_set_path("paper")


@dataclass(frozen=True)
class GainSet:
    """A resolved ``gains`` choice (:func:`gain_set`): its label (``paper``, ``robust``,
    ``defaults`` or ``file``), its file (None for ``defaults``) and each controller's
    ``params`` from that file (the file's other keys are metadata, not read)."""

    label: str
    path: Path | None
    entries: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, repr=False,
                                                      compare=False)
    #: The rig folder a named set was resolved for (None: the default rig's).
    rig: str | None = None
    #: A gains file's entries' ``rig`` (the rig each was tuned on; :func:`read_rigs`).
    rigs: Mapping[str, str] = field(default_factory=dict, repr=False, compare=False)

    @property
    def where(self) -> str:
        """The file as messages name it (a shipped set by its place in the source tree)."""
        if self.path is None:
            return ""
        return (f"controllers/gains/{self.label}.toml"
                if self.label in GAIN_SETS and self.path == gain_set_path(self.label)
                else str(self.path))

    def for_spec(self, spec: ScenarioSpec | None) -> "GainSet":
        """This set on ``spec``'s rig: gain sets are per rig. The default rig's named sets
        are ``controllers/gains/NAME.toml``; another rig's are ``gains/NAME.toml`` in its
        folder (none there: the defaults). A file or ``defaults`` is the same on every rig."""
        rig = None if spec is None else spec.scenario.rig
        if self.label not in GAIN_SETS or spec is None or rig == self.rig:
            return self
        if rig is None:
            return gain_set(self.label)
        path = Path(rig) / "gains" / f"{self.label}.toml"
        if not path.is_file():
            return GainSet(self.label, None, rig=rig)
        return GainSet(self.label, path, read_gains(path), rig=rig)

    def key(self, controller: str) -> str | None:
        """The entry ``controller`` runs with: the one under its registered name
        (:func:`quadrig_controllers.gains_key`: a plug-in's ``name``, whatever path loaded
        it), else one under the reference as written (files of older versions), else None."""
        k = qc.gains_key(controller)
        return k if k in self.entries else controller if controller in self.entries else None

    def check_rig(self, controller: str, spec: ScenarioSpec | None) -> None:
        """Refuse, in one line, a gains file's entry tuned on another rig than ``spec``'s:
        ``quadrig tune --rig RIG`` writes ``rig = "NAME"`` into an entry tuned on a rig
        other than the default one; an entry without it was tuned on the default rig
        (``seed``). A rig's own gain sets (``gains/NAME.toml`` in its folder) are its own
        and not checked."""
        k = self.key(controller)
        if self.label != "file" or spec is None or k is None:
            return
        tuned = self.rigs.get(k, DEFAULT_RIG)
        run = spec.scenario.rig_name
        if tuned != run:
            raise QuadrigError(
                f"gains file {self.where}: [{k}] was tuned on rig {tuned}, not on rig {run} "
                f"(this run's): tune it there (quadrig tune {controller} --rig {run}) or "
                "choose other --gains")

    def params(self, controller: str) -> dict[str, Any]:
        """``controller``'s parameters from the set ({} when it has no entry)."""
        k = self.key(controller)
        return {} if k is None else dict(self.entries[k])

    def source(self, controller: str, spec: ScenarioSpec | None = None) -> str:
        """Which gains a run of ``controller`` actually uses, in words: ``paper
        (controllers/gains/paper.toml)``, ``defaults: robust (controllers/gains/robust.toml)
        has no entry for NAME``, ``defaults``, ``file (PATH)``; plus ``+ the scenario's
        [controller.config]`` when the scenario file sets some."""
        if spec is not None and self.for_spec(spec) is not self:
            return self.for_spec(spec).source(controller, spec)
        if self.path is None:
            text = "defaults"
        elif self.key(controller) is not None:
            text = f"{self.label} ({self.where})"
        else:
            text = (f"defaults: {self.label} ({self.where}) has no entry for "
                    f"{qc.gains_key(controller)}")
        if spec is not None and spec.controller == controller and spec.controller_config:
            text += " + the scenario's [controller.config]"
        return text

    def metadata(self, controller: str, spec: ScenarioSpec | None = None) -> dict[str, Any]:
        """What runs record about their gains (JSON output, MCAP metadata): ``gains`` (the
        label), ``gains_path`` (the file, or None) and ``gains_used`` (:meth:`source`)."""
        if spec is not None and self.for_spec(spec) is not self:
            return self.for_spec(spec).metadata(controller, spec)
        return {"gains": self.label, "gains_path": None if self.path is None else str(self.path),
                "gains_used": self.source(controller, spec)}


#: What ``gains`` arguments take: a set's name, a file's path, a resolved set, or None
#: (:data:`DEFAULT_GAINS`).
Gains = str | os.PathLike[str] | GainSet | None


def gain_set(gains: Gains = None) -> GainSet:
    """The gain set ``gains`` names: ``"paper"``, ``"robust"``, ``"defaults"`` (None:
    :data:`DEFAULT_GAINS`) or the path of a gains file (the format ``quadrig tune --out
    FILE`` writes: a ``[NAME]`` table with a ``[NAME.params]`` subtable per controller;
    :func:`read_gains`). The file is read and checked here, once; a bad name or a missing,
    unreadable or malformed file is a one-line :class:`QuadrigError` naming it."""
    if isinstance(gains, GainSet):
        return gains
    if gains is None:
        gains = DEFAULT_GAINS
    if gains == "defaults":
        return GainSet("defaults", None)
    if isinstance(gains, str) and gains in GAIN_SETS:
        path = gain_set_path(gains)
        return GainSet(gains, path, read_gains(path))
    if not isinstance(gains, (str, os.PathLike)) or not os.fspath(gains):
        raise QuadrigError(f"gains = {gains!r} must be one of {', '.join(GAINS)} or the path "
                           "of a gains file (quadrig tune --out FILE)")
    path = Path(gains)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "is no such file"
        raise QuadrigError(f"gains {os.fspath(gains)!r} is none of {', '.join(GAINS)} and "
                           f"{what} (a gains file is written by quadrig tune --out FILE)")
    path = path.absolute()
    return GainSet("file", path, read_gains(path), rigs=read_rigs(path))


def controller_config(name: str, spec: ScenarioSpec | None = None,
                      config: Mapping[str, Any] | None = None,
                      gains: Gains = DEFAULT_GAINS) -> dict[str, Any]:
    """The parameters a run uses, later sources winning: the controller's defaults, the
    gain set's entry for it (:func:`gain_set`; none for ``"defaults"`` or when the set has
    no entry), the scenario file's ``[controller.config]`` (if the file names this
    controller), then ``config``. Returns only the overrides of the defaults."""
    chosen = gain_set(gains).for_spec(spec)
    chosen.check_rig(name, spec)
    out = chosen.params(name)
    if spec is not None and spec.controller == name:
        out.update(spec.controller_config)
    out.update(config or {})
    return out


def gains_source(name: str, spec: ScenarioSpec | None = None,
                 gains: Gains = DEFAULT_GAINS) -> str:
    """Which gains a run of ``name`` actually uses, in words (:meth:`GainSet.source`)."""
    return gain_set(gains).source(name, spec)


def make_controller(name: str, spec: ScenarioSpec | None = None,
                    config: Mapping[str, Any] | None = None,
                    gains: Gains = DEFAULT_GAINS):
    """A controller built on the controllers' (nominal) model of ``spec``'s rig."""
    qc.resolve(name)  # one line naming the known controllers if there is none
    spec = spec if spec is not None else load_scenario("nominal")
    return qc.make(name, controllers_model(spec.scenario),
                   controller_config(name, spec, config, gains))


def read_tuned_raw(path: Path) -> dict[str, dict[str, Any]]:
    """Every entry of a gains file as TOML gives it (metadata included)."""
    try:
        return tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        msg = e.strerror if isinstance(e, OSError) and e.strerror else e
        raise QuadrigError(f"cannot read gains file {path}: {msg}") from None


def read_gains(path: Path) -> dict[str, dict[str, Any]]:
    """``{controller: params}`` of a gains file: each top-level ``[NAME]`` table must hold a
    ``[NAME.params]`` table (the controller's overrides of its defaults); its other keys
    are metadata and are not read."""
    out = {}
    for name, e in read_tuned_raw(path).items():
        if not isinstance(e, dict):
            raise QuadrigError(f"gains file {path}: {name} = {e!r} is not a [{name}] table of "
                               "a controller")
        params = e.get("params")
        if not isinstance(params, dict):
            raise QuadrigError(f"gains file {path}: [{name}] lacks a [{name}.params] table")
        out[name] = dict(params)
    return out


#: The rig an entry of a gains file without ``rig`` was tuned on (every file written before
#: rigs existed, and every tuning on the default rig: their entries stay as they were).
DEFAULT_RIG = "seed"


def read_rigs(path: Path) -> dict[str, str]:
    """``{controller: rig}`` of the entries of a gains file that name the rig they were
    tuned on (``rig = "NAME"``, written by ``quadrig tune --rig``); a ``rig`` that is not a
    string is a one-line error."""
    out = {}
    for name, e in read_tuned_raw(path).items():
        rig = e.get("rig") if isinstance(e, dict) else None
        if rig is None:
            continue
        if not isinstance(rig, str):
            raise QuadrigError(f"gains file {path}: [{name}] rig = {rig!r} is not a rig's name")
        out[name] = rig
    return out


def tuned_params(controller: str, path: Path) -> dict[str, float]:
    """The parameters of ``controller`` in the gains file ``path`` (its entry under the
    registered name, :meth:`GainSet.key`), or {} when the file does not exist or has no
    entry for it."""
    return GainSet("file", path, read_gains(path)).params(controller) if path.exists() else {}


