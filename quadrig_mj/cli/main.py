"""``quadrig`` command line: one module per subcommand, registered below.

Every subcommand module exposes ``register(subparsers)`` which adds its parser and sets
``func`` (taking the parsed ``argparse.Namespace``, returning an exit code). User errors
(:class:`QuadrigError`) print one line ``quadrig: <message>`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

from quadrig_mj.errors import QuadrigError, Terminated

#: Subcommand modules, in the order ``quadrig --help`` lists them.
COMMAND_MODULES = (
    "quadrig_mj.cli.cmd_hover",
    "quadrig_mj.cli.cmd_run",
    "quadrig_mj.cli.cmd_compare",
    "quadrig_mj.cli.cmd_tune",
    "quadrig_mj.cli.cmd_info",
    "quadrig_mj.cli.cmd_recover",
    "quadrig_mj.cli.cmd_render",
    "quadrig_mj.cli.cmd_sweep",
    "quadrig_mj.cli.cmd_view",
    "quadrig_mj.cli.cmd_plot",
    "quadrig_mj.cli.cmd_export",
)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line with exit status 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        sub = self.prog.removeprefix("quadrig").strip()
        raise QuadrigError(f"{sub}: {message}" if sub else message)


def build_parser() -> argparse.ArgumentParser:
    from quadrig_mj import __version__

    parser = _Parser(prog="quadrig", description="MuJoCo simulation of the 3-DOF quadrotor "
                     "gimbal rig and its controllers (the seed's four, a PID, your own).")
    parser.add_argument("--version", action="version", version=f"quadrig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    from quadrig_mj.cli.names import strip_markup
    strip_markup(parser)  # the subcommands' docstrings are Sphinx text
    return parser


#: Signals that end a command the way Ctrl-C does (cleanup, then exit 128 + signal).
TERMINATING_SIGNALS = ("SIGTERM", "SIGHUP")


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM and SIGHUP raise :class:`Terminated` (a KeyboardInterrupt)
    in the main thread, so pools, recordings and temporary files are cleaned up as on
    SIGINT; the previous handlers are restored afterwards. A signal the caller ignores
    (``nohup``) stays ignored."""
    old: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for name in TERMINATING_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            prev = signal.getsignal(sig)
            if prev is signal.SIG_IGN:
                continue
            old[sig] = signal.signal(sig, _raise_terminated)
    try:
        yield
    finally:
        for sig, prev in old.items():
            signal.signal(sig, prev)  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> int:
    try:
        with terminate_as_interrupt():
            args = build_parser().parse_args(argv)
            return int(args.func(args) or 0)
    except QuadrigError as e:
        print(f"quadrig: {e}", file=sys.stderr)
        return 2
    except Terminated as e:
        print("quadrig: terminated", file=sys.stderr)
        return 128 + e.signum
    except KeyboardInterrupt:
        print("quadrig: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:  # the one place an OS error becomes the one-line error
        print(f"quadrig: {os_error_line(e)}", file=sys.stderr)
        return 2


def os_error_line(e: OSError) -> str:
    """``PATH: reason`` for an OS error (disk full, file too large, name too long, ...)."""
    import errno

    why = e.strerror or str(e) or type(e).__name__
    hint = {errno.ENOSPC: "disk full", errno.EFBIG: "file size limit",
            errno.EDQUOT: "disk quota"}.get(e.errno or 0)
    if hint and hint not in why.lower():
        why = f"{why} ({hint})"
    names = [str(n) for n in (e.filename, e.filename2) if n is not None]
    where = " -> ".join(names)
    line = f"{where}: {why}" if where else f"{why}"
    return " ".join(line.split())


if __name__ == "__main__":
    sys.exit(main())
