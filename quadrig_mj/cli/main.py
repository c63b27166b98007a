"""``quadrig`` command line: one module per subcommand, registered below.

Every subcommand module exposes ``register(subparsers)`` which adds its parser and sets
``func`` (taking the parsed ``argparse.Namespace``, returning an exit code). User errors
(:class:`QuadrigError`) print one line ``quadrig: <message>`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence

from quadrig_mj import interrupts
from quadrig_mj.errors import QuadrigError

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
    "quadrig_mj.cli.cmd_fit",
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
#: Time a signalled command has to clean up (stop its pool, remove its temporary files)
#: and exit [s]; then it is ended without waiting further (:func:`_end_within`).
EXIT_GRACE_S = 5.0


def _end_within(seconds: float, code: int) -> None:
    """Make sure this process ends within about ``seconds``, whatever its threads wait
    for (a pool's pipe, a lock): ``os._exit(code)`` then, and SIGALRM (whose default
    action ends the process in the kernel) two seconds later should that not run. Its
    children end with it (the pool's workers watch their parent). Call it from the exit
    guard's thread (:func:`_exit_guard`). ``interrupts.allow_cleanup`` extends it."""
    deadline = time.monotonic() + seconds
    while True:
        left = deadline + interrupts.extra_cleanup_s() - time.monotonic()
        if left <= 0:
            break
        # SIGALRM has no Python handler (SIG_DFL); each alarm() replaces the previous one
        signal.alarm(int(math.ceil(left)) + 2)
        time.sleep(min(0.5, left))
    try:
        sys.stderr.flush()
        if _claim_report():  # the main thread never got to say it: say it here, once
            os.write(2, f"quadrig: {_ending_word(code - 128)}\n".encode())
    finally:
        os._exit(code)


def _exit_guard() -> None:
    """Start the exit guard: a daemon thread woken by the C-level signal handler itself
    (``signal.set_wakeup_fd``), so it arms :func:`_end_within` at a terminating signal
    even while the main thread is inside a long C call that released the GIL (a Python
    handler runs only once that call returns)."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # pragma: no cover - not the main thread
        os.close(r)
        os.close(w)
        return

    def watch() -> None:
        ending = {signal.SIGINT} | {getattr(signal, n) for n in TERMINATING_SIGNALS
                                    if hasattr(signal, n)}
        while True:
            data = os.read(r, 64)
            for signum in data:
                if signum in ending:  # (the handler may already be restored: main ended)
                    _end_within(EXIT_GRACE_S, 128 + signum)

    threading.Thread(target=watch, name="quadrig-exit-guard", daemon=True).start()


@contextlib.contextmanager
def terminate_as_interrupt(guarantee_exit: bool = False) -> Iterator[None]:
    """While inside, SIGINT raises KeyboardInterrupt and SIGTERM and SIGHUP raise
    :class:`Terminated` (a KeyboardInterrupt) in the main thread, once
    (:mod:`quadrig_mj.interrupts`), so pools, recordings and temporary files are cleaned up
    as on Ctrl-C; the previous handlers are restored afterwards. A signal the caller
    ignores (``nohup``) stays ignored.

    ``guarantee_exit`` (the ``quadrig`` process itself): the first signal also arms
    the exit guard (:func:`_exit_guard`), so the process ends within :data:`EXIT_GRACE_S`
    seconds even if its cleanup or the interpreter's exit would block.
    """
    old: dict[int, object] = {}
    interrupts.reset()
    if threading.current_thread() is threading.main_thread():
        if guarantee_exit:
            _exit_guard()
        for name in ("SIGINT",) + TERMINATING_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is None:
                continue
            prev = signal.getsignal(sig)
            if prev is signal.SIG_IGN:
                continue
            old[sig] = signal.signal(sig, interrupts.on_signal)
    try:
        yield
    finally:
        for sig, prev in old.items():
            signal.signal(sig, prev)  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status. ``argv`` None: the process's own command line
    (``quadrig ...``), whose end after a signal is then guaranteed (:data:`EXIT_GRACE_S`)."""
    try:
        with terminate_as_interrupt(guarantee_exit=argv is None):
            args = build_parser().parse_args(argv)
            return int(args.func(args) or 0)
    except QuadrigError as e:
        if interrupts.received() is not None:
            return _signalled(interrupts.received())
        print(f"quadrig: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Terminated included
        return _signalled(getattr(e, "signum", interrupts.received() or signal.SIGINT))
    except BrokenPipeError:
        return 0
    except OSError as e:  # the one place an OS error becomes the one-line error
        if interrupts.received() is not None:
            return _signalled(interrupts.received())
        print(f"quadrig: {os_error_line(e)}", file=sys.stderr)
        return 2
    except Exception:
        # A signal that arrived inside an extension's import or a C call can come out as
        # another error (``ImportError: initialization failed`` from ``import mujoco``):
        # still the signal's end, not a traceback.
        if interrupts.received() is not None:
            return _signalled(interrupts.received())
        raise


#: Whether this process has claimed its one line about the signal that ends it (the main
#: thread and the exit guard's thread race for it; :func:`_claim_report`).
_reported = False
_report_lock = threading.Lock()


def _claim_report() -> bool:
    """True for the one caller that is to print the line about the ending signal: the
    claim and the check are one step under a lock, so the main thread and the exit guard
    never both print it."""
    global _reported
    with _report_lock:
        if _reported:
            return False
        _reported = True
        return True


def _ending_word(signum: int) -> str:
    return "interrupted" if signum == signal.SIGINT else "terminated"


def _signalled(signum: int) -> int:
    """Report the end of a command by ``signum``: one line, exit status 128 + signum."""
    if _claim_report():
        print(f"quadrig: {_ending_word(signum)}", file=sys.stderr, flush=True)
    return 128 + signum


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
