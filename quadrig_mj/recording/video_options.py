"""Video options (``quadrig run --video``, ``quadrig render``) without importing MuJoCo.

The argparse options are registered when ``quadrig --help`` builds its parser, so this
module imports only the standard library and :mod:`quadrig_mj.errors`; the renderer is
:mod:`quadrig_mj.recording.render`.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from quadrig_mj.errors import QuadrigError

CAMERAS = ("fixed", "tracking", "both")


@dataclass(frozen=True)
class VideoOptions:
    """What to render: frame size [px] (even, for 4:2:0 H.264), rate [1/s], camera, overlay."""

    width: int = 640
    height: int = 360
    fps: float = 30.0
    camera: str = "both"
    overlay: bool = True
    crf: int = 20
    #: Compile the MJCF attached to the recording instead of the installed rig model.
    attached_model: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 16 <= v <= 4096 and v % 2 == 0):
                raise QuadrigError(f"video {name} = {v!r} must be an even number of pixels "
                                   "in 16..4096 (H.264 4:2:0)")
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps)
                and 0 < self.fps <= 240):
            raise QuadrigError(f"video fps = {self.fps!r} must be in (0, 240]")
        if self.camera not in CAMERAS:
            raise QuadrigError(f"camera {self.camera!r} is not one of {', '.join(CAMERAS)}")
        if self.camera == "both" and self.width % 4:
            raise QuadrigError(f"video width = {self.width} must be a multiple of 4 with "
                               "camera 'both' (two even halves)")
        if not (isinstance(self.crf, int) and 0 <= self.crf <= 51):
            raise QuadrigError(f"video crf = {self.crf!r} must be an integer in 0..51")


def add_video_arguments(p: argparse.ArgumentParser) -> None:
    """The video options shared by ``render`` and ``run --video``."""
    d = VideoOptions()
    p.add_argument("--fps", type=float, default=d.fps, help=f"frames per second "
                   f"(default {d.fps:g})")
    p.add_argument("--size", default=f"{d.width}x{d.height}", metavar="WxH",
                   help=f"frame size in pixels, even numbers (default {d.width}x{d.height})")
    p.add_argument("--camera", choices=CAMERAS, default=d.camera,
                   help=f"fixed, tracking, or both side by side (default {d.camera})")
    p.add_argument("--no-overlay", action="store_true",
                   help="no text overlay of time and angles")
    p.add_argument("--attached-model", action="store_true",
                   help="render with the MJCF attached to the recording (self-contained, "
                   "checked) instead of the installed models/rig.xml")


def video_options(args: argparse.Namespace) -> VideoOptions:
    """:class:`VideoOptions` from the parsed arguments of :func:`add_video_arguments`."""
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise QuadrigError(f"--size {args.size!r} must be WIDTHxHEIGHT, e.g. 640x360") from None
    return VideoOptions(width=w, height=h, fps=args.fps, camera=args.camera,
                        overlay=not args.no_overlay,
                        attached_model=bool(getattr(args, "attached_model", False)))
