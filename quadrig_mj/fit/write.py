"""The fitted rig folder and its report: ``rig.toml``, the MJCF, ``fit.md``, ``fit.json``
and two figures, every file checked before the first is written and each written
atomically (:mod:`quadrig_mj.outputs`); nothing is overwritten without ``force``."""

from __future__ import annotations

import io
import json
import math
import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.fit.core import CATALOGUE, FitResult, RotorFitRig
from quadrig_mj.outputs import check_output, open_regular, write_output
from quadrig_mj.plant.rigdesc import RIG_FILE, RigDescription

__all__ = ["REPORT_FILES", "rig_folder_files", "toml_text", "write_files", "write_fit"]

#: The report's files in the fitted folder (besides rig.toml and the MJCF).
REPORT_FILES = ("fit.md", "fit.json", "fit_angles.png", "fit_residuals.png")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise QuadrigError(f"cannot write {v!r} as TOML")


def toml_text(data: dict[str, Any], header: str = "") -> str:
    """A rig description's TOML: top-level keys, then one ``[table]`` per table, tables
    inside tables inline (the layout of ``rig.toml``)."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    lines += [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _figures(res: FitResult) -> tuple[bytes, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segs = res.plot_segments
    assert segs is not None
    log = segs.log
    order = [("yaw", "pitch", "roll").index(r) for r in res.rig.description.state]
    lead = segs.lead
    t_seg = segs.times[:, lead:]
    before, after = res.sim_before[:, lead:], res.sim_after[:, lead:]
    measured = segs.measured[:, lead:]
    out = []

    def joined(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segments (S, n) as one line broken by NaN between segments (one artist)."""
        gap = np.full((len(t), 1), np.nan)
        return (np.concatenate([t, gap], axis=1).ravel(),
                np.concatenate([y, gap], axis=1).ravel())

    for kind in ("angles", "residuals"):
        fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
        for j, (ax, role) in enumerate(zip(axes, res.rig.description.state)):
            if kind == "angles":
                ax.plot(log.t, np.degrees(log.angles[:, order[j]]), color="0.3", lw=0.8,
                        label="measured")
                ax.plot(*joined(t_seg, np.degrees(before[:, :, j])), color="tab:red", lw=0.8,
                        ls="--", label="unfitted rig")
                ax.plot(*joined(t_seg, np.degrees(after[:, :, j])), color="tab:blue", lw=1.0,
                        label="fitted rig")
                ax.set_ylabel(f"{role} [deg]")
            else:
                ax.plot(*joined(t_seg, np.degrees(measured[:, :, j] - before[:, :, j])),
                        color="tab:red", lw=0.6, alpha=0.6, label="unfitted rig")
                ax.plot(*joined(t_seg, np.degrees(measured[:, :, j] - after[:, :, j])),
                        color="tab:blue", lw=0.8, label="fitted rig")
                ax.axhline(0.0, color="0.5", lw=0.5)
                ax.set_ylabel(f"{role} residual [deg]")
            ax.grid(True, lw=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("t [s]")
        what = "measured angles and predictions" if kind == "angles" else \
            "residual: measured - predicted"
        axes[0].set_title(f"{what}: {segs.horizon_s:g} s segments, each from its state "
                          f"estimated over the {lead * segs.k * segs.dt:g} s before",
                          fontsize=10)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
        plt.close(fig)
        out.append(buf.getvalue())
    return out[0], out[1]


def _num(v: float) -> str:
    return "inf" if not math.isfinite(v) else f"{v:.5g}"


def report_markdown(res: FitResult, rig_text: str, log_text: str, command: str) -> str:
    """``fit.md``: the fitted parameters with intervals, the errors before and after."""
    segs = res.segments
    p0, p1 = res.nominal_rig.params, res.rig.params
    md = [f"# Fit of rig {res.rig.description.name} to {Path(log_text).name}", "",
          f"Written by `{command}` (quadrig_mj/fit, on `mujoco.sysid`; method: docs/fit.md).",
          "", f"- rig: `{rig_text}`; log: `{log_text}`, t = {segs.log.t[0]:g} to "
          f"{segs.log.t[-1]:g} s ({len(segs.log)} samples at {segs.log.period_s * 1e3:g} ms)",
          f"- {len(segs)} segments of {segs.horizon_s:g} s, each simulated from its measured "
          f"start state ({segs.skipped_stops} left out near the stops); "
          f"{100 * segs.clipped_fraction:.1f} % of the logged commands clipped to the "
          f"actuators' ctrlrange, {100 * segs.zero_fraction:.1f} % at 0", f"- free: {', '.join(res.keys)}; {res.evaluations} "
          f"rollouts of all segments, {res.iterations} iterations", "",
          "## Fitted parameters (95 % confidence intervals)", "",
          "The interval used is the segment-robust one (clustered by segment, no assumption "
          "on the noise inside a segment); `sysid` is `mujoco.sysid.calculate_intervals`' "
          "white-noise interval, for comparison. `inf`: the log does not determine it.", "",
          "| parameter | unit | unfitted | fitted | ± 95 % | ± 95 % (sysid, white) | note |",
          "|---|---|---|---|---|---|---|"]
    white = res.white_half_widths if res.white_half_widths is not None else \
        np.full(len(res.estimates), math.nan)
    for e, w in zip(res.estimates, white):
        md.append(f"| {e.label} | {e.unit} | {_num(e.nominal)} | {_num(e.value)} | "
                  f"{_num(e.half_width)} | {_num(float(w))} | "
                  f"{'at a bound' if e.at_bound else ''} |")
    md += ["", "What each parameter is: " + "; ".join(
        f"`{k}` {CATALOGUE[k].doc}" for k in res.keys) + ".", "",
        "## Prediction error before and after", "",
        "RMS angle error after the horizon, each segment simulated from its measured "
        "(estimated) start state with the logged commands (what `quadrig fit --check` "
        "prints).", "",
        "| span | horizon | segments | unfitted rig [deg] | fitted rig [deg] |",
        "|---|---|---|---|---|"]
    for label, (a, b) in res.predictions.items():
        md.append(f"| {label} (t = {a.t0:g} to {a.t1:g} s) | {a.horizon_s:g} s | "
                  f"{a.segments} | {math.degrees(a.rms_all_rad):.4g} | "
                  f"{math.degrees(b.rms_all_rad):.4g} |")
    md += ["", f"The figures' segments ({segs.horizon_s:g} s, each predicted from its start "
           f"state estimated from the 0.1 s before it, as `--check` does), RMS error over all "
           f"their samples: {math.degrees(res.residual_rms_before_rad):.4g} deg unfitted, "
           f"{math.degrees(res.residual_rms_after_rad):.4g} deg fitted. The fit's own "
           f"residual (initial-state error projected out): "
           f"{math.degrees(res.projected_rms_rad):.4g} deg RMS.",
           "", "![angles](fit_angles.png)", "", "![residuals](fit_residuals.png)", "",
           "## The fitted rig, read back by the loader", "",
           "| quantity | unfitted | fitted |", "|---|---|---|",
           *_readback_rows(res.nominal_rig, res.rig), "",
           f"Use it as a rig: `--rig {{this folder}}` (it loads with "
           f"`quadrig_mj.plant.rigdesc.load_rig_folder`).", ""]
    return "\n".join(md)


def _readback_rows(r0: Any, r1: Any) -> list[str]:
    """The table rows of the unfitted and fitted rigs' read-back parameters."""
    p0, p1 = r0.params, r1.params
    if isinstance(r0, RotorFitRig):  # a rotor-speed rig: its aero coefficients
        rows = [f"| b [N s^2] | {r0.rig.params.b:.6g} | {r1.rig.params.b:.6g} |",
                f"| d [N m s^2] | {r0.rig.params.d:.6g} | {r1.rig.params.d:.6g} |"]
    else:
        rows = [f"| Kf [N/V] | {p0.Kf:.6g} | {p1.Kf:.6g} |",
                f"| Kt [N m/V] | {p0.Kt:.6g} | {p1.Kt:.6g} |",
                f"| motor lag [s] | {p0.motor_lag_s:.6g} | {p1.motor_lag_s:.6g} |"]
    rows += [f"| damping [N m s/rad] | {_tuple(p0.damping)} | {_tuple(p1.damping)} |",
             f"| friction [N m] | {_tuple(p0.frictionloss)} | {_tuple(p1.frictionloss)} |"]
    if not isinstance(r0, RotorFitRig):
        rows.append(f"| centre of mass below pivot [m] | {p0.com_below_pivot_m:.6g} | "
                    f"{p1.com_below_pivot_m:.6g} |")
    rows.append(f"| inertia [kg m^2] | {_tuple(p0.inertia)} | {_tuple(p1.inertia)} |")
    return rows


def _tuple(v: Sequence[float]) -> str:
    return ", ".join(f"{x:.5g}" for x in v)


def rig_folder_files(desc: RigDescription, spec: mujoco.MjSpec, title: str, header: str
                     ) -> dict[str, str | bytes]:
    """The files of a rig folder that is ``desc``'s rig with the MJCF of ``spec``: its
    ``rig.toml`` (``title`` changed, the name kept so per-rig settings apply), the MJCF
    (``MjSpec.to_xml``) and the source folder's gain sets (``gains/*.toml``, as they are)."""
    if any(len(getattr(spec, kind)) for kind in ("meshes", "textures", "hfields", "skins")):
        raise QuadrigError(f"rig {desc.name}: its MJCF uses asset files (meshes, textures, "
                           "height fields or skins), which a written rig folder does not "
                           "copy yet")
    with open_regular(desc.source, "a rig description") as f:
        data = tomllib.loads(f.read().decode())
    data["title"] = title
    data["mjcf"] = desc.mjcf.name
    files: dict[str, str | bytes] = {RIG_FILE: toml_text(data, header),
                                     desc.mjcf.name: spec.to_xml()}
    gains = desc.folder / "gains"
    if gains.is_dir():
        for g in sorted(gains.glob("*.toml")):
            with open_regular(g, "a gain set") as f:
                files[f"gains/{g.name}"] = f.read()
    return files


def write_files(out_dir: str | os.PathLike[str], files: dict[str, str | bytes], force: bool
                ) -> list[Path]:
    """Write ``files`` (relative name -> content) into ``out_dir``: every one checked
    first (none overwritten without ``force``), then each atomically."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise QuadrigError(f"-o {out} is not a directory")
    if out.is_dir():
        for n in files:
            if (out / n).parent.is_dir():
                check_output(out / n, force)
    try:
        for n in files:
            (out / n).parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise QuadrigError(f"cannot create directory {out}: {e.strerror or e}") from None
    for n in files:
        check_output(out / n, force)
    return [write_output(out / n, data, force) for n, data in files.items()]


def write_fit(res: FitResult, out_dir: str | os.PathLike[str], force: bool, *,
              rig_text: str, log_text: str, command: str) -> list[Path]:
    """Write the fitted rig folder ``out_dir`` (module doc); returns the files written."""
    desc = res.rig.description
    header = (f"{desc.title}, fitted by quadrig fit to {log_text}: see fit.md.\n"
              "This file only names things; the fitted numbers are in the MJCF.")
    files = rig_folder_files(desc, res.spec, f"{desc.title} (fitted to {Path(log_text).name})",
                             header)
    fig_angles, fig_res = _figures(res)
    files.update({
        "fit.md": report_markdown(res, rig_text, log_text, command),
        "fit.json": json.dumps({
            "rig": rig_text, "log": log_text, "params": list(res.keys),
            "horizon_s": res.segments.horizon_s, "segments": len(res.segments),
            "estimates": [{"label": e.label, "unit": e.unit, "value": e.value,
                           "nominal": e.nominal, "half_width_95": e.half_width,
                           "at_bound": e.at_bound} for e in res.estimates],
            "prediction_rms_rad": {k: {"unfitted": a.rms_all_rad, "fitted": b.rms_all_rad,
                                       "horizon_s": a.horizon_s, "t0": a.t0, "t1": a.t1}
                                   for k, (a, b) in res.predictions.items()},
        }, indent=1, allow_nan=True) + "\n",
        "fit_angles.png": fig_angles, "fit_residuals.png": fig_res})
    return write_files(out_dir, files, force)
