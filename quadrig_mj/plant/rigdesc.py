"""Rigs as folders: read a rig description (``rig.toml``), compile its MJCF, read it back.

A rig folder holds an MJCF and a ``rig.toml`` that only *names* things: the three angle
joints by role (yaw, pitch, roll), the input kind and the actuators in input order, the
encoders (sensor, counts per revolution, sign) and the controllers' nominal model (state
order, keyframe). Every physical number lives once, in the MJCF; :func:`load_rig_folder`
compiles it and reads the parameters back into a
:class:`~quadrig_mj.plant.voltage.VoltageRigParams` (kinematics at the keyframe, the joint
inertias from MuJoCo's mass matrix, Kf and Kt from the actuators' gear). See
``docs/rigs.md``.

Built-in rigs are the folders of the package ``quadrig_models`` (source folder
``models/``) that hold a ``rig.toml``, e.g. ``hover``; any other folder is given by its
path. The package folder itself is a rig too: ``models/rig.toml`` describes the seed's
OS4 rig (``models/rig.xml``), the default rig (:func:`default_rig`).

Input kinds (:data:`INPUT_KINDS`):

``"voltage"``
    ctrl is the motor voltage [V]: thrust Kf V, reaction torque Kt V, no spinning
    propellers (:class:`VoltageRig`, parameters
    :class:`~quadrig_mj.plant.voltage.VoltageRigParams`).
``"rotor-speed"``
    ctrl drives speed servos of spinning propellers, thrust b Omega^2 and drag torque
    d Omega^2 written by the rotor law: the seed's OS4 layout, compiled and checked by
    :func:`quadrig_mj.plant.model.load_rig` (its joint, actuator and sensor names are the
    ones :mod:`quadrig_mj.plant.params` lists, which the description must name).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.limits import MAX_RIG_DESCRIPTION_BYTES
from quadrig_mj.outputs import read_text
from quadrig_mj.plant.params import ROTOR_SPEED
from quadrig_mj.plant.voltage import VOLTAGE, VoltageRigParams
from quadrig_mj.resources import MODELS, package_dir

if TYPE_CHECKING:
    from quadrig_mj.plant.model import Rig

__all__ = ["ANGLE_ROLES", "INPUT_KINDS", "RIG_FILE", "ROTOR_SPEED", "VOLTAGE", "Encoder",
           "RigDescription", "VoltageRig", "builtin_rigs", "default_rig", "load_rig_folder",
           "read_description", "rig_folder"]

#: The description's file name inside a rig folder.
RIG_FILE = "rig.toml"
#: The roles of the three angle joints.
ANGLE_ROLES = ("yaw", "pitch", "roll")
#: Input kinds (module doc).
INPUT_KINDS = (VOLTAGE, ROTOR_SPEED)

_TOP = {"name", "title", "mjcf", "joints", "input", "encoders", "model"}
_INPUT = {"kind", "actuators"}
_ENCODER = {"sensor", "counts_per_rev", "sign"}
_MODEL = {"state", "keyframe", "collective_v"}
_NAME = re.compile(r"[a-z0-9][a-z0-9_-]*\Z")
#: Actuator dynamics a voltage motor may have: none, or a first-order lag (filterexact).
_MOTOR_DYN = (int(mujoco.mjtDyn.mjDYN_NONE), int(mujoco.mjtDyn.mjDYN_FILTEREXACT))
#: Relative tolerance of the read-back's structural checks (equal gears, equal arms, one
#: pivot, a diagonal mass matrix): far above rounding, far below any real asymmetry.
_TOL = 1e-9


@dataclass(frozen=True)
class Encoder:
    """One angle's encoder: the MJCF ``jointpos`` sensor, counts per revolution after
    quadrature decoding, and the sign (``angle = sign 2 pi counts / counts_per_rev``)."""

    sensor: str
    counts_per_rev: int
    sign: int


@dataclass(frozen=True)
class RigDescription:
    """A parsed and checked ``rig.toml`` (names only; see the module doc)."""

    folder: Path
    name: str
    title: str
    mjcf: Path
    joints: Mapping[str, str]  # role -> MJCF joint
    kind: str
    actuators: tuple[str, ...]  # input order
    encoders: Mapping[str, Encoder]  # role -> encoder
    state: tuple[str, str, str]  # roles in state order
    keyframe: str
    #: ``model.collective_v``: the voltage every motor holds at the operating point of the
    #: controllers' model (the courseware's bias; 0 when not given).
    collective_v: float = 0.0

    @property
    def source(self) -> Path:
        return self.folder / RIG_FILE


# ------------------------------------------------------------------------ finding a rig

def _builtins() -> dict[str, Path]:
    """Built-in rig name -> folder: the package folder's own rig (by the name its
    ``rig.toml`` gives) and each subfolder with a ``rig.toml`` (by the folder's name)."""
    root = package_dir(MODELS)
    out = {p.name: p for p in sorted(root.iterdir()) if (p / RIG_FILE).is_file()}
    if (root / RIG_FILE).is_file():
        out[default_rig()] = root
    return out


def default_rig() -> str:
    """The name of the default rig: the one the package folder ``models/`` itself holds."""
    root = package_dir(MODELS)
    name = _parse(root / RIG_FILE).get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise QuadrigError(f"rig {root / RIG_FILE}: name = {name!r} must be lower-case "
                           "letters, digits, '-' or '_'")
    return name


def builtin_rigs() -> tuple[str, ...]:
    """Names of the built-in rigs (sorted)."""
    return tuple(sorted(_builtins()))


def rig_folder(name_or_path: str | os.PathLike[str]) -> Path:
    """The folder of a built-in rig by name, or a folder (or its ``rig.toml``) by path."""
    s = os.fspath(name_or_path)
    builtin = _builtins()
    if s in builtin:
        return builtin[s]
    p = Path(s)
    if p.name == RIG_FILE and p.is_file():
        return p.parent
    if (p / RIG_FILE).is_file():
        return p
    raise QuadrigError(f"unknown rig {s!r}: neither a built-in rig "
                       f"({', '.join(builtin_rigs()) or 'none'}) nor a folder with a {RIG_FILE}")


# ------------------------------------------------------------------------ the description

def read_description(name_or_path: str | os.PathLike[str]) -> RigDescription:
    """Parse and check a rig's ``rig.toml`` (one-line :class:`QuadrigError` naming the key)."""
    folder = rig_folder(name_or_path)
    src = folder / RIG_FILE
    data = _parse(src)
    where = f"rig {src}"
    _known(data, _TOP, where, "")
    name = _str(data, "name", where)
    if not _NAME.match(name):
        raise QuadrigError(f"{where}: name = {name!r} must be lower-case letters, digits, "
                           "'-' or '_'")
    title = _str(data, "title", where, default=name)
    mjcf_name = _str(data, "mjcf", where)
    mjcf = folder / mjcf_name
    if not mjcf.is_file():
        raise QuadrigError(f"{where}: mjcf = {mjcf_name!r}: file not found ({mjcf})")

    joints_t = _table(data, "joints", where)
    _exactly(joints_t, ANGLE_ROLES, where, "joints.")
    joints = {r: _str(joints_t, r, where, prefix="joints.") for r in ANGLE_ROLES}
    _distinct(list(joints.values()), where, "joints")

    inp = _table(data, "input", where)
    _known(inp, _INPUT, where, "input.")
    kind = _str(inp, "kind", where, prefix="input.")
    if kind not in INPUT_KINDS:
        raise QuadrigError(f"{where}: input.kind = {kind!r}: known kinds are "
                           f"{', '.join(INPUT_KINDS)}")
    acts = inp.get("actuators")
    if (not isinstance(acts, list) or not acts
            or not all(isinstance(a, str) and a for a in acts)):
        raise QuadrigError(f"{where}: input.actuators = {acts!r} must be a non-empty list of "
                           "actuator names")
    _distinct(acts, where, "input.actuators")

    enc_t = _table(data, "encoders", where)
    _exactly(enc_t, ANGLE_ROLES, where, "encoders.")
    encoders = {r: _encoder(enc_t, r, where) for r in ANGLE_ROLES}

    model_t = _table(data, "model", where)
    _known(model_t, _MODEL, where, "model.")
    state = model_t.get("state")
    if not (isinstance(state, list) and sorted(map(str, state)) == sorted(ANGLE_ROLES)
            and all(isinstance(s, str) for s in state)):
        raise QuadrigError(f"{where}: model.state = {state!r} must list {', '.join(ANGLE_ROLES)} "
                           "once each, in the order of the controllers' state")
    keyframe = _str(model_t, "keyframe", where, prefix="model.")
    cv = model_t.get("collective_v", 0.0)
    if isinstance(cv, bool) or not isinstance(cv, (int, float)) or not (0 <= cv < math.inf):
        raise QuadrigError(f"{where}: model.collective_v = {cv!r} must be a finite number >= 0 "
                           "[V]")
    return RigDescription(folder=folder, name=name, title=title, mjcf=mjcf, joints=joints,
                          kind=kind, actuators=tuple(acts), encoders=encoders,
                          state=tuple(state), keyframe=keyframe, collective_v=float(cv))


def _parse(src: Path) -> dict[str, Any]:
    text = read_text(src, "a rig description", MAX_RIG_DESCRIPTION_BYTES, name=f"rig {src}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise QuadrigError(f"rig {src} is not valid TOML: {e}") from None


def _known(t: Mapping[str, Any], known: set[str], where: str, prefix: str) -> None:
    for k in t:
        if k not in known:
            raise QuadrigError(f"{where}: unknown key '{prefix}{k}' (known: "
                               f"{', '.join(sorted(prefix + x for x in known))})")


def _exactly(t: Mapping[str, Any], keys: tuple[str, ...], where: str, prefix: str) -> None:
    _known(t, set(keys), where, prefix)
    for k in keys:
        if k not in t:
            raise QuadrigError(f"{where}: missing key '{prefix}{k}'")


def _str(t: Mapping[str, Any], key: str, where: str, *, prefix: str = "",
         default: str | None = None) -> str:
    if key not in t:
        if default is not None:
            return default
        raise QuadrigError(f"{where}: missing key '{prefix}{key}'")
    v = t[key]
    if not isinstance(v, str) or not v:
        raise QuadrigError(f"{where}: {prefix}{key} = {v!r} must be a non-empty string")
    return v


def _table(t: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    if key not in t:
        raise QuadrigError(f"{where}: missing table [{key}]")
    v = t[key]
    if not isinstance(v, dict):
        raise QuadrigError(f"{where}: {key} = {v!r} must be a table")
    return v


def _distinct(names: list[str], where: str, key: str) -> None:
    for n in names:
        if names.count(n) > 1:
            raise QuadrigError(f"{where}: {key} names {n!r} twice")


def _encoder(t: Mapping[str, Any], role: str, where: str) -> Encoder:
    key = f"encoders.{role}"
    e = t[role]
    if not isinstance(e, dict):
        raise QuadrigError(f"{where}: {key} = {e!r} must be a table")
    _exactly(e, ("sensor", "counts_per_rev", "sign"), where, key + ".")
    cpr, sign = e["counts_per_rev"], e["sign"]
    if isinstance(cpr, bool) or not isinstance(cpr, int) or cpr < 1:
        raise QuadrigError(f"{where}: {key}.counts_per_rev = {cpr!r} must be a whole number >= 1")
    if isinstance(sign, bool) or sign not in (1, -1):
        raise QuadrigError(f"{where}: {key}.sign = {sign!r} must be 1 or -1")
    return Encoder(sensor=_str(e, "sensor", where, prefix=key + "."), counts_per_rev=cpr,
                   sign=int(sign))


# ------------------------------------------------------------------------ the compiled rig

class VoltageRig:
    """A compiled voltage-input rig: its description, model, indices and read-back params.

    Index arrays are in the description's state order (angles) and input order (motors).
    """

    #: The input kind (what the loop dispatches on).
    input_kind = VOLTAGE
    #: The unit of the input u (and of ``Result.omega_cmd`` for this kind).
    input_unit = "V"
    motor_lag = False
    #: The scenario's ``[plant]`` factors it was built with (set by the scenario; None:
    #: the rig as its folder gives it).
    perturbation: Any = None

    def __init__(self, desc: RigDescription, model: mujoco.MjModel) -> None:
        self.description = desc
        self.model = model
        self.path = desc.mjcf
        try:
            self.xml = desc.mjcf.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise QuadrigError(f"rig {desc.name}: cannot read {desc.mjcf}: {e}") from None
        m, where = model, f"rig {desc.name} ({desc.mjcf})"
        self.joint = np.array([_id(m, mujoco.mjtObj.mjOBJ_JOINT, desc.joints[r], where, "joint")
                               for r in desc.state])
        self.qpos = m.jnt_qposadr[self.joint].copy()
        self.dof = m.jnt_dofadr[self.joint].copy()
        self.actuator = np.array([_id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a, where, "actuator")
                                  for a in desc.actuators])
        self.key = _id(m, mujoco.mjtObj.mjOBJ_KEY, desc.keyframe, where, "keyframe")
        self._check_structure(where)
        self.params = self._read_params(where)
        # The loop's view (the names it shares with quadrig_mj.plant.model.Rig): angle
        # addresses in state order, the input actuators, no propellers or aero actuators.
        self.angle_qpos, self.angle_dof = self.qpos, self.dof
        self.motor = self.actuator
        self.prop_dof = self.prop_qpos = self.aero = np.zeros(0, dtype=int)
        #: The body a torque disturbance acts on: the innermost angle joint's.
        self.frame_body = int(m.jnt_bodyid[self.joint[desc.state.index(ANGLE_ROLES[-1])]])
        self.angle_names: tuple[str, str, str] = desc.state
        self.input_names: tuple[str, ...] = desc.actuators
        self.input_limits = (self.params.v_min, self.params.v_max)

    def state_ranges(self) -> list[tuple[float, float]]:
        """Each angle's joint range (lo, hi) [rad] in state order; unlimited: (-inf, inf)."""
        return [r if r is not None else (-np.inf, np.inf) for r in self.params.ranges]

    @property
    def name(self) -> str:
        return self.description.name

    def make_data(self) -> mujoco.MjData:
        """``MjData`` at the rig's keyframe, forward kinematics done."""
        d = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, d, self.key)
        mujoco.mj_forward(self.model, d)
        return d

    def state(self, data: mujoco.MjData) -> np.ndarray:
        """``(q, q_dot)`` (6,) [rad, rad/s] in state order."""
        return np.concatenate([data.qpos[self.qpos], data.qvel[self.dof]])

    # -------------------------------------------------------------- checks and read-back
    def _check_structure(self, where: str) -> None:
        m, desc = self.model, self.description
        if m.nq != 3 or m.nv != 3:
            raise QuadrigError(f"{where}: the model must have exactly the three angle joints "
                               f"(nq = {m.nq}, nv = {m.nv})")
        if m.nu != len(desc.actuators):
            raise QuadrigError(f"{where}: the model has {m.nu} actuators, {RIG_FILE} names "
                               f"{len(desc.actuators)}: every actuator must be a motor of the "
                               "input")
        if np.any(m.key_qvel[self.key] != 0) or np.any(m.key_ctrl[self.key] != 0) \
                or np.any(m.key_act[self.key] != 0):
            raise QuadrigError(f"{where}: keyframe {desc.keyframe!r} must be at rest with every "
                               "motor at 0 (qvel and ctrl zero): the nominal model's "
                               "operating point")
        body: dict[str, int] = {}
        for r in ANGLE_ROLES:
            j = _id(m, mujoco.mjtObj.mjOBJ_JOINT, desc.joints[r], where, "joint")
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise QuadrigError(f"{where}: joint {desc.joints[r]!r} ({r}) must be a hinge")
            body[r] = int(m.jnt_bodyid[j])
            if m.jnt_stiffness[j] != 0:
                raise QuadrigError(f"{where}: joint {desc.joints[r]!r} ({r}) has a spring "
                                   f"(stiffness {float(m.jnt_stiffness[j])}); the nominal model "
                                   "has none")
        for outer, inner in (("yaw", "pitch"), ("pitch", "roll")):
            if body[outer] == body[inner] or not _inside(m, body[outer], body[inner]):
                raise QuadrigError(f"{where}: joint {desc.joints[inner]!r} ({inner}) must be "
                                   f"inside joint {desc.joints[outer]!r} ({outer})")
        for name, a in zip(desc.actuators, self.actuator):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_SITE:
                raise QuadrigError(f"{where}: actuator {name!r} must act at a site")
            site_body = int(m.site_bodyid[m.actuator_trnid[a, 0]])
            if not _inside(m, body["roll"], site_body):
                raise QuadrigError(f"{where}: actuator {name!r}'s site must move with joint "
                                   f"{desc.joints['roll']!r} (roll)")
            if not m.actuator_ctrllimited[a]:
                raise QuadrigError(f"{where}: actuator {name!r} needs a ctrlrange (the motor "
                                   "voltage limits)")
            if int(m.actuator_dyntype[a]) not in _MOTOR_DYN or m.actuator_biastype[a] \
                    != mujoco.mjtBias.mjBIAS_NONE or m.actuator_gaintype[a] \
                    != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_gainprm[a, 0] != 1.0 \
                    or np.any(m.actuator_damping[a] != 0):
                raise QuadrigError(f"{where}: actuator {name!r} must be a plain motor "
                                   "(force = gear * ctrl, or gear * act with a first-order "
                                   "motor lag dyntype=\"filterexact\"; no other dynamics, "
                                   "bias, gain or damping)")
            if m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_FILTEREXACT and not (
                    m.actuator_dynprm[a, 0] > 0 and m.actuator_actearly[a]):
                raise QuadrigError(f"{where}: actuator {name!r}: a motor lag needs a time "
                                   f"constant dynprm > 0 (got {float(m.actuator_dynprm[a, 0])}) "
                                   "and actearly=\"true\" (no extra step of delay)")
            g = m.actuator_gear[a]
            if g[0] != 0 or g[1] != 0 or g[3] != 0 or g[4] != 0 or g[2] <= 0 or g[5] == 0:
                raise QuadrigError(f"{where}: actuator {name!r} gear {g.tolist()} must be "
                                   "(0 0 Kf 0 0 +-Kt) with Kf, Kt > 0 (a voltage motor)")
        _check_encoders(m, desc, where)

    def _read_params(self, where: str) -> VoltageRigParams:
        m, desc = self.model, self.description
        d = self.make_data()
        gear = m.actuator_gear[self.actuator]
        Kf, Kt = _common(gear[:, 2], "thrust gear Kf", desc.actuators, where), \
            _common(np.abs(gear[:, 5]), "torque gear |Kt|", desc.actuators, where)
        # Motor lag: the filter's time constant, 0 for a plain motor; one value for all.
        lag = np.where(m.actuator_dyntype[self.actuator] == mujoco.mjtDyn.mjDYN_FILTEREXACT,
                       m.actuator_dynprm[self.actuator, 0], 0.0)
        lag_s = 0.0 if not lag.any() else _common(lag, "motor lag time constant",
                                                  desc.actuators, where)
        lo = _common(m.actuator_ctrlrange[self.actuator, 0], "ctrlrange low", desc.actuators,
                     where)
        hi = _common(m.actuator_ctrlrange[self.actuator, 1], "ctrlrange high", desc.actuators,
                     where)

        anchor = d.xanchor[self.joint]  # (3, 3) world
        axis = d.xaxis[self.joint]
        pivot = anchor[0]
        if np.abs(anchor - pivot).max() > _TOL * (1.0 + np.abs(pivot).max()):
            raise QuadrigError(f"{where}: the three angle joints must share one pivot "
                               f"(anchors {anchor.tolist()})")
        site = m.actuator_trnid[self.actuator, 0]
        pos = d.site_xpos[site]  # (n, 3)
        z = d.site_xmat[site].reshape(-1, 3, 3)[:, :, 2]  # each site's z axis (thrust)
        arm = np.linalg.norm(pos - pivot, axis=1)
        arm_m = _common(arm, "pivot-to-motor distance", desc.actuators, where)
        # Torque about joint k of unit thrust along z_j at pos_j, and of a unit reaction
        # torque about z_j with the gear's sign (the spin direction).
        lever = np.einsum("jc,kc->kj", np.cross(pos - pivot, z), axis)
        spin = np.sign(gear[:, 5])[None, :] * (axis @ z.T) + 0.0  # + 0.0: no -0.0

        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        Mq = M[np.ix_(self.dof, self.dof)]
        J = np.diag(Mq).copy()
        off = Mq - np.diag(J)
        if np.abs(off).max() > _TOL * J.max():
            raise QuadrigError(f"{where}: the mass matrix at keyframe {desc.keyframe!r} must be "
                               f"diagonal in the angle joints (got {Mq.tolist()})")

        g = m.opt.gravity.copy()
        top = int(m.jnt_bodyid[self.joint[desc.state.index('yaw')]])
        com = d.subtree_com[top] - pivot
        gn = float(np.linalg.norm(g))
        up = -g / gn if gn > 0 else np.array([0.0, 0.0, 1.0])  # gravity off: z is up
        horizontal = com - (com @ up) * up
        if np.linalg.norm(horizontal) > _TOL * arm_m:
            raise QuadrigError(f"{where}: the moving centre of mass {com.tolist()} must lie on "
                               "the vertical through the pivot at the keyframe")
        # Gravity stiffness of joint k: the subtree it moves, centre c_k about the anchor,
        # turned by d(angle): d tau/d angle = m ((e x c) x g) . e.
        stiff = []
        for k, j in enumerate(self.joint):
            b = int(m.jnt_bodyid[j])
            c = d.subtree_com[b] - anchor[k]
            stiff.append(0.0 - float(m.body_subtreemass[b] * np.cross(np.cross(axis[k], c), g)
                                      @ axis[k]))

        ranges: list[tuple[float, float] | None] = []
        for j in self.joint:
            ranges.append((float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1]))
                          if m.jnt_limited[j] else None)
        enc = [desc.encoders[r] for r in desc.state]
        return VoltageRigParams(
            name=desc.name, angles=desc.state, joints=tuple(desc.joints[r] for r in desc.state),
            actuators=desc.actuators, Kf=Kf, Kt=Kt, arm_m=arm_m, inertia=_floats(J),
            lever_m=tuple(_floats(row) for row in lever),
            spin=tuple(_floats(row) for row in spin), v_min=lo, v_max=hi,
            moving_mass_kg=float(m.body_subtreemass[top]),
            gravity_m_s2=gn, com_below_pivot_m=0.0 - float(com @ up),
            gravity_stiffness=tuple(stiff), damping=_floats(m.dof_damping[self.dof]),
            frictionloss=_floats(m.dof_frictionloss[self.dof]), ranges=tuple(ranges),
            counts_per_rev=tuple(e.counts_per_rev for e in enc),
            encoder_sign=tuple(e.sign for e in enc),
            timestep_s=float(m.opt.timestep), collective_v=desc.collective_v,
            axes=tuple(_floats(e) for e in axis), motor_lag_s=float(lag_s))


def _floats(v: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str, where: str, what: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise QuadrigError(f"{where} has no {what} {name!r} (named in {RIG_FILE})")
    return int(i)


def _inside(m: mujoco.MjModel, outer: int, inner: int) -> bool:
    """Body ``inner`` is body ``outer`` or lies inside it."""
    b = inner
    while b > 0:
        if b == outer:
            return True
        b = int(m.body_parentid[b])
    return outer == 0


def _common(values: np.ndarray, what: str, names: tuple[str, ...], where: str) -> float:
    """The one value all motors share (to :data:`_TOL` relative), else a one-line error."""
    v0 = float(values[0])
    for n, v in zip(names, values):
        if abs(float(v) - v0) > _TOL * max(abs(v0), 1e-300):
            raise QuadrigError(f"{where}: {what} differs between motors ({names[0]}: {v0}, "
                               f"{n}: {float(v)}); the nominal model needs one value")
    return v0


def load_rig_folder(name_or_path: str | os.PathLike[str], *,
                    edit: Callable[[mujoco.MjSpec], None] | None = None
                    ) -> "VoltageRig | Rig":
    """Read a rig folder's description, compile its MJCF and read its parameters back.

    ``edit`` changes the ``MjSpec`` before compiling (variants are made in code, e.g. a fit
    setting the centre-of-mass offset or the joint damping). A voltage rig is a
    :class:`VoltageRig`; a rotor-speed rig is :func:`quadrig_mj.plant.model.load_rig`'s
    :class:`~quadrig_mj.plant.model.Rig` of the description's MJCF.
    """
    desc = read_description(name_or_path)
    if desc.kind == ROTOR_SPEED:
        return load_rotor_speed(desc, edit=edit)
    spec = _compile_step(desc, lambda: mujoco.MjSpec.from_file(str(desc.mjcf)))
    if edit is not None:
        edit(spec)  # the caller's code: its errors are its own
    return VoltageRig(desc, _compile_step(desc, spec.compile))


def _compile_step(desc: RigDescription, step: Callable[[], Any]) -> Any:
    """Run a parse or compile step; MuJoCo's multi-line error becomes one line."""
    try:
        return step()
    except Exception as e:  # mujoco raises ValueError; keep every line of it, on one
        why = "; ".join(s.strip() for s in str(e).splitlines() if s.strip())
        raise QuadrigError(f"rig {desc.name}: cannot compile {desc.mjcf}: "
                           f"{why or type(e).__name__}") from None


def check_rotor_speed(desc: RigDescription) -> None:
    """A rotor-speed description must name the OS4 layout that
    :func:`quadrig_mj.plant.model.load_rig` reads (joints ``phi, theta, psi`` in state
    order, actuators ``motor1..4``, keyframe ``hover``); one line naming the key if not."""
    from quadrig_mj.plant.params import ANGLE_JOINTS, MOTORS

    where = f"rig {desc.source}"
    joints = tuple(desc.joints[r] for r in desc.state)
    if joints != ANGLE_JOINTS:
        raise QuadrigError(f"{where}: a {ROTOR_SPEED} rig names the joints "
                           f"{', '.join(ANGLE_JOINTS)} in state order (model.state with "
                           f"[joints]); got {', '.join(joints)}")
    if desc.actuators != MOTORS:
        raise QuadrigError(f"{where}: a {ROTOR_SPEED} rig's input.actuators are "
                           f"{', '.join(MOTORS)}; got {', '.join(desc.actuators)}")
    if desc.keyframe != "hover":
        raise QuadrigError(f"{where}: a {ROTOR_SPEED} rig's model.keyframe is 'hover' (the "
                           f"operating point of its rotors); got {desc.keyframe!r}")


def load_rotor_speed(desc: RigDescription, **kwargs: Any) -> "Rig":
    """The :class:`~quadrig_mj.plant.model.Rig` of a rotor-speed description (``kwargs``:
    :func:`~quadrig_mj.plant.model.load_rig`'s), its encoders checked against the MJCF."""
    from quadrig_mj.plant.model import load_rig

    check_rotor_speed(desc)
    rig = load_rig(desc.mjcf, **kwargs)
    _check_encoders(rig.model, desc, f"rig {desc.name} ({desc.mjcf})")
    return rig


def _check_encoders(m: mujoco.MjModel, desc: RigDescription, where: str) -> None:
    """Each encoder the description names is a ``jointpos`` sensor of its angle's joint."""
    for r in ANGLE_ROLES:
        enc = desc.encoders[r]
        s = _id(m, mujoco.mjtObj.mjOBJ_SENSOR, enc.sensor, where, "sensor")
        j = _id(m, mujoco.mjtObj.mjOBJ_JOINT, desc.joints[r], where, "joint")
        if m.sensor_type[s] != mujoco.mjtSensor.mjSENS_JOINTPOS or m.sensor_objid[s] != j:
            raise QuadrigError(f"{where}: encoder sensor {enc.sensor!r} ({r}) must be a "
                               f"jointpos sensor of joint {desc.joints[r]!r}")


def encoders_in_state_order(desc: RigDescription) -> tuple[tuple[int, int], ...]:
    """(counts per revolution, sign) of each angle's encoder, in state order."""
    return tuple((desc.encoders[r].counts_per_rev, desc.encoders[r].sign) for r in desc.state)
