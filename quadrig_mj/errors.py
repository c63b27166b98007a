"""The one exception type users see: a one-line message naming the bad value."""

from __future__ import annotations


class QuadrigError(Exception):
    """A problem with user input (model file, parameter, scenario, option).

    The CLI prints ``quadrig: <message>`` and exits with status 2; the message is a single
    line that names the offending value.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class Terminated(KeyboardInterrupt):
    """SIGTERM (or SIGHUP) received: handled like Ctrl-C (pools stopped, recordings
    finalized, temporary files removed), reported as ``quadrig: terminated``.

    A subclass of :class:`KeyboardInterrupt` so that every cleanup path written for
    SIGINT runs for SIGTERM too.
    """

    def __init__(self, signum: int = 15) -> None:
        super().__init__(signum)
        self.signum = signum
