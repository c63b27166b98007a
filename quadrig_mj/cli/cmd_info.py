"""``quadrig info FILE``: summarize a recording (run, outcome, metrics, channels).

Reads only the file's summary section and metadata, so it is instant for any length.
"""

from __future__ import annotations

import argparse
import json



def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarize a recorded run (.mcap)", description=__doc__)
    p.add_argument("file", metavar="FILE", help="recording written by quadrig run/compare")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items()) or "-"
    if isinstance(v, list):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return str(v)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.recording.reader import inspect_recording

    s = inspect_recording(args.file)
    r, res = s.run, s.result or {}
    if args.json:
        print(json.dumps({"file": str(s.path), "size_bytes": s.size_bytes, "run": r,
                          "result": s.result, "channels": {t: {"schema": sc, "messages": n}
                                                           for t, (sc, n) in s.channels.items()},
                          "attachments": s.attachments}, indent=2))
        return 0
    scen = r.get("scenario", {}) if isinstance(r.get("scenario"), dict) else {}
    vers = r.get("versions", {}) if isinstance(r.get("versions"), dict) else {}
    metrics = res.get("metrics", {}) if isinstance(res.get("metrics"), dict) else {}
    dur = res.get("duration_s")
    rows = [
        ("file", f"{s.path} ({s.size_bytes / 1e6:.2f} MB, {s.chunk_count} chunks, "
                 f"{s.message_count} messages)"),
        ("controller", f"{r.get('controller', '?')}  config: {_fmt(r.get('controller_config', {}))}"),
        ("scenario", f"{r.get('scenario_name', '?')}: initial angles "
                     f"{_fmt(scen.get('initial_angles_rad', '?'))} rad, rates "
                     f"{_fmt(scen.get('initial_rates_rad_s', '?'))} rad/s, planned "
                     f"{_fmt(scen.get('duration_s', '?'))} s"),
        ("plant", f"perturbation {_fmt(r.get('perturbation', {}))}, motor lag "
                  f"{r.get('motor_lag', '?')}, timestep {r.get('timestep_s', '?')} s, "
                  f"control period {r.get('control_period_s', '?')} s"),
        ("status", f"{s.status}" + (f"  ({res['message']})" if res.get("message") else "")),
        ("duration", f"{_fmt(dur)} s simulated, {res.get('n_steps', '?')} control steps"
                     if dur is not None else "unknown (the run did not finish)"),
        ("metrics", _fmt(metrics)),
        ("seed", "none (the run draws no random numbers)" if r.get("seed") is None
                 else _fmt(r.get("seed"))),
        ("versions", ", ".join(f"{k} {v}" for k, v in vers.items())),
        ("created", str(r.get("created_utc", "?"))),
    ]
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print("channels")
    tw = max(len(t) for t in s.channels)
    sw = max(len(sc) for sc, _ in s.channels.values())
    for t, (sc, n) in sorted(s.channels.items()):
        print(f"  {t:<{tw}}  {sc:<{sw}}  {n:>8}")
    print("attachments")
    for name, n in s.attachments.items():
        print(f"  {name}  {n} bytes")
    return 0
