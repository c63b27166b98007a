"""The recording options of ``quadrig run`` and ``quadrig compare``, in one place.

``run``: ``--out PATH`` (default ``runs/<scenario>_<controller>_<time>.mcap``),
``--no-record``, ``--force``, ``--video OUT.mp4`` with the video options of ``render``.
``compare``: the same with ``--out DIR`` and ``--video DIR`` (one file per run).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from quadrig_mj.errors import QuadrigError
from quadrig_mj.outputs import check_distinct, check_output

#: Where recordings go when no ``--out`` is given (relative to the working directory).
DEFAULT_DIR = Path("runs")


def add_arguments(p: argparse.ArgumentParser, many: bool = False) -> None:
    """Add the recording and video options (``many``: directories, one file per run)."""
    from quadrig_mj.recording.video_options import add_video_arguments

    # One convention on every command: -o/--out is one output file (here the recording),
    # a directory is an --...-dir option; a command that records many runs takes
    # --record-dir and --video-dir (the old --out / --video of compare still work, hidden).
    if many:
        p.add_argument("--record-dir", dest="out", metavar="DIR", default=None,
                       help=f"directory for the recordings, one .mcap per run (default "
                       f"{DEFAULT_DIR}/compare_TIME)")
        p.add_argument("--out", dest="out", default=None, help=argparse.SUPPRESS)
    else:
        p.add_argument("-o", "--out", metavar="RUN.mcap", default=None,
                       help=f"recording file (default {DEFAULT_DIR}/SCENARIO_CONTROLLER_TIME"
                       ".mcap)")
    p.add_argument("--no-record", action="store_true", help="do not write a recording")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing recording and video files")
    if many:
        p.add_argument("--video-dir", dest="video", metavar="DIR", default=None,
                       help="also render an attitude video of every run into DIR")
        p.add_argument("--video", dest="video", default=None, help=argparse.SUPPRESS)
    else:
        p.add_argument("--video", metavar="OUT.mp4", default=None,
                       help="also render an attitude video")
    add_video_arguments(p)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", s).strip("-") or "run"


def default_path(scenario: str, controller: str, directory: Path = DEFAULT_DIR) -> Path:
    """A new file name in ``directory``: scenario, controller and local time."""
    stem = f"{_slug(scenario)}_{_slug(controller)}_{time.strftime('%Y%m%d-%H%M%S')}"
    p, i = directory / f"{stem}.mcap", 2
    while p.exists():
        p, i = directory / f"{stem}-{i}.mcap", i + 1
    return p


def metrics_for(spec: Any) -> Callable[[Any], Mapping[str, float]]:
    """The run's metrics as the harness computes them (numbers only, inf as None)."""
    from quadrig_mj.sim.metrics import compute
    from quadrig_mj.sim.scenario import operating_input
    from quadrig_mj.sim.scenarios import controllers_model

    hover = operating_input(controllers_model(spec.scenario))

    def metrics(result: Any) -> Mapping[str, float]:
        return {k: v for k, v in compute(result, hover).json_dict().items()
                if not isinstance(v, str)}

    return metrics


class RunRecording:
    """Recording (and optional video) of one run as the CLI options ask.

    Use ``with rr: ... simulate(..., observers=rr.observers)`` and then :meth:`finish`.
    With ``--no-record --video`` the recording goes to a temporary file, deleted after
    the video is rendered.
    """

    def __init__(self, args: argparse.Namespace, scenario: str, controller: str,
                 metrics: Callable[[Any], Mapping[str, float]] | None = None,
                 out: Path | None = None, video: Path | None = None,
                 metadata: Mapping[str, Any] | None = None) -> None:
        from quadrig_mj.recording.render import video_options

        self.video = video if video is not None else (
            Path(args.video) if args.video else None)
        self.opts = video_options(args) if self.video is not None else None
        self.force = bool(args.force)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if self.video is not None:
            from quadrig_mj.recording.render import check_can_render

            check_can_render()  # a bad MUJOCO_GL is refused before the run
            check_output(self.video, self.force)
            if self.video.suffix.lower() not in (".mp4", ".m4v", ".mov"):
                raise QuadrigError(f"--video {self.video} must end in .mp4")
        if args.no_record:
            if self.video is None:
                self.path = None
            else:
                self._tmp = tempfile.TemporaryDirectory(prefix="quadrig-")
                self.path = Path(self._tmp.name) / "run.mcap"
        elif out is not None or args.out is not None:
            self.path = Path(out if out is not None else args.out)
        else:
            _make_dir(DEFAULT_DIR, "the default recording directory")
            self.path = default_path(scenario, controller)
        if not args.no_record:  # refused before the run, not after it
            check_distinct([("--out", self.path), ("--video", self.video)])
        self.keep = not args.no_record
        from quadrig_mj.recording.record import Recorder

        self.recorder = None if self.path is None else Recorder(
            self.path, force=self.force or self._tmp is not None, metrics=metrics,
            metadata=metadata)

    @property
    def observers(self) -> list[Any]:
        return [] if self.recorder is None else [self.recorder]

    def __enter__(self) -> "RunRecording":
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.recorder is not None:
            self.recorder.__exit__(*exc)
        if exc[0] is not None and self._tmp is not None:
            self._tmp.cleanup()

    def finish(self) -> list[str]:
        """Render the video if asked; returns what to tell the user (one line each)."""
        notes = []
        try:
            if self.path is not None and self.keep:
                notes.append(f"recorded {self.path}")
            if self.video is not None and self.path is not None:
                from quadrig_mj.recording.reader import load_recording
                from quadrig_mj.recording.render import write_video

                rep = write_video(load_recording(self.path), self.video, self.opts,
                                  force=self.force)
                notes.append(f"wrote {rep.path}: {rep.frames} frames, {rep.width}x"
                             f"{rep.height} at {rep.fps:g} fps")
        finally:
            if self._tmp is not None:
                self._tmp.cleanup()
        return notes


def recording_mapper(args: argparse.Namespace, gains: Any = None,
                     progress: Callable[[], Any] | None = None,
                     ) -> tuple[Callable[..., Any], list[str]]:
    """A ``report.run_all`` mapper that records every job as ``compare``'s options ask,
    with the gain set ``gains`` (``api.gain_set``; the report passes ``paper``);
    ``progress()``, if given, makes one more observer of the first job (a progress bar
    over its control steps: all jobs run in one loop).

    Returns the mapper and the list it appends its notes to (one line per file).
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = Path(args.out) if args.out else DEFAULT_DIR / f"compare_{stamp}"
    video_dir = Path(args.video) if args.video else None
    notes: list[str] = []
    if not args.no_record:
        _make_dir(out_dir, "--record-dir")
    if video_dir is not None:
        _make_dir(video_dir, "--video-dir")

    def mapper(fn: Callable[[Any], Any], jobs: Any) -> Any:
        from quadrig_mj import api

        jobs = list(jobs)
        gset = api.gain_set(gains)
        stems = [f"{_slug(j.scenario)}_{_slug(j.controller)}" for j in jobs]
        for stem in stems:  # every output is checked before the first run starts
            if not args.no_record:
                check_output(out_dir / f"{stem}.mcap", args.force)
            if video_dir is not None:
                check_output(video_dir / f"{stem}.mp4", args.force)
        specs = [api.load_scenario(j.scenario) for j in jobs]
        with contextlib.ExitStack() as stack:  # every run recorded, all in one loop
            rrs = [stack.enter_context(RunRecording(
                args, job.scenario, job.controller, metrics_for(spec),
                out=None if args.no_record else out_dir / f"{stem}.mcap",
                video=None if video_dir is None else video_dir / f"{stem}.mp4",
                metadata={**gset.metadata(job.controller, spec), "compare": stamp}))
                for job, stem, spec in zip(jobs, stems, specs)]
            observers = [list(rr.observers) for rr in rrs]
            if progress is not None and observers:
                observers[0].append(progress())
            outs = api.run_many(specs, [j.controller for j in jobs], gains=gset,
                                observers=observers)
        for rr in rrs:
            notes.extend(rr.finish())
        return outs

    return mapper, notes


def _make_dir(d: Path, option: str) -> None:
    try:
        if d.exists() and not d.is_dir():
            raise QuadrigError(f"{option} {d} is a file, not a directory")
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise QuadrigError(f"{option}: cannot create directory {d}: {e.strerror or e}") from None


def check_writable_dir(d: Path, option: str) -> None:
    """Create ``d`` and prove a file can be written there, before any long computation."""
    _make_dir(d, option)
    try:  # a fresh, exclusive name: a planted symlink is never followed
        fd, probe = tempfile.mkstemp(prefix=".quadrig-write-test-", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise QuadrigError(f"{option}: cannot write in {d}: {e.strerror or e}") from None
