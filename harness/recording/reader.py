"""The MCAP reader: a recording's records and its fixed-layout topics decoded in bulk (docs/design.md §6).

:func:`load_recording` reads the file's records (schemas, channels, metadata and attachments with the
``mcap`` library's record classes) and decodes the fixed-layout topics in bulk: each chunk is
decompressed once, the message offsets come from the chunk's message indexes (what the indexes do not
cover is walked record by record, e.g. the last chunk of a cut-off file), and all messages of a topic
are gathered with one numpy fancy-index per chunk and viewed as the topic's dtype.  A truncated file
yields everything up to its last complete chunk, with ``truncated=True`` and a warning.
"""

from __future__ import annotations

import json
import logging
import mmap
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC

from rcbench.harness.recording import schema as rs

log = logging.getLogger("rcbench.harness.recording.reader")

MCAP_MAGIC = MCAP0_MAGIC                  # the file's first and last 8 bytes
# the mcap library's opcodes, as plain ints (compared once per record in the reader's inner loops)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
_OP_CHUNK, _OP_MESSAGE_INDEX = int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX)
_OP_FOOTER, _OP_ATTACHMENT = int(Opcode.FOOTER), int(Opcode.ATTACHMENT)
_OP_METADATA, _OP_DATA_END = int(Opcode.METADATA), int(Opcode.DATA_END)
_MSG_HEADER = 2 + 4 + 8 + 8            # channel id, sequence, log time, publish time
_REC_HEADER = 9                        # opcode + u64 length

class RecordingError(ValueError):
    """The file is not an MCAP recording this tool can read."""


@dataclass
class Recording:
    path: Path
    truncated: bool
    warnings: list[str]
    topics: dict[str, str]                      # topic -> schema name
    counts: dict[str, int]                      # topic -> messages found
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    arrays: dict[str, np.ndarray]               # fixed-layout topics (or wire prefixes), structured arrays
    json: dict[str, list[dict]]                 # JSON topics, decoded
    _columns: dict = field(default_factory=dict, repr=False)

    def column(self, topic: str, name: str) -> np.ndarray:
        """One field of a topic as a contiguous array (cached: searchsorted on a strided field copies)."""
        key = (topic, name)
        if key not in self._columns:
            self._columns[key] = np.ascontiguousarray(self.array(topic)[name])
        return self._columns[key]

    def array(self, topic: str) -> np.ndarray:
        """The topic's structured array (empty, with the right dtype, if the file has none)."""
        if topic in self.arrays:
            return self.arrays[topic]
        t = rs.TOPIC_BY_NAME.get(topic)
        layout = t.layout or t.prefix if t else None
        return np.zeros(0, layout.numpy_dtype()) if layout else np.zeros(0)

    @property
    def suite_toml(self) -> tuple[str, str] | None:
        """The suite TOML the run attached, and where it came from (for error messages); None if absent."""
        raw = self.attachments.get(rs.SUITE_ATTACHMENT)
        return None if raw is None else (raw.decode(), f"{self.path}:{rs.SUITE_ATTACHMENT}")

    @property
    def emulated(self) -> bool:
        """True if emulator telemetry was recorded (a bench without it is real hardware)."""
        return any(t.startswith("/emulator/") and n for t, n in self.counts.items())

    def trial_records(self) -> list[dict]:
        return self.json.get("/trial", [])


# --- reading -----------------------------------------------------------------------------------------

class _Channels:
    def __init__(self) -> None:
        self.schemas: dict[int, tuple[str, str]] = {}      # id -> (name, encoding)
        self.channels: dict[int, tuple[str, int, str]] = {}  # id -> (topic, schema id, msg encoding)

    def add_record(self, op: int, body: bytes) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        stream = ReadDataStream(BytesIO(body))
        if op == _OP_SCHEMA:
            s = Schema.read(stream)
            self.schemas[s.id] = (s.name, s.encoding)
        elif op == _OP_CHANNEL:
            c = Channel.read(stream)
            self.channels[c.id] = (c.topic, c.schema_id, c.message_encoding)


class _Collector:
    """Accumulates the decoded messages of each wanted topic, chunk by chunk."""

    def __init__(self, channels: _Channels, wanted: set[str] | None) -> None:
        self.ch = channels
        self.wanted = wanted
        self.fixed: dict[str, list[np.ndarray]] = {}
        self.blobs: dict[str, list[bytes]] = {}
        self.counts: dict[str, int] = {}
        self.bad_sizes: dict[str, int] = {}

    def take(self, buf: np.ndarray, raw: bytes | memoryview, cid: int, offs: np.ndarray, lens: np.ndarray) -> None:
        meta = self.ch.channels.get(cid)
        if meta is None:
            return
        topic = meta[0]
        self.counts[topic] = self.counts.get(topic, 0) + len(offs)
        if self.wanted is not None and topic not in self.wanted:
            return
        t = rs.TOPIC_BY_NAME.get(topic)
        layout = (t.layout or t.prefix) if t else None
        if layout is not None:
            size = layout.size
            ok = lens >= _MSG_HEADER + size if t.prefix is not None else lens == _MSG_HEADER + size
            if not ok.all():
                self.bad_sizes[topic] = self.bad_sizes.get(topic, 0) + int((~ok).sum())
                offs = offs[ok]
            start = offs + (_REC_HEADER + _MSG_HEADER)
            rows = buf[start[:, None] + np.arange(size)]
            self.fixed.setdefault(topic, []).append(rows.reshape(-1).view(layout.numpy_dtype()))
        elif t is not None and t.message_encoding == "json":
            lst = self.blobs.setdefault(topic, [])
            for o, n in zip(offs.tolist(), lens.tolist()):
                lst.append(bytes(raw[o + _REC_HEADER + _MSG_HEADER:o + _REC_HEADER + n]))


def _u64_at(buf: np.ndarray, offs: np.ndarray) -> np.ndarray:
    return buf[offs[:, None] + np.arange(8)].reshape(-1).view("<u8").astype(np.int64)


def _walk(raw, start: int, end: int, channels: _Channels, per_channel: dict[int, list[tuple[int, int]]]) -> None:
    """Walk records in raw[start:end] one by one (for what no message index covers)."""
    pos = start
    while pos + _REC_HEADER <= end:
        op = raw[pos]
        (n,) = struct.unpack_from("<Q", raw, pos + 1)
        if pos + _REC_HEADER + n > end:
            break
        if op == _OP_MESSAGE:
            (cid,) = struct.unpack_from("<H", raw, pos + _REC_HEADER)
            per_channel.setdefault(cid, []).append((pos, n))
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            channels.add_record(op, bytes(raw[pos + _REC_HEADER:pos + _REC_HEADER + n]))
        pos += _REC_HEADER + n


def _process_chunk(records: bytes, index: dict[int, np.ndarray], channels: _Channels, out: _Collector) -> None:
    buf = np.frombuffer(records, np.uint8)
    size = len(records)
    offs_all = [o for o in index.values() if len(o)]
    per_channel: dict[int, list[tuple[int, int]]] = {}
    if offs_all:
        offs = np.sort(np.concatenate(offs_all))          # sort + mask: numpy's hash-based unique is 10x slower
        offs = offs[np.concatenate(([True], offs[1:] != offs[:-1]))]
        offs = offs[(offs >= 0) & (offs + _REC_HEADER <= size)]
        lens = _u64_at(buf, offs + 1)
        ends = offs + _REC_HEADER + lens
        gap_from = np.concatenate(([0], ends))
        gap_to = np.concatenate((offs, [size]))
        for a, b in zip(gap_from[gap_from < gap_to].tolist(), gap_to[gap_from < gap_to].tolist()):
            _walk(records, a, b, channels, per_channel)
        cids = buf[offs[:, None] + np.array([_REC_HEADER, _REC_HEADER + 1])].reshape(-1).view("<u2")
        order = np.argsort(cids, kind="stable")
        cids_s, offs_s, lens_s = cids[order], offs[order], lens[order]
        bounds = np.flatnonzero(np.diff(cids_s)) + 1
        for grp_c, grp_o, grp_l in zip(np.split(cids_s, bounds), np.split(offs_s, bounds), np.split(lens_s, bounds)):
            if len(grp_c):
                out.take(buf, records, int(grp_c[0]), grp_o, grp_l)
    else:
        _walk(records, 0, size, channels, per_channel)
    for cid, items in per_channel.items():
        arr = np.array(items, dtype=np.int64).reshape(-1, 2)
        out.take(buf, records, cid, arr[:, 0], arr[:, 1])


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # type: ignore

        return lz4.frame.decompress(data)
    raise RecordingError(f"unsupported chunk compression {compression!r}")


def load_recording(path: str | Path, topics: tuple[str, ...] | None = None, log_warnings: bool = True) -> Recording:
    """Read an rcbench MCAP file; ``topics``: the topics to decode (None = every known one; the others
    are only counted).  The warnings (a truncated file, skipped messages) are in ``Recording.warnings``
    and, unless ``log_warnings`` is False (a caller polling a file still being written), logged too."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording {'is not a file' if p.exists() else 'not found'}: {p}")
    with open(p, "rb") as f:
        if p.stat().st_size < len(MCAP_MAGIC) or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{p}: not an MCAP file (no MCAP magic at the start)")
        raw = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    channels = _Channels()
    out = _Collector(channels, None if topics is None else set(topics))
    try:
        scan = _scan(raw, channels, out)
    finally:
        try:
            raw.close()
        except BufferError:      # a numpy view still alive; the mapping goes with it
            pass
    warnings = scan.warnings
    if not scan.complete:
        warnings.append(f"{p}: recording is truncated (no MCAP footer); read up to byte {scan.end} of {scan.size}")
    for topic, bad in out.bad_sizes.items():
        warnings.append(f"{topic}: {bad} messages of unexpected size skipped")
    arrays = _time_ordered_arrays(out)
    decoded_json = _decoded_json(out, warnings)
    names = {cid: channels.schemas.get(sid, ("", ""))[0] for cid, (_, sid, _) in channels.channels.items()}
    topics_map = {topic: names[cid] for cid, (topic, _, _) in channels.channels.items()}
    counts = {t: out.counts.get(t, 0) for t in topics_map}
    for w in warnings if log_warnings else ():
        log.warning(w)
    return Recording(p, not scan.complete, warnings, topics_map, counts, scan.metadata, scan.attachments, arrays,
                     decoded_json)


@dataclass
class _Scan:
    """What one pass over the file's records found besides the messages (those go to the collector)."""

    size: int
    end: int = 0                                   # the byte the pass stopped at
    complete: bool = False                         # the footer was reached
    warnings: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


def _scan(raw: mmap.mmap, channels: _Channels, out: _Collector) -> _Scan:
    """One pass over the records: each chunk decompressed once and handed to the collector with its
    message indexes; schemas, channels, metadata and attachments kept; messages outside chunks gathered."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Metadata

    scan = _Scan(size=len(raw))
    pos = len(MCAP_MAGIC)
    chunk: tuple[bytes, dict[int, np.ndarray]] | None = None
    top_level_msgs: dict[int, list[tuple[int, int]]] = {}
    in_summary = False
    while pos + _REC_HEADER <= scan.size:
        op = raw[pos]
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        body_at = pos + _REC_HEADER
        if body_at + length > scan.size:
            break
        if op != _OP_MESSAGE_INDEX and chunk is not None:       # a chunk's indexes follow it
            _process_chunk(chunk[0], chunk[1], channels, out)
            chunk = None
        if op == _OP_CHUNK:
            try:
                chunk = (_chunk_records(memoryview(raw)[body_at:body_at + length]), {})
            except Exception as exc:   # a corrupt chunk: keep the rest of the file
                scan.warnings.append(f"chunk at byte {pos} unreadable: {exc}")
        elif op == _OP_MESSAGE_INDEX:
            if chunk is not None:
                (cid,) = struct.unpack_from("<H", raw, body_at)
                (blen,) = struct.unpack_from("<I", raw, body_at + 2)
                pairs = np.frombuffer(raw, "<u8", count=blen // 8, offset=body_at + 6).reshape(-1, 2)
                chunk[1][cid] = pairs[:, 1].astype(np.int64)
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            channels.add_record(op, raw[body_at:body_at + length])
        elif op == _OP_MESSAGE and not in_summary:
            (cid,) = struct.unpack_from("<H", raw, body_at)
            top_level_msgs.setdefault(cid, []).append((pos, length))
        elif op == _OP_METADATA:
            m = Metadata.read(ReadDataStream(BytesIO(raw[body_at:body_at + length])))
            scan.metadata[m.name] = dict(m.metadata)
        elif op == _OP_ATTACHMENT:
            a = Attachment.read(ReadDataStream(BytesIO(raw[body_at:body_at + length])))
            scan.attachments[a.name] = bytes(a.data)
        elif op == _OP_DATA_END:
            in_summary = True
        elif op == _OP_FOOTER:
            scan.complete = True
            break
        pos = body_at + length
    scan.end = pos
    if chunk is not None:
        _process_chunk(chunk[0], chunk[1], channels, out)
    if top_level_msgs:
        buf = np.frombuffer(raw, np.uint8)
        for cid, items in top_level_msgs.items():
            arr = np.array(items, dtype=np.int64)
            out.take(buf, raw, cid, arr[:, 0], arr[:, 1])
        del buf
    return scan


def _chunk_records(c: memoryview) -> bytes:
    """A chunk record's body -> its records, decompressed."""
    try:
        (usize,) = struct.unpack_from("<Q", c, 16)
        (clen,) = struct.unpack_from("<I", c, 28)
        comp = bytes(c[32:32 + clen]).decode()
        (rlen,) = struct.unpack_from("<Q", c, 32 + clen)
        data = bytes(c[40 + clen:40 + clen + rlen])
    finally:
        c.release()
    return _decompress(comp, data, usize)


def _time_ordered_arrays(out: _Collector) -> dict[str, np.ndarray]:
    """Each fixed-layout topic as one array, in stamp order (chunks may interleave)."""
    arrays = {}
    for topic, parts in out.fixed.items():
        a = np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        if "t_ns" in a.dtype.names and len(a) > 1 and not np.all(np.diff(a["t_ns"]) >= 0):
            a = a[np.argsort(a["t_ns"], kind="stable")]
        arrays[topic] = a
    return arrays


def _decoded_json(out: _Collector, warnings: list[str]) -> dict[str, list[dict]]:
    decoded: dict[str, list[dict]] = {}
    for topic, blobs in out.blobs.items():
        items = []
        for b in blobs:
            try:
                items.append(json.loads(b))
            except ValueError:
                warnings.append(f"{topic}: undecodable JSON message skipped")
        decoded[topic] = items
    return decoded
