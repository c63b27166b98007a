"""Stream a run to Foxglove while it runs, over the Foxglove WebSocket protocol.

:class:`LiveStream` is an observer of the simulation loop, like the MCAP
:class:`~quadrig_mj.recording.record.Recorder`, and shares its instrumentation
(:class:`~quadrig_mj.recording.record.Instrument`): the same topics, schemas and bytes
(``/rig/state``, ``/rig/command``, ``/controller/info``, ``/tf``, ``/rig/scene``,
``/run/result``; see :mod:`quadrig_mj.recording.record`), so ``docs/foxglove_layout.json``
shows a live run exactly as it shows a recording. Only the sink differs: instead of an
MCAP file, each message is logged on a channel of the official Foxglove SDK
(``foxglove-sdk``, module ``foxglove``), whose WebSocket server sends it to every client
subscribed to that topic. Message times are simulation time, t = 0 at the start, as in the
recordings.

Pacing: the loop is slowed to ``speed`` x real time by sleeping in :meth:`step` (the
simulation itself is much faster than real time). Messages go out in blocks of
``speed / 60`` s of simulated time (one block per frame of a 60 Hz display).

Clients that subscribe late still get the once-only messages (the scene at t = 0, the
result at the end): they are sent again to a topic when it gets a new subscriber.
The server binds to ``127.0.0.1`` unless told otherwise; it stops at the end of the run
(after ``linger_s``, so the last messages reach the clients).
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import foxglove
from foxglove.websocket import ServerListener

from quadrig_mj.errors import QuadrigError
from quadrig_mj.recording.record import TOPIC_RESULT, Instrument, _jsonable, _ns

#: Default address of the server (loopback only).
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: The WebSocket subprotocol the SDK's server speaks. foxglove-sdk 0.30 accepts only this
#: name; it is the Foxglove WebSocket protocol formerly named ``foxglove.websocket.v1``
#: (same messages, renamed); current Foxglove apps ask for either.
SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"


class _Sink:
    """The MCAP writer's interface (:class:`~quadrig_mj.recording.mcapio.BulkMcapWriter`)
    on Foxglove SDK channels of one context: what :class:`Instrument` writes to."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self.schemas: list[foxglove.Schema] = []
        self.channels: list[foxglove.Channel] = []
        self.latched: dict[int, tuple[bytes, int]] = {}  # channel -> its one message
        self.count: dict[str, int] = {}

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self.schemas.append(foxglove.Schema(name=name, encoding=encoding, data=bytes(data)))
        return len(self.schemas) - 1

    def register_channel(self, topic: str, encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        ch = foxglove.Channel(topic, schema=self.schemas[schema_id], message_encoding=encoding,
                              context=self.context, metadata=dict(metadata or {}))
        self.channels.append(ch)
        self.count[topic] = 0
        return len(self.channels) - 1

    def add_message(self, channel: int, log_time_ns: int, data: bytes) -> None:
        self.latched[channel] = (bytes(data), int(log_time_ns))
        self._log(channel, bytes(data), int(log_time_ns))

    def add_messages(self, channel: int, log_times_ns: Any, rows: Any, size: int) -> None:
        raw = rows if isinstance(rows, (bytes, bytearray)) else rows.tobytes()
        raw = bytes(raw)
        for i, t in enumerate(log_times_ns.tolist()):
            self._log(channel, raw[i * size:(i + 1) * size], int(t))

    def _log(self, channel: int, data: bytes, t_ns: int) -> None:
        ch = self.channels[channel]
        ch.log(data, log_time=t_ns)
        self.count[ch.topic()] += 1

    def relog(self, topic: str) -> None:
        """Send a topic's once-only message again (a new subscriber)."""
        for cid, (data, t) in list(self.latched.items()):
            if self.channels[cid].topic() == topic:
                self._log(cid, data, t)

    # metadata and attachments have no place in the WebSocket protocol
    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        pass

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        pass

    def flush(self) -> None:
        pass


class _Listener(ServerListener):
    """Notes subscriptions (the server's thread); the loop's thread acts on them."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.new_topics: set[str] = set()
        self.subscribed = threading.Event()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.new_topics.add(channel.topic)
        self.subscribed.set()

    def take(self) -> set[str]:
        with self.lock:
            out, self.new_topics = self.new_topics, set()
        return out


class LiveStream(Instrument):
    """Observer that streams one run to Foxglove (see the module docstring); also a
    context manager (leaving it stops the server).

    Parameters
    ----------
    host, port:
        Address to serve on (default ``127.0.0.1:8765``; port 0: any free port, see
    :attr:`port` once serving).
    speed:
        Simulated seconds per wall-clock second (> 0; default 1 = real time).
    wait_for_client:
        Before the first step, wait until a client subscribes to a topic (then
        ``0.25`` s more for its other subscriptions); ``wait_timeout_s`` bounds the wait
        (``None``: no bound).
    linger_s:
        Wall-clock time the server stays up after the run's result is sent.
    tf_rate_hz, metrics, seed, metadata:
        As for :class:`~quadrig_mj.recording.record.Recorder`.
    on_serving:
        Called with the server's URL once it serves (in :meth:`start`).

    The server starts in :meth:`start`, once every channel but the controller's info
    (whose keys appear with the first command) exists: a client that connects earlier
    could otherwise subscribe to a channel the SDK has advertised but not yet registered
    (``Unknown channel ID``, seen with foxglove-sdk 0.30). The address is checked at
    construction.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
                 speed: float = 1.0, wait_for_client: bool = False,
                 wait_timeout_s: float | None = None, linger_s: float = 0.5,
                 tf_rate_hz: float = 100.0,
                 metrics: Callable[[Any], Mapping[str, float]] | None = None,
                 seed: int | None = None, metadata: Mapping[str, Any] | None = None,
                 name: str = "quadrig",
                 on_serving: Callable[[str], None] | None = None) -> None:
        for what, v in (("speed", speed), ("tf_rate_hz", tf_rate_hz), ("linger_s", linger_s + 1)):
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v > 0):
                raise QuadrigError(f"live: {what} = {v!r} must be a finite number > 0")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise QuadrigError(f"live: port {port!r} must be an integer in 0..65535")
        self.speed = float(speed)
        self.flush_interval_s = self.speed / 60.0
        self.tf_rate_hz = float(tf_rate_hz)
        self.metrics = metrics
        self.seed = seed
        self.extra = dict(metadata or {})
        self.wait_for_client = bool(wait_for_client)
        self.wait_timeout_s = wait_timeout_s
        self.linger_s = float(linger_s)
        self._emitted, self._k = 0, -1
        self._context = foxglove.Context()
        self._listener = _Listener()
        self.sink = _Sink(self._context)
        self.host, self.port, self._name = host, int(port), name
        self.on_serving = on_serving
        self.server: Any = None
        if port:  # a taken port or a bad host fails now, before the run
            try:
                with socket.create_server((host, port)):
                    pass
            except OSError as e:
                raise QuadrigError(f"live: cannot serve on {host}:{port}: "
                                   f"{e.strerror or e}") from None
        self.status: str | None = None
        self._wall0 = time.perf_counter()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _writer(self) -> _Sink:
        return self.sink

    # --------------------------------------------------------------- observer API
    def start(self, run: Any) -> None:
        super().start(run)
        try:
            self.server = foxglove.start_server(name=self._name, host=self.host,
                                                port=self.port, context=self._context,
                                                server_listener=self._listener)
        except Exception as e:  # noqa: BLE001 - the SDK raises its own error types
            raise QuadrigError(f"live: cannot serve on {self.host}:{self.port}: {e}") from None
        self.port = int(self.server.port)
        if self.on_serving is not None:
            self.on_serving(self.url)
        if self.wait_for_client:
            if not self._listener.subscribed.wait(self.wait_timeout_s):
                raise QuadrigError(f"live: no client subscribed at {self.url} within "
                                   f"{self.wait_timeout_s:g} s")
            time.sleep(0.25)
        self._relatch()
        self._wall0 = time.perf_counter()

    def step(self, run: Any, k: int) -> None:
        if k == 0:  # the controller's info channel exists now: advertise it at once
            self._register_info(run)
            if self.wait_for_client:
                time.sleep(0.25)  # time for the client to subscribe to it
            self._wall0 = time.perf_counter()
        super().step(run, k)
        if self._listener.new_topics:
            self._relatch()
        ahead = self._wall0 + (k + 1) * self._dt / self.speed - time.perf_counter()
        if ahead > 0.002:  # sleep in whole blocks of a few ms: the clock stays exact
            time.sleep(ahead)

    def finish(self, run: Any, result: Any) -> None:
        n = result.n
        self._k = n - 1
        self._emit(run, n, final=True)
        metrics = dict(self.metrics(result)) if self.metrics is not None else {}
        duration = float(n * self._dt)
        res = {"status": result.status, "message": result.message, "n_steps": int(n),
               "duration_s": duration, "metrics": _jsonable(metrics)}
        self.sink.add_message(self._ch_result, _ns(duration),
                              json.dumps(res, allow_nan=False).encode())
        self.status = result.status
        self._relatch()
        time.sleep(self.linger_s)
        self.close()

    def _relatch(self) -> None:
        for topic in self._listener.take():
            self.sink.relog(topic)

    @property
    def counts(self) -> dict[str, int]:
        """Messages logged per topic so far."""
        return dict(self.sink.count)

    # --------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Stop the server (idempotent)."""
        srv, self.server = getattr(self, "server", None), None
        if srv is not None:
            srv.stop()

    def __enter__(self) -> "LiveStream":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["LiveStream", "DEFAULT_HOST", "DEFAULT_PORT", "SUBPROTOCOL", "TOPIC_RESULT"]
