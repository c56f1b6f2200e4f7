"""The emulator backplane (design.md §2.4): Zenoh session configuration, key layout, sample layouts.

Every process of a bench (the three emulators, the harness, the recorder, tools) opens its Zenoh
session through :func:`open_session`, so the rules of the workplace hold in one place:

* peer mode, endpoints on ``tcp/127.0.0.1`` only, multicast scouting **off**;
* each process *role* listens on a fixed port ``base_port + offset`` and connects to the ports of all
  other roles (Zenoh retries until they are up), so processes may start in any order;
* a bench spread over several machines instead gives a ``router`` endpoint (a ``zenohd``), and then
  every process only connects to it.

Keys live under ``rcbench/<bench>/...``; :class:`Keys` builds them.  Hot-path samples are
fixed-layout little-endian binary structs (one :class:`SampleLayout` each) so that a reader can
decode them without per-field Python work; low-rate status and fault controls are JSON.

Timestamps on the backplane are ``time.monotonic_ns()`` of the publishing process: all processes on
one host share CLOCK_MONOTONIC, which is what makes the one-way latency measurements possible.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
from dataclasses import dataclass, field
from typing import Any

# --- process roles and their listening ports -------------------------------------------------------

DEFAULT_BENCH = "local"
DEFAULT_BASE_PORT = 7460
LOOPBACK = "127.0.0.1"

#: Role name -> offset from the base port.  A process with role ``None`` (a tool, a test client)
#: listens nowhere and only connects.
ROLE_PORT_OFFSET: dict[str, int] = {
    "plant": 0,
    "iiwa": 1,
    "crane": 2,
    "harness": 3,
    "recorder": 4,
}

EMULATOR_NAMES = ("plant", "iiwa", "crane")
#: other names of an emulator on the command line: the world process keeps the plant's backplane name
EMULATOR_ALIASES = {"world": "plant"}


@dataclass(frozen=True)
class BackplaneConfig:
    """Where a bench's processes meet.  ``router``: e.g. ``"tcp/127.0.0.1:7447"`` of a zenohd."""

    bench: str = DEFAULT_BENCH
    base_port: int = DEFAULT_BASE_PORT
    host: str = LOOPBACK
    router: str | None = None

    def __post_init__(self) -> None:
        if not self.bench or any(c in self.bench for c in "/*?#$ "):
            raise ValueError(f"bench name {self.bench!r} must be a single Zenoh key chunk")
        if not (1024 <= self.base_port <= 65535 - len(ROLE_PORT_OFFSET)):
            raise ValueError(f"base_port {self.base_port} out of range 1024..{65535 - len(ROLE_PORT_OFFSET)}")

    def endpoint(self, role: str) -> str:
        return f"tcp/{self.host}:{self.base_port + ROLE_PORT_OFFSET[role]}"

    def zenoh_config_json(self, role: str | None) -> dict[str, Any]:
        """The Zenoh configuration (as JSON-able dict) of a process with this role."""
        if self.router:
            listen: list[str] = []
            connect = [self.router]
        else:
            listen = [self.endpoint(role)] if role else []
            connect = [self.endpoint(r) for r in ROLE_PORT_OFFSET if r != role]
        config = {
            "mode": "peer",
            "listen": {"endpoints": listen},
            "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        }
        if role in EMULATOR_NAMES and not self.router:
            # Between the world and the devices (the hot links: set-points, measurements, read
            # schedules, < 100 bytes; a device's configuration JSON, < 1 kB), a put is written to the
            # socket by the thread that makes it instead of waking a Zenoh tx thread: one wake fewer per
            # sample on the bench's two CPUs.
            # Only there: Zenoh's low-latency transport is used when both ends ask for it, and it does
            # not fragment -- measured here, it lost 2 of 50 puts of 60 kB and a 400 kB one cut the
            # link -- so every other process (the recorder's batches, a tool's arbitrary input) keeps the
            # default transport with each of them.
            config["transport"] = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
        return config

    @property
    def keys(self) -> "Keys":
        return Keys(self.bench)


#: how a process retries a peer that is not listening yet: Zenoh's default first retry after 1 s made a
#: bench's processes find each other ~1.5 s after they were up (every start of every run); 50 ms, then
#: doubling up to 1 s, for a peer that does not exist (a role not run) costs nothing measurable
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}

#: Zenoh's runtimes (RON, read from the environment once per process, at its first session): all of
#: them on one worker thread.  By default a process runs five pools (rx with two workers); a received
#: sample then woke two threads and every timer a third, and each wake on the bench's two CPUs costs
#: ~20-50 us on the run queue.  The price: a handler that blocks holds up all of the process's Zenoh
#: I/O -- every subscriber here is a channel or a callback that only queues.  A user's own
#: ``ZENOH_RUNTIME`` is left as it is.
ZENOH_RUNTIME = "(app: (worker_threads: 1), rx: (handover: app), tx: (handover: app), " \
                "acc: (handover: app), net: (handover: app))"


def open_session(config: BackplaneConfig, role: str | None):
    """Open a Zenoh session for a process of ``role`` (see :data:`ROLE_PORT_OFFSET`)."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    import zenoh  # imported here so that pure-maths users of protocols/ need not load Zenoh

    if role is not None and role not in ROLE_PORT_OFFSET:
        raise ValueError(f"unknown backplane role {role!r}; known: {sorted(ROLE_PORT_OFFSET)}")
    zconf = zenoh.Config()
    for key, value in _flatten(config.zenoh_config_json(role)).items():
        try:
            zconf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:     # e.g. a malformed --router endpoint: a configuration error
            raise ValueError(f"backplane configuration {key} = {value!r} rejected: {exc}") from None
    zconf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return zenoh.open(zconf)


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, path + "/"))
        else:
            flat[path] = value
    return flat


# --- key layout ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Keys:
    """Key expressions of one bench (design.md §2.4)."""

    bench: str = DEFAULT_BENCH

    @property
    def root(self) -> str:
        return f"rcbench/{self.bench}"

    # physics shared between emulators (hot path, binary layouts below)
    @property
    def ee_position(self) -> str:          # iiwa -> plant: flange position (m, world)
        return f"{self.root}/iiwa/ee_position"

    @property
    def trolley_position(self) -> str:     # crane -> plant: trolley/bridge/hoist position (m)
        return f"{self.root}/crane/trolley_position"

    @property
    def contact_force(self) -> str:        # plant -> iiwa: force the robot applies to the payload (N)
        return f"{self.root}/plant/contact_force"

    @property
    def plant_truth(self) -> str:          # plant -> anyone: payload position, sway angle, contact
        return f"{self.root}/plant/truth"

    # per-emulator telemetry
    def wire_rx(self, emulator: str) -> str:   # every datagram/frame the emulator received
        return f"{self.root}/{emulator}/wire/rx"

    def wire_tx(self, emulator: str) -> str:   # every datagram/frame the emulator sent
        return f"{self.root}/{emulator}/wire/tx"

    def truth(self, emulator: str) -> str:     # the emulator's internal state (binary, per tick)
        return f"{self.root}/{emulator}/truth"

    def status(self, emulator: str) -> str:    # JSON counters and state, a few Hz
        return f"{self.root}/{emulator}/status"

    def events(self, emulator: str) -> str:    # JSON log lines: rejections, faults, state changes
        return f"{self.root}/{emulator}/events"

    def fault(self, emulator: str) -> str:     # JSON fault-injection settings (partial updates)
        return f"{self.root}/{emulator}/fault"

    def control(self, emulator: str) -> str:   # JSON operator commands, e.g. plant {"align": true}
        return f"{self.root}/{emulator}/control"

    def alive(self, process: str) -> str:      # liveliness token
        return f"{self.root}/alive/{process}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    # the emulated world's internal links (device <-> world set-points and measurements).  They live
    # outside ``rcbench/<bench>/**`` on purpose: the recorder subscribes to that, and these streams are
    # the world's plumbing, not telemetry (the world's truth and the devices' wires are recorded).
    @property
    def link_root(self) -> str:
        return f"rcbench-link/{self.bench}"

    @property
    def arm_setpoint(self) -> str:         # iiwa -> world: the servo destination (ARM_SETPOINT)
        return f"{self.link_root}/arm/setpoint"

    @property
    def world_measurement(self) -> str:    # world -> iiwa and crane: WORLD_MEASUREMENT (one put for both)
        return f"{self.link_root}/measurement"

    @property
    def drive_setpoint(self) -> str:       # crane -> world: the speed each drive is asked for
        return f"{self.link_root}/drive/setpoint"

    def device_config(self, device: str) -> str:   # device -> world: its physical parameters (JSON)
        return f"{self.link_root}/{device}/config"

    def sample_schedule(self, device: str) -> str:  # device -> world: when it reads the measurement (SAMPLE_SCHEDULE)
        return f"{self.link_root}/{device}/schedule"


# --- binary sample layouts -------------------------------------------------------------------------

_ROS1_TYPES = {"q": "int64", "Q": "uint64", "d": "float64", "I": "uint32", "H": "uint16", "B": "uint8", "i": "int32"}


@dataclass(frozen=True)
class SampleLayout:
    """A fixed-layout little-endian sample: ``struct`` for one at a time, numpy dtype for bulk.

    ``finite``: :meth:`unpack` rejects a NaN or infinite float field (design.md §5: a decoder checks
    finiteness), which is right for every physics sample on the backplane.  A layout that uses NaN
    on purpose for "not known yet" (the harness's own recording layouts) sets ``finite=False``.
    """

    name: str
    fields: tuple[tuple[str, str], ...]   # (field name, struct code)
    finite: bool = True
    _struct: struct.Struct = field(init=False, repr=False, compare=False)
    _float_fields: tuple[tuple[int, str], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_struct", struct.Struct("<" + "".join(c for _, c in self.fields)))
        object.__setattr__(self, "_float_fields",
                           tuple((i, n) for i, (n, c) in enumerate(self.fields) if c in "fd"))

    @property
    def size(self) -> int:
        return self._struct.size

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.fields)

    def pack(self, *values) -> bytes:
        return self._struct.pack(*values)

    def unpack(self, data: bytes | bytearray | memoryview) -> tuple:
        """The field values; ``ValueError`` naming the problem for a wrong length or (``finite``)
        a non-finite float field."""
        if len(data) != self._struct.size:
            raise ValueError(f"{self.name}: expected {self._struct.size} bytes, got {len(data)}")
        values = self._struct.unpack(data)
        if self.finite:
            for i, name in self._float_fields:
                if not math.isfinite(values[i]):
                    raise ValueError(f"{self.name}: field {name} is not finite ({values[i]!r})")
        return values

    def split(self, data: bytes) -> list[bytes] | None:
        """The samples of a batch (``k`` packed samples back to back, see :class:`SampleBatch`), each as its
        bytes; a single sample is a batch of one.  None if the length is not a whole number of samples."""
        size = self._struct.size
        if not data or len(data) % size:
            return None
        return [data[i:i + size] for i in range(0, len(data), size)]

    def unpack_many(self, data: bytes | bytearray | memoryview) -> list[tuple]:
        """The samples of a batch, unpacked; ``ValueError`` if the length is not a whole number of samples."""
        samples = self.split(bytes(data))
        if samples is None:
            raise ValueError(f"{self.name}: a batch is a multiple of {self._struct.size} bytes, got {len(data)}")
        return [self.unpack(s) for s in samples]

    def ros1msg_schema(self) -> str:
        """The ROS 1 message definition of this layout: a ROS 1 message of fixed-size fields serialises
        to exactly this packed little-endian struct, so MCAP readers (Foxglove) decode it as is."""
        return "\n".join(f"{_ROS1_TYPES[c]} {n}" for n, c in self.fields) + "\n"

    def numpy_dtype(self):
        import numpy as np

        codes = {"q": "<i8", "Q": "<u8", "d": "<f8", "I": "<u4", "H": "<u2", "B": "u1", "i": "<i4"}
        return np.dtype([(n, codes[c]) for n, c in self.fields])


#: t_ns: monotonic ns at publication; positions in metres, world frame (x along the rail).
EE_POSITION = SampleLayout("ee_position", (("t_ns", "q"), ("x_m", "d"), ("y_m", "d"), ("z_m", "d")))
TROLLEY_POSITION = SampleLayout("trolley_position", (("t_ns", "q"), ("x_m", "d"), ("y_m", "d"), ("z_m", "d")))
#: The force the robot applies to the payload, world frame: +x when the robot pushes along +x.
CONTACT_FORCE = SampleLayout("contact_force", (("t_ns", "q"), ("fx_N", "d"), ("fy_N", "d"), ("fz_N", "d")))
PLANT_TRUTH = SampleLayout(
    "plant_truth",
    (("t_ns", "q"), ("payload_x_m", "d"), ("payload_z_m", "d"), ("sway_rad", "d"),
     ("sway_rate_radps", "d"), ("trolley_x_m", "d"), ("ee_x_m", "d"), ("contact", "B")),
)
#: iiwa -> world: the servo's destination, as received (t_ns: the datagram's arrival at the robot's
#: socket; the world applies it after the servo's dead time); ``hold`` 1: stop where you are (the
#: application ended), the pose fields are then ignored.  Angles: KUKA A, B, C (rad).
ARM_SETPOINT = SampleLayout(
    "arm_setpoint",
    (("t_ns", "q"), ("x_m", "d"), ("y_m", "d"), ("z_m", "d"), ("a_rad", "d"), ("b_rad", "d"), ("c_rad", "d"),
     ("hold", "B")),
)
#: world -> iiwa: the flange at the world's time t_ns: position, velocity (m, m/s, world frame),
#: orientation (rotation matrix, row-major), the servo's current destination and the true contact
#: force (scheme sign: what the robot applies to the payload, +x pushing +x).
ARM_MEASUREMENT = SampleLayout(
    "arm_measurement",
    (("t_ns", "q"), ("x_m", "d"), ("y_m", "d"), ("z_m", "d"), ("vx_mps", "d"), ("vy_mps", "d"), ("vz_mps", "d"),
     *((f"r{i}{j}", "d") for i in range(3) for j in range(3)),
     ("target_x_m", "d"), ("target_y_m", "d"), ("target_z_m", "d"),
     ("fx_N", "d"), ("fy_N", "d"), ("fz_N", "d")),
)
#: crane -> world: the speed each drive is asked for (bridge, trolley, hoist; 0 unless remote active),
#: t_ns: when the PLC decided it (the world applies it after the drive's dead time).
DRIVE_SETPOINT = SampleLayout(
    "drive_setpoint", (("t_ns", "q"), ("bridge_mps", "d"), ("trolley_mps", "d"), ("hoist_mps", "d")))
#: world -> crane: per drive (bridge, trolley, hoist) the speed asked, the ramp set-point, the speed
#: and the position at the world's time t_ns; ``instance``: the PLC instance whose configuration the
#: drives run (0 = none yet; the PLC stays in boot until its own comes back: its drives are online).
DRIVE_MEASUREMENT = SampleLayout(
    "drive_measurement",
    (("t_ns", "q"), *((f"{axis}_{name}", "d") for axis in ("bridge", "trolley", "hoist")
                      for name in ("cmd_mps", "setpoint_mps", "v_mps", "x_m")), ("instance", "q")),
)

#: world -> devices: the arm's and the drives' measurements at the world's time t_ns, in one sample (one
#: put serves both devices).  ``ARM_MEASUREMENT`` is its first part, ``DRIVE_MEASUREMENT`` (with the same
#: t_ns) the rest: :func:`split_world_measurement`.
WORLD_MEASUREMENT = SampleLayout("world_measurement", ARM_MEASUREMENT.fields + DRIVE_MEASUREMENT.fields[1:])


#: device -> world: when the device next reads the world's measurement, so the world sends one just
#: before (:attr:`Keys.sample_schedule`) instead of on every wake.  ``next_ns``: the read, monotonic ns (the
#: host's one clock); ``period_ns``: a periodic reader's period (the world serves ``next_ns + k period_ns``
#: until told otherwise), 0 for this read only; ``next_ns`` 0 cancels the stream.  ``stream`` tells one
#: device's schedules apart (the PLC's status and position-feedback cycles).
SAMPLE_SCHEDULE = SampleLayout("sample_schedule", (("t_ns", "q"), ("stream", "B"), ("next_ns", "q"), ("period_ns", "q")))


def split_world_measurement(values: tuple) -> tuple[tuple, tuple]:
    """(arm measurement, drive measurement) values of one unpacked WORLD_MEASUREMENT."""
    n = len(ARM_MEASUREMENT.fields)
    return values[:n], (values[0], *values[n:])


#: One datagram/frame seen on an emulator's wire.  ``ident``: CAN id, or UDP port; ``digest``: first
#: 8 bytes of BLAKE2b of the payload (lets the harness match its own send log); ``verdict`` 0 = valid,
#: else an emulator-specific rejection code.
WIRE_EVENT = SampleLayout(
    "wire_event",
    (("t_ns", "q"), ("ident", "I"), ("length", "H"), ("digest", "Q"), ("verdict", "B")),
)


class SampleBatch:
    """Telemetry samples of one layout published together: one Zenoh put per ``period_s`` instead of
    one per sample (a put costs ~0.1 ms of CPU on this bench, the sample a few µs).  The payload is
    the packed samples back to back (:meth:`SampleLayout.unpack_many`); each keeps its own ``t_ns``,
    and the recorder stores them as the separate messages they were.  The owner's loop calls
    :meth:`flush_due` on every wake and wakes for :meth:`next_due_ns`."""

    #: a batch never holds more than this many bytes (Zenoh fragments above ~64 kB)
    MAX_BYTES = 32_000

    def __init__(self, publisher, period_s: float) -> None:
        self.publisher = publisher
        self.period_ns = int(period_s * 1e9)
        self._parts: list[bytes] = []
        self._bytes = 0
        self._due_ns: int | None = None
        self.puts = 0

    def add(self, now_ns: int, sample: bytes) -> None:
        self._parts.append(sample)
        self._bytes += len(sample)
        if self._due_ns is None:
            self._due_ns = now_ns + self.period_ns
        if self._bytes >= self.MAX_BYTES:
            self.flush()

    def next_due_ns(self) -> int | None:
        return self._due_ns

    def flush_due(self, now_ns: int) -> None:
        if self._due_ns is not None and now_ns >= self._due_ns:
            self.flush()

    def flush(self) -> None:
        if self._parts and self.publisher is not None:
            self.publisher.put(b"".join(self._parts))
            self.puts += 1
        self._parts.clear()
        self._bytes = 0
        self._due_ns = None


class SampleScheduler:
    """A device's side of :data:`SAMPLE_SCHEDULE`: tells the world when the device reads its measurement.

    :meth:`one_off` announces a single read (the stock iiwa application: its next state is due a fixed
    time after it sent the last one).  :meth:`periodic` keeps the world told of a periodic read: it puts
    only when the read leaves the grid it last announced (the start, a resync after falling behind), so a
    steady reader costs nothing; :meth:`reannounce` repeats every grid (with the device's configuration,
    for a world that started after the device)."""

    def __init__(self, publisher) -> None:
        self.publisher = publisher
        self._grids: dict[int, tuple[int, int]] = {}     # stream -> (next_ns, period_ns) announced
        self.puts = 0

    def one_off(self, stream: int, next_ns: int) -> None:
        self._grids.pop(stream, None)                     # (the world now holds this read on the stream)
        self._put(stream, next_ns, 0)

    def periodic(self, stream: int, next_ns: int, period_ns: int) -> None:
        grid = self._grids.get(stream)
        if grid is not None and grid[1] == period_ns and (next_ns - grid[0]) % period_ns == 0:
            return                                        # still on the announced grid
        self._grids[stream] = (next_ns, period_ns)
        self._put(stream, next_ns, period_ns)

    def cancel(self, stream: int, always: bool = False) -> None:
        """No more reads on ``stream``; put only if a grid was announced there, unless ``always`` (a new
        device instance clearing what an earlier one may have left in the world)."""
        if self._grids.pop(stream, None) is not None or always:
            self._put(stream, 0, 0)

    def cancel_all(self) -> None:
        """No more reads at all (the device stops: its grids would keep the world waking for nobody)."""
        for stream in list(self._grids):
            self.cancel(stream)

    def reannounce(self) -> None:
        """Every periodic grid again, from its next read on."""
        now_ns = time.monotonic_ns()
        for stream, (next_ns, period_ns) in self._grids.items():
            if next_ns < now_ns:
                next_ns += period_ns * -(-(now_ns - next_ns) // period_ns)
                self._grids[stream] = (next_ns, period_ns)
            self._put(stream, next_ns, period_ns)

    def _put(self, stream: int, next_ns: int, period_ns: int) -> None:
        self.publisher.put(SAMPLE_SCHEDULE.pack(time.monotonic_ns(), stream, next_ns, period_ns))
        self.puts += 1


#: how long telemetry (wire events, truth, the world's recorded streams) is batched before it is sent
TELEMETRY_BATCH_S = 0.05


def payload_digest(payload: bytes) -> int:
    """The 64-bit digest that ties a harness send log entry to the emulator's receive stamp."""
    import hashlib

    return int.from_bytes(hashlib.blake2b(payload, digest_size=8).digest(), "little")
