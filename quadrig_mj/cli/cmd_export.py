"""quadrig export RUN.mcap --csv DIR (or --parquet DIR): a recording as plain tables.

Writes states.csv (one row per recorded state: t_s, angles, rates, references, rotor
speeds, thrusts), commands.csv (one row per control command: t_s, commanded rotor
speeds, saturated, the controller's info_* entries) and run.csv (the run's metadata, one
key,value row each; JSON values) into DIR, all in SI units as the column names say.
--parquet writes the same tables as Parquet and needs pyarrow. No file is overwritten
without --force.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a recording as CSV (or Parquet) tables",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="RUN.mcap", help="recording written by quadrig run/compare")
    fmt = p.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--csv", metavar="DIR", default=None, help="write CSV tables into DIR")
    fmt.add_argument("--parquet", metavar="DIR", default=None,
                     help="write Parquet tables into DIR (needs pyarrow)")
    p.add_argument("--force", action="store_true", help="overwrite existing tables")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.recording.reader import load_recording
    from quadrig_mj.report.plots import export_tables

    fmt, out_dir = ("csv", args.csv) if args.csv is not None else ("parquet", args.parquet)
    if fmt == "parquet":
        export_tables_check = __import__("importlib.util").util.find_spec("pyarrow")
        if export_tables_check is None:
            from quadrig_mj.errors import QuadrigError

            raise QuadrigError("export --parquet needs pyarrow (pip install pyarrow); --csv "
                               "works without it")
    rec = load_recording(args.file)
    written = export_tables(rec, out_dir, fmt, force=args.force)
    print("wrote " + ", ".join(str(p) for p in written)
          + f" ({len(rec.t)} states, {len(rec.t_cmd)} commands)")
    return 0
