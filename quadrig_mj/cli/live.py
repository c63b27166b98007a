"""The live-view options of ``quadrig run``: ``--live`` streams the run to Foxglove.

``--live`` serves the run over the Foxglove WebSocket protocol
(:mod:`quadrig_mj.recording.live`) at ``--host``:``--port`` (default 127.0.0.1:8765,
loopback only; port 0 picks a free one), paced at ``--speed`` x real time (default 1);
``--wait`` holds the run until a client subscribes. The address is printed on stderr
before the run starts.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from quadrig_mj.errors import QuadrigError


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("live view (Foxglove WebSocket)")
    g.add_argument("--live", action="store_true",
                   help="stream the run to Foxglove while it runs (open a Foxglove "
                        "WebSocket connection to the address printed on stderr)")
    g.add_argument("--speed", type=float, default=None, metavar="X",
                   help="with --live: simulated seconds per wall-clock second (default 1)")
    g.add_argument("--host", default=None,
                   help="with --live: address to serve on (default 127.0.0.1, this machine "
                        "only)")
    g.add_argument("--port", type=int, default=None,
                   help="with --live: port (default 8765; 0 = any free port)")
    g.add_argument("--wait", action="store_true",
                   help="with --live: start the run only once a client has subscribed")


@contextlib.contextmanager
def live_observers(args: argparse.Namespace,
                   metrics: Callable[[Any], Mapping[str, float]] | None = None
                   ) -> Iterator[list[Any]]:
    """``[LiveStream]`` with ``--live`` (the server stops on leaving), else ``[]``."""
    used = [o for o, v in (("--speed", args.speed), ("--host", args.host),
                           ("--port", args.port), ("--wait", args.wait or None))
            if v is not None]
    if not args.live:
        if used:
            raise QuadrigError(f"{' '.join(used)} only with --live")
        yield []
        return
    from quadrig_mj.recording.live import DEFAULT_HOST, DEFAULT_PORT, LiveStream

    host = args.host if args.host is not None else DEFAULT_HOST
    speed = 1.0 if args.speed is None else args.speed
    note = " (reachable from other machines)" if host not in ("127.0.0.1", "localhost",
                                                               "::1") else ""

    def serving(url: str) -> None:
        print(f"live: {url}{note} at {speed:g}x real time"
              + (", waiting for a client" if args.wait else ""), file=sys.stderr, flush=True)

    live = LiveStream(host, DEFAULT_PORT if args.port is None else args.port, speed=speed,
                      wait_for_client=args.wait, metrics=metrics, on_serving=serving)
    with live:
        yield [live]
