"""``quadrig recover BROKEN.mcap -o FIXED.mcap``: rebuild a recording cut short.

A run that was killed leaves an MCAP file without its summary and index. Every chunk
that was completely written (the recorder closes one every simulated second) is kept;
the rest of the file is dropped. The result is a complete, indexed file with status
``truncated`` (unless the run had finished).
"""

from __future__ import annotations

import argparse
from quadrig_mj.errors import QuadrigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rebuild a truncated recording into a valid, "
                       "indexed MCAP file", description=__doc__)
    p.add_argument("file", metavar="BROKEN.mcap", help="truncated recording")
    p.add_argument("-o", "--out", required=True, metavar="FIXED.mcap", help="output file")
    p.add_argument("--force", action="store_true", help="overwrite the output file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from quadrig_mj.recording.reader import RecoveryReport, recover

    def accept(rep: RecoveryReport) -> None:  # before the output replaces anything
        if rep.last_state_t_s is None:
            raise QuadrigError(f"nothing recoverable in {args.file}: no complete chunk with "
                               f"rig states in its first {rep.bytes_read} bytes "
                               f"({rep.stopped})")

    rep = recover(args.file, args.out, force=args.force, accept=accept)
    kept = ", ".join(f"{t} {n}" for t, n in sorted(rep.messages.items())) or "no messages"
    t = "no state" if rep.last_state_t_s is None else f"states up to t = {rep.last_state_t_s:.6g} s"
    how = "the file was complete" if rep.complete else f"the file ended early ({rep.stopped})"
    print(f"wrote {args.out}: {how}; kept {kept}; {t}")
    return 0
