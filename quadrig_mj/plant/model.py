"""Load ``models/rig.xml``, check it, and read the rig's physical parameters back from it.

The MJCF is the single source of truth for every physical number; this module only reads
them from the compiled ``MjModel`` (never from its own constants) and checks that they are
physical and mutually consistent.

State convention used throughout quadrig (the seed's order)::

    x = (phi, theta, psi, phi_dot, theta_dot, psi_dot)     [rad, rad/s]

MuJoCo's own order is the nesting order: ``qpos = (psi, phi, theta, prop1..prop4)``.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
# Conventions and the parameter record live in the mujoco-free params module (the
# controllers import them from there); re-exported here so existing imports keep working.
from quadrig_mj.plant.params import (  # noqa: F401
    AEROS, ANGLE_AXES, ANGLE_JOINTS, BODIES, MOTORS, PROP_JOINTS, ROTOR_DIRECTIONS,
    ROTOR_SITES, ROTOR_SPEED, SPIN, RigParams)
from quadrig_mj.resources import MODELS, resource_path

#: Default rig model (``models/rig.xml``, package data); ``QUADRIG_MODEL`` overrides it.
DEFAULT_MODEL = resource_path(MODELS, "rig.xml")

@dataclass(frozen=True)
class Perturbation:
    """Multiplicative errors of the plant relative to the nominal model (1.0 = exact).

    ``inertia`` scales the frame and propeller inertia tensors per axis (x, y, z), so the
    assembly inertias Ix, Iy, Iz scale by the same factors; ``jp`` scales the propellers'
    spin (and transverse) inertia; ``b`` and ``d`` scale the aerodynamic coefficients.
    """

    inertia: tuple[float, float, float] = (1.0, 1.0, 1.0)
    jp: float = 1.0
    b: float = 1.0
    d: float = 1.0

    def __post_init__(self) -> None:
        vals = {"inertia": self.inertia, "jp": (self.jp,), "b": (self.b,), "d": (self.d,)}
        for name, v in vals.items():
            for x in v:
                if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
                    raise QuadrigError(f"perturbation {name}={x!r} must be a finite factor > 0")
        if len(self.inertia) != 3:
            raise QuadrigError(f"perturbation inertia={self.inertia!r} needs 3 factors")

    @property
    def is_identity(self) -> bool:
        return self == Perturbation()


class Rig:
    """A compiled rig model with its named indices and parameters.

    Attributes are read-only views onto the model; create ``MjData`` with :meth:`make_data`.
    """

    #: The input kind (what the loop dispatches on; :mod:`quadrig_mj.plant.rigdesc`).
    input_kind = ROTOR_SPEED
    #: The unit of the input (rotor-speed commands).
    input_unit = "rad/s"
    angle_names = ANGLE_JOINTS
    input_names = MOTORS

    def __init__(self, model: mujoco.MjModel, path: Path, xml: str,
                 motor_lag: bool = False, perturbation: Perturbation | None = None) -> None:
        self.model = model
        self.path = path
        self.xml = xml  # the exact MJCF text the model was compiled from (before edits)
        self.motor_lag = motor_lag
        self.perturbation = perturbation or Perturbation()
        m = model

        def jid(name: str) -> int:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise QuadrigError(f"model {path} lacks required joint '{name}'")
            if m.jnt_type[i] != mujoco.mjtJoint.mjJNT_HINGE:
                raise QuadrigError(f"model {path}: joint '{name}' must be a hinge")
            return i

        self.angle_joint = {n: jid(n) for n in ANGLE_JOINTS}
        self.prop_joint = [jid(n) for n in PROP_JOINTS]
        #: qpos / dof addresses in seed order (phi, theta, psi)
        self.angle_qpos = np.array([m.jnt_qposadr[self.angle_joint[n]] for n in ANGLE_JOINTS])
        self.angle_dof = np.array([m.jnt_dofadr[self.angle_joint[n]] for n in ANGLE_JOINTS])
        self.prop_dof = np.array([m.jnt_dofadr[j] for j in self.prop_joint])
        self.prop_qpos = np.array([m.jnt_qposadr[j] for j in self.prop_joint])
        self.body = {}
        for n in BODIES:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
            if i < 0:
                raise QuadrigError(f"model {path} lacks required body '{n}'")
            self.body[n] = i
        self.site = []
        for n in ROTOR_SITES:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)
            if i < 0:
                raise QuadrigError(f"model {path} lacks required site '{n}'")
            self.site.append(i)

        def aid(name: str) -> int:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if i < 0:
                raise QuadrigError(f"model {path} lacks required actuator '{name}'")
            return i

        self.motor = np.array([aid(n) for n in MOTORS])
        self.aero = np.array([aid(n) for n in AEROS])
        self._check_structure()
        self.params = self._read_params()
        self._check_params()
        #: The body a torque disturbance acts on.
        self.frame_body = self.body["frame"]
        self.input_limits = (self.params.omega_min, self.params.omega_max)

    def state_ranges(self) -> list[tuple[float, float]]:
        """Each angle's joint range (lo, hi) [rad] in state order (phi, theta, psi)."""
        return [self.joint_range(n) for n in ANGLE_JOINTS]

    # ------------------------------------------------------------------ structure
    def _check_structure(self) -> None:
        m, path = self.model, self.path
        for n, axis in ANGLE_AXES.items():
            j = self.angle_joint[n]
            if not np.allclose(m.jnt_axis[j], axis):
                raise QuadrigError(f"model {path}: joint '{n}' axis {m.jnt_axis[j].tolist()} "
                                   f"must be {list(axis)}")
        chain = [("psi", "yaw_ring", 0), ("phi", "tilt_ring", "yaw_ring"),
                 ("theta", "frame", "tilt_ring")]
        for jn, bn, parent in chain:
            b = self.body[bn]
            if m.jnt_bodyid[self.angle_joint[jn]] != b:
                raise QuadrigError(f"model {path}: joint '{jn}' must belong to body '{bn}'")
            want_parent = 0 if parent == 0 else self.body[parent]
            if m.body_parentid[b] != want_parent:
                raise QuadrigError(f"model {path}: body '{bn}' must be a child of "
                                   f"'{parent or 'world'}'")
            if m.body_jntnum[b] != 1:
                raise QuadrigError(f"model {path}: body '{bn}' must have exactly one joint")
            if not (np.allclose(m.body_pos[b], 0) and np.allclose(m.body_quat[b], [1, 0, 0, 0])):
                raise QuadrigError(f"model {path}: body '{bn}' must sit at its parent's origin "
                                   "with no rotation (all three rotations share one centre)")
        frame = self.body["frame"]
        for i, j in enumerate(self.prop_joint):
            b = m.jnt_bodyid[j]
            if m.body_parentid[b] != frame:
                raise QuadrigError(f"model {path}: propeller joint 'prop{i + 1}' must be on a "
                                   "child body of 'frame'")
            if not np.allclose(m.body_quat[b], [1, 0, 0, 0]):
                raise QuadrigError(f"model {path}: propeller body of 'prop{i + 1}' must be "
                                   "aligned with the frame")
            if not np.allclose(m.jnt_axis[j], [0, 0, SPIN[i]]):
                raise QuadrigError(f"model {path}: joint 'prop{i + 1}' axis "
                                   f"{m.jnt_axis[j].tolist()} must be {[0, 0, SPIN[i]]} "
                                   "(rotors 2, 4 spin about +z, rotors 1, 3 about -z)")
            if m.site_bodyid[self.site[i]] != b:
                raise QuadrigError(f"model {path}: site 'rotor{i + 1}' must be on the body of "
                                   f"'prop{i + 1}'")
            if not np.allclose(m.site_quat[self.site[i]], [1, 0, 0, 0]):
                raise QuadrigError(f"model {path}: site 'rotor{i + 1}' must be aligned with "
                                   "its propeller body")
        for i, a in enumerate(self.motor):
            if (m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT
                    or m.actuator_trnid[a, 0] != self.prop_joint[i]):
                raise QuadrigError(f"model {path}: actuator 'motor{i + 1}' must drive joint "
                                   f"'prop{i + 1}'")
            if m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_AFFINE or not (
                    m.actuator_gainprm[a, 0] > 0
                    and math.isclose(m.actuator_biasprm[a, 2], -m.actuator_gainprm[a, 0])):
                raise QuadrigError(f"model {path}: actuator 'motor{i + 1}' must be a velocity "
                                   "servo (<velocity kv=...>)")
            if not m.actuator_ctrllimited[a]:
                raise QuadrigError(f"model {path}: actuator 'motor{i + 1}' needs a ctrlrange "
                                   "(the rotor-speed limits)")
        for i, a in enumerate(self.aero):
            if (m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_SITE
                    or m.actuator_trnid[a, 0] != self.site[i]):
                raise QuadrigError(f"model {path}: actuator 'aero{i + 1}' must act at site "
                                   f"'rotor{i + 1}'")
            g = m.actuator_gear[a]
            if not np.allclose(g[[0, 1, 3, 4]], 0):
                raise QuadrigError(f"model {path}: actuator 'aero{i + 1}' gear {g.tolist()} "
                                   "may only have a z force and a z torque")
            if m.actuator_ctrllimited[a]:
                raise QuadrigError(f"model {path}: actuator 'aero{i + 1}' must not be "
                                   "ctrllimited (its ctrl is Omega^2)")

    # ---------------------------------------------------------------- parameters
    def _read_params(self) -> RigParams:
        m, path = self.model, self.path
        frame = self.body["frame"]
        props = [m.jnt_bodyid[j] for j in self.prop_joint]

        def diag(b: int) -> np.ndarray:
            """Body inertia in the body frame (the model must not rotate inertial frames)."""
            if not np.allclose(np.abs(m.body_iquat[b]), [1, 0, 0, 0]):
                raise QuadrigError(f"model {path}: body '{mujoco.mj_id2name(m, 1, b)}' must "
                                   "have an axis-aligned inertial frame (no quat)")
            return m.body_inertia[b].copy()

        # Assembly inertia about the centre, frame axes (propellers are axis-aligned).
        inertia = diag(frame)
        if not np.allclose(m.body_ipos[frame], 0):
            raise QuadrigError(f"model {path}: the frame's centre of mass must be at the centre")
        masses, jps, jts = [], [], []
        arms = []
        for i, b in enumerate(props):
            I = diag(b)
            if not math.isclose(I[0], I[1], rel_tol=1e-9):
                raise QuadrigError(f"model {path}: propeller {i + 1} must be axisymmetric "
                                   f"(inertia {I.tolist()})")
            p = m.body_pos[b] + m.body_ipos[b]
            if not np.allclose(m.body_ipos[b], 0) or abs(p[2]) > 1e-12:
                raise QuadrigError(f"model {path}: propeller {i + 1}'s centre of mass must lie "
                                   "on its axis in the plane of the centre")
            mp = m.body_mass[b]
            inertia = inertia + I + mp * (p @ p - p * p)
            masses.append(mp)
            jps.append(I[2])
            jts.append(I[0])
            arm = float(np.hypot(p[0], p[1]))
            if arm <= 0 or not np.allclose(p[:2], arm * ROTOR_DIRECTIONS[i], atol=1e-9 * arm):
                raise QuadrigError(f"model {path}: rotor {i + 1} at {p[:2].tolist()} must lie at "
                                   f"{ROTOR_DIRECTIONS[i].tolist()} x l (DESIGN.md layout)")
            arms.append(arm)
        b_all = m.actuator_gear[self.aero, 2]
        d_all = -SPIN * m.actuator_gear[self.aero, 5]
        kv_all = m.actuator_gainprm[self.motor, 0]
        lo = m.actuator_ctrlrange[self.motor, 0]
        hi = m.actuator_ctrlrange[self.motor, 1]
        for name, vals in (("propeller mass", masses), ("Jp", jps), ("arm length l", arms),
                           ("thrust coefficient b", b_all), ("drag coefficient d", d_all),
                           ("motor kv", kv_all), ("rotor speed minimum", lo),
                           ("rotor speed maximum", hi)):
            if not np.allclose(vals, vals[0], rtol=1e-9, atol=0):
                raise QuadrigError(f"model {path}: {name} differs between rotors "
                                   f"({np.asarray(vals).tolist()})")
        tau_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, "motor_time_constant_s")
        tau = float(m.numeric_data[m.numeric_adr[tau_id]]) if tau_id >= 0 else float("nan")
        return RigParams(
            mass_kg=float(m.body_subtreemass[frame]),
            gravity_m_s2=float(np.linalg.norm(m.opt.gravity)),
            arm_m=float(arms[0]),
            Ix=float(inertia[0]), Iy=float(inertia[1]), Iz=float(inertia[2]),
            Jp=float(jps[0]), Jt=float(jts[0]), prop_mass_kg=float(masses[0]),
            b=float(b_all[0]), d=float(d_all[0]), kv=float(kv_all[0]),
            omega_min=float(lo[0]), omega_max=float(hi[0]),
            motor_time_constant_s=tau,
            yaw_ring_inertia=tuple(float(x) for x in diag(self.body["yaw_ring"])),
            tilt_ring_inertia=tuple(float(x) for x in diag(self.body["tilt_ring"])),
            frame_inertia=tuple(float(x) for x in diag(frame)),
            timestep_s=float(m.opt.timestep),
        )

    def _check_params(self) -> None:
        p, path = self.params, self.path
        positive = {"total mass m": p.mass_kg, "gravity g": p.gravity_m_s2, "arm length l": p.arm_m,
                    "Ix": p.Ix, "Iy": p.Iy, "Iz": p.Iz, "Jp": p.Jp, "thrust coefficient b": p.b,
                    "drag coefficient d": p.d, "motor kv": p.kv, "timestep": p.timestep_s}
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0):
                raise QuadrigError(f"model {path}: {name} = {v!r} must be finite and > 0")
        if not (0 <= p.omega_min < p.omega_hover < p.omega_max):
            raise QuadrigError(f"model {path}: rotor speed range [{p.omega_min}, {p.omega_max}] "
                               f"rad/s must contain the hover speed {p.omega_hover:.4g} rad/s")
        if p.Jp >= p.Iz:
            raise QuadrigError(f"model {path}: Jp = {p.Jp} must be far below Iz = {p.Iz}")
        if not (p.motor_time_constant_s > 0):
            raise QuadrigError(f"model {path}: custom numeric motor_time_constant_s = "
                               f"{p.motor_time_constant_s!r} must be > 0")
        m = self.model
        com = np.zeros(3)
        # Centre of mass of everything that moves must be the centre of rotation.
        for b in range(1, m.nbody):
            com += m.body_mass[b] * (m.body_ipos[b] + _pos_in_world0(m, b))
        if np.linalg.norm(com) > 1e-9 * m.body_subtreemass[0]:
            raise QuadrigError(f"model {path}: centre of mass {com.tolist()} is not at the centre "
                               "of the three rotations (gravity would exert a torque)")

    # ------------------------------------------------------------------- helpers
    def make_data(self, keyframe: str | None = "hover") -> mujoco.MjData:
        """New ``MjData``, reset to a keyframe (default: hover) and forwarded."""
        d = mujoco.MjData(self.model)
        if keyframe is not None:
            k = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, keyframe)
            if k < 0:
                raise QuadrigError(f"model {self.path} lacks keyframe '{keyframe}'")
            mujoco.mj_resetDataKeyframe(self.model, d, k)
            if self.model.na:
                d.act[:] = d.ctrl[self.motor]
        mujoco.mj_forward(self.model, d)
        return d

    def state(self, data: mujoco.MjData) -> np.ndarray:
        """Frame state x = (phi, theta, psi, phi_dot, theta_dot, psi_dot)."""
        return np.concatenate([data.qpos[self.angle_qpos], data.qvel[self.angle_dof]])

    def set_state(self, data: mujoco.MjData, x: np.ndarray,
                  omega: np.ndarray | float | None = None) -> None:
        """Set frame state and (optionally) the rotor speeds, then forward."""
        x = np.asarray(x, dtype=float)
        data.qpos[self.angle_qpos] = x[:3]
        data.qvel[self.angle_dof] = x[3:6]
        if omega is not None:
            data.qvel[self.prop_dof] = omega
        mujoco.mj_forward(self.model, data)

    def rotor_speeds(self, data: mujoco.MjData) -> np.ndarray:
        """Actual rotor speeds Omega_i [rad/s] (joint velocities of prop1..prop4)."""
        return data.qvel[self.prop_dof].copy()

    def joint_range(self, name: str) -> tuple[float, float]:
        j = self.angle_joint[name]
        lo, hi = self.model.jnt_range[j]
        return float(lo), float(hi)


def _pos_in_world0(m: mujoco.MjModel, b: int) -> np.ndarray:
    """Body origin at qpos0 (all bodies here are unrotated relative to their parents)."""
    p = np.zeros(3)
    while b > 0:
        p += m.body_pos[b]
        b = m.body_parentid[b]
    return p


def _apply_motor_lag(spec: mujoco.MjSpec, tau: float) -> None:
    for name in MOTORS:
        a = spec.actuator(name)
        a.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
        a.dynprm[0] = tau


def _apply_perturbation(spec: mujoco.MjSpec, p: Perturbation, nominal: RigParams,
                        path: Path) -> None:
    """Scale the assembly inertias by ``p.inertia``, the propellers' own by ``p.jp``."""
    k = np.asarray(p.inertia, dtype=float)
    asm = np.array([nominal.Ix, nominal.Iy, nominal.Iz])
    own = np.array([4 * nominal.Jt, 4 * nominal.Jt, 4 * nominal.Jp])  # the 4 propellers
    frame = k * asm - (asm - np.asarray(nominal.frame_inertia)) - (p.jp - 1.0) * own
    if np.any(frame <= 0):
        raise QuadrigError(f"perturbation inertia={p.inertia!r}, jp={p.jp!r} leaves the frame "
                           f"of {path} with a non-positive inertia {frame.tolist()}")
    spec.body("frame").inertia = frame
    for name in PROP_JOINTS:
        body = spec.body(name)
        body.inertia = np.asarray(body.inertia) * p.jp
    for name in AEROS:
        a = spec.actuator(name)
        g = np.array(a.gear)
        g[2] *= p.b
        g[5] *= p.d
        a.gear = g


_MESSAGES_LOCK = threading.RLock()


@contextlib.contextmanager
def mujoco_messages() -> Iterator[list[str]]:
    """MuJoCo's warnings of the block, collected into the list yielded.

    Without it, MuJoCo's C library prints each one to stderr with a blank line and
    appends it to ``MUJOCO_LOG.TXT`` in the working directory, ahead of quadrig's own
    one-line error. The handler (``mju_user_warning``) is process-global: blocks of
    different threads take turns, and the previous handler is restored afterwards.
    """
    msgs: list[str] = []
    with _MESSAGES_LOCK:
        prev = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(msgs.append)
        try:
            yield msgs
        finally:
            mujoco.set_mju_user_warning(prev)


@contextlib.contextmanager
def mujoco_warnings_on_success() -> Iterator[None]:
    """MuJoCo's warnings of the block: dropped if it fails (its error says why, in one
    line), passed on as Python warnings (``RuntimeWarning``) if it succeeds."""
    with mujoco_messages() as msgs:
        yield
    for m in msgs:
        warnings.warn(f"MuJoCo: {m}", RuntimeWarning, stacklevel=3)


def load_rig(path: str | os.PathLike[str] | None = None, *, motor_lag: bool = False,
             perturbation: Perturbation | None = None,
             edit: Callable[[mujoco.MjSpec], None] | None = None) -> Rig:
    """Compile the rig model and check it.

    Parameters
    ----------
    path
        MJCF file; default ``$QUADRIG_MODEL`` or ``models/rig.xml``.
    motor_lag
        Give each motor a first-order lag with the model's ``motor_time_constant_s``
        (the commanded speed is filtered before the speed loop). Off by default.
    perturbation
        Multiplicative plant errors (model-uncertainty scenarios).
    edit
        Further edits of the ``MjSpec`` before compiling (variants are made in code).

    Raises
    ------
    QuadrigError
        Missing or malformed file, missing joint/site/actuator, unphysical parameter.
    """
    p = Path(path if path is not None else os.environ.get("QUADRIG_MODEL", DEFAULT_MODEL))
    if not p.is_file():
        raise QuadrigError(f"model file not found: {p}")
    try:
        xml = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise QuadrigError(f"cannot read model file {p}: {e}") from None
    try:
        with mujoco_warnings_on_success():
            spec = mujoco.MjSpec.from_file(str(p))
            if perturbation is not None and not perturbation.is_identity:
                _apply_perturbation(spec, perturbation, load_nominal_params(p), p)
            if motor_lag:
                tau = _numeric(spec, "motor_time_constant_s", p)
                _apply_motor_lag(spec, tau)
            if edit is not None:
                edit(spec)
            model = spec.compile()
    except QuadrigError:
        raise
    except Exception as e:  # mujoco raises ValueError with a multi-line message
        # Keep every line (joined into one): an XML parse error names its line and
        # element only on the second, a compile error names the element on the second.
        lines = [s.strip().rstrip(":") for s in str(e).strip().splitlines() if s.strip()]
        why = "; ".join(lines) if lines else type(e).__name__
        raise QuadrigError(f"cannot compile model {p}: {why}") from None
    rig = Rig(model, p, xml, motor_lag=motor_lag, perturbation=perturbation)
    if perturbation is not None and not perturbation.is_identity:
        _check_perturbed(rig, perturbation)
    return rig


def _numeric(spec: mujoco.MjSpec, name: str, path: Path) -> float:
    for n in spec.numerics:
        if n.name == name:
            return float(n.data[0])
    raise QuadrigError(f"model {path} lacks custom numeric '{name}'")


def _check_perturbed(rig: Rig, p: Perturbation) -> None:
    """The perturbation must scale exactly what it says (guards the spec edits)."""
    n, q = load_nominal_params(rig.path), rig.params
    want = {"Ix": n.Ix * p.inertia[0], "Iy": n.Iy * p.inertia[1], "Iz": n.Iz * p.inertia[2],
            "Jp": n.Jp * p.jp, "b": n.b * p.b, "d": n.d * p.d}
    for name, v in want.items():
        if not math.isclose(getattr(q, name), v, rel_tol=1e-9):
            raise QuadrigError(f"internal error: perturbed {name} = {getattr(q, name)} != {v}")


_NOMINAL_CACHE: dict[tuple[str, float], RigParams] = {}


def load_nominal_params(path: str | os.PathLike[str] | None = None) -> RigParams:
    """Parameters of the unperturbed model at ``path`` (cached per file and mtime)."""
    p = Path(path if path is not None else os.environ.get("QUADRIG_MODEL", DEFAULT_MODEL))
    key = (str(p.resolve()), p.stat().st_mtime if p.exists() else 0.0)
    if key not in _NOMINAL_CACHE:
        _NOMINAL_CACHE[key] = load_rig(p).params
    return _NOMINAL_CACHE[key]


_RANGES_CACHE: dict[tuple[str, float], dict[str, tuple[float, float]]] = {}


def load_nominal_joint_ranges(path: str | os.PathLike[str] | None = None
                              ) -> dict[str, tuple[float, float]]:
    """Joint ranges (lo, hi) [rad] of phi, theta, psi of the model at ``path`` (cached)."""
    p = Path(path if path is not None else os.environ.get("QUADRIG_MODEL", DEFAULT_MODEL))
    key = (str(p.resolve()), p.stat().st_mtime if p.exists() else 0.0)
    if key not in _RANGES_CACHE:
        rig = load_rig(p)
        _RANGES_CACHE[key] = {n: rig.joint_range(n) for n in ("phi", "theta", "psi")}
    return _RANGES_CACHE[key]
