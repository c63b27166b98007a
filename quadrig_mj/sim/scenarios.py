"""Scenarios as TOML files: the built-ins in ``scenarios/`` and any file a user writes.

A scenario file holds everything that defines a run except (optionally) the controller::

    name = "nominal"                 # optional, default: the file's stem
    description = "..."              # optional
    duration_s = 10.0                # horizon [s], > 0
    timestep_s = 0.001               # optional physics step [s]; default: the MJCF's own
    control_period_s = 0.001         # [s], a whole multiple of the physics step
    motor_lag = false                # first-order motor lag (models/rig.xml)
    model = "../models/rig.xml"      # optional MJCF, relative to this file
    rig = "hover"                    # optional rig: a built-in (seed, hover) or a folder
                                     # relative to this file (docs/rigs.md); --rig overrides
                                     # only a scenario that names none
    plant_model = "mujoco"           # or "seed-equations": the seed's eqs. 2.1-2.3 as the
                                     # plant (quadrig_mj.sim.loop.SeedEngine)

    [initial]
    angles_rad = [0.5, 0.3, -0.2]    # (phi, theta, psi) [rad]
    rates_rad_s = [0.0, 0.0, 0.0]    # (phi_dot, theta_dot, psi_dot) [rad/s]

    [plant]                          # plant / controllers' model, 1 = exact
    inertia = [1.0, 1.0, 1.0]        # Ix, Iy, Iz factors
    jp = 1.0
    b = 1.0
    d = 1.0

    [criteria]                       # optional: when the run has passed (status ok)
    final_error_rad = 0.01           # largest angle error at the end [rad], default 0.01
    settle_by_s = 4.0                # optional: within final_error_rad from then on [s]

    [controller]                     # optional
    name = "lqr"
    config = { q_angle = 10.0 }      # optional, overrides tuned gains and defaults

Hardware realism and faults (all optional, default: the paper's ideal rig; units, defaults
and sources in docs/hardware.md): ``[hardware]`` (sensor and board models), ``[[faults]]``
(``kind = "rotor" | "dropout" | "torque"``), ``[recovery]``, ``stops = "end" | "hold"``,
``max_saturation_s``, ``seed``. ``[reference]`` (per-angle steps, ramps, sinusoids and
CSV tables the angles should follow; docs/references.md). ``extends = "realistic"`` (a
built-in or a path) starts from another scenario file, whose tables this file's keys override.

Every key is checked: an unknown key, a wrong type, a non-finite number or a duration that
is not positive raises :class:`QuadrigError` naming the key and the value. The controllers
always get the *unperturbed* model of the scenario's MJCF (:func:`controllers_model`); the
``[plant]`` factors change only the simulated rig.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import quadrig_controllers as qc
from quadrig_mj.errors import QuadrigError
from quadrig_mj.outputs import open_regular
from quadrig_mj.limits import MAX_EXTENDS_DEPTH, MAX_SCENARIO_BYTES, MAX_TOML_DEPTH, check_horizon
from quadrig_mj.sim.faults import REALISM_KEYS, from_table, realism_from_tables
from quadrig_mj.plant.model import Perturbation
from quadrig_mj.plant.rigdesc import read_description
from quadrig_mj.sim.reference import Reference, parse_reference
from quadrig_mj.resources import SCENARIOS, package_dir
from quadrig_mj.sim.scenario import MUJOCO, Scenario, controllers_model, rig_fields  # noqa: F401
from quadrig_mj.sim.verdict import Criteria

#: Directory of the built-in scenarios (``scenarios/``, package data).
SCENARIO_DIR = package_dir(SCENARIOS)
#: The built-ins, in report order.
PAPER = ("nominal", "uncertain")
#: The same two runs with the seed's own equations as the plant (``plant_model``).
PAPER_SEED = ("nominal_seed", "uncertain_seed")
#: Hardware realism (docs/hardware.md) and the fault scenarios built on it.
REALISTIC, FAULTS = "realistic", ("rotor_loss", "sensor_dropout", "torque_step", "stops")
#: Reference tracking in the spirit of the Quanser 3 DOF Hover labs (docs/references.md).
REFERENCES = ("yaw_step", "pitch_step", "roll_step", "yaw_sweep")
BUILTINS = PAPER + PAPER_SEED + (REALISTIC,) + FAULTS + REFERENCES

_TOP = {"name", "description", "duration_s", "timestep_s", "control_period_s", "motor_lag",
        "model", "initial", "plant", "controller", "reference", "plant_model",
        "criteria", "rig"} | REALISM_KEYS
_INITIAL = {"angles_rad", "rates_rad_s"}
_PLANT = {"inertia", "jp", "b", "d"}
_CONTROLLER = {"name", "config"}


@dataclass(frozen=True)
class ScenarioSpec:
    """A loaded scenario file: the simulation :class:`Scenario` plus an optional controller.

    ``controller`` is a controller name (``quadrig_controllers.NAMES``) or None;
    ``controller_config`` its parameters from the file (empty when none are given).
    """

    scenario: Scenario
    controller: str | None = None
    controller_config: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""

    @property
    def name(self) -> str:
        return self.scenario.name

    def with_overrides(self, *, initial_angles_rad: tuple[float, float, float] | None = None,
                       duration_s: float | None = None,
                       plant_model: str | None = None,
                       reference: Reference | None = None) -> "ScenarioSpec":
        """A copy with another initial attitude [rad], horizon [s], plant model
        (``"mujoco"``, ``"seed-equations"``) and/or reference (it replaces the scenario's
        whole ``[reference]``), checked again."""
        changes: dict[str, Any] = {}
        if reference is not None:
            changes["reference"] = reference
        if initial_angles_rad is not None:
            changes["initial_angles_rad"] = tuple(float(a) for a in initial_angles_rad)
        if duration_s is not None:
            changes["duration_s"] = float(duration_s)
        if plant_model is not None:
            changes["plant_model"] = plant_model
        sc = dataclasses.replace(self.scenario, **changes)
        check_timing(sc)
        sc.check_reference(sc.nominal_ranges())
        return dataclasses.replace(self, scenario=sc)

    #: The rig the scenario file names (``rig = ...``), None if it names none.
    file_rig: str | None = None

    def with_rig(self, rig: str | os.PathLike[str] | None) -> "ScenarioSpec":
        """A copy on the rig ``rig`` (``seed``, ``hover``, a folder or its ``rig.toml``;
        None: unchanged), checked again. A scenario file that names a rig runs on that rig,
        or on a variant of it: a folder whose description has the same name, input kind and
        state order (a folder ``quadrig fit`` wrote from it keeps them), since its angles
        and reference are written in that rig's state order."""
        if rig is None:
            return self
        fields = rig_fields(rig)
        if self.file_rig is not None:
            if rig_fields(self.file_rig) == fields:
                return self
            mine, theirs = read_description(self.file_rig), read_description(rig)
            if (mine.name, mine.kind, mine.state) != (theirs.name, theirs.kind, theirs.state):
                raise QuadrigError(f"scenario {self.name} is written for rig "
                                   f"{self.scenario.rig_name}, not --rig {os.fspath(rig)} "
                                   f"(rig {theirs.name!r}, a {theirs.kind} rig with the angles "
                                   f"{', '.join(theirs.state)})")
        sc = dataclasses.replace(self.scenario, **fields)
        check_timing(sc)
        sc.check_initial_angles(sc.build_rig() if sc.input_kind == "voltage" else _Ranges(sc))
        return dataclasses.replace(self, scenario=sc)


class _Ranges:
    """A rotor-speed rig's nominal joint ranges in the shape :meth:`Scenario.check_initial_angles`
    reads (without compiling the plant)."""

    def __init__(self, sc: Scenario) -> None:
        self._r = sc.nominal_ranges()

    def state_ranges(self) -> list[tuple[float, float]]:
        return [self._r[n] for n in ("phi", "theta", "psi")]


def builtin_path(name: str) -> Path:
    return SCENARIO_DIR / f"{name}.toml"


def load_scenario(name_or_path: str | Path) -> ScenarioSpec:
    """A built-in scenario by name (``nominal``, ``uncertain``) or a TOML file by path."""
    s = str(name_or_path)
    if s in BUILTINS or (s.isidentifier() and builtin_path(s).is_file()):
        return load_file(builtin_path(s))
    p = Path(s)
    if p.suffix != ".toml" and not p.exists():
        raise QuadrigError(f"scenario '{s}' is neither a built-in ({', '.join(BUILTINS)}) nor "
                           "a .toml file")
    return load_file(p)


def load_file(path: str | Path) -> ScenarioSpec:
    """Read and check one scenario file."""
    p = Path(path)
    data = _read_toml(p, ())
    return parse_scenario(data, source=str(p), base_dir=p.parent, default_name=p.stem)


def _read_toml(p: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The file's tables; ``extends = "<built-in or path>"`` starts from another file's
    tables, which this file's keys replace (tables merged key by key, arrays replaced)."""
    data = _parse_toml(p)
    if "extends" not in data:
        return data
    base = data.pop("extends")
    if not isinstance(base, str) or not base.strip():
        raise QuadrigError(f"scenario {p}: extends = {base!r} must be a built-in scenario name "
                           "or a .toml path")
    bp = builtin_path(base) if base in BUILTINS else (p.parent / base)
    if len(chain) >= MAX_EXTENDS_DEPTH:
        raise QuadrigError(f"scenario {p}: extends = {base!r} is more than "
                           f"{MAX_EXTENDS_DEPTH} files deep (quadrig_mj/limits.py)")
    if bp.resolve() in chain + (p.resolve(),):
        raise QuadrigError(f"scenario {p}: extends = {base!r} makes a cycle")
    merged = _read_toml(bp, chain + (p.resolve(),))
    merged.pop("name", None)  # the name is this file's (or its stem), never the base's
    for k, v in data.items():
        if isinstance(v, dict) and isinstance(merged.get(k), dict):
            merged[k] = {**merged[k], **v}
        else:
            merged[k] = v
    return merged


def _read_bounded(p: Path) -> str:
    """The text of a regular file of at most MAX_SCENARIO_BYTES (checked before reading:
    a FIFO or device is refused without blocking, a huge file without reading it)."""
    if not p.exists():
        raise QuadrigError(f"scenario file not found: {p}")
    with open_regular(p, "a scenario file") as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_SCENARIO_BYTES:
            raise QuadrigError(f"scenario file {p} has {size} bytes, more than the "
                               f"limit of {MAX_SCENARIO_BYTES} (quadrig_mj/limits.py)")
        try:
            raw = f.read(MAX_SCENARIO_BYTES + 1)
        except OSError as e:
            raise QuadrigError(f"cannot read scenario file {p}: {e.strerror or e}") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise QuadrigError(f"scenario file {p} is longer than the limit of "
                           f"{MAX_SCENARIO_BYTES} bytes (quadrig_mj/limits.py)")
    try:
        return raw.decode()
    except UnicodeDecodeError as e:
        raise QuadrigError(f"cannot read scenario file {p}: not UTF-8 ({e.reason} at byte "
                           f"{e.start})") from None


def _toml_depth(v: Any) -> int:
    """Nesting depth of tables and arrays (iterative: no recursion on hostile input)."""
    deepest, stack = 0, [(v, 0)]
    while stack:
        x, d = stack.pop()
        if isinstance(x, dict):
            x = list(x.values())
        elif not isinstance(x, list):
            continue
        deepest = max(deepest, d + 1)
        if d + 1 > MAX_TOML_DEPTH:
            return d + 1
        stack.extend((y, d + 1) for y in x)
    return deepest


def _parse_toml(p: Path) -> dict[str, Any]:
    text = _read_bounded(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise QuadrigError(f"scenario file {p} is not valid TOML: {e}") from None
    except RecursionError:
        data = None
    if data is None or _toml_depth(data) > MAX_TOML_DEPTH:
        raise QuadrigError(f"scenario file {p} nests tables or arrays deeper than the limit "
                           f"of {MAX_TOML_DEPTH} (quadrig_mj/limits.py)")
    return data


def parse_scenario(data: Mapping[str, Any], *, source: str = "<scenario>",
                   base_dir: Path | None = None, default_name: str = "scenario") -> ScenarioSpec:
    """Check a scenario's TOML tables and build the :class:`ScenarioSpec`."""
    where = f"scenario {source}"
    _known(data, _TOP, where, "")
    name = _string(data, "name", where, default_name)
    description = _string(data, "description", where, "")
    duration = _positive(data, "duration_s", where, required=True)
    timestep = _positive(data, "timestep_s", where, required=False)
    period = _positive(data, "control_period_s", where, required=True)
    motor_lag = _bool(data, "motor_lag", where, False)
    plant_model = _string(data, "plant_model", where, MUJOCO)  # value checked by Scenario
    rig: dict[str, Any] = {}
    file_rig = None
    if "rig" in data:
        r = _string(data, "rig", where, "")
        rp = Path(r)
        file_rig = (str(base_dir / rp) if base_dir is not None and not rp.is_absolute()
                    and (base_dir / rp).exists() else r)
        try:
            rig = rig_fields(file_rig)
        except QuadrigError as e:
            raise QuadrigError(f"{where}: rig = {r!r}: {e}") from None
        if "model" in data:
            raise QuadrigError(f"{where}: give either rig or model, not both")
    model_path = rig.get("model_path")
    if "model" in data:
        m = _string(data, "model", where, "")
        mp = Path(m)
        if not mp.is_absolute() and base_dir is not None:
            mp = base_dir / mp
        if not mp.is_file():
            raise QuadrigError(f"{where}: model = {m!r}: file not found ({mp})")
        model_path = str(mp)
    initial = _table(data, "initial", where, required=True)
    _known(initial, _INITIAL, where, "initial.")
    angles = _vector(initial, "angles_rad", where, "initial.", required=True)
    rates = _vector(initial, "rates_rad_s", where, "initial.", required=False) or (0.0,) * 3
    plant = _table(data, "plant", where, required=False)
    _known(plant, _PLANT, where, "plant.")
    factors = {"inertia": _vector(plant, "inertia", where, "plant.", required=False,
                                  positive=True) or (1.0, 1.0, 1.0)}
    for k in ("jp", "b", "d"):
        factors[k] = _positive(plant, k, where, required=False, prefix="plant.") or 1.0
    roles = None
    if rig.get("rig") is not None:
        from quadrig_mj.plant.rigdesc import read_description
        roles = read_description(rig["rig"]).state
    reference = (parse_reference(data["reference"], where, base_dir, roles=roles)
                 if "reference" in data else Reference())
    criteria = (from_table(Criteria, data["criteria"], f"{where}: [criteria]")
                if "criteria" in data else Criteria())
    scenario = Scenario(name=name, initial_angles_rad=angles, initial_rates_rad_s=rates,
                        duration_s=duration, timestep_s=timestep, control_period_s=period,
                        perturbation=Perturbation(**factors), motor_lag=motor_lag,
                        model_path=model_path, description=description, reference=reference,
                        plant_model=plant_model, criteria=criteria, rig=rig.get("rig"),
                        **realism_from_tables(dict(data), where))
    check_timing(scenario)
    scenario.check_reference(scenario.nominal_ranges())
    controller, config = None, {}
    if "controller" in data:
        ctl = _table(data, "controller", where, required=True)
        _known(ctl, _CONTROLLER, where, "controller.")
        controller = _string(ctl, "name", where, None, prefix="controller.")
        if controller is None:
            raise QuadrigError(f"{where}: [controller] needs a 'name'")
        config = dict(_table(ctl, "config", where, required=False, prefix="controller."))
        _check_controller(controller, config, where)
    return ScenarioSpec(scenario=scenario, controller=controller, controller_config=config,
                        source=source, file_rig=file_rig)


def check_timing(scenario: Scenario) -> None:
    """Control period a whole multiple of the physics step, horizon of the control period."""
    dt = (scenario.timestep_s if scenario.timestep_s is not None
          else scenario.nominal_timestep())
    scenario.substeps(dt)
    check_horizon(f"scenario {scenario.name}", scenario.duration_s, scenario.control_steps())


# ------------------------------------------------------------------------ checking helpers

def _known(table: Mapping[str, Any], known: set[str], where: str, prefix: str) -> None:
    for k in table:
        if k not in known:
            raise QuadrigError(f"{where}: unknown key '{prefix}{k}' (known: "
                               f"{', '.join(sorted(prefix + x for x in known))})")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _positive(t: Mapping[str, Any], key: str, where: str, *, required: bool,
              prefix: str = "") -> float | None:
    if key not in t:
        if required:
            raise QuadrigError(f"{where}: missing key '{prefix}{key}'")
        return None
    v = t[key]
    if not _is_number(v) or not math.isfinite(v) or v <= 0:
        raise QuadrigError(f"{where}: {prefix}{key} = {v!r} must be a finite number > 0")
    return float(v)


def _string(t: Mapping[str, Any], key: str, where: str, default: str | None, *,
            prefix: str = "") -> str | None:
    if key not in t:
        return default
    v = t[key]
    if not isinstance(v, str) or not v.strip():
        raise QuadrigError(f"{where}: {prefix}{key} = {v!r} must be a non-empty string")
    return v


def _bool(t: Mapping[str, Any], key: str, where: str, default: bool) -> bool:
    v = t.get(key, default)
    if not isinstance(v, bool):
        raise QuadrigError(f"{where}: {key} = {v!r} must be true or false")
    return v


def _table(t: Mapping[str, Any], key: str, where: str, *, required: bool,
           prefix: str = "") -> Mapping[str, Any]:
    if key not in t:
        if required:
            raise QuadrigError(f"{where}: missing table [{prefix}{key}]")
        return {}
    v = t[key]
    if not isinstance(v, dict):
        raise QuadrigError(f"{where}: {prefix}{key} = {v!r} must be a table")
    return v


def _vector(t: Mapping[str, Any], key: str, where: str, prefix: str, *, required: bool,
            positive: bool = False) -> tuple[float, float, float] | None:
    if key not in t:
        if required:
            raise QuadrigError(f"{where}: missing key '{prefix}{key}'")
        return None
    v = t[key]
    ok = (isinstance(v, list) and len(v) == 3
          and all(_is_number(x) and math.isfinite(x) and (x > 0 or not positive) for x in v))
    if not ok:
        what = "finite numbers > 0" if positive else "finite numbers"
        raise QuadrigError(f"{where}: {prefix}{key} = {v!r} must be a list of three {what}")
    return tuple(float(x) for x in v)  # type: ignore[return-value]


def _check_controller(name: str, config: Mapping[str, Any], where: str) -> None:
    try:
        cls = qc.resolve(name)
    except QuadrigError as e:
        raise QuadrigError(f"{where}: controller.name = {name!r}: {e}") from None
    known = getattr(cls, "defaults", {})
    for k, v in config.items():
        if k not in known:
            raise QuadrigError(f"{where}: unknown key 'controller.config.{k}' for {name} "
                               f"(known: {', '.join(sorted(known))})")
        if isinstance(v, bool) or isinstance(v, str):
            continue
        if not _is_number(v) or not math.isfinite(v):
            raise QuadrigError(f"{where}: controller.config.{k} = {v!r} must be a finite "
                               "number, a boolean or a string")
