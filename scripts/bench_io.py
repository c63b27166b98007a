"""Cost of recording and of rendering, each against a baseline measured in the same run.

1. Recording: the same run (nominal scenario, project controllers) with and without the
   MCAP recorder, in interleaved pairs; the median of the pairs' ratios is the
   recorder's cost.
   Target: at most 1.25.

Times are this process's CPU time (``time.process_time``, all its threads), which other
jobs on a shared machine disturb far less than wall-clock time; wall-clock ratios are
printed beside them.
2. Rendering: ``quadrig render``'s pipeline (scene, pose, overlay, H.264 encoding,
   one camera) against bare ``mujoco.Renderer`` (update_scene + render) on the same
   frames of the same scene, each timed from building its scene and renderer to the
   last frame. Target: within 20 % (ratio <= 1.2).

Usage: ``python scripts/bench_io.py [--duration S] [--repeats N] [--render-repeats N]
[--frames N] [--controllers a,b]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import quadrig_mj  # noqa: F401  (sets MUJOCO_GL=egl before mujoco is imported)
import mujoco

from quadrig_mj import api
from quadrig_mj.recording.record import Recorder
from quadrig_mj.recording.reader import load_recording
from quadrig_mj.recording.render import VideoOptions, build_scene, frame_indices, write_video
from quadrig_mj.sim.loop import simulate


class Clock:
    """CPU and wall time of one measured block."""

    def __enter__(self) -> "Clock":
        self.c0, self.w0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu = time.process_time() - self.c0
        self.wall = time.perf_counter() - self.w0


def bench_recording(controller: str, duration: float, repeats: int, tmp: Path) -> dict:
    spec = api.load_scenario("nominal", duration_s=duration)
    ctrl = api.make_controller(controller, spec, gains="paper")  # as docs/performance.md
    plain, recorded, sizes = [], [], []
    for i in range(repeats):
        with Clock() as c:
            simulate(spec.scenario, ctrl)
        plain.append(c)
        path = tmp / f"{controller}_{i}.mcap"
        with Clock() as c:
            with Recorder(path) as rec:
                res = simulate(spec.scenario, ctrl, observers=[rec])
        recorded.append(c)
        sizes.append(path.stat().st_size)
        path.unlink()
    n = res.n
    p = statistics.median(c.cpu for c in plain)
    r = statistics.median(c.cpu for c in recorded)
    # Ratio of each interleaved pair (run back to back, so under the same load), median.
    ratio = statistics.median(b.cpu / a.cpu for a, b in zip(plain, recorded))
    wall = statistics.median(b.wall / a.wall for a, b in zip(plain, recorded))
    return {"controller": controller, "steps": n, "plain_us": p / n * 1e6,
            "recorded_us": r / n * 1e6, "ratio": ratio, "wall_ratio": wall,
            "bytes_per_s": sizes[0] / duration}


def bench_render(n_frames: int, tmp: Path, repeats: int) -> dict:
    spec = api.load_scenario("nominal", duration_s=4.0)
    path = tmp / "render.mcap"
    with Recorder(path) as rec:
        simulate(spec.scenario, api.make_controller("lqr", spec, gains="paper"), observers=[rec])
    recording = load_recording(path)
    W, H, fps = 320, 240, n_frames / recording.duration_s
    opts = VideoOptions(width=W, height=H, fps=fps, camera="fixed", overlay=True)
    idx = frame_indices(recording.t, fps, recording.duration_s)

    def bare() -> Clock:
        with Clock() as c:
            model = build_scene(recording.mjcf, W, H)
            qa = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
                  for j in ("phi", "theta", "psi")]
            qp = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
                  for j in ("prop1", "prop2", "prop3", "prop4")]
            data = mujoco.MjData(model)
            with mujoco.Renderer(model, H, W) as renderer:
                for k in idx:
                    data.qpos[qa] = recording.x[k, :3]
                    data.qpos[qp] = recording.prop_angle_rad[k]
                    mujoco.mj_forward(model, data)
                    renderer.update_scene(data, camera="overview")
                    renderer.render()
        return c

    def ours(camera: str) -> Clock:
        out = tmp / f"v_{camera}.mp4"
        o = opts if camera == "fixed" else VideoOptions(W, H, fps, camera, True)
        with Clock() as c:
            write_video(recording, out, o, force=True)
        return c

    bare()  # warm up both GL paths once
    ours("fixed")
    tb, to, t2 = [], [], []
    for _ in range(repeats):
        tb.append(bare())
        to.append(ours("fixed"))
        t2.append(ours("both"))
    b, o, two = (statistics.median(c.cpu for c in v) for v in (tb, to, t2))
    wall = statistics.median(c.wall for c in to) / statistics.median(c.wall for c in tb)
    return {"frames": len(idx), "size": f"{W}x{H}", "bare_fps": len(idx) / b,
            "ours_fps": len(idx) / o, "ratio": o / b, "wall_ratio": wall,
            "both_fps": len(idx) / two}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0,
                    help="simulated time per run [s] (default: the scenarios' horizon)")
    ap.add_argument("--repeats", type=int, default=11,
                    help="interleaved pairs of runs per controller")
    ap.add_argument("--render-repeats", type=int, default=3, help="render passes each")
    ap.add_argument("--frames", type=int, default=40, help="frames per render pass")
    ap.add_argument("--controllers", default="lqr,sliding-mode",
                    help="comma-separated controllers for the recording benchmark")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"recording: {a.duration:g} s runs, median of {a.repeats} interleaved pairs")
        print(f"  {'controller':<24} {'plain us/step':>14} {'recorded':>10} {'ratio':>7} "
              f"{'wall':>6} {'file kB/s':>10}  (CPU time; target ratio <= 1.25)")
        for c in a.controllers.split(","):
            r = bench_recording(c.strip(), a.duration, a.repeats, tmp)
            print(f"  {r['controller']:<24} {r['plain_us']:14.1f} {r['recorded_us']:10.1f} "
                  f"{r['ratio']:7.3f} {r['wall_ratio']:6.3f} {r['bytes_per_s'] / 1e3:10.1f}")
        r = bench_render(a.frames, tmp, max(1, a.render_repeats))
        print(f"rendering: {r['frames']} frames at {r['size']}, one camera, median of "
              f"{max(1, a.render_repeats)}")
        print(f"  bare mujoco.Renderer             {r['bare_fps']:7.2f} frames/s (CPU time)")
        print(f"  quadrig render (+overlay, H.264) {r['ours_fps']:7.2f} frames/s  time ratio "
              f"{r['ratio']:.3f} (wall {r['wall_ratio']:.3f})  target <= 1.2")
        print(f"  quadrig render, both cameras     {r['both_fps']:7.2f} frames/s "
              "(two views per frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
