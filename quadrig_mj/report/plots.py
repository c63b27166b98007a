"""Plots and tabular export of recorded runs (``quadrig plot``, ``quadrig export``).

:func:`plot_recordings` draws one figure of four panels from one or more recordings
(:func:`quadrig_mj.recording.reader.load_recording`), overlaid on a common time axis:

1. the angles phi, theta, psi [rad] with their references (dashed; the ``*_ref_rad``
   fields of the recording);
2. the rates [rad/s];
3. the rotor speeds [rad/s], commanded (solid, one line per rotor) against actual
   (dotted), with the rotor limits as horizontal lines and the control periods in which a
   limit cut the command shaded (one recording: grey; several: each in its own colour);
4. the frame torques tau_x, tau_y, tau_z [N m] the controller recorded in its ``info``
   (requested torques for torque controllers, the produced torques for LQR and gain
   scheduling), when it recorded them.

With one recording each quantity has its own colour; with several, each recording has one
colour and the line style tells the axes apart. Rendering uses Matplotlib's Agg backend (no
display needed); the format follows the file's suffix (``.png`` or ``.svg``).

:func:`export_tables` writes the same arrays as tables, one file per topic: ``states``
(one row per recorded state), ``commands`` (one row per control command, with the
controller's ``info``) and ``run`` (the metadata, one ``key,value`` row each), as CSV or
Parquet (pyarrow). Columns are named by the rig: ``phi_rad``, ..., ``omega1_rad_s``,
``omega1_cmd_rad_s`` on the seed's rig; ``yaw_rad``, ..., ``v_front``, ... [V] (states: the
voltage held before the row; commands: the command) on a voltage rig such as the Hover.

:func:`plot_runs_with_saturation` draws runs of the scripted API side by side (angles;
rotor speeds commanded against actual with the saturated periods shaded): the robustness
figure of ``quadrig compare``.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadrig_mj.errors import QuadrigError
from quadrig_mj.outputs import AtomicOutput
from quadrig_mj.plant.params import ANGLE_LABELS

#: Formats ``quadrig plot`` writes (by the output's suffix).
FORMATS = (".png", ".svg")
AXES = ("φ", "θ", "ψ")
#: The angle lines' labels: the symbol with the seed's word for it (docs/model.md).
LABELS = tuple(ANGLE_LABELS[n] for n in ("phi", "theta", "psi"))
_TAB = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
        "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
_STYLES = ("-", "--", ":", "-.")


def _intervals(t: np.ndarray, flag: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """Start and end [s] of each run of True in ``flag`` (one entry per control period)."""
    flag = np.asarray(flag, dtype=bool)
    if not flag.any():
        return []
    d = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[s]), float(t[e]) + dt) for s, e in zip(starts, ends)]


def _label(rec: Any) -> str:
    sc = rec.run.get("scenario_name") or rec.run.get("scenario", {}).get("name", "?")
    return f"{rec.controller} on {sc} ({rec.status})"


def plot_recordings(recs: Sequence[Any], path: str | Path, force: bool = False,
                    title: str | None = None) -> Path:
    """Write the figure of ``recs`` (module doc) to ``path`` (.png or .svg) atomically."""
    path = Path(path)
    fmt = path.suffix.lower()
    if fmt not in FORMATS:
        raise QuadrigError(f"plot: {path} must end in {' or '.join(FORMATS)}")
    if not recs:
        raise QuadrigError("plot: no recording given")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    many = len(recs) > 1
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    any_torque = False
    for k, rec in enumerate(recs):
        col = _TAB[k % len(_TAB)]
        lab = _label(rec)
        t, x = rec.t, rec.x
        # the rig's names: the seed's symbols on its rig, else the rig's own (docs/rigs.md)
        seed = rec.input_kind != "voltage"
        labels = LABELS if seed else rec.angle_names
        axes = AXES if seed else tuple(f"{a} rate" for a in rec.angle_names)
        inputs = (tuple(f"Ω{j + 1}" for j in range(4)) if seed else rec.input_names)
        for i in range(3):
            c = col if many else _TAB[i]
            ls = _STYLES[i] if many else "-"
            ax[0].plot(t, x[:, i], color=c, ls=ls, lw=1.2,
                       label=(f"{lab}: {labels[i]}" if many else labels[i]))
            if rec.reference.size and np.any(rec.reference[:, i] != 0) or not many:
                ax[0].plot(t, rec.reference[:, i], color=c, ls=(0, (4, 3)), lw=0.8, alpha=0.7,
                           label=None if many else f"{labels[i]} ref")
            ax[1].plot(t, x[:, 3 + i], color=c, ls=ls, lw=1.0,
                       label=(f"{lab}: {axes[i]}" if many else axes[i]) if not seed else
                       (f"{lab}: {AXES[i]}̇" if many else f"{AXES[i]}̇"))
        tc = rec.t_cmd
        dt = float(np.median(np.diff(tc))) if len(tc) > 1 else 0.0
        for j in range(rec.omega_cmd.shape[1]):
            c = col if many else _TAB[j]
            ax[2].plot(tc, rec.omega_cmd[:, j], color=c, lw=0.9,
                       label=(f"{lab}" if many and j == 0 else None if many
                              else f"{inputs[j]} commanded"))
            ax[2].plot(t, rec.omega[:, j], color=c, lw=0.9, ls=":",
                       label=None if many else f"{inputs[j]} actual")
        shade = col if many else "0.5"
        for n, (a, b) in enumerate(_intervals(tc, rec.saturated, dt)):
            ax[2].axvspan(a, b, color=shade, alpha=0.15, lw=0,
                          label=("saturated" if n == 0 and not many else None))
        model = rec.run.get("controller_model") or rec.run.get("plant_params") or {}
        for key in ("omega_min", "omega_max", "v_min", "v_max"):
            if key in model:
                ax[2].axhline(float(model[key]), color="k", lw=0.6, ls="--")
        names = ("tau_x", "tau_y", "tau_z")
        if all(n in rec.info for n in names):
            any_torque = True
            for i, n in enumerate(names):
                c = col if many else _TAB[i]
                ls = _STYLES[i] if many else "-"
                ax[3].plot(tc, rec.info[n], color=c, ls=ls, lw=0.9,
                           label=(f"{lab}: {n}" if many else n))
    if not any_torque:
        ax[3].text(0.5, 0.5, "no frame torques recorded by the controller", ha="center",
                   va="center", transform=ax[3].transAxes, color="0.4")
    volts = all(r.input_kind == "voltage" for r in recs)
    ylabels = ("angle [rad]", "rate [rad/s]",
               "motor voltage [V]" if volts else "rotor speed [rad/s]", "frame torque [N m]")
    heads = ("angles (dashed: references)", "rates",
             ("motor voltages" if volts else "rotor speeds")
             + ": commanded (solid), actual (dotted); shaded: a limit cut the "
             "command; dashed: limits", "frame torques (controller info)")
    for a, yl, h in zip(ax, ylabels, heads):
        a.set_ylabel(yl)
        a.set_title(h, fontsize=9, loc="left")
        a.grid(alpha=0.3)
        handles, _ = a.get_legend_handles_labels()
        if handles:
            a.legend(fontsize=7, loc="upper right", ncol=2 if not many else 1)
    ax[0].axhline(0.0, color="k", lw=0.4)
    ax[3].set_xlabel("t [s]")
    fig.suptitle(title or (" vs ".join(_label(r) for r in recs) if len(recs) <= 3 else
                           f"{len(recs)} recordings"), fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt[1:], dpi=100, metadata={"Software": None} if fmt == ".png"
                else {"Creator": None, "Date": None})
    plt.close(fig)
    with AtomicOutput(path, force) as out:
        out.file.write(buf.getvalue())
    return path


def plot_runs_with_saturation(runs: Mapping[str, Any], path: str | Path,
                              limits: tuple[float, float], title: str = "",
                              force: bool = False) -> Path:
    """One column per run (``{label: RunOutput}``, e.g. one per controller): the angles
    phi, theta, psi [rad] on top; below, the four rotor speeds [rad/s] commanded (solid)
    against actual (dotted), the rotor ``limits`` (min, max) dashed and the control periods
    in which a limit cut the command shaded. PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not runs:
        raise QuadrigError("plot: no run given")
    n = len(runs)
    fig, ax = plt.subplots(2, n, figsize=(3.6 * n + 1.0, 6.4), sharex=True, squeeze=False)
    for k, (label, out) in enumerate(runs.items()):
        t = out.t
        tc = t[:len(out.omega_cmd)]
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
        for i in range(3):
            ax[0, k].plot(t, out.angles[:, i], color=_TAB[i], lw=1.1, label=LABELS[i])
        for j in range(4):
            ax[1, k].plot(tc, out.omega_cmd[:, j], color=_TAB[j], lw=0.8, label=f"Ω{j + 1}")
            ax[1, k].plot(t, out.omega[:, j], color=_TAB[j], lw=0.8, ls=":",
                          label="actual (dotted)" if j == 0 else None)
        for m, (a, b) in enumerate(_intervals(tc, out.saturated, dt)):
            ax[1, k].axvspan(a, b, color="0.5", alpha=0.2, lw=0,
                             label="saturated" if m == 0 else None)
        for lim in limits:
            ax[1, k].axhline(float(lim), color="k", lw=0.6, ls="--")
        sat = float(out.metrics.saturated_share)
        ax[0, k].set_title(f"{label}: {out.metrics.status}, saturated {sat:.0%}", fontsize=9)
        ax[0, k].axhline(0.0, color="k", lw=0.4)
        ax[1, k].set_xlabel("t [s]")
        for a in ax[:, k]:
            a.grid(alpha=0.3)
    ax[0, 0].set_ylabel("angle [rad]")
    ax[1, 0].set_ylabel("rotor speed [rad/s]")
    ax[0, 0].legend(fontsize=7, loc="upper right")
    ax[1, 0].legend(fontsize=6, loc="lower right", ncol=2)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    path = Path(path)
    with AtomicOutput(path, force) as f:
        f.file.write(buf.getvalue())
    return path


def tables(rec: Any) -> dict[str, dict[str, np.ndarray | list[str]]]:
    """The recording as columns: ``states``, ``commands`` and ``run`` (module doc)."""
    states: dict[str, Any] = {"t_s": rec.t}
    volts = rec.input_kind == "voltage"
    angles = rec.angle_names if volts else ("phi", "theta", "psi")
    for i, n in enumerate(angles):
        states[f"{n}_rad"] = rec.x[:, i]
    for i, n in enumerate(angles):
        states[f"{n}_dot_rad_s"] = rec.x[:, 3 + i]
    for i, n in enumerate(angles):
        states[f"{n}_ref_rad"] = rec.reference[:, i]
    # a voltage rig's inputs by its actuators' names, in volts (v_front, ...: the columns
    # of the fit's CSV logs, docs/rigs.md); the seed's rotors by number
    inputs = ([f"v_{u}" for u in rec.input_names] if volts
              else [f"omega{j + 1}" for j in range(4)])
    unit = "" if volts else "_rad_s"
    for j, n in enumerate(inputs):
        states[f"{n}{unit}"] = rec.omega[:, j]
    for j in range(len(inputs)):
        states[f"{rec.input_names[j]}_thrust_n" if volts else f"thrust{j + 1}_n"] = \
            rec.thrust_n[:, j]
    commands: dict[str, Any] = {"t_s": rec.t_cmd}
    for j, n in enumerate(inputs):
        commands[f"{n}{'' if volts else '_cmd_rad_s'}"] = rec.omega_cmd[:, j]
    commands["saturated"] = rec.saturated.astype(np.int8)
    for k, v in rec.info.items():
        v = np.asarray(v, dtype=float)
        if v.ndim == 1:
            commands[f"info_{k}"] = v
        else:
            for m in range(v.reshape(len(v), -1).shape[1]):
                commands[f"info_{k}_{m}"] = v.reshape(len(v), -1)[:, m]
    meta = dict(rec.run)
    if rec.result is not None:
        meta["result"] = rec.result
    run = {"key": list(meta), "value": [v if isinstance(v, str) else json.dumps(v)
                                        for v in meta.values()]}
    return {"states": states, "commands": commands, "run": run}


def _csv_bytes(cols: dict[str, Any]) -> bytes:
    import csv

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    for row in zip(*cols.values()):
        w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else
                    (int(v) if isinstance(v, (np.integer,)) else v) for v in row])
    return buf.getvalue().encode()


def export_tables(rec: Any, out_dir: str | Path, fmt: str = "csv",
                  force: bool = False) -> list[Path]:
    """Write ``states``, ``commands`` and ``run`` of ``rec`` into ``out_dir`` as ``fmt``
    (``csv``: floats printed exactly (repr); ``parquet``: needs pyarrow). Every file is
    checked before the first is written; none is overwritten without ``force``."""
    from quadrig_mj.outputs import check_output

    if fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise QuadrigError("export --parquet needs pyarrow (pip install pyarrow); "
                               "--csv works without it") from None
    elif fmt != "csv":
        raise QuadrigError(f"export: unknown format {fmt!r}")
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise QuadrigError(f"cannot create directory {out_dir}: {e.strerror or e}") from None
    if not out_dir.is_dir():
        raise QuadrigError(f"{out_dir} is not a directory")
    data = tables(rec)
    paths = {name: out_dir / f"{name}.{fmt}" for name in data}
    for p in paths.values():
        check_output(p, force)
    written = []
    for name, cols in data.items():
        if fmt == "csv":
            payload = _csv_bytes(cols)
        else:
            buf = pa.BufferOutputStream()
            pq.write_table(pa.table({k: (list(v) if isinstance(v, list) else np.asarray(v))
                                     for k, v in cols.items()}), buf)
            payload = buf.getvalue().to_pybytes()
        with AtomicOutput(paths[name], force) as out:
            out.file.write(payload)
        written.append(paths[name])
    return written
