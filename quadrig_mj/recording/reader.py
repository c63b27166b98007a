"""Read quadrig recordings back into numpy arrays, and recover truncated ones.

:func:`load_recording` needs a complete, indexed file; :func:`recover` turns a file cut
short (a killed run) into one, keeping every chunk that was completely written.
Messages of the fixed-layout protobuf types are decoded in bulk with numpy (checked
against their tags first); anything else goes through protobuf's own decoder, built
from the schema stored in the file, so the reader does not depend on this version's
message definitions beyond the field names.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os
import threading
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mcap.stream_reader
import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from quadrig_mj.errors import QuadrigError
from quadrig_mj.outputs import open_regular
from quadrig_mj.recording.mcapio import MAGIC, BulkMcapWriter, Field, PackedLayout
from quadrig_mj.recording.record import (
    FORMAT_VERSION,
    META_RESULT,
    META_RUN,
    MJCF_ATTACHMENT,
    TOPIC_COMMAND,
    TOPIC_INFO,
    TOPIC_RESULT,
    TOPIC_STATE,
)
from quadrig_mj.limits import (MAX_CHUNK_BYTES, MAX_CHUNK_RATIO, MAX_CHUNK_SMALL_BYTES,
                               MAX_DECOMPRESSED_BYTES)
from quadrig_mj.outputs import AtomicOutput, check_distinct

#: Channels a quadrig recording must have.
REQUIRED_TOPICS = (TOPIC_STATE, TOPIC_COMMAND)


@dataclass
class Recording:
    """One recorded run as arrays (SI units, the rig's state order).

    ``t, x, reference, omega, thrust_n, prop_angle_rad`` have one row per recorded state
    (control steps and the final state); ``t_cmd, omega_cmd, saturated`` and ``info`` one
    row per control command. ``run`` and ``result`` are the metadata records with JSON
    values decoded; ``result`` is ``None`` if the run never finished.

    **The rig-neutral view** (what a fit reads; the same for every input kind):

    ``angle_names`` (3,)
        the state's angles in order: ``("phi", "theta", "psi")`` on the seed's rig,
        ``("yaw", "pitch", "roll")`` on the Hover (``rig.toml`` ``model.state``).
    ``t`` (M,) [s], :attr:`angles` (M, 3) [rad], :attr:`rates` (M, 3) [rad/s],
    :attr:`angles_ref` (M, 3) [rad]
        the true (simulated) angles, rates and reference at each state row (M = N + 1:
        one before each command and the final state). The recording holds the plant's
        state, not the sensors' reading: quantize it to the encoders to make a log of
        what a board would have read.
    ``t_cmd`` (N,) [s], :attr:`u_cmd` (N, 4) [``input_unit``]
        the command after the rig's limits, applied from ``t_cmd[k]`` to
        ``t_cmd[k] + control period`` (zero-order hold).
    :attr:`u` (M, 4) [``input_unit``]
        the input acting just before each state row: row 0 the keyframe's, row k + 1 the
        command of sample k as the motors got it (after the board's delay).
    ``input_kind`` (``"rotor-speed"``, ``"voltage"``), ``input_names`` (the rig's
    actuators in input order, e.g. ``("front", "back", "right", "left")``),
    ``input_unit`` (``"rad/s"``, ``"V"``), ``saturated`` (N,) bool
        what the input columns are.
    """

    path: Path
    t: np.ndarray
    x: np.ndarray
    reference: np.ndarray
    omega: np.ndarray
    thrust_n: np.ndarray
    prop_angle_rad: np.ndarray
    t_cmd: np.ndarray
    omega_cmd: np.ndarray
    saturated: np.ndarray
    info: dict[str, np.ndarray]
    run: dict[str, Any]
    result: dict[str, Any] | None
    mjcf: str
    channels: dict[str, tuple[str, int]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    input_kind: str = "rotor-speed"
    input_names: tuple[str, ...] = ("motor1", "motor2", "motor3", "motor4")
    input_unit: str = "rad/s"
    angle_names: tuple[str, str, str] = ("phi", "theta", "psi")

    @property
    def angles(self) -> np.ndarray:
        """(M, 3) the angles [rad] in :attr:`angle_names` order."""
        return self.x[:, :3]

    @property
    def rates(self) -> np.ndarray:
        """(M, 3) the angular rates [rad/s]."""
        return self.x[:, 3:6]

    @property
    def angles_ref(self) -> np.ndarray:
        """(M, 3) the reference angles [rad]."""
        return self.reference

    @property
    def u_cmd(self) -> np.ndarray:
        """(N, 4) the commanded input after the limits [:attr:`input_unit`]."""
        return self.omega_cmd

    @property
    def u(self) -> np.ndarray:
        """(M, 4) the input acting before each state row [:attr:`input_unit`]."""
        return self.omega

    @property
    def status(self) -> str:
        return self.result["status"] if self.result else "unfinished"

    @property
    def duration_s(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    @property
    def controller(self) -> str:
        return str(self.run.get("controller", "?"))


def _decode_meta(d: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
    return out


def _open(path: str | os.PathLike[str]) -> Any:
    p = Path(path)
    f = open_regular(p, "an MCAP file")
    if f.read(len(MAGIC)) != MAGIC:
        f.close()
        raise QuadrigError(f"{p} is not an MCAP file (bad magic bytes)")
    f.seek(0)
    return f


# ------------------------------------------------------------ bounded decompression
class _Budget(threading.local):
    total = 0
    path = ""


_budget = _Budget()


def _bounded_chunk_data_stream(chunk: Chunk, validate_crc: bool = False) -> Any:
    """``mcap.stream_reader.get_chunk_data_stream`` with a bound on what a chunk inflates to.

    Before anything is decompressed, the declared ``uncompressed_size`` is checked
    against :data:`MAX_CHUNK_BYTES`, against :data:`MAX_CHUNK_RATIO` times the chunk's
    compressed size (chunks over :data:`MAX_CHUNK_SMALL_BYTES`), and the running total of
    one read against :data:`MAX_DECOMPRESSED_BYTES`; the decompressor then reads at most
    the declared size plus one byte, so a chunk that lies about its size cannot inflate
    further (a zstd bomb). The inflated records are checked to be records a chunk may
    hold (schemas, channels, messages) before they are parsed one by one, so a chunk of
    filler (zeros read as millions of empty records) is refused at once.
    """
    size = int(chunk.uncompressed_size)
    if size > MAX_CHUNK_BYTES:
        raise QuadrigError(f"{_budget.path}: a chunk declares {size} bytes uncompressed, "
                           f"more than the limit of {MAX_CHUNK_BYTES} bytes "
                           "(quadrig_mj/limits.py)")
    packed = len(chunk.data)
    if chunk.compression and size > MAX_CHUNK_SMALL_BYTES and size > MAX_CHUNK_RATIO * packed:
        raise QuadrigError(f"{_budget.path}: a chunk of {packed} compressed bytes declares "
                           f"{size} bytes uncompressed, more than {MAX_CHUNK_RATIO} times "
                           "its size (a decompression bomb? quadrig_mj/limits.py)")
    _budget.total += size
    if _budget.total > MAX_DECOMPRESSED_BYTES:
        raise QuadrigError(f"{_budget.path}: its chunks declare more than "
                           f"{MAX_DECOMPRESSED_BYTES} bytes uncompressed in all "
                           "(the limit, quadrig_mj/limits.py)")
    if chunk.compression == "zstd":
        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as r:
            data = r.read(size + 1)
        if len(data) != size:
            raise McapError(f"chunk inflates to {'more' if len(data) > size else 'fewer'} "
                            f"than its declared {size} bytes")
        chunk = dataclasses.replace(chunk, compression="", data=data)
    elif chunk.compression == "lz4":
        raise McapError("lz4-compressed chunks are not read (quadrig writes zstd)")
    _check_chunk_records(chunk.data)
    return _unbounded_chunk_data_stream(chunk, validate_crc=validate_crc)


#: The records a chunk may hold (MCAP specification): Schema, Channel, Message.
_CHUNK_OPCODES = frozenset((0x03, 0x04, 0x05))


def _check_chunk_records(data: bytes) -> None:
    """Each record of an inflated chunk is a schema, channel or message that fits in it
    (an :class:`McapError` naming the first that is not)."""
    view, pos, end = memoryview(data), 0, len(data)
    while pos < end:
        if end - pos < 9:
            raise McapError(f"chunk ends inside a record header at byte {pos}")
        op = view[pos]
        length = int.from_bytes(view[pos + 1:pos + 9], "little")
        if op not in _CHUNK_OPCODES:
            raise McapError(f"chunk holds a record of opcode 0x{op:02x} at byte {pos} (a "
                            "chunk holds schemas, channels and messages only)")
        pos += 9 + length
        if pos > end:
            raise McapError(f"chunk record at byte {pos - 9 - length} runs past the chunk")


_unbounded_chunk_data_stream = mcap.stream_reader.get_chunk_data_stream
# The mcap readers (stream and seeking) decompress every chunk through this function.
mcap.stream_reader.get_chunk_data_stream = _bounded_chunk_data_stream


class _bounded_reads:
    """Count the decompressed bytes of one read of ``path`` (see above)."""

    def __init__(self, path: Any) -> None:
        self.path = str(path)

    def __enter__(self) -> None:
        self._old = (_budget.total, _budget.path)
        _budget.total, _budget.path = 0, self.path

    def __exit__(self, *exc: Any) -> None:
        _budget.total, _budget.path = self._old


class _Decoder:
    """Decodes all messages of one channel into arrays by field name."""

    def __init__(self, schema: Schema) -> None:
        if schema.encoding != "protobuf":
            raise QuadrigError(f"schema {schema.name}: encoding {schema.encoding!r}, "
                               "expected protobuf")
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        self.desc = pool.FindMessageTypeByName(schema.name)
        self.cls = message_factory.GetMessageClass(self.desc)

    def _layout(self, first: bytes) -> PackedLayout | None:
        F = descriptor_pb2.FieldDescriptorProto
        msg = self.cls.FromString(first)
        fields = []
        for i, f in enumerate(self.desc.fields, start=1):
            if f.number != i:
                return None
            rep = f.is_repeated
            if f.type == F.TYPE_DOUBLE:
                n = len(getattr(msg, f.name)) if rep else 1
                if rep and n == 0:
                    return None
                fields.append(Field(f.name, "doubles" if rep else "double", n))
            elif f.type == F.TYPE_BOOL and not rep:
                fields.append(Field(f.name, "bool"))
            else:
                return None
        return PackedLayout(self.desc.full_name, fields)

    def decode(self, datas: list[bytes]) -> dict[str, np.ndarray]:
        if not datas:
            return {f.name: np.zeros(0) for f in self.desc.fields}
        layout = self._layout(datas[0])
        if layout is not None and all(len(d) == layout.size for d in datas):
            raw = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), -1)
            if layout.matches(raw):
                rows = raw.reshape(-1).view(layout.dtype)
                out = {}
                for f in layout.fields:
                    v = rows[f.name]
                    out[f.name] = v.astype(bool) if f.kind == "bool" else v.astype(float)
                return out
        cols: dict[str, list[Any]] = defaultdict(list)
        for d in datas:
            m = self.cls.FromString(d)
            for f in self.desc.fields:
                v = getattr(m, f.name)
                cols[f.name].append(list(v) if f.is_repeated else v)
        try:
            return {k: np.array(v) for k, v in cols.items()}
        except ValueError as e:
            raise QuadrigError(f"messages of {self.desc.full_name} are inconsistent: "
                               f"{e}") from None


@dataclass
class RecordingSummary:
    """What a recording's summary section and metadata say, without reading messages."""

    path: Path
    size_bytes: int
    run: dict[str, Any]
    result: dict[str, Any] | None
    channels: dict[str, tuple[str, int]]
    attachments: dict[str, int]
    message_count: int
    chunk_count: int
    start_ns: int
    end_ns: int

    @property
    def status(self) -> str:
        return self.result["status"] if self.result else "unfinished"


def _validated(p: Path, f: Any) -> tuple[SeekingReader, Any, dict[str, dict[str, str]], dict]:
    reader = SeekingReader(f, validate_crcs=True)
    try:
        summary = reader.get_summary()
    except (McapError, EOFError, ValueError, OSError) as e:
        summary = None
        why = str(e) or type(e).__name__
    else:
        why = "no summary section"
    if summary is None:
        raise QuadrigError(f"{p} is a truncated or unindexed MCAP file ({why}); "
                           f"`quadrig recover {p} -o FIXED.mcap` rebuilds it")
    try:
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    except (McapError, EOFError, ValueError) as e:
        raise QuadrigError(f"{p}: unreadable metadata or attachments ({e})") from None
    topics = {c.topic for c in summary.channels.values()}
    missing = [t for t in REQUIRED_TOPICS if t not in topics]
    if META_RUN not in meta or missing:
        what = (f"lacks the rig's channels {', '.join(missing)}" if missing
                else f"has no '{META_RUN}' metadata")
        raise QuadrigError(f"{p} is an MCAP file but not a quadrig recording (it {what})")
    fv = str(meta[META_RUN].get("format_version", "?"))
    if fv != FORMAT_VERSION:
        raise QuadrigError(f"{p}: recording format version {fv!r}, this quadrig reads "
                           f"{FORMAT_VERSION!r}")
    return reader, summary, meta, attachments


def _channel_table(summary: Any) -> dict[str, tuple[str, int]]:
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return {c.topic: (summary.schemas[c.schema_id].name if c.schema_id else "",
                      int(counts.get(c.id, 0))) for c in summary.channels.values()}


def _damaged_file_errors(fn: Any) -> Any:
    """Whatever a damaged file makes the parsing code raise becomes one QuadrigError.

    Fuzzing (tests/test_fuzz.py) found corrupt bytes surfacing as ZstdError, DecodeError,
    struct.error, KeyError, IndexError, TypeError, OSError and JSON/Unicode errors from
    the layers below; the file is the user's input, so each is reported as such.
    """
    @functools.wraps(fn)
    def wrapper(path: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            with _bounded_reads(path):
                return fn(path, *args, **kwargs)
        except QuadrigError:
            raise
        except Exception as e:  # noqa: BLE001 - see the docstring
            why = (str(e).strip().splitlines() or [""])[0][:200]
            raise QuadrigError(f"{path}: corrupt recording ({type(e).__name__}: {why})"
                               ) from None
    return wrapper


@_damaged_file_errors
def inspect_recording(path: str | os.PathLike[str]) -> RecordingSummary:
    """Metadata, channels and counts of a complete quadrig recording (no message data)."""
    p = Path(path)
    with _open(p) as f:
        _, summary, meta, attachments = _validated(p, f)
        st = summary.statistics
        return RecordingSummary(
            path=p, size_bytes=p.stat().st_size, run=_decode_meta(meta[META_RUN]),
            result=_decode_meta(meta[META_RESULT]) if META_RESULT in meta else None,
            channels=_channel_table(summary),
            attachments={n: len(a.data) for n, a in attachments.items()},
            message_count=int(st.message_count) if st else 0,
            chunk_count=len(summary.chunk_indexes),
            start_ns=int(st.message_start_time) if st else 0,
            end_ns=int(st.message_end_time) if st else 0)


@_damaged_file_errors
def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Load a complete quadrig recording.

    Raises
    ------
    QuadrigError
        Not a file, not MCAP, truncated (no summary), or not a quadrig recording.
    """
    p = Path(path)
    with _open(p) as f:
        reader, summary, meta, attachments = _validated(p, f)
        run = _decode_meta(meta[META_RUN])
        result = _decode_meta(meta[META_RESULT]) if META_RESULT in meta else None
        channels = _channel_table(summary)
        datas: dict[int, list[bytes]] = defaultdict(list)
        wanted = {c.id for c in summary.channels.values()
                  if c.topic in REQUIRED_TOPICS or c.topic.startswith(TOPIC_INFO)}
        try:
            for _, ch, msg in reader.iter_messages(
                    topics=[summary.channels[i].topic for i in wanted]):
                datas[ch.id].append(msg.data)
        except (McapError, EOFError, ValueError) as e:
            raise QuadrigError(f"{p}: corrupt message data ({e})") from None
    by_topic = {c.topic: c for c in summary.channels.values()}

    def decode(topic: str) -> dict[str, np.ndarray]:
        c = by_topic[topic]
        return _Decoder(summary.schemas[c.schema_id]).decode(datas[c.id])

    st, cmd = decode(TOPIC_STATE), decode(TOPIC_COMMAND)
    if run.get("input_kind", "rotor-speed") == "voltage":
        return _voltage_recording(p, st, cmd, run, result, channels, attachments, summary,
                                  datas)
    try:
        x = np.stack([st[k] for k in ("phi_rad", "theta_rad", "psi_rad", "phi_dot_rad_s",
                                      "theta_dot_rad_s", "psi_dot_rad_s")], axis=-1)
        ref = np.stack([st[k] for k in ("phi_ref_rad", "theta_ref_rad", "psi_ref_rad")],
                       axis=-1)
        rec = Recording(
            path=p, t=st["t_s"], x=x, reference=ref,
            omega=st["omega_rad_s"].reshape(-1, 4), thrust_n=st["thrust_n"].reshape(-1, 4),
            prop_angle_rad=st["prop_angle_rad"].reshape(-1, 4), t_cmd=cmd["t_s"],
            omega_cmd=cmd["omega_cmd_rad_s"].reshape(-1, 4),
            saturated=cmd["saturated"].astype(bool), info={}, run=run, result=result,
            mjcf=attachments[MJCF_ATTACHMENT].data.decode() if MJCF_ATTACHMENT in
            attachments else "", channels=channels, attachments=sorted(attachments))
    except KeyError as e:
        raise QuadrigError(f"{p}: channel {TOPIC_STATE} or {TOPIC_COMMAND} lacks field "
                           f"{e}") from None
    _read_info(rec, summary, datas)
    return rec


def _voltage_recording(p: Path, st: dict[str, np.ndarray], cmd: dict[str, np.ndarray],
                       run: dict[str, Any], result: dict[str, Any] | None,
                       channels: dict[str, tuple[str, int]], attachments: Any, summary: Any,
                       datas: Any) -> Recording:
    """A voltage rig's recording (the layouts of
    :func:`quadrig_mj.recording.record.voltage_layouts`)."""
    from quadrig_mj.recording.record import voltage_layouts

    angles, inputs = tuple(run.get("angle_names", ())), tuple(run.get("input_names", ()))
    if len(angles) != 3 or not inputs:
        raise QuadrigError(f"{p}: a voltage recording's quadrig.run metadata lacks "
                           "angle_names or input_names")
    sl, cl = voltage_layouts(angles, inputs)
    names = [f.name for f in sl.fields]
    n_in = len(inputs)
    try:
        cols = [st[k] for k in names[1:]]
        x = np.stack(cols[:6], axis=-1)
        ref = np.stack(cols[6:9], axis=-1)
        u = np.stack(cols[9:9 + n_in], axis=-1)
        thrust = np.stack(cols[9 + n_in:], axis=-1)
        u_cmd = np.stack([cmd[f.name] for f in cl.fields[1:-1]], axis=-1)
        rec = Recording(
            path=p, t=st["t_s"], x=x, reference=ref, omega=u, thrust_n=thrust,
            prop_angle_rad=np.zeros((len(x), 0)), t_cmd=cmd["t_s"], omega_cmd=u_cmd,
            saturated=cmd["saturated"].astype(bool), info={}, run=run, result=result,
            mjcf=attachments[MJCF_ATTACHMENT].data.decode() if MJCF_ATTACHMENT in
            attachments else "", channels=channels, attachments=sorted(attachments),
            input_kind="voltage", input_names=inputs,
            input_unit=str(run.get("input_unit", "V")),
            angle_names=angles)  # type: ignore[arg-type]
    except KeyError as e:
        raise QuadrigError(f"{p}: channel {TOPIC_STATE} or {TOPIC_COMMAND} lacks field "
                           f"{e}") from None
    _read_info(rec, summary, datas)
    return rec


def _read_info(rec: Recording, summary: Any, datas: Any) -> None:
    """The ``/controller/info*`` channels into ``rec.info`` (rows of ``rec.t_cmd``)."""
    for c in summary.channels.values():
        if not c.topic.startswith(TOPIC_INFO):
            continue
        cols = _Decoder(summary.schemas[c.schema_id]).decode(datas[c.id])
        keys = json.loads(c.metadata.get("keys", "{}"))
        t_info = cols.get("t_s", np.zeros(0))
        idx = np.searchsorted(rec.t_cmd, t_info)
        for key, spec in keys.items():
            v = np.asarray(cols[spec["field"]], dtype=float)
            shape = tuple(spec["shape"])
            full = np.full((len(rec.t_cmd),) + shape, np.nan)
            full[idx] = v.reshape((len(v),) + shape)
            rec.info[key] = full


# ---------------------------------------------------------------------- recovery
@dataclass
class RecoveryReport:
    """What :func:`recover` kept: messages per topic, the last state time, why it stopped."""

    complete: bool
    stopped: str
    messages: dict[str, int]
    last_state_t_s: float | None
    bytes_read: int


def _records(f: Any) -> Iterator[Any]:
    """Records of ``f`` in file order, until the end or the first unreadable record."""
    reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 32)
    yield from reader.records


@_damaged_file_errors
def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], force: bool = False,
            accept: Callable[[RecoveryReport], None] | None = None) -> RecoveryReport:
    """Rewrite the readable part of ``src`` as a complete, indexed MCAP file ``dst``.

    Every record before the first incomplete one is kept: schemas, channels, metadata,
    attachments and the messages of every complete chunk. A file without the
    ``quadrig.result`` metadata (a run that never finished) gets one with status
    ``truncated``. ``dst`` is written to a fresh temporary file next to it and renamed
    at the end (:class:`quadrig_mj.outputs.AtomicOutput`); ``accept(report)`` may raise
    to refuse the result, and then an existing ``dst`` is left as it was.
    """
    src, dst = Path(src), Path(dst)
    check_distinct([("output", dst)], [("recording", src)])
    out = AtomicOutput(dst, force)  # checks dst; an old dst stays until the new one is done
    try:
        report = _recover_into(src, out.file, dst)
        if accept is not None:
            accept(report)
    except BaseException:
        out.discard()
        raise
    out.commit()
    return report


def _recover_into(src: Path, out: Any, dst: Path) -> RecoveryReport:
    with _open(src) as f:
        w = BulkMcapWriter(out, library="quadrig-recover")
        schema_map: dict[int, int] = {}
        chan_map: dict[int, int] = {}
        topics: dict[int, str] = {}
        counts: dict[str, int] = defaultdict(int)
        has_result = False
        last_state: int | None = None
        pending: list[Message] = []
        complete, stopped = False, "end of file"

        def drain() -> None:
            i = 0
            while i < len(pending):
                j = i
                c, n = pending[i].channel_id, len(pending[i].data)
                while j < len(pending) and pending[j].channel_id == c and \
                        len(pending[j].data) == n:
                    j += 1
                group = pending[i:j]
                w.add_messages(chan_map[c], np.array([m.log_time for m in group],
                                                     dtype=np.uint64),
                               b"".join(m.data for m in group), n)
                i = j
            pending.clear()
            w.flush()

        try:
            for r in _records(f):
                if isinstance(r, Schema):
                    if r.id not in schema_map:
                        schema_map[r.id] = w.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel):
                    if r.id not in chan_map:
                        chan_map[r.id] = w.register_channel(
                            r.topic, r.message_encoding, schema_map.get(r.schema_id, 0),
                            r.metadata)
                        topics[r.id] = r.topic
                elif isinstance(r, Message):
                    if r.channel_id not in chan_map:
                        raise McapError(f"message on unknown channel {r.channel_id}")
                    pending.append(r)
                    counts[topics[r.channel_id]] += 1
                    if topics[r.channel_id] == TOPIC_STATE:
                        last_state = r.log_time if last_state is None else max(
                            last_state, r.log_time)
                    if len(pending) >= 50_000:
                        drain()
                elif isinstance(r, Metadata):
                    drain()
                    w.add_metadata(r.name, r.metadata)
                    has_result |= r.name == META_RESULT
                elif isinstance(r, Attachment):
                    drain()
                    w.add_attachment(r.name, r.media_type, r.data, r.log_time, r.create_time)
                elif isinstance(r, Footer):
                    complete = True
        except InvalidMagic:
            if not complete:
                stopped = "bad magic bytes"
        except Exception as e:  # noqa: BLE001 - any unreadable record ends the good part
            stopped = (str(e) if isinstance(e, QuadrigError) else
                       f"{type(e).__name__} {e}".strip())
        bytes_read = f.tell()
        drain()
        if not has_result:
            t_last = None if last_state is None else last_state * 1e-9
            msg = (f"recovered from {src.name}: the file ended early ({stopped}); states "
                   f"up to t = {t_last} s kept")
            res = {"status": "truncated", "message": msg,
                   "n_steps": str(counts.get(TOPIC_COMMAND, 0)),
                   "duration_s": repr(t_last if t_last is not None else 0.0),
                   "metrics": "{}"}
            result_ch = [c for c, t in topics.items() if t == TOPIC_RESULT]
            if result_ch:
                body = {"status": "truncated", "message": msg,
                        "n_steps": counts.get(TOPIC_COMMAND, 0),
                        "duration_s": t_last or 0.0, "metrics": {}}
                w.add_message(chan_map[result_ch[0]], int(last_state or 0),
                              json.dumps(body).encode())
            w.add_metadata(META_RESULT, res)
        w.finish()
    return RecoveryReport(complete=complete, stopped=stopped, messages=dict(counts),
                          last_state_t_s=None if last_state is None else last_state * 1e-9,
                          bytes_read=bytes_read)
