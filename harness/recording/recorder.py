"""The MCAP recorder (design.md §7): cheap on the control thread, written by another process.

The control process only packs each message into a small binary frame and appends it to a batch; a
batch (≤ ``PIPE_BUF`` bytes, so every write is atomic) goes down a non-blocking pipe to a **writer
process** (``python -m rcbench.harness.recording.recorder --writer FD``), which owns the ``mcap`` writer, zstd
compression and the disk — nothing competes for the control process's GIL.  A full pipe never blocks
the control thread: the batch is dropped and counted (the count is reported by :meth:`Recorder.close`,
as an event and in the file's ``recorder_stats`` metadata).

The writer finishes a chunk at least every ``flush_period_s`` (0.5 s), so a killed run leaves a file
readable up to its last half second: if the *harness* is killed, the writer sees end-of-file on the pipe
and finishes the file properly (summary included); if the *writer* is killed, the file lacks only its
summary and last chunk, and :func:`rcbench.harness.verdict.analysis.load_recording` reads what is there.

With a ``backplane``, the writer process also subscribes to ``rcbench/<bench>/**`` (a callback on Zenoh's
own receive thread queues each sample with its receive time; role ``"recorder"``) and records the
emulators' telemetry with its own receive time (see :func:`schema.topic_for_key`).

Frame on the pipe: ``<I frame_len><H topic_id><q t_ns>payload`` (``frame_len`` counts what follows it);
for wire topics the payload is ``<I ident>data`` and the writer adds the digest.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import platform
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.decode import Decoder, log_with_utc
from rcbench.protocols.backplane import BackplaneConfig, payload_digest
from rcbench.validate import check_positive

log = logging.getLogger("rcbench.harness.recording.recorder")

_HEADER = struct.Struct("<IHq")
_CYCLE_FRAME = struct.Struct("<IHq" + rs.CONTROL_CYCLE._struct.format[1:])
_TIMING_FRAME = struct.Struct("<IHq" + rs.CONTROL_TIMING._struct.format[1:])
_WIRE_FRAME = struct.Struct("<IHqI")   # + data; the writer turns it into a WireRecord (adds the digest)
_WIRE_TOPIC_IDS = frozenset(rs.TOPIC_ID[t] for t in ("/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx", "/wire/can/rx"))
PIPE_BUF = select.PIPE_BUF            # writes up to this size are atomic on a pipe
CONTROL_TOPIC_ID = 0xFFFF             # recorder-internal frames (JSON), e.g. the final drop count
_TID = rs.TOPIC_ID
_TID_CYCLE, _TID_TIMING = _TID["/control/cycle"], _TID["/control/timing"]
_TID_UDP_TX, _TID_UDP_RX = _TID["/wire/udp/tx"], _TID["/wire/udp/rx"]
_TID_CAN_TX, _TID_CAN_RX = _TID["/wire/can/tx"], _TID["/wire/can/rx"]
_TID_EVENTS = _TID["/events"]
_CYCLE_SIZE = rs.CONTROL_CYCLE.size + 10
_TIMING_SIZE = rs.CONTROL_TIMING.size + 10
BATCH_MAX_AGE_NS = 20_000_000         # a batch whose first frame is older than this is shipped
DRIFT_WARN_NS = 1_000_000             # wall clock vs monotonic drift reported as an event beyond this
#: a batched sample's own stamp is its log time if within this of the batch's arrival (else the arrival:
#: a sample from another clock, or a corrupt one, never moves a message far on the timeline)
BATCH_STAMP_WINDOW_NS = 5_000_000_000


@dataclass
class RecorderStats:
    path: str
    frames_sent: int = 0
    frames_dropped: int = 0           # dropped in the control process (pipe full or writer gone)
    messages_written: int = 0         # reported by the writer process
    zenoh_samples: int = 0
    writer_exit_code: int | None = None


def git_state(repo: Path | None = None) -> dict[str, str]:
    """The revision and dirty flag of the checkout at ``repo`` (default: this source tree); "unknown" for
    each that git cannot tell (no git, an installed package, or ``repo`` inside some other checkout)."""
    from rcbench.harness.recording.provenance import SOURCE_ROOT, git_revision

    revision, dirty = git_revision(repo or SOURCE_ROOT)
    return {"revision": revision, "dirty": dirty}


def default_metadata(extra: dict[str, dict[str, str]] | None = None) -> dict[str, dict[str, str]]:
    """Host, Python, package versions and git revision, plus ``extra`` (parameters, ...)."""
    from importlib import metadata as im

    versions = {}
    for pkg in ("rcbench", "numpy", "mcap", "zstandard", "eclipse-zenoh", "python-can", "cantools",
                "matplotlib"):
        try:
            versions[pkg] = im.version(pkg)
        except im.PackageNotFoundError:
            versions[pkg] = "not installed"
    meta = {
        "host": {"hostname": socket.gethostname(), "platform": platform.platform(), "machine": platform.machine(),
                 "cpus": str(os.cpu_count())},
        "python": {"version": sys.version.split()[0], "implementation": platform.python_implementation(),
                   "executable": sys.executable},
        "versions": versions,
        "git": git_state(),
    }
    for name, values in (extra or {}).items():
        meta[name] = {str(k): str(v) for k, v in values.items()}
    return meta


def default_attachments(suite_text: str | None) -> dict[str, bytes]:
    """The suite TOML (the verdicts' limits) and the crane DBC, if present."""
    out: dict[str, bytes] = {}
    if suite_text is not None:
        out[rs.SUITE_ATTACHMENT] = suite_text.encode()
    try:
        from importlib import resources

        dbc = resources.files("rcbench.protocols").joinpath("crane.dbc")
        if dbc.is_file():
            out[rs.DBC_ATTACHMENT] = dbc.read_bytes()
    except (ModuleNotFoundError, OSError):
        pass
    return out


class Recorder:
    """Record one suite run into ``path`` (see the module docstring).

    Control-thread API (cheap, never blocks): :meth:`cycle`, :meth:`timing`, :meth:`log`, :meth:`wire`
    and its shorthands.  They batch frames and ship a batch (one ``write``) when it reaches PIPE_BUF or
    its first frame is older than 20 ms (judged by the ``t_ns`` passed in), so an idle loop should call
    :meth:`flush`.  :meth:`event`, :meth:`trial_start` and :meth:`trial_end` ship at once (any thread).
    """

    def __init__(self, path: str | Path, backplane: BackplaneConfig | None = None,
                 metadata: dict[str, dict[str, str]] | None = None, attachments: dict[str, bytes] | None = None,
                 *, flush_period_s: float = 0.5, pipe_size: int = 1 << 20, lossless: bool = False,
                 live_port: int | None = None, rope_m: float = 0.5) -> None:
        """``lossless``: wait for the writer instead of dropping when the pipe is full — for offline
        producers (simulation, tests, benchmarks), never for a real-time loop.  ``live_port``: also serve
        every channel to the Foxglove app over its WebSocket protocol on 127.0.0.1:PORT (0 = any free port;
        :attr:`live_url` tells which), from the writer process.  ``rope_m``: the payload's rope, for the
        3D scene (the suite's environment)."""
        if not (0.0 < flush_period_s <= 1.0):
            raise ValueError(f"flush_period_s must be in (0, 1] s (design.md §7: on disk at least once a second), "
                             f"got {flush_period_s}")
        self.path = Path(path)
        self.backplane = backplane
        self.metadata = metadata or {}
        self.attachments = attachments or {}
        self.flush_period_s = flush_period_s
        self.lossless = lossless
        self.pipe_size = pipe_size
        self.live_port = live_port
        self.rope_m = check_positive("rope_m", rope_m)
        self.live_url: str | None = None
        self.stats = RecorderStats(str(self.path))
        self._proc: subprocess.Popen | None = None
        self._fd: int | None = None
        self._lock = threading.Lock()
        self._batch = bytearray()
        self._batch_frames = 0
        self._batch_t0 = 0
        self._dead = False

    # --- lifecycle --------------------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0) -> None:
        """Spawn the writer process; returns once the file is open (and Zenoh subscribed, if any)."""
        if self._proc is not None:
            raise RuntimeError("recorder already started")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        read_fd, write_fd = os.pipe()
        try:
            import fcntl

            fcntl.fcntl(write_fd, 1031, self.pipe_size)   # F_SETPIPE_SZ: room for ~1 s of data
        except OSError:
            pass
        os.set_blocking(write_fd, False)
        config = {
            "path": str(self.path), "flush_period_s": self.flush_period_s, "live_port": self.live_port,
            "rope_m": self.rope_m,
            "backplane": None if self.backplane is None else {
                "bench": self.backplane.bench, "base_port": self.backplane.base_port,
                "host": self.backplane.host, "router": self.backplane.router},
            "metadata": self.metadata,
            "attachments": {k: base64.b64encode(v).decode() for k, v in self.attachments.items()},
        }
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "rcbench.harness.recording.recorder", "--writer", str(read_fd)],
            pass_fds=(read_fd,), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        os.close(read_fd)
        self._fd = write_fd
        self._proc.stdin.write(json.dumps(config))
        self._proc.stdin.close()
        ready, _, _ = select.select([self._proc.stdout], [], [], timeout_s)
        line = self._proc.stdout.readline() if ready else ""
        if not line.startswith("ready"):
            self._proc.kill()
            self._proc.wait()
            raise RuntimeError(f"recorder writer process did not start (got {line!r}); see its stderr")
        if " live " in line:
            self.live_url = line.split(" live ", 1)[1].strip()
            log.info("live: open %s in the Foxglove app (Open connection -> Foxglove WebSocket)", self.live_url)

    @property
    def writer_pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def shared_pipe_fd(self) -> int:
        """A duplicate (inheritable) of the pipe's write end, for a child process that records a topic itself
        (the bench witness): it writes whole frames ``_HEADER.pack(len(payload) + 10, TOPIC_ID[topic], t_ns) +
        payload`` of at most PIPE_BUF bytes, each one ``write`` (atomic: never interleaved with ours)."""
        if self._fd is None:
            raise RuntimeError("recorder not started")
        fd = os.dup(self._fd)
        os.set_inheritable(fd, True)
        return fd

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """A metadata record ``name`` known only once the run is under way (written at the end of the file)."""
        if self._fd is None:
            raise RuntimeError("recorder not started")
        body = json.dumps({"metadata": {name: {str(k): str(v) for k, v in values.items()}}}).encode()
        with self._lock:
            self._write_large_locked(_HEADER.pack(len(body) + 10, CONTROL_TOPIC_ID, time.monotonic_ns()) + body)

    @property
    def dropped(self) -> int:
        return self.stats.frames_dropped

    def close(self, timeout_s: float = 60.0) -> RecorderStats:
        """Ship what is batched, tell the writer the drop count, wait for it to finish the file."""
        if self._proc is None or self._fd is None:
            return self.stats
        self._ship()
        with self._lock:
            if self.stats.frames_dropped:      # waits for room: this one must reach the file
                t_ns = time.monotonic_ns()
                text = f"recorder dropped {self.stats.frames_dropped} messages (pipe full or writer gone)"
                body = rs.foxglove_log(t_ns, "warning", text, "recorder")
                self._write_large_locked(_HEADER.pack(len(body) + 10, _TID["/events"], t_ns) + body)
            body = json.dumps({"frames_sent": self.stats.frames_sent,
                               "frames_dropped": self.stats.frames_dropped}).encode()
            self._write_large_locked(_HEADER.pack(len(body) + 10, CONTROL_TOPIC_ID, time.monotonic_ns()) + body)
        os.close(self._fd)
        self._fd = None
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        out = self._proc.stdout.read()
        self._proc.stdout.close()
        self.stats.writer_exit_code = self._proc.returncode
        for line in (out or "").splitlines():
            if line.startswith("{"):
                try:
                    done = json.loads(line)
                    self.stats.messages_written = int(done.get("messages_written", 0))
                    self.stats.zenoh_samples = int(done.get("zenoh_samples", 0))
                except ValueError:
                    pass
        if self.stats.frames_dropped:
            log.warning("recorder dropped %d of %d messages", self.stats.frames_dropped,
                        self.stats.frames_sent + self.stats.frames_dropped)
        self._proc = None
        return self.stats

    def __enter__(self) -> "Recorder":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- control-thread API (one thread only: the batch is not locked) ---------------------------
    def cycle(self, *, t_ns: int, cycle: int, trial_time_s: float, v_xd_mps: float, v_ar_mps: float,
              v_cmd_mps: float, x_cmd_m: float, x_r_m: float, v_xr_mps: float, force_N: float,
              force_filtered_N: float, v_ac_mps: float, v_ac_sent_mps: float, x_c_m: float, v_c_mps: float,
              state_age_s: float, crane_state: int, crane_faults: int, supervisor: int) -> None:
        """One ``/control/cycle`` sample, by the names of :data:`schema.CONTROL_CYCLE` (checked at import);
        log time = ``t_ns``."""
        self._add(_CYCLE_FRAME.pack(_CYCLE_SIZE, _TID_CYCLE, t_ns, t_ns, cycle, trial_time_s, v_xd_mps, v_ar_mps,
                                    v_cmd_mps, x_cmd_m, x_r_m, v_xr_mps, force_N, force_filtered_N, v_ac_mps,
                                    v_ac_sent_mps, x_c_m, v_c_mps, state_age_s, crane_state, crane_faults,
                                    supervisor), t_ns)

    def timing(self, *, cycle: int, scheduled_ns: int, wake_ns: int, compute_ns: int, cpu_ns: int,
               overrun: int) -> None:
        """One ``/control/timing`` sample, by the names of :data:`schema.CONTROL_TIMING`; log time = ``wake_ns``."""
        self._add(_TIMING_FRAME.pack(_TIMING_SIZE, _TID_TIMING, wake_ns, cycle, scheduled_ns, wake_ns, compute_ns,
                                     cpu_ns, overrun), wake_ns)

    def log(self, topic: str, t_ns: int, payload: bytes) -> None:
        """Any topic of :data:`schema.TOPICS`, payload already encoded."""
        self._add(_HEADER.pack(len(payload) + 10, _TID[topic], t_ns) + payload, t_ns)

    def wire(self, topic: str, t_ns: int, ident: int, data: bytes) -> None:
        """A raw datagram / CAN frame seen by the harness (``/wire/udp/tx`` etc.): ``ident`` = the peer's
        UDP port or the CAN id.  The writer process adds the payload digest (kept off this thread)."""
        self._add(_WIRE_FRAME.pack(len(data) + 14, _TID[topic], t_ns, ident) + data, t_ns)

    def udp_tx(self, t_ns: int, port: int, data: bytes) -> None:
        self._add(_WIRE_FRAME.pack(len(data) + 14, _TID_UDP_TX, t_ns, port) + data, t_ns)

    def udp_rx(self, t_ns: int, port: int, data: bytes) -> None:
        self._add(_WIRE_FRAME.pack(len(data) + 14, _TID_UDP_RX, t_ns, port) + data, t_ns)

    def can_tx(self, t_ns: int, can_id: int, data: bytes) -> None:
        self._add(_WIRE_FRAME.pack(len(data) + 14, _TID_CAN_TX, t_ns, can_id) + data, t_ns)

    def can_rx(self, t_ns: int, can_id: int, data: bytes) -> None:
        self._add(_WIRE_FRAME.pack(len(data) + 14, _TID_CAN_RX, t_ns, can_id) + data, t_ns)

    def flush(self) -> None:
        """Ship the batch now (from the control thread, e.g. when its loop is idle or stops)."""
        self._ship()

    # --- any-thread API ---------------------------------------------------------------------------
    def event(self, level: str | int, message: str, **fields: Any) -> None:
        """A ``foxglove.Log`` line on ``/events``; ``fields`` are appended to the message as JSON."""
        t_ns = time.monotonic_ns()
        text = f"{message} {json.dumps(fields, default=str, sort_keys=True)}" if fields else message
        self._send_now("/events", t_ns, rs.foxglove_log(t_ns, level, text, "harness"))

    def trial_start(self, name: str, spec: dict[str, Any], t_ns: int | None = None) -> None:
        t_ns = time.monotonic_ns() if t_ns is None else t_ns
        body = {"kind": "start", "t_ns": t_ns, "trial": name, "spec": spec}
        self._send_now("/trial", t_ns, json.dumps(body, default=str).encode())

    def trial_end(self, name: str, outcome: dict[str, Any], t_ns: int | None = None) -> None:
        """``outcome``: at least ``{"stop_reason": None | str}`` (the supervisor's reason, if it stopped)."""
        t_ns = time.monotonic_ns() if t_ns is None else t_ns
        body = {"kind": "end", "t_ns": t_ns, "trial": name, "outcome": outcome}
        self._send_now("/trial", t_ns, json.dumps(body, default=str).encode())

    # --- internals --------------------------------------------------------------------------------
    def _add(self, frame: bytes, t_ns: int) -> None:
        batch = self._batch
        if batch and (len(batch) + len(frame) > PIPE_BUF or t_ns - self._batch_t0 > BATCH_MAX_AGE_NS):
            self._ship()
        if not batch:
            self._batch_t0 = t_ns
        batch += frame
        self._batch_frames += 1
        if len(frame) > PIPE_BUF:        # a single oversized frame: never batched with others
            self._ship()

    def _ship(self) -> None:
        n = self._batch_frames
        if not n:
            return
        with self._lock:
            if self.lossless or len(self._batch) > PIPE_BUF:
                self._write_large_locked(bytes(self._batch), timeout_s=60.0 if self.lossless else 5.0, frames=n)
            elif self._dead or self._fd is None:
                self.stats.frames_dropped += n
            else:
                try:
                    os.write(self._fd, self._batch)      # <= PIPE_BUF: all or nothing, never interleaved
                    self.stats.frames_sent += n
                except BlockingIOError:
                    self.stats.frames_dropped += n
                except OSError:                          # BrokenPipeError: the writer is gone
                    self._dead = True
                    self.stats.frames_dropped += n
        self._batch.clear()
        self._batch_frames = 0

    def _send_now(self, topic: str, t_ns: int, payload: bytes) -> None:
        """From any thread: its own atomic write (or a waited-for one if large), never the batch."""
        frame = _HEADER.pack(len(payload) + 10, _TID[topic], t_ns) + payload
        with self._lock:
            if len(frame) <= PIPE_BUF and not self.lossless and not self._dead and self._fd is not None:
                try:
                    os.write(self._fd, frame)
                    self.stats.frames_sent += 1
                    return
                except BlockingIOError:
                    pass                                  # wait for room: these records matter
                except OSError:
                    self._dead = True
            self._write_large_locked(frame)

    def _write_large_locked(self, frame: bytes, timeout_s: float = 5.0, frames: int = 1) -> None:
        """A frame larger than PIPE_BUF (trial spec, final stats): wait for room, never tear a frame."""
        if self._dead or self._fd is None:
            self.stats.frames_dropped += frames
            return
        view = memoryview(frame)
        deadline = time.monotonic() + timeout_s
        try:
            while view:
                try:
                    n = os.write(self._fd, view)
                    view = view[n:]
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise BrokenPipeError("recorder writer not draining") from None
                    select.select([], [self._fd], [], min(left, 0.1))
            self.stats.frames_sent += frames
        except (BrokenPipeError, OSError):
            self._dead = True
            self.stats.frames_dropped += frames


# ====================================================================================================
# The writer process
# ====================================================================================================

def monotonic_to_utc_offset_ns(samples: int = 16) -> tuple[int, int]:
    """(CLOCK_REALTIME - CLOCK_MONOTONIC in ns, uncertainty in ns): the tightest of ``samples`` bracketed reads."""
    best = None
    for _ in range(samples):
        a = time.monotonic_ns()
        r = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[1]:
            best = (r - (a + b) // 2, b - a)
    return best


class WallClock:
    """Log times are UTC: ``log_time = t_ns (monotonic, as in the payload) + offset_ns``, one offset for the
    whole file (so log times keep the monotonic stamps' order and spacing).  :meth:`check`, called at every
    chunk flush, re-measures the offset: a drift beyond ``warn_ns`` (an NTP step or slew of the wall clock)
    is reported once per further ``warn_ns`` and recorded in the file's ``clock`` metadata."""

    def __init__(self, warn_ns: int = DRIFT_WARN_NS) -> None:
        self.offset_ns, self.uncertainty_ns = monotonic_to_utc_offset_ns()
        self.warn_ns = warn_ns
        self.checks = 0
        self.max_drift_ns = 0
        self.last_drift_ns = 0
        self._warned_at_ns = 0

    def check(self) -> int | None:
        """Re-measure; returns the drift (ns) if it crossed a new multiple of ``warn_ns``, else None."""
        offset, _ = monotonic_to_utc_offset_ns(4)
        drift = offset - self.offset_ns
        self.checks += 1
        self.last_drift_ns = drift
        if abs(drift) > abs(self.max_drift_ns):
            self.max_drift_ns = drift
        if abs(drift) >= self._warned_at_ns + self.warn_ns:
            self._warned_at_ns = abs(drift) // self.warn_ns * self.warn_ns
            return drift
        return None

    def metadata(self) -> dict[str, str]:
        return {"log_time": "UTC ns (CLOCK_REALTIME) = payload monotonic t_ns + monotonic_to_utc_offset_ns",
                "monotonic_to_utc_offset_ns": str(self.offset_ns),
                "offset_uncertainty_ns": str(self.uncertainty_ns), "drift_checks": str(self.checks),
                "max_drift_ns": str(self.max_drift_ns), "last_drift_ns": str(self.last_drift_ns),
                "drift_warn_ns": str(self.warn_ns)}


class _Writer:
    def __init__(self, config: dict[str, Any]) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = config["path"]
        self.flush_period_ns = int(float(config["flush_period_s"]) * 1e9)
        self.file = open(self.path, "wb")
        self.mcap = Writer(self.file, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        self.mcap.start(profile="", library="rcbench recorder")
        self.channels: dict[str, int] = {}
        self.schemas: dict[tuple[str, str], int] = {}
        self.sequence: dict[int, int] = {}
        self.messages = 0
        self.harness_stats: dict[str, Any] = {}
        self.extra_metadata: dict[str, dict[str, str]] = {}     # Recorder.add_metadata, written at the end
        self.zenoh_samples = 0
        self.zenoh_mismatched = 0
        self.clock = WallClock()
        self.decoder = Decoder(float(config.get("rope_m", 0.5)))
        self.decode_errors = 0
        self.live = _Live(int(config["live_port"])) if config.get("live_port") is not None else None
        bp = config.get("backplane")
        self.bench = bp["bench"] if bp else None
        meta = dict(config.get("metadata") or {})
        meta.setdefault("recording", {})
        meta["recording"] = {**{k: str(v) for k, v in meta["recording"].items()},
                             "format_version": rs.RECORDING_FORMAT_VERSION,
                             "start_monotonic_ns": str(time.monotonic_ns()),
                             "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                             "start_utc_ns": str(time.time_ns()),
                             "monotonic_to_utc_offset_ns": str(self.clock.offset_ns),
                             "bench": self.bench or ""}
        for name, values in meta.items():
            self.mcap.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        now = time.time_ns()
        for name, b64 in (config.get("attachments") or {}).items():
            media = "application/toml" if name.endswith(".toml") else "text/plain"
            self.mcap.add_attachment(create_time=now, log_time=now, name=name, media_type=media,
                                     data=base64.b64decode(b64))
        for name in rs.HARNESS_TOPICS:
            self.channel(name)
        self.file.flush()

    def channel(self, topic_name: str) -> int:
        cid = self.channels.get(topic_name)
        if cid is None:
            topic = rs.TOPIC_BY_NAME[topic_name]
            key = (topic.schema_name, topic.schema_text)
            sid = self.schemas.get(key)
            if sid is None:
                sid = self.schemas[key] = self.mcap.register_schema(topic.schema_name, topic.schema_encoding,
                                                                    topic.schema_bytes)
            cid = self.channels[topic_name] = self.mcap.register_channel(topic_name, topic.message_encoding, sid)
            self.sequence[cid] = 0
        return cid

    def write(self, topic_name: str, t_ns: int, payload: bytes) -> None:
        cid = self.channel(topic_name)
        seq = self.sequence[cid] = self.sequence[cid] + 1
        utc_ns = t_ns + self.clock.offset_ns
        self.mcap.add_message(channel_id=cid, log_time=utc_ns, publish_time=utc_ns, data=payload, sequence=seq)
        if self.live is not None:
            self.live.log(topic_name, utc_ns, payload)
        self.messages += 1

    def derive(self, decoded) -> None:
        """Write the decoded messages of one record; a decoder bug costs the decoded copy, never the file."""
        try:
            for topic_name, t_ns, payload in decoded:
                self.write(topic_name, t_ns, payload)
        except Exception as exc:
            self.decode_errors += 1
            if self.decode_errors == 1:
                log.exception("decoding failed (raw records are kept): %s", exc)

    def event(self, t_ns: int, payload: bytes) -> None:
        """A foxglove.Log on ``/events`` (monotonic timestamp) and its UTC copy on ``/log``."""
        self.write("/events", t_ns, payload)
        utc = log_with_utc(payload, self.clock.offset_ns)
        if utc is not None:
            self.write(rs.LOG_TOPIC, t_ns, utc)

    def record(self, tid: int, t_ns: int, payload: bytes) -> None:
        """One frame from the harness's pipe: the raw record, then what is decoded from it."""
        if tid in _WIRE_TOPIC_IDS:
            (ident,) = struct.unpack_from("<I", payload)
            data = payload[4:]
            topic_name = rs.TOPICS[tid].name
            self.write(topic_name, t_ns, rs.encode_wire(t_ns, ident, payload_digest(data), data))
            self.derive(self.decoder.wire(topic_name, t_ns, ident, data))
        elif tid == _TID_EVENTS:
            self.event(t_ns, payload)
        else:
            self.write(rs.TOPICS[tid].name, t_ns, payload)
            self.derive(self.decoder.telemetry(rs.TOPICS[tid].name, t_ns, payload))
            if tid == _TID_CYCLE:
                self.derive(self.decoder.cycle(t_ns, t_ns + self.clock.offset_ns, payload))

    def zenoh_sample(self, t_ns: int, key: str, payload: bytes) -> None:
        """One Zenoh sample, received at ``t_ns``.  A payload of a fixed layout is a batch
        (``backplane.SampleBatch``; a single sample is a batch of one): one message per sample, each at its
        own time (its ``t_ns`` field, the source's CLOCK_MONOTONIC) -- on Foxglove's timeline the samples of
        a 50 ms batch do not pile up at its end, and a sample logs at the same time whichever batch it
        came in; JSON and layouts without a stamp keep the arrival time."""
        self.zenoh_samples += 1
        topic_name = rs.topic_for_key(self.bench, key)
        topic = rs.TOPIC_BY_NAME[topic_name]
        if topic_name.endswith("/events"):
            log_msg = rs.emulator_event_to_log(payload, key.split("/")[2], t_ns)
            self.write(topic_name, t_ns, log_msg)
            utc = log_with_utc(log_msg, self.clock.offset_ns)
            if utc is not None:
                self.write(rs.LOG_TOPIC, t_ns, utc)
            return
        layout = topic.sample_layout
        if layout is None:
            self._zenoh_one(topic, key, t_ns, payload)
            return
        samples = layout.split(payload)
        if samples is None:                          # counted, kept as it came, never decoded
            self.zenoh_mismatched += 1
            raw_topic = topic.name if topic.layout is None else "/zenoh/other"
            self.write(raw_topic, t_ns, rs.encode_raw(key, payload))
            return
        stamped = layout.fields[0] == ("t_ns", "q")
        for sample in samples:
            own_ns = struct.unpack_from("<q", sample)[0] if stamped else t_ns
            self._zenoh_one(topic, key, own_ns if abs(own_ns - t_ns) < BATCH_STAMP_WINDOW_NS else t_ns, sample)

    def _zenoh_one(self, topic: rs.Topic, key: str, t_ns: int, payload: bytes) -> None:
        """One sample: what is decoded from it, and the sample itself (a raw topic's with its key)."""
        self.derive(self.decoder.telemetry(topic.name, t_ns, payload))
        raw = topic.schema_name == "rcbench/RawSample"
        self.write(topic.name, t_ns, rs.encode_raw(key, payload) if raw else payload)

    def check_clock(self) -> None:
        drift = self.clock.check()
        if drift is not None:
            t_ns = time.monotonic_ns()
            text = (f"wall clock moved {drift / 1e6:+.3f} ms against the monotonic clock since the start (NTP?); "
                    f"log times keep the start offset")
            self.event(t_ns, rs.foxglove_log(t_ns, "warning", text, "recorder"))

    def finish(self) -> None:
        self.check_clock()
        self.mcap.add_metadata("clock", self.clock.metadata())
        for name, values in self.extra_metadata.items():
            self.mcap.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        self.mcap.add_metadata("recorder_stats", {
            "messages_written": str(self.messages), "zenoh_samples": str(self.zenoh_samples),
            "zenoh_size_mismatches": str(self.zenoh_mismatched), "decode_errors": str(self.decode_errors),
            **{k: str(v) for k, v in self.harness_stats.items()}})
        self.mcap.finish()
        if self.live is not None:
            self.live.close()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()


LIVE_HOST = "127.0.0.1"                # the live server binds loopback only (passed explicitly: the SDK's
DEFAULT_LIVE_PORT = 8765              # default is not a promise)


class _Live:
    """Foxglove WebSocket server in the writer process: every message written to the file is also
    served live (same topics, schemas and UTC log times), never from the control process."""

    def __init__(self, port: int) -> None:
        import foxglove

        self.fg = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="rcbench", host=LIVE_HOST, port=port, context=self.context)
        self.channels: dict[str, Any] = {}

    def log(self, topic_name: str, utc_ns: int, payload: bytes) -> None:
        ch = self.channels.get(topic_name)
        if ch is None:
            t = rs.TOPIC_BY_NAME[topic_name]
            schema = self.fg.Schema(name=t.schema_name, encoding=t.schema_encoding, data=t.schema_bytes)
            ch = self.channels[topic_name] = self.fg.Channel(topic_name, schema=schema,
                                                             message_encoding=t.message_encoding,
                                                             context=self.context)
        ch.log(payload, log_time=utc_ns)

    @property
    def port(self) -> int:
        return int(self.server.port)

    def close(self) -> None:
        self.server.stop()


class _ZenohTap:
    """Subscribes to the bench's keys; each sample is stamped on receipt and queued by Zenoh's own
    receive thread (a callback: no thread of ours wakes per sample; the writer drains the queue)."""

    def __init__(self, backplane: BackplaneConfig) -> None:
        from rcbench.protocols.backplane import open_session

        self.queue: deque = deque()
        self.session = open_session(backplane, "recorder")
        append, now_ns = self.queue.append, time.monotonic_ns
        self.sub = self.session.declare_subscriber(
            backplane.keys.everything,
            lambda sample: append((now_ns(), str(sample.key_expr), sample.payload.to_bytes())))

    def close(self) -> None:
        try:
            self.sub.undeclare()
            self.session.close()
        except Exception:
            pass


#: The writer drains the pipe and the Zenoh queue this often, not on every arrival: nothing waits on
#: it, and a process that wakes a few hundred times a second costs the bench's two CPUs run-queue wait
#: (the pipe holds ~1 s of data, the queue is unbounded).
WRITER_DRAIN_PERIOD_S = 0.02


def _record_frames(writer: _Writer, buf: bytearray) -> None:
    """Write every whole frame at the front of ``buf`` and remove it (a partial one waits for its rest)."""
    pos, end = 0, len(buf)
    while end - pos >= 4:
        (n,) = struct.unpack_from("<I", buf, pos)
        if end - pos - 4 < n:
            break
        tid, t_ns = struct.unpack_from("<Hq", buf, pos + 4)
        payload = bytes(buf[pos + 14:pos + 4 + n])
        pos += 4 + n
        if tid == CONTROL_TOPIC_ID:
            control = json.loads(payload)
            writer.extra_metadata.update(control.pop("metadata", {}))
            writer.harness_stats.update(control)
        else:
            writer.record(tid, t_ns, payload)
    del buf[:pos]


def _writer_main(read_fd: int) -> int:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C reaches the whole process group: the harness
    stop = threading.Event()                         # closes us; SIGTERM finishes the file and exits
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    config = json.loads(sys.stdin.read())
    writer = _Writer(config)
    tap = None
    if config.get("backplane"):
        tap = _ZenohTap(BackplaneConfig(**config["backplane"]))
    print("ready" + (f" live ws://{LIVE_HOST}:{writer.live.port}" if writer.live else ""), flush=True)
    buf = bytearray()
    last_flush = time.monotonic_ns()
    eof = False
    while not eof and not stop.is_set():
        ready, _, _ = select.select([read_fd], [], [], 0.05)
        if ready:
            data = os.read(read_fd, 1 << 20)
            eof = not data
            buf += data
            _record_frames(writer, buf)
        if tap is not None:
            q = tap.queue
            while q:
                writer.zenoh_sample(*q.popleft())
        now = time.monotonic_ns()
        if now - last_flush >= writer.flush_period_ns:
            writer.mcap.flush()          # finishes the chunk: on disk (page cache) from here on
            writer.check_clock()
            last_flush = now
        if not eof:
            stop.wait(WRITER_DRAIN_PERIOD_S)
    if not eof:                          # SIGTERM: what is already in the pipe goes in the file too
        os.set_blocking(read_fd, False)
        try:
            while data := os.read(read_fd, 1 << 20):
                buf += data
                _record_frames(writer, buf)
        except BlockingIOError:
            pass
    if tap is not None:
        tap.close()
        while tap.queue:
            writer.zenoh_sample(*tap.queue.popleft())
    writer.finish()
    print(json.dumps({"messages_written": writer.messages, "zenoh_samples": writer.zenoh_samples}), flush=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--writer":
        raise SystemExit(_writer_main(int(sys.argv[2])))
    print("usage: python -m rcbench.harness.recording.recorder --writer FD (spawned by Recorder.start)", file=sys.stderr)
    raise SystemExit(2)


def _check_keyword_records() -> None:
    """The keyword records pack their arguments in the layout's field order: a renamed or reordered field
    must fail here, at import, not as a silently shifted column in every recording."""
    import inspect

    for method, layout in ((Recorder.cycle, rs.CONTROL_CYCLE), (Recorder.timing, rs.CONTROL_TIMING)):
        params = tuple(inspect.signature(method).parameters)[1:]
        if params != layout.names:
            raise RuntimeError(f"Recorder.{method.__name__} arguments {params} != {layout.name} fields {layout.names}")


_check_keyword_records()
