"""Headless attitude videos of recorded runs: MuJoCo offscreen rendering into H.264 MP4.

The scene is ``models/scene.xml`` (floor, stand, lights, cameras) with its
``rig.xml`` include replaced by the installed rig model (``models/rig.xml``). A recording
is untrusted data: the MJCF attached to it (the exact model the run used) is compiled only
when asked (``attached_model=True``, ``render --attached-model``), and then only if it is
self-contained and small (:func:`check_attached_mjcf`: no ``<include>``, no file
references, no generators, bounded size); whichever model is used must have the rig's
joints and sensors (:func:`check_rig_model`). Cameras: ``fixed`` is the scene's ``overview`` camera, ``tracking`` its
``tracking`` camera (it keeps rotor 1 in the centre as the frame tilts and yaws);
``camera="both"`` puts them side by side in one frame (two viewports, one read-back).
Frame i shows the recorded state at or just before t = i / fps (no interpolation, so
every pixel shows a state the simulation really had); the propellers are drawn at their
recorded angles. Frames go straight from ``mjr_readPixels`` into the encoder (PyAV's
bundled libx264), so memory stays flat however long the run.

Headless OpenGL: ``quadrig_mj/__init__.py`` sets ``MUJOCO_GL=egl`` (unless already set)
before MuJoCo is first imported.
"""

from __future__ import annotations

import argparse
import math
import os
import xml.etree.ElementTree as ET
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
import quadrig_mj
from quadrig_mj import limits
from quadrig_mj.outputs import AtomicOutput, check_distinct
from quadrig_mj.progress import bar as progress_bar
from quadrig_mj.plant.model import (ANGLE_JOINTS, DEFAULT_MODEL, PROP_JOINTS,
                                    mujoco_warnings_on_success)
from quadrig_mj.resources import MODELS, resource_path
from quadrig_mj.recording.reader import Recording
from quadrig_mj.recording.video_options import (CAMERAS, VideoOptions,  # noqa: F401
                                                add_video_arguments, video_options)

#: The scene around the rig: floor, stand, lights and the two cameras.
SCENE_PATH = resource_path(MODELS, "scene.xml")
#: Camera names in the scene file for ``fixed`` and ``tracking``.
SCENE_CAMERAS = {"fixed": "overview", "tracking": "tracking"}


#: MJCF elements an attached model may use: the rig's own, plus harmless look and
#: structure. Anything else (``include``, ``model``, ``replicate``, ``composite``,
#: ``flexcomp``, ``hfield``, ``mesh``, ``texture``, ``plugin``, ...) is refused: they read
#: files or multiply the model.
MJCF_ELEMENTS = frozenset({
    "mujoco", "compiler", "option", "flag", "size", "visual", "global", "quality",
    "headlight", "map", "scale", "rgba", "statistic", "default", "custom", "numeric", "text",
    "tuple", "element", "asset", "material", "worldbody", "body", "frame", "inertial",
    "joint", "freejoint", "geom", "site", "camera", "light", "actuator", "motor", "general",
    "position", "velocity", "sensor", "jointpos", "jointvel", "actuatorfrc", "framequat",
    "gyro", "accelerometer", "keyframe", "key", "contact", "exclude", "pair", "equality",
    "tendon", "fixed", "spatial"})
#: Sensors the rig model must have (models/rig.xml); joints: ANGLE_JOINTS + PROP_JOINTS.
RIG_SENSORS = ("enc_psi", "enc_phi", "enc_theta", "rate_psi", "rate_phi", "rate_theta",
               "omega1", "omega2", "omega3", "omega4")


def installed_mjcf() -> str:
    """The installed rig model's MJCF text (``models/rig.xml``)."""
    try:
        return DEFAULT_MODEL.read_text()
    except OSError as e:
        raise QuadrigError(f"cannot read the rig model {DEFAULT_MODEL}: "
                           f"{e.strerror or e}") from None


def check_attached_mjcf(mjcf: str, where: str = "the recording's MJCF") -> None:
    """Refuse (one line) an attached MJCF that reads files or would be costly to compile.

    Checked before MuJoCo sees it: size (:data:`~quadrig_mj.limits.MAX_MJCF_BYTES`), no
    DTD or entities, elements only from :data:`MJCF_ELEMENTS` and at most
    :data:`~quadrig_mj.limits.MAX_MJCF_ELEMENTS` of them, no attribute naming a file or
    directory (``file``, ``meshdir``, ``fileright``, ...).
    """
    size = len(mjcf.encode())
    if size > limits.MAX_MJCF_BYTES:
        raise QuadrigError(f"{where} has {size} bytes, more than the limit of "
                           f"{limits.MAX_MJCF_BYTES} (quadrig_mj/limits.py)")
    if "<!" in mjcf.replace("<!--", ""):
        raise QuadrigError(f"{where} has a DTD, entity or CDATA section: refused")
    try:
        root = ET.fromstring(mjcf)
    except ET.ParseError as e:
        raise QuadrigError(f"{where} is not well-formed XML: {e}") from None
    n = 0
    for el in root.iter():
        n += 1
        if n > limits.MAX_MJCF_ELEMENTS:
            raise QuadrigError(f"{where} has more than {limits.MAX_MJCF_ELEMENTS} elements "
                               "(the limit, quadrig_mj/limits.py)")
        tag = el.tag if isinstance(el.tag, str) else "?"
        if tag not in MJCF_ELEMENTS:
            raise QuadrigError(f"{where} uses <{tag}>, which an attached model may not "
                               "(it could read files or grow the model)")
        for k in el.attrib:
            kl = k.lower()
            if "file" in kl or kl.endswith("dir") or kl.endswith("path"):
                raise QuadrigError(f"{where}: <{tag} {k}=...> references a file: refused")


def check_rig_model(model: mujoco.MjModel, where: str) -> None:
    """The model has the rig's joints (hinges) and sensors; a failed lookup is an error."""
    O = mujoco.mjtObj
    for n in ANGLE_JOINTS + PROP_JOINTS:
        j = mujoco.mj_name2id(model, O.mjOBJ_JOINT, n)
        if j < 0:
            raise QuadrigError(f"{where} has no joint '{n}' (the rig's joints: "
                               f"{', '.join(ANGLE_JOINTS + PROP_JOINTS)})")
        if int(model.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
            raise QuadrigError(f"{where}: joint '{n}' is not a hinge")
    for n in RIG_SENSORS:
        if mujoco.mj_name2id(model, O.mjOBJ_SENSOR, n) < 0:
            raise QuadrigError(f"{where} has no sensor '{n}' (the rig's sensors: "
                               f"{', '.join(RIG_SENSORS)})")
    if model.ngeom > limits.MAX_MODEL_GEOMS:
        raise QuadrigError(f"{where} has {model.ngeom} geoms, more than the limit of "
                           f"{limits.MAX_MODEL_GEOMS} (quadrig_mj/limits.py)")


def build_scene(mjcf: str | None, width: int, height: int,
                scene_path: str | os.PathLike[str] | None = None, *,
                trusted: bool = False) -> mujoco.MjModel:
    """``models/scene.xml`` with its ``rig.xml`` include replaced by ``mjcf`` (``None``:
    the installed rig model). Unless ``trusted``, ``mjcf`` must pass
    :func:`check_attached_mjcf`; the result must pass :func:`check_rig_model`."""
    sp = Path(scene_path) if scene_path is not None else SCENE_PATH
    where = "the installed rig model" if mjcf is None else "the recording's MJCF"
    if mjcf is None:
        mjcf, trusted = installed_mjcf(), True
    if not trusted:
        check_attached_mjcf(mjcf, where)
    try:
        scene_xml = sp.read_text()
    except OSError as e:
        raise QuadrigError(f"cannot read the scene file {sp}: {e.strerror or e}") from None
    try:
        with mujoco_warnings_on_success():
            spec = mujoco.MjSpec.from_string(scene_xml, include={"rig.xml": mjcf.encode()})
            spec.visual.global_.offwidth = max(int(spec.visual.global_.offwidth), width)
            spec.visual.global_.offheight = max(int(spec.visual.global_.offheight), height)
            # A 4096 px shadow map (the default) costs more than the frame itself on a
            # CPU rasterizer; 1024 px is sharp enough for a rig this size.
            spec.visual.quality.shadowsize = min(int(spec.visual.quality.shadowsize), 1024)
            model = spec.compile()
    except Exception as e:  # noqa: BLE001 - mujoco raises ValueError with details
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise QuadrigError(f"{where} in {sp.name} does not compile: {first}") from None
    for cam in SCENE_CAMERAS.values():
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
            raise QuadrigError(f"scene file {sp} lacks camera '{cam}'")
    check_rig_model(model, where)
    return model


def frame_indices(t: np.ndarray, fps: float, duration_s: float) -> np.ndarray:
    """Index of the recorded state shown in each frame (at or before i / fps)."""
    n = int(math.floor(duration_s * fps + 1e-9))
    times = np.arange(n) / fps
    # The states' own times are exact multiples of the control period; allow for the
    # rounding of i / fps so a frame that falls on a state shows that state.
    idx = np.searchsorted(t, times + 1e-9, side="right") - 1
    return np.clip(idx, 0, len(t) - 1)


def gl_problem() -> str | None:
    """Why rendering cannot work with the user's ``MUJOCO_GL`` (None: it may)."""
    return quadrig_mj.GL_PROBLEM


def check_can_render() -> None:
    """One-line error now if ``MUJOCO_GL`` rules rendering out (before any long work)."""
    problem = gl_problem()
    if problem is not None:
        raise QuadrigError(f"cannot render: {problem}")


def _gl_context_class() -> type:
    """EGL's context when ``MUJOCO_GL=egl`` even if MuJoCo was imported before quadrig set
    it (MuJoCo would then have picked GLFW, which needs a display); else MuJoCo's choice.
    A bad or disabled ``MUJOCO_GL`` is a one-line error naming the backends."""
    check_can_render()
    if os.environ.get("MUJOCO_GL", "").lower().strip() == "egl":
        try:
            from mujoco.egl import GLContext
        except Exception as e:  # noqa: BLE001 - no libEGL, no device, ...
            raise QuadrigError(f"cannot render: MUJOCO_GL='egl' is unavailable here "
                               f"({_first_line(e)}); {_backends()}") from None
        return GLContext
    cls = getattr(mujoco, "GLContext", None)
    if cls is None:
        raise QuadrigError(f"cannot render: MuJoCo has no OpenGL context (MUJOCO_GL="
                           f"{os.environ.get('MUJOCO_GL', '')!r}); {_backends()}")
    return cls


def _backends() -> str:
    return f"MUJOCO_GL backends on this platform: {', '.join(quadrig_mj.GL_BACKENDS)}"


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0][:200]


class FrameRenderer:
    """Offscreen renderer of the rig scene with the quadrig cameras and an overlay."""

    def __init__(self, model: mujoco.MjModel, opts: VideoOptions) -> None:
        self.model, self.opts = model, opts
        self.data = mujoco.MjData(model)
        self._ctx = None
        cls = _gl_context_class()
        try:
            # A context whose constructor fails must not then fail in its own __del__
            # (MuJoCo's backends free ``_context``), and GLFW's warnings are errors here.
            gl = cls.__new__(cls)
            gl._context = None
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                gl.__init__(opts.width, opts.height)
                gl.make_current()
            self._gl = gl
        except Exception as e:  # noqa: BLE001 - GL backends raise many kinds of errors
            raise QuadrigError(f"no headless OpenGL context (MUJOCO_GL="
                               f"{os.environ.get('MUJOCO_GL', '')!r}): {_first_line(e)}; "
                               f"{_backends()}") from None
        # MuJoCo's font sizes are fixed in pixels (18 px at scale 100, the smallest).
        scale = (mujoco.mjtFontScale.mjFONTSCALE_100 if opts.height < 700 else
                 mujoco.mjtFontScale.mjFONTSCALE_150)
        try:
            self._ctx = mujoco.MjrContext(model, scale.value)
        except Exception as e:  # noqa: BLE001 - mujoco.FatalError without a GL platform
            try:
                self._gl.free()
            except Exception:  # noqa: BLE001 - already failing
                pass
            raise QuadrigError(f"cannot create a MuJoCo render context (MUJOCO_GL="
                               f"{os.environ.get('MUJOCO_GL', '')!r}; it must be set before "
                               f"mujoco is first imported): {_first_line(e)}; "
                               f"{_backends()}") from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._opt = mujoco.MjvOption()
        names = [SCENE_CAMERAS["fixed"], SCENE_CAMERAS["tracking"]] \
            if opts.camera == "both" else [SCENE_CAMERAS[opts.camera]]
        w = opts.width // len(names)
        self._views = []
        for i, n in enumerate(names):
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n)
            self._views.append((cam, mujoco.MjrRect(i * w, 0, w, opts.height)))
        self._full = mujoco.MjrRect(0, 0, opts.width, opts.height)
        self._rgb = np.empty((opts.height, opts.width, 3), dtype=np.uint8)
        check_rig_model(model, "the render model")  # a missing name is never index -1
        self._qa = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                    for n in ANGLE_JOINTS]
        self._qp = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]
                    for n in PROP_JOINTS]

    def render(self, angles_rad: np.ndarray, prop_angles_rad: np.ndarray,
               text: tuple[str, str] | None = None,
               title: tuple[str, str] | None = None) -> np.ndarray:
        """One frame (height, width, 3) uint8, top row first; the array is reused."""
        m, d = self.model, self.data
        d.qpos[self._qa] = angles_rad
        d.qpos[self._qp] = prop_angles_rad
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        self._gl.make_current()
        for cam, rect in self._views:
            mujoco.mjv_updateScene(m, d, self._opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value,
                                   self._scene)
            mujoco.mjr_render(rect, self._scene, self._ctx)
        if text is not None:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT,
                               self._full, text[0], text[1], self._ctx)
        if title is not None:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL,
                               mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, self._full, title[0],
                               title[1], self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._full, self._ctx)
        return self._rgb[::-1]

    def close(self) -> None:
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()

    def __enter__(self) -> "FrameRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def overlay_text(t_s: float, x: np.ndarray) -> tuple[str, str]:
    """Left and right columns of the overlay: time and the three angles in degrees."""
    deg = np.degrees(x[:3])
    return ("t\nphi\ntheta\npsi",
            f"{t_s:7.3f} s\n{deg[0]:+7.2f} deg\n{deg[1]:+7.2f} deg\n{deg[2]:+7.2f} deg")


def check_renderable(input_kind: str, rig: str, where: str = "") -> None:
    """Videos show rotor-speed rigs only: the scene (``models/scene.xml``) and its cameras
    frame the seed's rig. One line naming the rig otherwise."""
    if input_kind != "rotor-speed":
        raise QuadrigError(f"{where}a video of a {input_kind} rig ({rig}) is not rendered yet: "
                           "the scene and its cameras are the seed's rig's (docs/rigs.md)")


def iter_frames(rec: Recording, opts: VideoOptions) -> Iterator[np.ndarray]:
    """Rendered frames of ``rec``, one at a time (the same buffer is reused)."""
    check_renderable(rec.input_kind, str(rec.run.get("rig", "?")), f"{rec.path}: ")
    if opts.attached_model and not rec.mjcf:
        raise QuadrigError(f"{rec.path} has no MJCF attachment (--attached-model)")
    model = build_scene(rec.mjcf if opts.attached_model else None, opts.width, opts.height)
    idx = frame_indices(rec.t, opts.fps, rec.duration_s)
    title = (f"{rec.controller}", f"{rec.run.get('scenario_name', '')}") if opts.overlay \
        else None
    with FrameRenderer(model, opts) as fr:
        for i, k in enumerate(idx):
            text = overlay_text(i / opts.fps, rec.x[k]) if opts.overlay else None
            yield fr.render(rec.x[k, :3], rec.prop_angle_rad[k], text, title)


@dataclass(frozen=True)
class VideoReport:
    path: Path
    frames: int
    fps: float
    width: int
    height: int


def write_video(rec: Recording, path: str | os.PathLike[str], opts: VideoOptions,
                force: bool = False, progress: bool | None = False) -> VideoReport:
    """Render ``rec`` to an H.264 MP4 at ``path`` (written aside, renamed when complete).

    ``progress``: a bar of the frames on stderr (None: when stderr is a terminal).
    """
    import av  # PyAV: imported here so recording and reading do not need FFmpeg loaded

    p = Path(path)
    if p.suffix.lower() not in (".mp4", ".m4v", ".mov"):
        raise QuadrigError(f"video output {p} must end in .mp4 (H.264 in an MP4 container)")
    check_distinct([("video output", p)], [("recording", rec.path)])
    if len(rec.t) == 0:
        raise QuadrigError(f"{rec.path}: no states to render")
    n = 0
    frames = len(frame_indices(rec.t, opts.fps, rec.duration_s))
    out = AtomicOutput(p, force)  # a fresh temporary file, renamed when complete
    bar = progress_bar(frames, unit="frame", desc="render", enabled=progress)
    try:
        container = av.open(out.file, mode="w", format="mp4")
        try:
            rate = Fraction(opts.fps).limit_denominator(1001)
            stream = container.add_stream("libx264", rate=rate)
            stream.width, stream.height = opts.width, opts.height
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": str(opts.crf), "preset": "veryfast"}
            for img in iter_frames(rec, opts):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
                frame.pts = n
                for packet in stream.encode(frame):
                    container.mux(packet)
                n += 1
                bar.update()
            for packet in stream.encode(None):
                container.mux(packet)
        finally:
            container.close()
        if n == 0:
            raise QuadrigError(f"{rec.path}: {rec.duration_s} s at {opts.fps} fps is no frame")
        out.commit()
    except (OSError, av.FFmpegError) as e:
        out.discard()
        raise QuadrigError(f"cannot write {p}: {getattr(e, 'strerror', None) or e}") from None
    except BaseException:
        out.discard()
        raise
    finally:
        bar.close()
    return VideoReport(path=p, frames=n, fps=opts.fps, width=opts.width, height=opts.height)
