"""Record a run to MCAP for Foxglove: an :class:`Observer` of :func:`quadrig_mj.sim.loop.simulate`.

Channels (topic, schema, rate; times are simulation time, t = 0 at the start):

==================  ============================  =====================================
``/rig/state``      ``quadrig.RigState``          every control step and the final state:
                                                  attitude, rates, reference, actual rotor
                                                  speeds, thrusts b*Omega^2, propeller
                                                  angles (with the angles: all of qpos)
``/rig/command``    ``quadrig.RotorCommand``      every control step: commanded rotor
                                                  speeds after the rig's limits, saturated
``/controller/info`` ``quadrig.controllers.<C>Info`` every control step: ``Command.info``
``/tf``             ``foxglove.FrameTransforms``  ``tf_rate_hz`` (default 100 Hz) and the
                                                  final state: world -> yaw_ring ->
                                                  tilt_ring -> frame -> prop1..4
``/rig/scene``      ``foxglove.SceneUpdate``      once at t = 0: the rig's geoms as cubes,
                                                  cylinders and spheres, frame-locked
``/run/result``     ``quadrig.RunResult`` (JSON)  once at the end: status and metrics
==================  ============================  =====================================

Metadata ``quadrig.run`` (written first) and ``quadrig.result`` (last) hold JSON strings:
controller, configuration, scenario, plant parameters, versions, seed, status, metrics,
and ``warnings`` (a JSON list of lines: a run that ends ``ok`` but spent more than
``quadrig_mj.sim.metrics.SATURATED_SHARE_WARN`` of its samples saturated gets one).
The exact MJCF text the plant was compiled from is attached as ``rig.xml``.

**Voltage rigs** (input kind ``"voltage"``, docs/rigs.md) use the same topics with layouts
named from the rig (:func:`voltage_layouts`): ``/rig/state`` is ``quadrig.VoltageRigState``
with ``t_s``, ``<angle>_rad``, ``<angle>_dot_rad_s``, ``<angle>_ref_rad`` for the rig's
three angles in state order (e.g. ``yaw_rad``), ``<actuator>_v`` the voltage each motor
held over the sample before (e.g. ``front_v``) and ``<actuator>_thrust_n`` (Kf V);
``/rig/command`` is ``quadrig.VoltageCommand`` with ``t_s``, ``<actuator>_cmd_v`` (the
command after the limits) and ``saturated``. The ``quadrig.run`` metadata says which:
``input_kind``, ``input_names`` (actuators, input order), ``input_unit`` and
``angle_names``; :func:`quadrig_mj.recording.reader.load_recording` reads both layouts.
The transforms and scene cover every body of a voltage rig's model.

Encoding: protobuf. The per-step messages hold float64 values, which protobuf stores as
their 8 bytes -- exactly, with no text round trip -- and since our messages have a fixed
layout a whole second of them is encoded with one numpy assignment per field
(:class:`quadrig_mj.recording.mcapio.PackedLayout`). JSON was measured first: ``json.dumps`` of
the 15 floats of one state costs about 8.5 us here (the shortest round-trip ``repr`` of a
full-precision double is slow), a quarter of a whole 35 us control step on its own, before
the 4 us per message that ``mcap.Writer.add_message`` adds. Foxglove reads protobuf
natively from the schema stored in the file, and its well-known ``foxglove.*`` schemas
come from the ``foxglove-schemas-protobuf`` package, so they are the official ones.

Per step the recorder only copies ``qpos`` (7 floats); every ``flush_interval_s``
(default 1 s of simulated time) it encodes the block from the run's own arrays, closes
an MCAP chunk and flushes the file, so a killed process loses at most that much.
Transforms go at 100 Hz by default: Foxglove draws at display rate (60 Hz at most) and
the exact attitude at every step is in ``/rig/state`` anyway.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from importlib.metadata import version
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from quadrig_mj import __version__
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.rotor import thrust_N
from quadrig_mj.outputs import AtomicOutput, check_output as _check_output
from quadrig_mj.recording.mcapio import (
    BulkMcapWriter,
    Field,
    PackedLayout,
    varint,
    file_descriptor_set,
    proto_name,
)
from quadrig_mj.plant.model import BODIES, Rig
from quadrig_mj.plant.voltage import VOLTAGE

#: Version of the recording layout below; readers check it.
FORMAT_VERSION = "1"
#: MCAP metadata record names.
META_RUN, META_RESULT = "quadrig.run", "quadrig.result"
#: Name of the MJCF attachment.
MJCF_ATTACHMENT = "rig.xml"

TOPIC_STATE = "/rig/state"
TOPIC_COMMAND = "/rig/command"
TOPIC_INFO = "/controller/info"
TOPIC_TF = "/tf"
TOPIC_SCENE = "/rig/scene"
TOPIC_RESULT = "/run/result"

#: Status written when the run did not reach ``simulate``'s own end.
INTERRUPTED = "interrupted"

STATE_LAYOUT = PackedLayout("quadrig.RigState", [
    Field("t_s", "double", doc="simulation time [s]"),
    Field("phi_rad", "double", doc="angle about body x (the seed's 'pitch')"),
    Field("theta_rad", "double", doc="angle about body y (the seed's 'roll')"),
    Field("psi_rad", "double", doc="yaw angle about z"),
    Field("phi_dot_rad_s", "double"),
    Field("theta_dot_rad_s", "double"),
    Field("psi_dot_rad_s", "double"),
    Field("phi_ref_rad", "double", doc="attitude reference"),
    Field("theta_ref_rad", "double"),
    Field("psi_ref_rad", "double"),
    Field("omega_rad_s", "doubles", 4, doc="actual rotor speeds Omega_1..4"),
    Field("thrust_n", "doubles", 4, doc="rotor thrusts b*Omega_i^2 [N]"),
    Field("prop_angle_rad", "doubles", 4, doc="propeller joint angles"),
])
def voltage_layouts(angles: tuple[str, ...], inputs: tuple[str, ...]
                    ) -> tuple[PackedLayout, PackedLayout]:
    """The state and command layouts of a voltage rig with these angle and actuator names
    (module doc)."""
    taken: set[str] = {"t_s"}
    state = [Field("t_s", "double", doc="simulation time [s]")]
    for a in angles:
        state.append(Field(proto_name(f"{a}_rad", taken), "double", doc=f"{a} angle [rad]"))
    for a in angles:
        state.append(Field(proto_name(f"{a}_dot_rad_s", taken), "double",
                           doc=f"{a} rate [rad/s]"))
    for a in angles:
        state.append(Field(proto_name(f"{a}_ref_rad", taken), "double",
                           doc=f"{a} reference [rad]"))
    for u in inputs:
        state.append(Field(proto_name(f"{u}_v", taken), "double",
                           doc=f"motor {u}: voltage held over the sample before [V]"))
    for u in inputs:
        state.append(Field(proto_name(f"{u}_thrust_n", taken), "double",
                           doc=f"motor {u}: thrust Kf V [N]"))
    taken = {"t_s", "saturated"}
    cmd = [Field("t_s", "double", doc="simulation time [s]")]
    for u in inputs:
        cmd.append(Field(proto_name(f"{u}_cmd_v", taken), "double",
                         doc=f"motor {u}: commanded voltage after the limits [V]"))
    cmd.append(Field("saturated", "bool", doc="the controller's or the rig's limits cut the "
                     "command"))
    return (PackedLayout("quadrig.VoltageRigState", state),
            PackedLayout("quadrig.VoltageCommand", cmd))


COMMAND_LAYOUT = PackedLayout("quadrig.RotorCommand", [
    Field("t_s", "double", doc="simulation time [s]"),
    Field("omega_cmd_rad_s", "doubles", 4, doc="commanded rotor speeds after the limits"),
    Field("saturated", "bool", doc="the controller's or the rig's limits cut the command"),
])

RESULT_SCHEMA = {
    "title": "quadrig.RunResult",
    "type": "object",
    "properties": {
        "status": {"type": "string"},
        "message": {"type": "string"},
        "n_steps": {"type": "integer"},
        "duration_s": {"type": "number"},
        "metrics": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
    },
}

#: The reference of a regulation run (the ``*_ref_rad`` fields of a run come from its
#: ``Run.ref``, the scenario's reference; docs/references.md).
REFERENCE_RAD = (0.0, 0.0, 0.0)


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    if isinstance(v, Path):
        return str(v)
    return repr(v)


def to_json(v: Any) -> str:
    """JSON text of ``v``; floats keep full precision (``repr`` round-trips exactly)."""
    return json.dumps(_jsonable(v), allow_nan=False)


@functools.lru_cache(maxsize=1)
def _versions() -> tuple[tuple[str, str], ...]:
    out = {"quadrig": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
           "python": platform.python_version()}
    for pkg in ("mcap", "protobuf", "foxglove-schemas-protobuf", "av"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # noqa: BLE001 - a missing version string is not an error
            out[pkg] = "?"
    return tuple(out.items())


def versions() -> dict[str, str]:
    """Versions of quadrig and the packages a recording depends on (cached)."""
    return dict(_versions())


# The one output helper (quadrig_mj.outputs); ``check_output`` is re-exported from here.
check_output = _check_output


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by unit quaternions ``q`` (w, x, y, z), broadcasting."""
    qv = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], axis=-1)
    return _quat_mul(_quat_mul(q, qv), _quat_conj(q))[..., 1:]


class TransformTree:
    """Parent-relative body poses of the rig, computed by ``mj_kinematics``."""

    def __init__(self, rig: Rig) -> None:
        m = rig.model
        self.model = m
        self.data = mujoco.MjData(m)
        self.bodies = [b for _, b in _bodies(rig)]
        self.parents = [int(m.body_parentid[b]) for b in self.bodies]
        self.names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.bodies]
        self.parent_names = ["world" if p == 0 else
                             mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, p)
                             for p in self.parents]
        self._names_pb = [_pb_string(2, p) + _pb_string(3, c)
                          for p, c in zip(self.parent_names, self.names)]
        self._templates: dict[int, np.ndarray] = {}

    def relative(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations (S, B, 3) and quaternions (S, B, 4, w first) for qpos rows (S, nq)."""
        S = len(qpos)
        xpos = np.empty((S, self.model.nbody, 3))
        xquat = np.empty((S, self.model.nbody, 4))
        d, m = self.data, self.model
        for i in range(S):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            xpos[i] = d.xpos
            xquat[i] = d.xquat
        c, p = self.bodies, self.parents
        qp = xquat[:, p]
        rel_q = _quat_mul(_quat_conj(qp), xquat[:, c])
        rel_t = _quat_rotate(_quat_conj(qp), xpos[:, c] - xpos[:, p])
        return rel_t, rel_q

    def encode(self, t_ns: np.ndarray, qpos: np.ndarray
               ) -> list[tuple[np.ndarray, bytes, int]]:
        """Serialized ``foxglove.FrameTransforms`` for rows of qpos, encoded by hand, as
        groups ``(log times, messages back to back, message size)``.

        Building them through the protobuf API costs about 17 us each; here only the
        timestamp varies in length, everything else is constant bytes or packed doubles.
        Field numbers: FrameTransforms.transforms = 1; FrameTransform timestamp = 1,
        parent_frame_id = 2, child_frame_id = 3, translation = 4, rotation = 5;
        Vector3 x, y, z = 1..3; Quaternion x, y, z, w = 1..4 (all doubles).
        """
        rel_t, rel_q = self.relative(qpos)
        S, B = rel_t.shape[:2]
        vec = np.empty((S, B), dtype=_VEC_DTYPE)
        vec["t_tag"] = (0x22, 27)
        vec["tx_tag"], vec["ty_tag"], vec["tz_tag"] = 0x09, 0x11, 0x19
        vec["tx"], vec["ty"], vec["tz"] = rel_t[..., 0], rel_t[..., 1], rel_t[..., 2]
        vec["q_tag"] = (0x2A, 36)
        vec["qx_tag"], vec["qy_tag"], vec["qz_tag"], vec["qw_tag"] = 0x09, 0x11, 0x19, 0x21
        vec["qw"], vec["qx"], vec["qy"], vec["qz"] = np.moveaxis(rel_q, -1, 0)
        out: list[tuple[np.ndarray, bytes, int]] = []
        t = np.asarray(t_ns, dtype=np.uint64)
        sec, nsec = t // np.uint64(1_000_000_000), t % np.uint64(1_000_000_000)
        slen, nlen = _varint_len(sec), _varint_len(nsec)
        # Messages whose timestamps have the same field lengths have one fixed layout: per
        # transform a tag and length, the timestamp, the two frame names, the vectors.
        for sl, nl in sorted(set(zip(slen.tolist(), nlen.tolist()))):
            sel = np.flatnonzero((slen == sl) & (nlen == nl))
            inner = (1 + sl if sl else 0) + (1 + nl if nl else 0)
            L = 2 + inner
            ts = np.empty((len(sel), L), dtype=np.uint8)
            ts[:, 0], ts[:, 1] = 0x0A, inner
            c = 2
            for tag, v, n in ((0x08, sec[sel], sl), (0x10, nsec[sel], nl)):
                if n:
                    ts[:, c] = tag
                    ts[:, c + 1:c + 1 + n] = _varint_bytes(v, n)
                    c += 1 + n
            template = self._templates.get(L)
            if template is None:
                template = self._templates[L] = self._template(L)
            rows = np.repeat(template, len(sel))
            for j in range(B):
                rows[f"t{j}"] = ts
                rows[f"v{j}"] = vec[sel, j]
            out.append((t[sel], rows.tobytes(), rows.dtype.itemsize))
        return out

    def _template(self, L: int) -> np.ndarray:
        """One FrameTransforms message whose timestamp takes ``L`` bytes: the constant
        parts (tags, lengths, frame names) filled in; timestamp and vectors are set later."""
        fields = []
        for j, names in enumerate(self._names_pb):
            head = b"\x0a" + varint(L + len(names) + _VEC_DTYPE.itemsize)
            fields += [(f"h{j}", "u1", (len(head),)), (f"t{j}", "u1", (L,)),
                       (f"n{j}", "u1", (len(names),)), (f"v{j}", _VEC_DTYPE)]
        row = np.zeros(1, dtype=np.dtype(fields))
        for j, names in enumerate(self._names_pb):
            head = b"\x0a" + varint(L + len(names) + _VEC_DTYPE.itemsize)
            row[f"h{j}"] = np.frombuffer(head, dtype=np.uint8)
            row[f"n{j}"] = np.frombuffer(names, dtype=np.uint8)
        return row


#: Translation (Vector3) and rotation (Quaternion) sub-messages of one FrameTransform.
_VEC_DTYPE = np.dtype([
    ("t_tag", "u1", (2,)), ("tx_tag", "u1"), ("tx", "<f8"), ("ty_tag", "u1"), ("ty", "<f8"),
    ("tz_tag", "u1"), ("tz", "<f8"), ("q_tag", "u1", (2,)), ("qx_tag", "u1"), ("qx", "<f8"),
    ("qy_tag", "u1"), ("qy", "<f8"), ("qz_tag", "u1"), ("qz", "<f8"), ("qw_tag", "u1"),
    ("qw", "<f8")])


def _varint_len(v: np.ndarray) -> np.ndarray:
    """Bytes of each value's varint, 0 for 0 (proto3 leaves zero fields out)."""
    n = np.zeros(v.shape, dtype=np.int64)
    for k in range(10):
        n += v >= (np.uint64(1) << np.uint64(7 * k))
    return n


def _varint_bytes(v: np.ndarray, n: int) -> np.ndarray:
    """(len(v), n) varint bytes of values that all take ``n`` bytes."""
    out = np.empty((len(v), n), dtype=np.uint8)
    for i in range(n):
        b = (v >> np.uint64(7 * i)) & np.uint64(0x7F)
        out[:, i] = b | np.uint64(0x80) if i < n - 1 else b
    return out


def _pb_string(number: int, s: str) -> bytes:
    b = s.encode()
    return varint(number << 3 | 2) + varint(len(b)) + b


def _bodies(rig: Any) -> list[tuple[str, int]]:
    """(name, id) of the bodies the transforms and the scene show: the seed layout's
    :data:`BODIES`; every body but the world on a voltage rig."""
    if rig.input_kind == VOLTAGE:
        m = rig.model
        return [(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}", b)
                for b in range(1, m.nbody)]
    return [(n, rig.body[n]) for n in BODIES]


def scene_update(rig: Rig) -> bytes:
    """The rig's visible geoms as Foxglove primitives, each locked to its body's frame.

    Boxes become cubes, cylinders cylinders, capsules a cylinder with two end spheres,
    spheres and ellipsoids spheres; sizes, poses and colours come from the model.
    """
    m = rig.model
    msg = SceneUpdate()
    G = mujoco.mjtGeom
    for bname, b in _bodies(rig):
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_rgba[g, 3] > 0]
        if not geoms:
            continue
        ent = msg.entities.add()
        ent.frame_id = bname
        ent.id = bname
        ent.frame_locked = True
        for g in geoms:
            size, pos, quat, rgba = m.geom_size[g], m.geom_pos[g], m.geom_quat[g], m.geom_rgba[g]

            def place(prim: Any, offset: np.ndarray = np.zeros(3)) -> None:
                p = pos + _quat_rotate(quat, offset)
                prim.pose.position.x, prim.pose.position.y, prim.pose.position.z = p.tolist()
                o = prim.pose.orientation
                o.w, o.x, o.y, o.z = quat.tolist()
                c = prim.color
                c.r, c.g, c.b, c.a = rgba.tolist()

            t = int(m.geom_type[g])
            if t == G.mjGEOM_BOX:
                prim = ent.cubes.add()
                place(prim)
                prim.size.x, prim.size.y, prim.size.z = (2 * size).tolist()
            elif t in (G.mjGEOM_CYLINDER, G.mjGEOM_CAPSULE):
                prim = ent.cylinders.add()
                place(prim)
                r, h = float(size[0]), float(size[1])
                prim.size.x, prim.size.y, prim.size.z = 2 * r, 2 * r, 2 * h
                prim.bottom_scale = prim.top_scale = 1.0
                if t == G.mjGEOM_CAPSULE:
                    for s in (-1.0, 1.0):
                        sph = ent.spheres.add()
                        place(sph, np.array([0.0, 0.0, s * h]))
                        sph.size.x = sph.size.y = sph.size.z = 2 * r
            elif t in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID):
                prim = ent.spheres.add()
                place(prim)
                s3 = size if t == G.mjGEOM_ELLIPSOID else np.full(3, size[0])
                prim.size.x, prim.size.y, prim.size.z = (2 * s3).tolist()
    return msg.SerializeToString()


def info_layout(controller_name: str, info: Mapping[str, np.ndarray], n_rows: int,
                suffix: str = "") -> tuple[PackedLayout, dict[str, tuple[str, tuple[int, ...]]]]:
    """Protobuf layout for ``Command.info`` keys; returns (layout, key -> (field, shape))."""
    taken = {"t_s"}
    fields = [Field("t_s", "double")]
    keymap: dict[str, tuple[str, tuple[int, ...]]] = {}
    for key, arr in info.items():
        shape = tuple(int(s) for s in arr.shape[1:])
        n = int(np.prod(shape)) if shape else 1
        fname = proto_name(key, taken)
        fields.append(Field(fname, "double" if not shape else "doubles", max(n, 1)))
        keymap[key] = (fname, shape)
    cname = "".join(p[:1].upper() + p[1:] for p in proto_name(controller_name, set())
                    .split("_") if p) or "Controller"
    return PackedLayout(f"quadrig.controllers.{cname}Info{suffix}", fields), keymap


class Instrument:
    """The instrumentation of a run, written once for every sink: the channels, schemas,
    metadata and the bulk encoding of each block of steps (see the module docstring).

    A sink is a writer with the interface of
    :class:`~quadrig_mj.recording.mcapio.BulkMcapWriter` (``register_schema``,
    ``register_channel``, ``add_message(s)``, ``add_metadata``, ``add_attachment``,
    ``flush``): :class:`Recorder` writes an MCAP file, :class:`quadrig_mj.recording.live.LiveStream`
    streams the same messages to Foxglove over its WebSocket protocol. Subclasses set
    ``flush_interval_s`` (simulated time per encoded block), ``tf_rate_hz``, ``seed``,
    ``extra`` (metadata), ``_emitted = 0``, ``_k = -1`` and provide :meth:`_writer`.
    """

    flush_interval_s: float
    tf_rate_hz: float
    seed: int | None
    extra: dict[str, Any]
    _w: Any = None
    _run: Any = None

    def _writer(self) -> Any:
        raise NotImplementedError

    # --------------------------------------------------------------- observer API
    def start(self, run: Any) -> None:
        rig: Rig = run.rig
        m = rig.model
        self._rig = rig
        self._dt = run.substeps * m.opt.timestep
        self._period_ns = _ns(self._dt)
        self._flush_every = max(1, int(math.floor(self.flush_interval_s / self._dt + 1e-9)))
        self._tf_every = max(1, int(round(1.0 / (self.tf_rate_hz * self._dt))))
        self._qpos = np.full((run.n_steps + 1, m.nq), np.nan)
        self._voltage = rig.input_kind == VOLTAGE
        self._input_kind = rig.input_kind
        if self._voltage:
            self._state_layout, self._cmd_layout = voltage_layouts(tuple(rig.angle_names),
                                                                   tuple(rig.input_names))
            self._b = m.actuator_gear[rig.motor, 2].copy()  # thrust = gear_z * ctrl (= Kf V)
        else:
            self._state_layout, self._cmd_layout = STATE_LAYOUT, COMMAND_LAYOUT
            self._b = m.actuator_gear[rig.aero, 2].copy()  # thrust = gear_z * ctrl (= Omega^2)
        self._tree = TransformTree(rig)
        w = self._w = self._writer()
        ctrl = run.controller
        lumped = getattr(ctrl, "model", None)
        meta = {
            "format_version": FORMAT_VERSION,
            "controller": getattr(ctrl, "name", type(ctrl).__name__),
            "controller_class": f"{type(ctrl).__module__}.{type(ctrl).__qualname__}",
            "controller_config": to_json(getattr(ctrl, "config", {})),
            "controller_model": to_json(lumped) if lumped is not None else "null",
            "scenario": to_json(run.scenario),
            "scenario_name": run.scenario.name,
            "plant_params": to_json(rig.params.as_dict() if hasattr(rig.params, "as_dict")
                                    else dataclasses.asdict(rig.params)),
            "model_path": str(rig.path),
            "motor_lag": to_json(rig.motor_lag),
            "perturbation": to_json(rig.perturbation),
            "timestep_s": repr(float(m.opt.timestep)),
            "control_period_s": repr(float(self._dt)),
            "n_steps_planned": str(run.n_steps),
            "flush_interval_s": repr(self.flush_interval_s),
            "tf_rate_hz": repr(1.0 / (self._tf_every * self._dt)),
            "seed": to_json(self.seed if self.seed is not None
                            else getattr(run.scenario, "rng_seed", None)),
            "versions": to_json(versions()),
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command_line": to_json(sys.argv),
        }
        if self._voltage:
            meta.update(input_kind=rig.input_kind, input_names=to_json(list(rig.input_names)),
                        input_unit=rig.input_unit, angle_names=to_json(list(rig.angle_names)),
                        rig=rig.name)
        for k, v in self.extra.items():
            meta[str(k)] = v if isinstance(v, str) else to_json(v)
        w.add_metadata(META_RUN, meta)
        w.add_attachment(MJCF_ATTACHMENT, "application/xml", rig.xml.encode())

        def channel(topic: str, layout: PackedLayout, **meta: str) -> int:
            sid = w.register_schema(layout.full_name, "protobuf", layout.descriptor_set())
            docs = {f.name: f.doc for f in layout.fields if f.doc}
            return w.register_channel(topic, "protobuf", sid, {"fields": json.dumps(docs),
                                                              **meta})

        self._ch_state = channel(TOPIC_STATE, self._state_layout)
        self._ch_cmd = channel(TOPIC_COMMAND, self._cmd_layout)
        sid = w.register_schema("foxglove.FrameTransforms", "protobuf",
                                file_descriptor_set(FrameTransforms))
        self._ch_tf = w.register_channel(TOPIC_TF, "protobuf", sid)
        sid = w.register_schema("foxglove.SceneUpdate", "protobuf",
                                file_descriptor_set(SceneUpdate))
        self._ch_scene = w.register_channel(TOPIC_SCENE, "protobuf", sid)
        sid = w.register_schema("quadrig.RunResult", "jsonschema",
                                json.dumps(RESULT_SCHEMA).encode())
        self._ch_result = w.register_channel(TOPIC_RESULT, "json", sid)
        self._info: list[tuple[int, PackedLayout, dict[str, tuple[str, tuple[int, ...]]]]] = []
        self._info_keys: set[str] = set()
        w.add_message(self._ch_scene, 0, scene_update(rig))
        w.flush()
        self._run = run

    def step(self, run: Any, k: int) -> None:
        self._qpos[k] = run.qpos
        self._k = k
        if k + 1 - self._emitted >= self._flush_every:
            self._emit(run, k + 1)
            self._w.flush()  # type: ignore[union-attr]

    # --------------------------------------------------------------- encoding
    def _emit(self, run: Any, upto: int, final: bool = False) -> None:
        """Encode steps [emitted, upto) (and the final state row ``upto`` if ``final``)."""
        a, b = self._emitted, upto
        w = self._w
        assert w is not None
        nb = b + 1 if final else b
        if nb > a:
            n = nb - a
            k = np.arange(a, nb, dtype=np.uint64)
            t_ns = k * np.uint64(self._period_ns)
            layout = self._state_layout
            rows = layout.empty(n)
            rows["t_s"] = run.t[a:nb]
            x = run.x[a:nb]
            names = [f.name for f in layout.fields]
            if self._voltage:  # fields in layout order: angles, rates, refs, inputs, thrusts
                ref = run.ref[a:nb]
                om = run.omega[a:nb]
                cols = [x[:, i] for i in range(6)] + [ref[:, i] for i in range(3)] + \
                    [om[:, j] for j in range(om.shape[1])] + \
                    [self._b[j] * om[:, j] for j in range(om.shape[1])]
                for name, col in zip(names[1:], cols):
                    rows[name] = col
            else:
                for i, name in enumerate(("phi_rad", "theta_rad", "psi_rad", "phi_dot_rad_s",
                                          "theta_dot_rad_s", "psi_dot_rad_s")):
                    rows[name] = x[:, i]
                ref = run.ref[a:nb]
                for i, name in enumerate(("phi_ref_rad", "theta_ref_rad", "psi_ref_rad")):
                    rows[name] = ref[:, i]
                om = run.omega[a:nb]
                rows["omega_rad_s"] = om
                rows["thrust_n"] = thrust_N(self._b, om, run.thrust_scale[a:nb])
                rows["prop_angle_rad"] = self._qpos[a:nb][:, self._rig.prop_qpos]
            w.add_messages(self._ch_state, t_ns, rows, layout.size)
            sel = np.flatnonzero(k % np.uint64(self._tf_every) == 0)
            if final and (not len(sel) or sel[-1] != n - 1):
                sel = np.append(sel, n - 1)
            if len(sel):
                for t, raw, size in self._tree.encode(t_ns[sel], self._qpos[a:nb][sel]):
                    w.add_messages(self._ch_tf, t, raw, size)
        if b > a:
            n = b - a
            t_ns = np.arange(a, b, dtype=np.uint64) * np.uint64(self._period_ns)
            layout = self._cmd_layout
            rows = layout.empty(n)
            rows["t_s"] = run.t[a:b]
            if self._voltage:
                for j, f in enumerate(layout.fields[1:-1]):
                    rows[f.name] = run.omega_cmd[a:b, j]
            else:
                rows["omega_cmd_rad_s"] = run.omega_cmd[a:b]
            rows["saturated"] = run.saturated[a:b]
            w.add_messages(self._ch_cmd, t_ns, rows, layout.size)
            self._emit_info(run, a, b, t_ns)
        self._emitted = b

    def _register_info(self, run: Any, n_rows: int = 1) -> None:
        """A channel for the ``Command.info`` keys not seen yet (one per new set)."""
        w = self._w
        assert w is not None
        new = [k for k in run.info if k not in self._info_keys]
        if new:
            suffix = "" if not self._info else f"_{len(self._info) + 1}"
            layout, keymap = info_layout(getattr(run.controller, "name", "controller"),
                                         {k: run.info[k] for k in new}, n_rows, suffix)
            sid = w.register_schema(layout.full_name, "protobuf", layout.descriptor_set())
            topic = TOPIC_INFO if not self._info else f"{TOPIC_INFO}{suffix}"
            meta = {"keys": json.dumps({k: {"field": f, "shape": list(s)}
                                        for k, (f, s) in keymap.items()})}
            cid = w.register_channel(topic, "protobuf", sid, meta)
            self._info.append((cid, layout, keymap))
            self._info_keys.update(new)

    def _emit_info(self, run: Any, a: int, b: int, t_ns: np.ndarray) -> None:
        w = self._w
        assert w is not None
        self._register_info(run, b - a)
        for cid, layout, keymap in self._info:
            rows = layout.empty(b - a)
            rows["t_s"] = run.t[a:b]
            for key, (fname, shape) in keymap.items():
                v = run.info[key][a:b]
                rows[fname] = v.reshape(b - a, -1) if shape else v
            w.add_messages(cid, t_ns, rows, layout.size)



class Recorder(Instrument):
    """Observer that writes one run to an MCAP file; also a context manager.

    Use as ``with Recorder(path) as rec: simulate(scenario, ctrl, observers=[rec])``:
    leaving the block by an exception (Ctrl-C included) finishes the file with status
    ``interrupted`` and every step simulated so far.

    Parameters
    ----------
    path:
        Output file; opened at once, so a bad path fails before the run.
    force:
        Replace an existing file (otherwise :class:`QuadrigError`).
    flush_interval_s:
        Simulated time between flushes to disk (chunk boundaries).
    tf_rate_hz:
        Rate of ``/tf`` messages; the control rate at most.
    metrics:
        ``Result -> {name: float}``, evaluated at the end and stored.
    seed:
        Seed of any randomness in the run (stored; ``None`` = the run is deterministic).
    metadata:
        Extra ``str -> JSON-able`` entries for the ``quadrig.run`` metadata.
    """

    def __init__(self, path: str | os.PathLike[str], *, force: bool = False,
                 flush_interval_s: float = 1.0, tf_rate_hz: float = 100.0,
                 metrics: Callable[[Any], Mapping[str, float]] | None = None,
                 seed: int | None = None, metadata: Mapping[str, Any] | None = None) -> None:
        for name, v in (("flush_interval_s", flush_interval_s), ("tf_rate_hz", tf_rate_hz)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise QuadrigError(f"recorder: {name} = {v!r} must be a finite number > 0")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.tf_rate_hz = float(tf_rate_hz)
        self.metrics = metrics
        self.seed = seed
        self.extra = dict(metadata or {})
        self._w: BulkMcapWriter | None = None
        self._run: Any = None
        self._done = True  # until the output is open: cleanup then has nothing to do
        # A new file is created in place (a killed run leaves its flushed part there, for
        # ``quadrig recover``); an existing one (--force) is replaced only at the end.
        self._out = AtomicOutput(self.path, force, direct_if_new=True)
        self._file = self._out.file
        self._done = False
        self._k = -1
        self._emitted = 0
        self._wall0 = time.perf_counter()
        self.status: str | None = None

    # --------------------------------------------------------------- observer API
    def _writer(self) -> BulkMcapWriter:
        return BulkMcapWriter(self._file, library=f"quadrig/{versions()['quadrig']}")

    # --------------------------------------------------------------- observer API
    def finish(self, run: Any, result: Any) -> None:
        n = result.n
        self._k = n - 1
        self._qpos[n] = run.qpos
        self._emit(run, n, final=True)
        metrics: Mapping[str, float] = {}
        if self.metrics is not None:
            metrics = self.metrics(result)
        self._close(result.status, result.message, n, metrics)

    # --------------------------------------------------------------- context manager
    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        """Finish the file with status ``interrupted``; never raises on a half-started
        recorder (a failure in :meth:`start` leaves no file behind)."""
        if self._done:
            return
        if self._w is None or self._run is None:  # the run never (fully) started
            self._done = True
            self._out.discard()
            return
        if isinstance(exc, OSError) and exc.filename == str(self.path):
            # Writing this file failed (disk full, size limit): keep what was flushed
            # (recoverable) rather than write more into the failing file.
            self._done = True
            self._out.discard(keep_direct=True)
            return
        status = INTERRUPTED
        signum = getattr(exc, "signum", None) if isinstance(exc, KeyboardInterrupt) else None
        if signum:  # quadrig_mj.errors.Terminated: SIGTERM or SIGHUP
            msg = f"interrupted ({signal.Signals(signum).name})"
        elif isinstance(exc, KeyboardInterrupt):
            msg = "interrupted (SIGINT)"
        else:
            msg = (f"stopped by {exc_type.__name__}: {exc}" if exc_type
                   else "stopped before the end")
        with _no_sigint():
            n = self._k + 1
            try:
                self._emit(self._run, n)
                self._close(status, msg, n, {})
            except BaseException:
                self._done = True
                self._out.discard(keep_direct=True)
                if exc_type is None:
                    raise

    # --------------------------------------------------------------- internals
    def _close(self, status: str, message: str, n: int, metrics: Mapping[str, float]) -> None:
        w = self._w
        assert w is not None
        duration = float(n * self._dt)
        from quadrig_mj.sim.metrics import warnings_from

        warnings = warnings_from(status, metrics, input_kind=self._input_kind)
        res = {"status": status, "message": message, "n_steps": int(n),
               "duration_s": duration, "metrics": _jsonable(dict(metrics)),
               "warnings": warnings}
        w.add_message(self._ch_result, _ns(duration), json.dumps(res, allow_nan=False).encode())
        w.add_metadata(META_RESULT, {
            "status": status, "message": message, "n_steps": str(n),
            "duration_s": repr(duration), "metrics": to_json(dict(metrics)),
            "warnings": to_json(warnings),
            "wall_time_s": repr(time.perf_counter() - self._wall0)})
        try:
            w.finish()
            self._out.commit()
        except BaseException:
            self._done = True
            self._out.discard(keep_direct=True)
            raise
        self._done = True
        self.status = status


class _no_sigint:
    """Ignore SIGINT, SIGTERM and SIGHUP while the file is being finished (main thread
    only), so a second signal cannot interrupt the finalization."""

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                    if hasattr(signal, n))

    def __enter__(self) -> None:
        self._old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, signal.SIG_IGN)

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
