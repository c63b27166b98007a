"""quadrig plot RUN.mcap [MORE.mcap ...]: a figure of recorded runs, without a display.

Four panels over time: the angles with their references (dashed), the rates, the rotor
speeds commanded (solid) against actual (dotted) with the control periods in which a
rotor limit cut the command shaded, and the frame torques the controller recorded.
Several recordings are overlaid (one colour each). Written to -o/--out (.png or .svg;
default: the first recording's name with .png), never over an existing file without
--force.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="plot recorded runs (angles and references, rates, "
                       "rotor speeds, torques) to PNG or SVG", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="RUN.mcap", help="recordings (several: overlaid)")
    p.add_argument("-o", "--out", default=None, metavar="FILE.png|FILE.svg",
                   help="figure file (default: the first recording with .png)")
    p.add_argument("--title", default=None, help="figure title (default: the runs)")
    p.add_argument("--force", action="store_true", help="overwrite the output file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.outputs import check_distinct, check_output
    from quadrig_mj.recording.reader import load_recording
    from quadrig_mj.report.plots import FORMATS, plot_recordings
    from quadrig_mj.errors import QuadrigError

    out = Path(args.out) if args.out else Path(args.files[0]).with_suffix(".png")
    if out.suffix.lower() not in FORMATS:
        raise QuadrigError(f"-o {out} must end in {' or '.join(FORMATS)}")
    check_output(out, args.force)  # before reading anything
    check_distinct([("-o", out)], [("recording", f) for f in args.files])
    recs = [load_recording(f) for f in args.files]
    path = plot_recordings(recs, out, force=args.force, title=args.title)
    print(f"wrote {path} ({len(recs)} recording{'s' if len(recs) != 1 else ''})")
    return 0
