"""``--gains paper|robust|defaults|FILE``: the one option of every command that runs a
controller (read without importing numpy or MuJoCo, so ``quadrig --help`` stays fast).

The value is resolved by :func:`quadrig_mj.sim.gains.gain_set`, which checks it (a bad
name, a missing, unreadable or malformed file: one line naming it).
"""

from __future__ import annotations

import argparse

#: The help text of ``--gains`` (the names and the default are those of
#: ``quadrig_mj.sim.gains.GAINS`` and ``DEFAULT_GAINS``; a test checks they agree).
HELP = ("gains: paper = least ITSE on nominal from the seed's start, as the seed tunes "
        "(controllers/gains/paper.toml); robust = tuned over plants, starts and realistic "
        "sensors (controllers/gains/robust.toml); defaults = each controller's own "
        "defaults; or FILE = a gains file written by `quadrig tune --out FILE` (a file "
        "named like a set: ./NAME). A controller the set has no entry for runs on its "
        "defaults, and the run says so")
DEFAULT = "robust"


def add_gains_argument(p: argparse.ArgumentParser, default: str = DEFAULT,
                       extra: str = "") -> None:
    """Add ``--gains`` to ``p``. Its value is None when the option is not given (the
    command then uses ``default``, which the help names); ``extra``: a sentence appended
    to the help."""
    p.add_argument("--gains", default=None, metavar="paper|robust|defaults|FILE",
                   help=f"{HELP} (default {default}" + (f"; {extra})" if extra else ")"))
