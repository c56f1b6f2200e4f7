"""Offline analysis of an rcbench MCAP recording: metrics and verdicts from the file alone (SPEC 7).

:func:`load_recording` reads the file's records (schemas, channels, metadata and attachments with the
``mcap`` library's record classes) and decodes the fixed-layout topics in bulk: each chunk is
decompressed once, the message offsets come from the chunk's message indexes (what the indexes do not
cover is walked record by record, e.g. the last chunk of a cut-off file), and all messages of a topic
are gathered with one numpy fancy-index per chunk and viewed as the topic's dtype.  A truncated file
yields everything up to its last complete chunk, with ``truncated=True`` and a warning.

:func:`analyze` segments the recording by its ``/trial`` records and judges every trial against the
limits of the suite TOML attached to the file (so the verdicts need nothing but the file); each
measured signal is compared with the design model (``simulate_scheme``) of that suite.
"""

from __future__ import annotations

import json
import logging
import mmap
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.harness import recording_schema as rs
from rcbench.harness.suite import CRITERIA, Limit, Suite, SuiteError, TrialSpec, parse_suite

log = logging.getLogger("rcbench.harness.analysis")

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07
_OP_FOOTER, _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = 0x02, 0x09, 0x0C, 0x0F
_MSG_HEADER = 2 + 4 + 8 + 8            # channel id, sequence, log time, publish time
_REC_HEADER = 9                        # opcode + u64 length

#: Topics decoded by default (what :func:`analyze` needs); every other topic is only counted.
ANALYSIS_TOPICS = ("/control/cycle", "/control/timing", "/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx",
                   "/wire/can/rx", "/emulator/iiwa/wire_rx", "/emulator/crane/wire_rx", "/plant/truth",
                   "/plant/contact_force",   # 1 kHz from another process: evidence of machine-wide stalls
                   "/trial", "/events")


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
    def suite(self) -> Suite | None:
        raw = self.attachments.get(rs.SUITE_ATTACHMENT)
        return None if raw is None else parse_suite(raw.decode(), f"{self.path}:{rs.SUITE_ATTACHMENT}")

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
        offs = np.unique(np.concatenate(offs_all))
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


def load_recording(path: str | Path, topics: tuple[str, ...] | None = ANALYSIS_TOPICS) -> Recording:
    """Read an rcbench MCAP file; ``topics``: the topics to decode (None = all known ones)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Metadata

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording {'is not a file' if p.exists() else 'not found'}: {p}")
    warnings: list[str] = []
    channels = _Channels()
    out = _Collector(channels, None if topics is None else set(topics))
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    complete = False
    with open(p, "rb") as f:
        if p.stat().st_size < len(MCAP_MAGIC) or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{p}: not an MCAP file (no MCAP magic at the start)")
        raw = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        n = len(raw)
        pos = len(MCAP_MAGIC)
        chunk: tuple[bytes, dict[int, np.ndarray]] | None = None
        top_level_msgs: dict[int, list[tuple[int, int]]] = {}
        in_summary = False
        while pos + _REC_HEADER <= n:
            op = raw[pos]
            (length,) = struct.unpack_from("<Q", raw, pos + 1)
            body_at = pos + _REC_HEADER
            if body_at + length > n:
                break
            if op != _OP_MESSAGE_INDEX and chunk is not None:
                _process_chunk(chunk[0], chunk[1], channels, out)
                chunk = None
            if op == _OP_CHUNK:
                c = memoryview(raw)[body_at:body_at + length]
                (usize,) = struct.unpack_from("<Q", c, 16)
                (clen,) = struct.unpack_from("<I", c, 28)
                comp = bytes(c[32:32 + clen]).decode()
                (rlen,) = struct.unpack_from("<Q", c, 32 + clen)
                data = bytes(c[40 + clen:40 + clen + rlen])
                c.release()
                try:
                    chunk = (_decompress(comp, data, usize), {})
                except Exception as exc:   # a corrupt chunk: keep the rest of the file
                    warnings.append(f"chunk at byte {pos} unreadable: {exc}")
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
                metadata[m.name] = dict(m.metadata)
            elif op == _OP_ATTACHMENT:
                a = Attachment.read(ReadDataStream(BytesIO(raw[body_at:body_at + length])))
                attachments[a.name] = bytes(a.data)
            elif op == _OP_DATA_END:
                in_summary = True
            elif op == _OP_FOOTER:
                complete = True
                break
            pos = body_at + length
        if chunk is not None:
            _process_chunk(chunk[0], chunk[1], channels, out)
        if top_level_msgs:
            buf = np.frombuffer(raw, np.uint8)
            for cid, items in top_level_msgs.items():
                arr = np.array(items, dtype=np.int64)
                out.take(buf, raw, cid, arr[:, 0], arr[:, 1])
            del buf
    finally:
        try:
            raw.close()
        except BufferError:      # a numpy view still alive; the mapping goes with it
            pass
    if not complete:
        warnings.append(f"{p}: recording is truncated (no MCAP footer); read up to byte {pos} of {n}")
    for topic, bad in out.bad_sizes.items():
        warnings.append(f"{topic}: {bad} messages of unexpected size skipped")
    arrays = {}
    for topic, parts in out.fixed.items():
        a = np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
        if "t_ns" in a.dtype.names and len(a) > 1 and not np.all(np.diff(a["t_ns"]) >= 0):
            a = a[np.argsort(a["t_ns"], kind="stable")]
        arrays[topic] = a
    decoded_json: dict[str, list[dict]] = {}
    for topic, blobs in out.blobs.items():
        items = []
        for b in blobs:
            try:
                items.append(json.loads(b))
            except ValueError:
                warnings.append(f"{topic}: undecodable JSON message skipped")
        decoded_json[topic] = items
    names = {cid: channels.schemas.get(sid, ("", ""))[0] for cid, (_, sid, _) in channels.channels.items()}
    topics_map = {topic: names[cid] for cid, (topic, _, _) in channels.channels.items()}
    counts = {t: out.counts.get(t, 0) for t in topics_map}
    for w in warnings:
        log.warning(w)
    return Recording(p, not complete, warnings, topics_map, counts, metadata, attachments, arrays, decoded_json)


# --- results -----------------------------------------------------------------------------------------

@dataclass
class CriterionResult:
    name: str
    measured: float | None          # None: not measurable from this recording
    limit: float | tuple[float, float]
    comparator: str                 # "<=", ">=", "in"
    unit: str
    passed: bool | None             # None: not measured (real hardware without emulator telemetry)
    source: str
    note: str = ""

    def verdict_text(self) -> str:
        lim = f"[{self.limit[0]:g}, {self.limit[1]:g}]" if isinstance(self.limit, tuple) else f"{self.limit:g}"
        m = "n/a" if self.measured is None else f"{self.measured:.4g}"
        state = "PASS" if self.passed else "n/a" if self.passed is None else "FAIL"
        return f"{state} {self.name}: measured {m} {self.unit}, limit {self.comparator} {lim} {self.unit}"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "measured": self.measured, "limit": self.limit, "comparator": self.comparator,
                "unit": self.unit, "passed": self.passed, "source": self.source, "note": self.note}


@dataclass
class TrialResult:
    name: str
    spec: TrialSpec | None
    criteria: list[CriterionResult]
    stop_reason: str | None
    complete: bool                  # the recording holds the trial's end record
    t_start_ns: int = 0
    t_end_ns: int = 0
    signals: dict[str, np.ndarray] = field(default_factory=dict, repr=False)   # measured, for plots
    model: dict[str, np.ndarray] = field(default_factory=dict, repr=False)     # design model, for plots
    notes: list[str] = field(default_factory=list)
    superseded: str | None = None   # why a later attempt of the same trial replaces this one

    @property
    def passed(self) -> bool:
        return self.complete and self.stop_reason is None and all(c.passed is not False for c in self.criteria)

    def failures(self) -> list[CriterionResult]:
        return [c for c in self.criteria if c.passed is False]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "passed": self.passed, "complete": self.complete,
                "stop_reason": self.stop_reason, "duration_s": (self.t_end_ns - self.t_start_ns) / 1e9,
                "notes": self.notes, "criteria": [c.to_dict() for c in self.criteria]}


@dataclass
class SuiteResult:
    suite_name: str
    trials: list[TrialResult]
    truncated: bool
    warnings: list[str]
    timing: dict[str, dict[str, float]]      # overall statistics (ms): name -> {p50, p99, max, n}

    @property
    def passed(self) -> bool:
        """Every trial's final attempt passes (an attempt superseded after a platform stall does not count)."""
        judged = [t for t in self.trials if not t.superseded]
        return bool(judged) and all(t.passed for t in judged) and not self.truncated

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite_name, "passed": self.passed, "truncated": self.truncated,
                "warnings": self.warnings, "timing": self.timing, "trials": [t.to_dict() for t in self.trials]}


# --- metric helpers ----------------------------------------------------------------------------------

def match_latency_ns(tx_t: np.ndarray, tx_digest: np.ndarray, rx_t: np.ndarray, rx_digest: np.ndarray,
                     window_ns: int) -> np.ndarray:
    """For each send, the delay to the first receive of the same digest at or after it (ns); -1 if none
    within ``window_ns``.  Vectorised: one lexsort over both logs by (digest, time)."""
    if len(tx_t) == 0:
        return np.zeros(0, np.int64)
    if len(rx_t) == 0:
        return np.full(len(tx_t), -1, np.int64)
    dig = np.concatenate((tx_digest.astype(np.uint64), rx_digest.astype(np.uint64)))
    t = np.concatenate((tx_t.astype(np.int64), rx_t.astype(np.int64)))
    is_rx = np.concatenate((np.zeros(len(tx_t), bool), np.ones(len(rx_t), bool)))
    # at equal times a receive sorts after its send (is_rx as the last key)
    order = np.lexsort((is_rx, t, dig))
    d_s, t_s, rx_s = dig[order], t[order], is_rx[order]
    n = len(order)
    pos = np.where(rx_s, np.arange(n), n)
    nxt = np.minimum.accumulate(pos[::-1])[::-1]       # index of the next receive at or after each row
    valid = nxt < n
    nxt_c = np.where(valid, nxt, 0)
    same = valid & (d_s[nxt_c] == d_s)
    lat = np.where(same, t_s[nxt_c] - t_s, -1)
    lat = np.where((lat >= 0) & (lat <= window_ns), lat, -1)
    out = np.empty(len(tx_t), np.int64)
    tx_rows = ~rx_s
    out[order[tx_rows]] = lat[tx_rows]
    return out


def _p99(x: np.ndarray) -> float | None:
    return float(np.percentile(x, 99)) if len(x) else None


def platform_stalls(tim: np.ndarray) -> dict[str, float]:
    """Cycles the platform stalled (woken late past a deadline, or preempted mid-cycle) and the longest
    stall (ms): the late wake-up, or the wall time the thread spent not running."""
    if len(tim) == 0:
        return {"cycles": 0, "max_ms": 0.0}
    flags = tim["overrun"] & (rs.OVERRUN_LATE_WAKE | rs.OVERRUN_PREEMPTED)
    hit = flags != 0
    if not np.any(hit):
        return {"cycles": 0, "max_ms": 0.0}
    late = (tim["wake_ns"] - tim["scheduled_ns"]).astype(np.float64)
    off_cpu = (tim["compute_ns"] - tim["cpu_ns"]).astype(np.float64)
    return {"cycles": int(np.count_nonzero(hit)), "max_ms": float(np.max(np.maximum(late, off_cpu)[hit]) / 1e6)}


def _stalled_elsewhere(starts_ns: np.ndarray, ends_ns: np.ndarray, other_t_ns: np.ndarray,
                       gap_ns: int = 3_000_000) -> int:
    """How many of the windows [start, end] overlap a gap > ``gap_ns`` in another process's 1 kHz stream
    (the plant's contact force): when two independent processes stall together, the machine stalled,
    not the control loop's own work.  Where the VM charges stolen time to the thread, this is the only
    evidence; on real hardware there is no such stream and every long cycle counts."""
    if len(starts_ns) == 0 or len(other_t_ns) < 2:
        return 0
    j = np.clip(np.searchsorted(other_t_ns, ends_ns, "left"), 1, len(other_t_ns) - 1)
    gap_start, gap_end = other_t_ns[j - 1], other_t_ns[j]
    return int(np.count_nonzero((gap_end - gap_start > gap_ns) & (gap_start < ends_ns) & (gap_end > starts_ns)))


def _runs_at_least(flag: np.ndarray, t_ns: np.ndarray, min_duration_ns: float) -> int:
    """Number of runs of True lasting at least ``min_duration_ns`` (first to last sample of the run)."""
    if len(flag) == 0:
        return 0
    f = np.concatenate([[0], flag.astype(np.int8), [0]])
    starts = np.flatnonzero(np.diff(f) == 1)
    ends = np.flatnonzero(np.diff(f) == -1) - 1
    return int(np.count_nonzero(t_ns[ends] - t_ns[starts] >= min_duration_ns))


def _edges(flag: np.ndarray) -> int:
    """Number of False -> True transitions (a flag already set at the start counts as one)."""
    if len(flag) == 0:
        return 0
    f = flag.astype(np.int8)
    return int(f[0] + np.count_nonzero(np.diff(f) == 1))


def _window(t: np.ndarray, a: int, b: int) -> slice:
    return slice(int(np.searchsorted(t, a, "left")), int(np.searchsorted(t, b, "right")))


def _stats_ms(x_ns: np.ndarray) -> dict[str, float]:
    if len(x_ns) == 0:
        return {"n": 0}
    x = x_ns / 1e6
    return {"n": int(len(x)), "p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x))}


# --- analysis ----------------------------------------------------------------------------------------

@dataclass
class _Derived:
    """Whole-file derived series, computed once and sliced per trial."""

    udp_tx_t: np.ndarray
    udp_lat: np.ndarray
    can_tx_t: np.ndarray
    can_lat: np.ndarray
    f2c_lat: np.ndarray              # per CAN send, from the producing cycle's wake; -1 if unmatched
    have_udp_rx: bool
    have_can_rx: bool


def _derive(rec: Recording, window_ns: int) -> _Derived:
    udp_tx, can_tx = rec.array("/wire/udp/tx"), rec.array("/wire/can/tx")
    iiwa_rx, crane_rx = rec.array("/emulator/iiwa/wire_rx"), rec.array("/emulator/crane/wire_rx")
    udp_lat = match_latency_ns(udp_tx["t_ns"], udp_tx["digest"], iiwa_rx["t_ns"], iiwa_rx["digest"], window_ns)
    can_lat = match_latency_ns(can_tx["t_ns"], can_tx["digest"], crane_rx["t_ns"], crane_rx["digest"], window_ns)
    f2c = np.full(len(can_tx), -1, np.int64)
    tim = rec.array("/control/timing")
    if len(tim) and len(can_tx):
        # A command belongs to the cycle whose work window [wake, wake + compute] holds its send time;
        # frames sent outside any cycle (connecting, the safe stop) have no force behind them.
        wake = tim["wake_ns"]
        idx = np.searchsorted(wake, can_tx["t_ns"], "right") - 1
        inside = idx >= 0
        inside[inside] &= can_tx["t_ns"][inside] <= wake[idx[inside]] + tim["compute_ns"][idx[inside]]
        ok = inside & (can_lat >= 0)
        rx_t = can_tx["t_ns"] + can_lat
        f2c[ok] = rx_t[ok] - wake[idx[ok]]
    return _Derived(rec.column("/wire/udp/tx", "t_ns"), udp_lat, rec.column("/wire/can/tx", "t_ns"), can_lat, f2c,
                    len(iiwa_rx) > 0, len(crane_rx) > 0)


def _segments(rec: Recording) -> list[dict]:
    """Trial segments from the /trial records: name, spec, start/end ns, outcome, complete."""
    segs: list[dict] = []
    open_seg: dict | None = None
    for r in sorted(rec.trial_records(), key=lambda r: r.get("t_ns", 0)):
        if r.get("kind") == "start":
            if open_seg is not None:
                open_seg["complete"] = False
                segs.append(open_seg)
            open_seg = {"name": str(r.get("trial")), "start": int(r["t_ns"]), "end": None,
                        "outcome": {}, "complete": False}
        elif r.get("kind") == "end" and open_seg is not None and str(r.get("trial")) == open_seg["name"]:
            open_seg.update(end=int(r["t_ns"]), outcome=r.get("outcome") or {}, complete=True)
            segs.append(open_seg)
            open_seg = None
    if open_seg is not None:
        segs.append(open_seg)
    cyc_t = rec.array("/control/cycle")["t_ns"]
    last_t = int(cyc_t[-1]) if len(cyc_t) else 0
    for s in segs:
        if s["end"] is None:
            s["end"] = max(last_t, s["start"])
    return segs


_model_cache: dict[tuple, Any] = {}


def _model(suite: Suite, spec: TrialSpec):
    from rcbench.controllers.simulation import simulate_scheme

    key = (suite.scheme, spec.trapezoid, suite.period_s)
    if key not in _model_cache:
        _model_cache[key] = simulate_scheme(suite.scheme, spec.trapezoid, dt_s=suite.period_s)
    return _model_cache[key]


def _criterion(name: str, measured: float | None, limit: Limit, note: str = "",
               not_measured_ok: bool = False) -> CriterionResult:
    unit = CRITERIA[name][0]
    lim: float | tuple[float, float]
    if limit.min is not None and limit.max is not None:
        lim = (limit.min, limit.max)
    else:
        lim = limit.max if limit.max is not None else limit.min
    if measured is None:
        passed = None if not_measured_ok else False
        note = note or "not measured: the recording has no data for it"
    else:
        passed = limit.check(measured)
    return CriterionResult(name, measured, lim, limit.comparator, unit, passed, limit.source, note)


def _analyze_trial(rec: Recording, suite: Suite, spec: TrialSpec, seg: dict, d: _Derived) -> TrialResult:
    a, b = seg["start"], seg["end"]
    cyc_all = rec.array("/control/cycle")
    cyc = cyc_all[_window(rec.column("/control/cycle", "t_ns"), a, b)]
    tim_all = rec.array("/control/timing")
    tim = tim_all[_window(rec.column("/control/timing", "wake_ns"), a, b)]
    trap = spec.trapezoid
    model = _model(suite, spec)
    notes: list[str] = []
    measured: dict[str, tuple[float | None, str]] = {}
    tt = cyc["trial_time_s"]
    if len(cyc) == 0:
        notes.append("no control cycles recorded in this trial")
    m_vxr = np.interp(tt, model.t_s, model.v_xr_mps)
    m_f = np.interp(tt, model.t_s, model.force_N)
    lo, hi = trap.motion_window()
    motion = (tt >= lo) & (tt <= hi)
    measured["velocity_error_rms_mps"] = (
        float(np.sqrt(np.mean((cyc["v_xr_mps"][motion] - m_vxr[motion]) ** 2))) if motion.any() else None, "")
    measured["peak_force_N"] = (float(np.max(cyc["force_N"])) if len(cyc) else None, "")
    measured["force_error_rms_N"] = (float(np.sqrt(np.mean((cyc["force_N"] - m_f) ** 2))) if len(cyc) else None, "")
    gap = cyc["x_r_m"] - cyc["x_c_m"]
    if len(cyc):
        rest = tt < trap.rest_s
        base = float(np.mean(gap[rest])) if rest.any() else float(gap[0])
        tail = tt >= tt[-1] - 0.2
        measured["final_gap_m"] = (abs(float(np.mean(gap[tail])) - base), "relative to the gap at rest")
    else:
        measured["final_gap_m"] = (None, "")
    # residual sway: the plant's truth if recorded, else from the gap (payload in contact with the flange)
    win_ns = int(suite.analysis.sway_window_s * 1e9)
    truth_all = rec.array("/plant/truth")
    truth = truth_all[_window(rec.column("/plant/truth", "t_ns"), b - win_ns, b)] if len(truth_all) else truth_all
    if len(truth) >= 3:
        sway, ts, how = truth["sway_rad"], truth["t_ns"], "from /plant/truth sway angle"
    elif len(cyc) >= 3:
        sel = cyc["t_ns"] >= b - win_ns
        sway = np.arcsin(np.clip(gap[sel] / suite.environment.rope_m, -1, 1))
        ts, how = cyc["t_ns"][sel], "estimated from x_r - x_c (no plant truth)"
    else:
        sway, ts, how = np.zeros(0), np.zeros(0), ""
    if len(sway) >= 3:
        x = (ts - ts[0]) / 1e9
        coef = np.polyfit(x, sway, 1)
        measured["residual_sway_deg"] = (float(np.degrees(np.max(np.abs(sway - np.polyval(coef, x))))), how)
    else:
        measured["residual_sway_deg"] = (None, "")
    watchdog = (cyc["crane_faults"] & rs.CRANE_FAULT_BITS["watchdog"]) != 0
    measured["watchdog_trips"] = (float(_edges(watchdog)) if len(cyc) else None, "")
    an = suite.analysis
    need_contact = ((cyc["v_xd_mps"] > an.contact_speed_fraction * trap.v_peak_mps)
                    & (m_f > an.contact_gate_factor * an.contact_threshold_N))
    lost = need_contact & (cyc["force_N"] < an.contact_threshold_N)
    measured["contact_losses"] = (float(_runs_at_least(lost, cyc["t_ns"], an.contact_min_duration_s * 1e9))
                                  if len(cyc) else None, "")
    stalls = platform_stalls(tim)
    compute = (tim["overrun"] & rs.OVERRUN_COMPUTE) != 0 if len(tim) else np.zeros(0, bool)
    shared = _stalled_elsewhere(tim["wake_ns"][compute], tim["wake_ns"][compute] + tim["compute_ns"][compute],
                                rec.column("/plant/contact_force", "t_ns") if rec.counts.get("/plant/contact_force")
                                else np.zeros(0, np.int64))
    note = []
    if stalls["cycles"]:
        note.append(f"platform stalls (not counted): {stalls['cycles']} cycle(s), longest {stalls['max_ms']:.1f} ms")
    if shared:
        note.append(f"{shared} long cycle(s) not counted: the plant process stalled at the same time (VM stall)")
    measured["loop_overruns"] = (float(np.count_nonzero(compute) - shared) if len(tim) else None, "; ".join(note))
    wake_err = (tim["wake_ns"] - tim["scheduled_ns"]).astype(np.float64)
    p = _p99(wake_err)
    measured["wake_error_p99_ms"] = (None if p is None else p / 1e6, "")
    sl = _window(d.udp_tx_t, a, b)
    lat = d.udp_lat[sl]
    ok = lat[lat >= 0]
    p = _p99(ok.astype(np.float64))
    measured["udp_latency_p99_ms"] = (None if p is None else p / 1e6,
                                      f"{len(ok)} of {len(lat)} commands matched" if len(lat) else "")
    sl = _window(d.can_tx_t, a, b)
    lat = d.can_lat[sl]
    ok = lat[lat >= 0]
    p = _p99(ok.astype(np.float64))
    measured["can_latency_p99_ms"] = (None if p is None else p / 1e6,
                                      f"{len(ok)} of {len(lat)} frames matched" if len(lat) else "")
    f2c = d.f2c_lat[sl]
    f2c = f2c[f2c >= 0]
    p = _p99(f2c.astype(np.float64))
    measured["force_to_crane_p99_ms"] = (None if p is None else p / 1e6, "")
    rx_all_t = rec.column("/wire/udp/rx", "t_ns")
    rx_t = rx_all_t[_window(rx_all_t, a, b)]
    if len(rx_t) >= 3:
        ia = np.diff(rx_t).astype(np.float64)
        measured["state_jitter_p99_ms"] = (float(np.percentile(np.abs(ia - np.median(ia)), 99)) / 1e6,
                                           f"median inter-arrival {np.median(ia) / 1e6:.2f} ms")
    else:
        measured["state_jitter_p99_ms"] = (None, "")
    stop = seg["outcome"].get("stop_reason") if seg["outcome"] else None
    sup_codes = cyc["supervisor"][cyc["supervisor"] != 0]
    if stop is None and len(sup_codes):
        stop = f"supervisor code {int(sup_codes[0])} in /control/cycle"
    measured["supervisor_stops"] = (1.0 if stop else 0.0, stop or "")
    hardware_only_gaps = {"udp_latency_p99_ms", "can_latency_p99_ms", "force_to_crane_p99_ms"}
    criteria = []
    for name in (n for n in CRITERIA if n in spec.criteria):
        limit = spec.criteria[name]
        value, note = measured[name]
        criteria.append(_criterion(name, value, limit, note,
                                   not_measured_ok=name in hardware_only_gaps and not rec.emulated))
    if not seg["complete"]:
        notes.append("the recording ends before this trial's end record")
    signals = {k: cyc[k].astype(np.float64) for k in ("trial_time_s", "v_xd_mps", "v_xr_mps", "force_N",
                                                          "v_ac_mps", "v_c_mps", "x_r_m", "x_c_m")}
    model_sig = {"t_s": model.t_s, "v_xd_mps": model.v_xd_mps, "v_xr_mps": model.v_xr_mps,
                 "force_N": model.force_N, "v_ac_mps": model.v_ac_mps, "v_c_mps": model.v_c_mps}
    superseded = seg["outcome"].get("superseded") if seg["outcome"] else None
    if superseded:
        notes.append(f"superseded: {superseded}")
    return TrialResult(seg["name"], spec, criteria, stop, seg["complete"], a, b, signals, model_sig, notes,
                       superseded)


def analyze(recording: Recording, suite: Suite | None = None) -> SuiteResult:
    """Judge every trial of the recording against its attached suite (or ``suite``, if given)."""
    warnings = list(recording.warnings)
    if suite is None:
        try:
            suite = recording.suite
        except SuiteError as exc:
            raise RecordingError(f"{recording.path}: the attached suite is invalid: {exc}") from None
        if suite is None:
            raise RecordingError(f"{recording.path}: no {rs.SUITE_ATTACHMENT} attachment, so no limits to "
                                 f"judge against (pass a suite explicitly)")
    d = _derive(recording, int(suite.analysis.latency_match_window_s * 1e9))
    results: list[TrialResult] = []
    seen: dict[str, int] = {}
    for seg in _segments(recording):
        try:
            spec = suite.trial(seg["name"])
        except KeyError:
            warnings.append(f"trial {seg['name']!r} in the recording is not in suite {suite.name!r}; skipped")
            continue
        seen[seg["name"]] = seen.get(seg["name"], 0) + 1
        r = _analyze_trial(recording, suite, spec, seg, d)
        if seen[seg["name"]] > 1:
            r.name = f"{seg['name']}#{seen[seg['name']]}"
        results.append(r)
    # The trials the run was asked for (``rcbench trials --trial``), else the whole suite.
    requested = recording.metadata.get("suite", {}).get("trials")
    expected = [t for t in suite.trials if t.name in requested.split(",")] if requested else list(suite.trials)
    judged = {r.name.split("#")[0] for r in results if not r.superseded}
    for spec in expected:
        if spec.name in seen and spec.name not in judged:
            results.append(TrialResult(spec.name, spec, [], None, False,
                                       notes=["every attempt was superseded after a platform stall: no verdict"]))
        elif spec.name not in seen:
            results.append(TrialResult(spec.name, spec, [], None, False,
                                       notes=["not in the recording (not run, or the file was cut before it)"]))
    tim = recording.array("/control/timing")
    timing = {
        "wake_error_ms": _stats_ms((tim["wake_ns"] - tim["scheduled_ns"]).astype(np.float64)),
        "compute_ms": _stats_ms(tim["compute_ns"].astype(np.float64)),
        "udp_latency_ms": _stats_ms(d.udp_lat[d.udp_lat >= 0].astype(np.float64)),
        "can_latency_ms": _stats_ms(d.can_lat[d.can_lat >= 0].astype(np.float64)),
        "force_to_crane_ms": _stats_ms(d.f2c_lat[d.f2c_lat >= 0].astype(np.float64)),
    }
    rx_t = recording.array("/wire/udp/rx")["t_ns"]
    if len(rx_t) >= 2:
        timing["state_inter_arrival_ms"] = _stats_ms(np.diff(rx_t).astype(np.float64))
    timing["overruns"] = {"n": int(np.count_nonzero(tim["overrun"] & rs.OVERRUN_COMPUTE)) if len(tim) else 0}
    timing["platform_stalls"] = {"n": platform_stalls(tim)["cycles"]}
    return SuiteResult(suite.name, results, recording.truncated, warnings, timing)
