"""Crane PLC emulator (design.md §2.3, §2.1): the CAN velocity interface of ``crane.dbc``, state machine,
watchdog and drive model, on any python-can channel (default udp_multicast, hop limit 0).

What it does each 1 ms tick:

1. drains the bus without blocking; its own echoed frames (status/feedback ids) are dropped, every
   other frame passes the receive-side wire faults and is judged: a command is *valid* only with
   DLC 8, a good CRC and an advanced alive counter; everything is counted and published as a
   WIRE_EVENT on ``Keys.wire_rx("crane")`` (verdicts: :class:`rcbench.protocols.crane.WireVerdict`);
2. supervises, as the PLC's state machine (:meth:`CraneEmulator._accept`, :meth:`_supervise`):

   * OFF -> READY after ``boot_s`` (DriveReady; brake closed);
   * READY -> ENABLED on an Enable rising edge with a zero reference (dead-man held, brake closed);
   * ENABLED -> REMOTE_ACTIVE on a Run rising edge with a zero reference (brake released, speed
     references applied); Run low -> STOPPING -> ENABLED at standstill; Enable low -> STOPPING ->
     READY (from ENABLED at once);
   * zero-reference interlock: an Enable, Run or FaultReset edge with any reference outside its axis
     dead band is refused: nothing changes, ``InterlockZeroRef`` is set (until Enable low or an
     accepted edge) and ``interlock_rejects`` counts it; an edge is consumed either way, so a refused
     or early edge never acts later by itself (a Run held high through enabling needs low, then high);
   * no valid command for ``watchdog_periods`` command periods while ENABLED or REMOTE_ACTIVE ->
     latch WATCHDOG; the ``estop`` fault -> latch ESTOP.  A latched fault makes every axis ramp to
     zero at its deceleration limit (STOPPING, then FAULT at standstill; DriveReady 0); a FaultReset
     rising edge with Enable high and a zero reference in FAULT, with the e-stop released, clears it
     (-> ENABLED; Run needs a new edge);
   * Local (``plc.remote = false``, ``--local`` or the live ``local`` fault): commands are judged and
     counted but their bits and references ignored, Remote = 0, a moving crane stops (STOPPING ->
     READY); back in Remote the controller must give a new Enable edge;
3. shapes each reference: clamped to +-100 % (flagged), zero inside the axis's dead band
   (``dead_band_pct``) or below its minimum speed (``min_speed_pct``); the drive model per axis (in
   the world, or here with ``--local-drives``) is a ramp generator at the acceleration/deceleration
   limits, a first-order velocity lag tau_c and the position integral; travel limit switches stop
   motion into the limit;
4. sends CraneStatus and the two position frames every 20 ms (through the send-side wire faults),
   each published on ``Keys.wire_tx("crane")``; the positions are those of an encoder: the true
   position plus Gaussian noise (``position_noise_mm``, a seeded RNG), quantised to
   ``position_resolution_mm``;
5. publishes the trolley position (TROLLEY_POSITION: x = trolley, y = bridge, z = hoist, metres,
   world frame) and its truth (CRANE_TRUTH) on the backplane.

The e-stop bit is a report only: this emulator, like the interface it models, is **not a safety
function**.

Receive stamps (``t_ns`` of wire_rx events, and the watchdog's time base) are the kernel's socket
receive time converted to CLOCK_MONOTONIC, as a CAN controller's hardware timestamp would be, so the
one-way latency a harness computes from them does not include this loop's 1 ms polling delay.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time
from dataclasses import asdict, dataclass, field, fields, replace
from importlib.resources import files
from pathlib import Path
from typing import Any

from rcbench.validate import check_finite, check_positive
from rcbench.tomlfile import ConfigError, loads_toml, no_unknown, read_toml, table
from rcbench.emulators.base import Emulator, process_main
from rcbench.emulators.faults import FaultSettings, WireFaults, add_fault_arguments, faults_from_args
from rcbench.protocols import crane as proto
from rcbench.protocols.backplane import (DEFAULT_BASE_PORT, DEFAULT_BENCH, DRIVE_SETPOINT, TROLLEY_POSITION,
                                         WIRE_EVENT, WORLD_MEASUREMENT, BackplaneConfig, SampleScheduler,
                                         payload_digest, split_world_measurement)
from rcbench.protocols.canbus import DEFAULT_CHANNEL_SPEC, SPEC_HELP, open_bus, parse_channel_spec
from rcbench.protocols.timestamps import realtime_offset_ns, realtime_to_monotonic_ns
from rcbench.protocols.crane import (AXES, CraneCommand, CraneFrameError, CranePosition, CraneState, CraneStatus,
                                     FaultBits, LimitBits, WireVerdict)

CONFIG_RESOURCE = "crane.toml"
#: Below this speed with a zero ramp setpoint an axis is at standstill (its brake closes).
STANDSTILL_MPS = 1e-3
#: A tick later than this is not integrated as one step (e.g. after ``freeze``): the gap is skipped.
MAX_STEP_S = 0.05
#: Frames handled per tick at most, so a flood cannot starve the loop (the rest waits in the socket).
#: A tick that stops at this cap has not drained its input, so it does not judge the watchdog: a PLC
#: that was paused with frames queued reads them all before it decides that none came.
MAX_RX_PER_TICK = 500
#: ... but a flood that never drains does not silence the watchdog for ever: after this many
#: consecutive undrained ticks it judges what it has read.
MAX_UNDRAINED_TICKS = 100
#: Rejected-frame events are rate-limited per verdict (the counters count every one).
REJECT_EVENT_INTERVAL_NS = 1_000_000_000
#: the drive set-point is repeated this often even when it did not change (a restarted world picks it up)
SETPOINT_KEEPALIVE_S = 0.1
#: how often the PLC tells the world its drive parameters (it also does at start)
CONFIG_PERIOD_S = 0.5
#: a drive measurement is extrapolated with its speed for at most this long (then held)
MAX_EXTRAPOLATION_S = 0.05
#: in STOPPING the PLC looks at the drives this often for standstill
STANDSTILL_POLL_S = 0.01
#: axis -> world coordinate it moves along
AXIS_WORLD = {"trolley": "x", "bridge": "y", "hoist": "z"}

_REASON_VERDICT = {"length": WireVerdict.LENGTH, "crc": WireVerdict.CRC}


# --- configuration ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class AxisConfig:
    rated_speed_mps: float
    accel_mps2: float
    decel_mps2: float
    tau_c_s: float
    min_m: float
    max_m: float
    #: a reference within +-dead_band_pct of rated speed is zero (and counts as zero for the interlock)
    dead_band_pct: float = 0.05
    #: a reference outside the dead band that asks less than this (% of rated) gives zero speed
    min_speed_pct: float = 0.1

    def validate(self, where: str) -> None:
        for name in ("rated_speed_mps", "accel_mps2", "decel_mps2", "tau_c_s"):
            check_positive(f"{where}.{name}", getattr(self, name))
        for name in ("dead_band_pct", "min_speed_pct"):
            value = getattr(self, name)
            check_finite(f"{where}.{name}", value)
            if not 0.0 <= value < 100.0:
                raise ValueError(f"{where}.{name} must be in [0, 100) % of rated speed, got {value!r}")
        for name in ("min_m", "max_m"):
            value = getattr(self, name)
            check_finite(f"{where}.{name}", value)
            if abs(value) > proto.POSITION_LIMIT_M:
                raise ValueError(f"{where}.{name} = {value} m is outside the position signal's range "
                                 f"+-{proto.POSITION_LIMIT_M:.3f} m")
        if self.min_m >= self.max_m:
            raise ValueError(f"{where}: min_m ({self.min_m}) must be below max_m ({self.max_m})")

    @property
    def dead_band_raw(self) -> int:
        """The dead band in raw reference units (0.01 %)."""
        return int(round(self.dead_band_pct / 100.0 * proto.REF_FULL_SCALE))

    def shaped_speed_mps(self, ref: int) -> float:
        """The speed the PLC asks of the drive for a clamped raw reference: zero inside the dead band
        and below the minimum speed."""
        if abs(ref) <= self.dead_band_raw:
            return 0.0
        if abs(ref) * 100.0 < self.min_speed_pct * proto.REF_FULL_SCALE:
            return 0.0
        return proto.ref_to_speed(ref, self.rated_speed_mps)


def _default_axes() -> dict[str, AxisConfig]:
    rated = proto.DEFAULT_RATED_SPEEDS
    return {
        "bridge": AxisConfig(rated.bridge, 0.5, 0.5, 0.1, -10.0, 10.0),
        "trolley": AxisConfig(rated.trolley, 0.5, 0.5, 0.1, -5.0, 5.0),
        "hoist": AxisConfig(rated.hoist, 0.3, 0.3, 0.1, 0.3, 4.0),
    }


@dataclass(frozen=True)
class CraneConfig:
    """Emulator settings; the TOML layout is ``[plc]``, ``[initial_position_m]``, ``[axes.<axis>]``."""

    channel: str = DEFAULT_CHANNEL_SPEC
    command_period_s: float = proto.COMMAND_PERIOD_S
    watchdog_periods: int = 3
    status_period_s: float = proto.STATUS_PERIOD_S
    feedback_period_s: float = proto.POSITION_PERIOD_S
    boot_s: float = 0.2
    tick_s: float = 0.001
    drive_dead_time_s: float = 0.005
    #: the Remote/Local key switch: False = Local, the CAN commands are ignored
    remote: bool = True
    #: position feedback as an encoder gives it: Gaussian noise (std), then quantised to the resolution
    position_resolution_mm: float = 0.1
    position_noise_mm: float = 0.05
    initial_position_m: dict[str, float] = field(default_factory=lambda: {"x": 0.57587, "y": 0.0, "z": 1.5})
    axes: dict[str, AxisConfig] = field(default_factory=_default_axes)

    def __post_init__(self) -> None:
        parse_channel_spec(self.channel)
        for name in ("command_period_s", "status_period_s", "feedback_period_s"):
            check_positive(f"plc.{name}", getattr(self, name))
        if not (0.0 <= self.boot_s <= 60.0):
            raise ValueError(f"plc.boot_s must be in 0..60 s, got {self.boot_s!r}")
        if not (0.0 < self.tick_s <= 0.01):
            raise ValueError(f"plc.tick_s must be in (0, 0.01] s, got {self.tick_s!r}")
        if not isinstance(self.remote, bool):
            raise ValueError(f"plc.remote must be true or false, got {self.remote!r}")
        check_positive("plc.position_resolution_mm", self.position_resolution_mm)
        steps = self.position_resolution_mm / proto.POSITION_SCALE_MM
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"plc.position_resolution_mm must be a multiple of the position signal's "
                             f"{proto.POSITION_SCALE_MM} mm LSB, got {self.position_resolution_mm!r}")
        check_finite("plc.position_noise_mm", self.position_noise_mm)
        if self.position_noise_mm < 0:
            raise ValueError(f"plc.position_noise_mm must be >= 0, got {self.position_noise_mm!r}")
        if isinstance(self.watchdog_periods, bool) or not isinstance(self.watchdog_periods, int) \
                or self.watchdog_periods < 1:
            raise ValueError(f"plc.watchdog_periods must be an integer >= 1, got {self.watchdog_periods!r}")
        if set(self.axes) != set(AXES):
            raise ValueError(f"axes: expected exactly {list(AXES)}, got {sorted(self.axes)}")
        if set(self.initial_position_m) != set(AXIS_WORLD.values()):
            raise ValueError(f"initial_position_m: expected keys x, y, z, got {sorted(self.initial_position_m)}")
        for axis, cfg in self.axes.items():
            cfg.validate(f"axes.{axis}")
            start = self.initial_position(axis)
            check_finite(f"initial_position_m.{AXIS_WORLD[axis]}", start)
            if not (cfg.min_m <= start <= cfg.max_m):
                raise ValueError(f"initial_position_m.{AXIS_WORLD[axis]} = {start} m is outside the {axis} "
                                 f"travel limits [{cfg.min_m}, {cfg.max_m}] m")

    def initial_position(self, axis: str) -> float:
        return self.initial_position_m[AXIS_WORLD[axis]]

    @property
    def rated_speeds(self) -> proto.RatedSpeeds:
        return proto.RatedSpeeds(*(self.axes[a].rated_speed_mps for a in AXES))

    @property
    def watchdog_s(self) -> float:
        return self.watchdog_periods * self.command_period_s

    def world_drive_config(self, instance: int) -> dict[str, Any]:
        """What the world needs to move these drives (sent on :meth:`Keys.device_config`)."""
        return {"instance": instance, "dead_time_s": self.drive_dead_time_s,
                "start_m": {a: self.initial_position(a) for a in AXES},
                "axes": {a: asdict(c) for a, c in self.axes.items()}}

    def with_tau_c(self, tau_c_s: float) -> "CraneConfig":
        return replace(self, axes={a: replace(c, tau_c_s=tau_c_s) for a, c in self.axes.items()})

    def to_mapping(self) -> dict[str, Any]:
        """The TOML layout of this configuration (inverse of :meth:`from_mapping`)."""
        plc = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("initial_position_m", "axes")}
        return {"plc": plc, "initial_position_m": dict(self.initial_position_m),
                "axes": {a: asdict(c) for a, c in self.axes.items()}}

    @classmethod
    def from_mapping(cls, data: dict[str, Any], source: str = "crane config") -> "CraneConfig":
        """Build from the TOML layout; missing keys keep the defaults, unknown keys are errors."""
        try:
            return cls._from_mapping(data)
        except (ValueError, TypeError, OverflowError) as exc:    # (OverflowError: a 400-digit integer)
            raise ConfigError(f"{source}: {exc}") from None

    @classmethod
    def _from_mapping(cls, data: dict[str, Any]) -> "CraneConfig":
        default = cls()
        no_unknown(data, {"plc", "initial_position_m", "axes"}, "")
        plc = _table(data, "plc")
        plc_fields = {f.name: f for f in fields(cls) if f.name not in ("initial_position_m", "axes")}
        no_unknown(plc, plc_fields, "plc")
        kwargs: dict[str, Any] = {}
        for name, value in plc.items():
            expected = type(getattr(default, name))
            kwargs[name] = _typed(f"plc.{name}", value, expected)
        start = _table(data, "initial_position_m")
        no_unknown(start, {"x", "y", "z"}, "initial_position_m")
        position = dict(default.initial_position_m)
        position.update({k: _typed(f"initial_position_m.{k}", v, float) for k, v in start.items()})
        axes_table = _table(data, "axes")
        no_unknown(axes_table, set(AXES), "axes")
        axes = dict(default.axes)
        for axis, values in axes_table.items():
            values = table(values, f"axes.{axis}")
            no_unknown(values, {f.name for f in fields(AxisConfig)}, f"axes.{axis}")
            axes[axis] = replace(axes[axis], **{k: _typed(f"axes.{axis}.{k}", v, float) for k, v in values.items()})
        return cls(**kwargs, initial_position_m=position, axes=axes)


def load_config(path: str | Path | None = None) -> CraneConfig:
    """The packaged ``crane.toml``, overridden key by key by the file at ``path`` if given."""
    base = loads_toml((files("rcbench.emulators") / CONFIG_RESOURCE).read_text(encoding="utf-8"), CONFIG_RESOURCE)
    config = CraneConfig.from_mapping(base, CONFIG_RESOURCE)
    if path is None:
        return config
    path = Path(path)
    override = read_toml(path)
    return CraneConfig.from_mapping(_deep_merge(config.to_mapping(), override), str(path))


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    return table(data.get(key, {}), key)


def _typed(key: str, value: Any, expected: type) -> Any:
    if expected is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a number, got {value!r}")
        return float(value)
    if expected is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an integer, got {value!r}")
        return value
    if not isinstance(value, expected):
        raise ValueError(f"{key} must be a {expected.__name__}, got {value!r}")
    return value


# --- drive model -------------------------------------------------------------------------------------

class AxisDrive:
    """One crane axis: ramp generator (accel/decel limits) -> first-order lag tau_c -> position."""

    def __init__(self, name: str, config: AxisConfig, position_m: float) -> None:
        self.name = name
        self.config = config
        self.cmd_mps = 0.0        # speed asked of the drive this step (before limit switches)
        self.setpoint_mps = 0.0   # ramp generator output
        self.v_mps = 0.0          # actual speed
        self.x_m = position_m

    @property
    def at_min(self) -> bool:
        return self.x_m <= self.config.min_m

    @property
    def at_max(self) -> bool:
        return self.x_m >= self.config.max_m

    @property
    def standstill(self) -> bool:
        return self.setpoint_mps == 0.0 and abs(self.v_mps) < STANDSTILL_MPS

    def step(self, dt_s: float, target_mps: float) -> None:
        cfg = self.config
        self.cmd_mps = target_mps
        if target_mps == 0.0 and self.setpoint_mps == 0.0 and self.v_mps == 0.0:
            return                # at standstill and asked to stay: brake closed, nothing moves
        # A limit switch stops motion further into the limit; moving away is allowed.
        if (self.at_max and target_mps > 0.0) or (self.at_min and target_mps < 0.0):
            target_mps = 0.0
        sp = self.setpoint_mps
        slowing = (sp > 0.0 and target_mps < sp) or (sp < 0.0 and target_mps > sp)
        max_change = (cfg.decel_mps2 if slowing else cfg.accel_mps2) * dt_s
        sp += max(-max_change, min(max_change, target_mps - sp))
        self.setpoint_mps = sp
        self.v_mps += (sp - self.v_mps) * (1.0 - math.exp(-dt_s / cfg.tau_c_s))
        if self.standstill:
            self.v_mps = 0.0      # brake closed
        self.x_m += self.v_mps * dt_s


# --- the emulator ------------------------------------------------------------------------------------

class CraneEmulator(Emulator):
    """The PLC: CAN protocol, state machine and watchdog; the drives move in the world.

    Event-driven: the loop wakes when a frame arrives on the bus (its fd) or a deadline is due (the
    cyclic status and feedback frames, the watchdog, the boot time, a fault-delayed frame).  The speed
    each drive is asked for goes to the world when it changes (and every :data:`SETPOINT_KEEPALIVE_S`);
    the drives' state comes back from the world's latest measurement, extrapolated to now.
    ``local_drives=True`` (tests, ``--local-drives``: a PLC without a world) integrates the drives here,
    once per wake.
    """

    name = "crane"

    def __init__(self, backplane: BackplaneConfig, config: CraneConfig | None = None,
                 faults: FaultSettings | None = None, seed: int | None = None, bus=None, local_drives: bool = False) -> None:
        config = config or CraneConfig()
        super().__init__(backplane, faults, tick_s=config.tick_s, seed=seed)
        self.config = config
        self.local_drives = local_drives
        self.instance = 0
        self._sent_targets: tuple[float, ...] | None = None
        self._next_setpoint_ns = 0
        self._next_config_ns = 0
        self._meas_t_ns: int | None = None
        self._meas_sub = self._pub_setpoint = self._pub_config = None
        self._reads: SampleScheduler | None = None     # tells the world when this PLC reads the drives
        self.bus = bus                          # injected (tests) or opened in setup()
        self._owns_bus = bus is None
        self.drives = {axis: AxisDrive(axis, config.axes[axis], config.initial_position(axis)) for axis in AXES}
        self.state = CraneState.OFF
        self.latched = FaultBits.NONE
        self._rx_faults: WireFaults = WireFaults(self.rng, in_order=True)    # a bus never reorders frames
        self._tx_faults: WireFaults = WireFaults(self.rng, in_order=True)
        self._prev_counter: int | None = None
        self._last_valid_ns: int | None = None
        self._requests_mps = (0.0, 0.0, 0.0)    # shaped speed requests of the last valid command
        self._enable = False                    # Enable / Run of the last valid command (False in Local)
        self._run_bit = False
        # the bits of the previous valid command, for edge detection (True: no edge until seen low)
        self._prev_enable = self._prev_run = self._prev_reset = False
        self._prev_run_raw = False              # Run as sent, with or without Enable
        self._interlock = False                 # InterlockZeroRef: the last edge was refused
        # a stop ends ENABLED only if it was a Run-low stop with Enable held throughout; any other
        # (Enable low, Local, a fault) ends READY: the next start needs its Enable edge again
        self._stop_to_enabled = False
        self._was_remote = config.remote
        # encoder noise: its own stream of the per-run seed, so the wire faults' pattern stays the seed's
        self._encoder_rng = random.Random(f"{self.seed}/encoder")
        self._overspeed = False
        self._crc_seen = False                  # since the last status frame
        self._stale_seen = False
        self._start_ns: int | None = None
        # the drives are online once the world runs this instance's configuration (boot waits for it)
        self._drives_online = True
        self._last_tick_ns = 0
        self._next_status_ns = 0
        self._next_feedback_ns = 0
        self._status_counter = 0
        self._feedback_counter = 0
        self._last_reject_event_ns: dict[WireVerdict, int] = {}
        self._undrained_ticks = 0
        self.last_watchdog_trip: dict[str, Any] | None = None
        self.counters = {name: 0 for name in (
            "rx_valid", "rx_crc", "rx_stale", "rx_length", "rx_unknown_id", "rx_format", "rx_undecodable",
            "rx_lost_commands", "rx_echoes", "tx_frames", "tx_errors", "watchdog_trips", "estops", "bad_measurements",
            "interlock_rejects", "fault_resets", "fault_resets_ignored", "run_without_enable", "rx_ignored_local")}
        self._pub_position = self._pub_truth = self._pub_rx = self._pub_tx = None

    # --- Emulator interface ------------------------------------------------------------------
    def setup(self) -> None:
        import zenoh

        if self.bus is None:
            self.bus = open_bus(self.config.channel)
        keys, s = self.keys, self.session
        self.instance = time.monotonic_ns()
        if self.local_drives:
            self._pub_position = s.declare_publisher(keys.trolley_position)
        else:
            self._meas_sub = s.declare_subscriber(keys.world_measurement, zenoh.handlers.RingChannel(1))
            self._drives_online = False
            self._pub_setpoint = s.declare_publisher(keys.drive_setpoint, express=True)
            self._pub_config = s.declare_publisher(keys.device_config(self.name))
            self._reads = SampleScheduler(s.declare_publisher(keys.sample_schedule(self.name), express=True))
            self._reads.cancel(1, always=True)     # an earlier instance's feedback grid, if it had its own
            self._publish_config(time.monotonic_ns())
        # telemetry for the recording, in batches (one put per batch): wire events, and the truth at the
        # feedback period (the recorder stores each sample as a message of its own)
        self._pub_truth = self.batch(s.declare_publisher(keys.truth(self.name)))
        self._pub_rx = self.batch(s.declare_publisher(keys.wire_rx(self.name)))
        self._pub_tx = self.batch(s.declare_publisher(keys.wire_tx(self.name)))

    def teardown(self) -> None:
        if self._reads is not None:
            self._reads.cancel_all()
        for pub in (self._pub_position, self._pub_setpoint, self._pub_config, self._meas_sub):
            if pub is not None:
                pub.undeclare()
        self._pub_position = self._pub_truth = self._pub_rx = self._pub_tx = None
        self._pub_setpoint = self._pub_config = self._meas_sub = self._reads = None
        if self.bus is not None and self._owns_bus:
            self.bus.shutdown()
            self.bus = None

    def wait_fds(self) -> list[int]:
        try:
            return [self.bus.fileno()]
        except (AttributeError, NotImplementedError, OSError):
            return []          # a bus without a file descriptor (python-can virtual): deadlines only

    def next_deadline_ns(self, now_ns: int) -> int:
        if self._start_ns is None:
            return now_ns
        if self.local_drives or not self.wait_fds():
            return now_ns + int(self.tick_s * 1e9)           # integrate here / no fd to wait on: tick
        deadlines = [self._next_status_ns, self._next_feedback_ns]
        if self.state == CraneState.OFF:
            deadlines.append(self._start_ns + int(self.config.boot_s * 1e9))
        elif self.state in (CraneState.ENABLED, CraneState.REMOTE_ACTIVE) and self._last_valid_ns is not None:
            deadlines.append(self._last_valid_ns + int(self.config.watchdog_s * 1e9) + 1)
        elif self.state == CraneState.STOPPING:
            deadlines.append(now_ns + int(STANDSTILL_POLL_S * 1e9))
        if self._pub_setpoint is not None:
            deadlines += [self._next_setpoint_ns, self._next_config_ns]
        for queue in (self._rx_faults, self._tx_faults):
            due = queue.next_due_ns()
            if due is not None:
                deadlines.append(due)
        return min(deadlines)

    def tick(self, now_ns: int) -> None:
        if self._start_ns is None:
            self._start_ns = self._last_tick_ns = self._next_status_ns = self._next_feedback_ns = now_ns
        dt_s = (now_ns - self._last_tick_ns) / 1e9
        self._last_tick_ns = now_ns
        if dt_s > MAX_STEP_S:
            dt_s = self.tick_s
        drained = self._receive(now_ns)
        self._undrained_ticks = 0 if drained else self._undrained_ticks + 1
        self._supervise(now_ns, judge_watchdog=self._undrained_ticks == 0
                        or self._undrained_ticks >= MAX_UNDRAINED_TICKS)
        if self.local_drives:
            self._integrate(dt_s)
        else:
            self._send_setpoint(now_ns)
            self._sync_drives(now_ns)
        self._publish_physics(now_ns)         # before the status frame clears the per-status flags
        self._transmit(now_ns)
        if self._pub_config is not None and now_ns >= self._next_config_ns:
            self._publish_config(now_ns)

    def status(self) -> dict[str, Any]:
        return {
            "state": self.state.name,
            "fault_bits": _flag_names(self.reported_faults()),   # ("faults" is the base's injected faults)
            "drives_online": self._drives_online,
            "latched_bits": _flag_names(self.latched),
            "limit_bits": _flag_names(self.limits()),
            "enable": self._enable,
            "run": self._run_bit,
            "remote": self.remote,
            "drive_ready": self.drive_ready,
            "brake_released": self.brake_released,
            "interlock_zero_ref": self._interlock,
            "interface_version": proto.INTERFACE_VERSION,
            "channel": self.config.channel,
            "position_m": {a: round(d.x_m, 6) for a, d in self.drives.items()},
            "speed_mps": {a: round(d.v_mps, 6) for a, d in self.drives.items()},
            "last_watchdog_trip": self.last_watchdog_trip,
            "rx_dropped_by_fault": self._rx_faults.dropped,
            "tx_dropped_by_fault": self._tx_faults.dropped,
            **self.counters,
        }

    def on_faults_changed(self, old: FaultSettings, new: FaultSettings) -> None:
        if new.estop and not old.estop:
            self._latch(FaultBits.ESTOP, "e-stop opened")
        elif old.estop and not new.estop:
            self.event("info", "e-stop released; clear the latched fault with a FaultReset edge (Enable high, "
                       "zero reference)")
        if new.local != old.local:
            self.event("warning" if new.local else "info",
                       "Remote/Local switch: " + ("Local (CAN commands ignored)" if new.local else
                                                  "Remote (a new Enable edge is needed)"))

    # --- state -------------------------------------------------------------------------------
    @property
    def remote(self) -> bool:
        """The Remote/Local switch: the configuration's position unless the ``local`` fault turns it."""
        return self.config.remote and not self.faults.local

    @property
    def drive_ready(self) -> bool:
        """DriveReady: booted and no latched fault."""
        return self.state != CraneState.OFF and not self.latched

    @property
    def brake_released(self) -> bool:
        """BrakeReleased: running, or still moving while stopping."""
        return self.state == CraneState.REMOTE_ACTIVE or (
            self.state == CraneState.STOPPING and not all(d.standstill for d in self.drives.values()))

    def limits(self) -> LimitBits:
        bits = LimitBits.NONE
        for axis, drive in self.drives.items():
            if drive.at_min:
                bits |= LimitBits.for_axis(axis, upper=False)
            if drive.at_max:
                bits |= LimitBits.for_axis(axis, upper=True)
        return bits

    def reported_faults(self) -> FaultBits:
        bits = self.latched
        if self._crc_seen:
            bits |= FaultBits.CRC
        if self._stale_seen:
            bits |= FaultBits.STALE_COUNTER
        if self._overspeed:
            bits |= FaultBits.OVERSPEED_REQUEST
        if self.limits():
            bits |= FaultBits.LIMIT_SWITCH
        return bits

    def _stop(self, reason: str, to_enabled: bool = False) -> None:
        """Ramp every axis to zero (STOPPING); ``to_enabled``: a Run-low stop, which ends ENABLED."""
        self._stop_to_enabled = to_enabled
        self._set_state(CraneState.STOPPING, reason)

    def _set_state(self, state: CraneState, reason: str) -> None:
        if state != self.state:
            self.event("info", f"state {self.state.name} -> {state.name}: {reason}",
                       state=state.name, previous=self.state.name)
            self.state = state

    def _latch(self, bits: FaultBits, reason: str, **fields: Any) -> None:
        new = bits & ~self.latched
        if not new:
            return
        self.latched |= new
        if FaultBits.ESTOP in new:
            self.counters["estops"] += 1
        self.event("warning", f"fault latched: {reason}", fault=_flag_names(new), **fields)
        if self.state in (CraneState.READY, CraneState.ENABLED, CraneState.REMOTE_ACTIVE):
            self._stop(reason)

    # --- receive -----------------------------------------------------------------------------
    def _receive(self, now_ns: int) -> bool:
        """Read the bus (at most :data:`MAX_RX_PER_TICK` frames); True if it is now empty."""
        import can

        # CLOCK_REALTIME (the kernel's receive stamp) -> CLOCK_MONOTONIC offset, once per drain.
        offset_ns = realtime_offset_ns()
        drained = False
        for _ in range(MAX_RX_PER_TICK):
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError, ValueError):
                self.counters["rx_undecodable"] += 1   # not even a CAN frame (garbage datagram)
                continue
            if msg is None:
                drained = True
                break
            if not msg.is_extended_id and msg.arbitration_id in proto.PLC_TX_IDS:
                self.counters["rx_echoes"] += 1        # our own frames, echoed by udp_multicast
                continue
            self._rx_faults.submit(_monotonic_stamp(msg.timestamp, offset_ns, now_ns), msg, self.faults)
        # a frame's stamp is its arrival on the wire -- the kernel's, plus any injected bus delay -- as a CAN
        # controller's hardware stamp would be: never when this loop got round to it
        for arrival_ns, msg in self._rx_faults.due_with_time(max(now_ns, time.monotonic_ns())):
            self._handle_frame(arrival_ns, msg)
        return drained

    def _handle_frame(self, t_ns: int, msg) -> None:
        data = bytes(msg.data)
        verdict, command = self._judge(msg, data)
        self._pub_rx.add(t_ns, WIRE_EVENT.pack(t_ns, msg.arbitration_id, len(data), payload_digest(data), verdict))
        if command is not None:
            self._accept(command, t_ns)
        else:
            self._count_reject(verdict, msg, data, t_ns)

    def _judge(self, msg, data: bytes) -> tuple[WireVerdict, CraneCommand | None]:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            return WireVerdict.FORMAT, None
        if msg.arbitration_id != proto.COMMAND_ID:
            return WireVerdict.UNKNOWN_ID, None
        if msg.dlc != len(data):
            return WireVerdict.LENGTH, None
        try:
            command = proto.decode_command(data)
        except CraneFrameError as exc:
            return _REASON_VERDICT.get(exc.reason, WireVerdict.FORMAT), None
        if not proto.counter_advanced(self._prev_counter, command.counter):
            return WireVerdict.STALE, None
        return WireVerdict.VALID, command

    def _count_reject(self, verdict: WireVerdict, msg, data: bytes, t_ns: int) -> None:
        key = {WireVerdict.CRC: "rx_crc", WireVerdict.STALE: "rx_stale", WireVerdict.LENGTH: "rx_length",
               WireVerdict.UNKNOWN_ID: "rx_unknown_id", WireVerdict.FORMAT: "rx_format"}[verdict]
        self.counters[key] += 1
        if verdict == WireVerdict.CRC:
            self._crc_seen = True
        elif verdict == WireVerdict.STALE:
            self._stale_seen = True
        last = self._last_reject_event_ns.get(verdict)
        if last is None or t_ns - last >= REJECT_EVENT_INTERVAL_NS:
            self._last_reject_event_ns[verdict] = t_ns
            self.event("warning", f"frame rejected: {verdict.name.lower()}", can_id=msg.arbitration_id,
                       data=data.hex(), count=self.counters[key])

    def _accept(self, command: CraneCommand, t_ns: int) -> None:
        if self._prev_counter is not None:
            self.counters["rx_lost_commands"] += proto.counter_delta(self._prev_counter, command.counter) - 1
        self._prev_counter = command.counter
        self._last_valid_ns = t_ns
        self.counters["rx_valid"] += 1
        if not self.remote:
            # Local: the pendant has the crane; the frame was judged and counted, its content is ignored
            self.counters["rx_ignored_local"] += 1
            self._enable = self._run_bit = self._overspeed = False
            self._requests_mps = (0.0, 0.0, 0.0)
            return
        clamped = [proto.clamp_ref(ref) for ref in command.refs]
        self._overspeed = any(flag for _, flag in clamped)
        axes = [self.config.axes[axis] for axis in AXES]
        self._requests_mps = tuple(cfg.shaped_speed_mps(ref) for cfg, (ref, _) in zip(axes, clamped))
        zero_ref = all(abs(ref) <= cfg.dead_band_raw for cfg, (ref, _) in zip(axes, clamped))
        enable, run, reset = command.enable, command.run and command.enable, command.fault_reset
        if command.run and not command.enable and not self._prev_run_raw:
            self.counters["run_without_enable"] += 1      # ignored: Run counts only under the dead-man
        self._prev_run_raw = command.run
        rise_enable, rise_run, rise_reset = (enable and not self._prev_enable, run and not self._prev_run,
                                             reset and not self._prev_reset)
        self._prev_enable, self._prev_run, self._prev_reset = enable, run, reset
        self._enable, self._run_bit = enable, run
        if not enable:
            self._interlock = False
        if self.state == CraneState.OFF:
            return
        if self.latched:
            if rise_reset:
                self._fault_reset(enable, zero_ref, command)
            return
        if self.state == CraneState.READY:
            if rise_enable and self._interlock_ok(zero_ref, "Enable", command):
                self._set_state(CraneState.ENABLED, "Enable high, zero reference")
        elif self.state == CraneState.ENABLED:
            if not enable:
                self._set_state(CraneState.READY, "Enable low")
            elif rise_run and self._interlock_ok(zero_ref, "Run", command):
                self._set_state(CraneState.REMOTE_ACTIVE, "Run high, zero reference: brake released")
        elif self.state == CraneState.REMOTE_ACTIVE:
            if not enable:
                self._stop("Enable low")
            elif not run:
                self._stop("Run low", to_enabled=True)
        elif self.state == CraneState.STOPPING and not enable:
            self._stop_to_enabled = False       # Enable dropped while stopping: ends READY

    def _interlock_ok(self, zero_ref: bool, what: str, command: CraneCommand) -> bool:
        """The zero-reference interlock for an edge of ``what``: False (refused, flagged, counted) when a
        reference is outside its dead band."""
        if zero_ref:
            self._interlock = False
            return True
        self._interlock = True
        self.counters["interlock_rejects"] += 1
        self.event("warning", f"{what} edge refused by the zero-reference interlock: references "
                   f"{list(command.refs)} (0.01 %) are not all zero; send it again with zero references",
                   refs=list(command.refs), count=self.counters["interlock_rejects"])
        return False

    def _fault_reset(self, enable: bool, zero_ref: bool, command: CraneCommand) -> None:
        if not enable:
            why = "Enable is low"
        elif self.state != CraneState.FAULT:
            why = "not yet at standstill"
        elif self.faults.estop:
            why = "e-stop still open"
        else:
            if not self._interlock_ok(zero_ref, "FaultReset", command):
                return
            cleared, self.latched = self.latched, FaultBits.NONE
            self.counters["fault_resets"] += 1
            self.event("info", "latched fault cleared by FaultReset", cleared=_flag_names(cleared))
            self._set_state(CraneState.ENABLED, "fault reset, Enable high")
            return
        self.counters["fault_resets_ignored"] += 1
        self.event("warning", f"FaultReset ignored: {why}; give a new FaultReset edge (Enable high, zero reference)")

    # --- supervise, integrate ----------------------------------------------------------------
    def _supervise(self, now_ns: int, judge_watchdog: bool = True) -> None:
        if self.state == CraneState.OFF and now_ns - self._start_ns >= self.config.boot_s * 1e9 \
                and self._drives_online:
            self._set_state(CraneState.STOPPING if self.latched else CraneState.READY, "boot complete")
        if self.faults.estop and FaultBits.ESTOP not in self.latched:
            self._latch(FaultBits.ESTOP, "e-stop opened")
        remote = self.remote
        if remote != self._was_remote:
            self._was_remote = remote
            # either way the controller must show a new edge of every bit before it acts
            self._prev_enable = self._prev_run = self._prev_reset = True
            self._interlock = False
            if not remote:
                self._enable = self._run_bit = self._overspeed = False
                self._requests_mps = (0.0, 0.0, 0.0)
                if self.state == CraneState.REMOTE_ACTIVE:
                    self._stop("switched to Local")
                elif self.state == CraneState.STOPPING:
                    self._stop_to_enabled = False
                elif self.state == CraneState.ENABLED:
                    self._set_state(CraneState.READY, "switched to Local")
        if judge_watchdog and self.state in (CraneState.ENABLED, CraneState.REMOTE_ACTIVE) and \
                now_ns - self._last_valid_ns > self.config.watchdog_s * 1e9:
            since_ms = (now_ns - self._last_valid_ns) / 1e6
            self.counters["watchdog_trips"] += 1
            self.last_watchdog_trip = {"t_ns": now_ns, "last_valid_rx_ns": self._last_valid_ns,
                                       "since_last_valid_ms": round(since_ms, 3)}
            self._latch(FaultBits.WATCHDOG, f"no valid command for {since_ms:.1f} ms "
                        f"(limit {self.config.watchdog_s * 1e3:.1f} ms)", since_last_valid_ms=round(since_ms, 3))

    def drive_targets(self) -> tuple[float, ...]:
        """The speed each drive is asked for: the requests while remote active, else zero (a stop)."""
        active = self.state == CraneState.REMOTE_ACTIVE
        return tuple(request if active else 0.0 for request in self._requests_mps)

    def _integrate(self, dt_s: float) -> None:
        for axis, target in zip(AXES, self.drive_targets()):
            self.drives[axis].step(dt_s, target)
        self._check_standstill()

    def _check_standstill(self) -> None:
        if self.state == CraneState.STOPPING and all(d.standstill for d in self.drives.values()):
            if self.latched:
                self._set_state(CraneState.FAULT, "standstill")
            elif self._stop_to_enabled and self._enable and self.remote:
                self._set_state(CraneState.ENABLED, "standstill after Run low, Enable held: brake closed")
            else:
                self._set_state(CraneState.READY, "standstill: brake closed")

    def _send_setpoint(self, now_ns: int) -> None:
        targets = self.drive_targets()
        if targets == self._sent_targets and now_ns < self._next_setpoint_ns:
            return
        stamp = self._last_valid_ns if targets != self._sent_targets and self._last_valid_ns else now_ns
        self._pub_setpoint.put(DRIVE_SETPOINT.pack(min(stamp, now_ns), *targets))
        self._sent_targets = targets
        self._next_setpoint_ns = now_ns + int(SETPOINT_KEEPALIVE_S * 1e9)

    def _sync_drives(self, now_ns: int) -> None:
        """The drives as the world's latest measurement has them, extrapolated to ``now_ns``."""
        sample = self._meas_sub.try_recv()
        if sample is not None:
            try:
                _, m = split_world_measurement(WORLD_MEASUREMENT.unpack(bytes(sample.payload.to_bytes())))
            except ValueError:
                self.counters["bad_measurements"] += 1
                m = None
            if m is not None:
                if not self._drives_online and m[13] == self.instance:
                    self._drives_online = True
                    self.event("info", "drives online: the world runs this PLC's drive configuration")
                self._meas_t_ns = m[0]
                for k, axis in enumerate(AXES):
                    d = self.drives[axis]
                    d.cmd_mps, d.setpoint_mps, d.v_mps, d.x_m = m[1 + 4 * k:5 + 4 * k]
                self._meas_x_m = {axis: self.drives[axis].x_m for axis in AXES}
        if self._meas_t_ns is not None:
            ahead_s = min(max((now_ns - self._meas_t_ns) / 1e9, 0.0), MAX_EXTRAPOLATION_S)
            for axis in AXES:
                d = self.drives[axis]
                d.x_m = self._meas_x_m[axis] + d.v_mps * ahead_s
        self._check_standstill()

    def _announce_reads(self) -> None:
        """Tell the world when the drives are read next: the status and the position-feedback cycles (one
        grid when they coincide, as with the DBC's 20 ms each); called when a cycle's deadline advances, and
        the scheduler puts only when a grid starts or moves."""
        if self._reads is None:
            return
        status_period_ns = int(self.config.status_period_s * 1e9)
        feedback_period_ns = int(self.config.feedback_period_s * 1e9)
        self._reads.periodic(0, self._next_status_ns, status_period_ns)
        if feedback_period_ns == status_period_ns and (self._next_feedback_ns - self._next_status_ns) % status_period_ns == 0:
            self._reads.cancel(1)
        else:
            self._reads.periodic(1, self._next_feedback_ns, feedback_period_ns)

    def _publish_config(self, now_ns: int) -> None:
        # often at first (a world that comes up after this PLC must get it before motion starts)
        self._config_period_s = min(CONFIG_PERIOD_S, 2.0 * getattr(self, "_config_period_s", 0.025))
        self._next_config_ns = now_ns + int(self._config_period_s * 1e9)
        self._pub_config.put(json.dumps(self.config.world_drive_config(self.instance)))
        if self._reads is not None:
            self._reads.reannounce()

    # --- transmit, publish -------------------------------------------------------------------
    def _transmit(self, now_ns: int) -> None:
        grids_moved = now_ns >= self._next_status_ns or now_ns >= self._next_feedback_ns
        if now_ns >= self._next_status_ns:
            self._next_status_ns = _next_deadline(self._next_status_ns, now_ns, self.config.status_period_s)
            status = CraneStatus(self.state, self.reported_faults(), self.limits(), self.counters["rx_crc"],
                                 self.counters["rx_stale"], self._enable, self._status_counter,
                                 run_active=self._run_bit, remote=self.remote, drive_ready=self.drive_ready,
                                 brake_released=self.brake_released, interlock_zero_ref=self._interlock,
                                 interface_version=proto.INTERFACE_VERSION)
            self._status_counter = proto.next_counter(self._status_counter)
            self._crc_seen = self._stale_seen = False
            self._tx_faults.submit(now_ns, (proto.STATUS_ID, proto.encode_status(status)), self.faults)
        if now_ns >= self._next_feedback_ns:
            self._next_feedback_ns = _next_deadline(self._next_feedback_ns, now_ns, self.config.feedback_period_s)
            bridge, trolley, hoist = (self.encoder_mm(self.drives[a].x_m) for a in AXES)
            position = CranePosition(bridge, trolley, hoist, self._feedback_counter)
            self._feedback_counter = proto.next_counter(self._feedback_counter)
            for frame in proto.encode_feedback(position):
                self._tx_faults.submit(now_ns, frame, self.faults)
        if grids_moved:
            self._announce_reads()
        for can_id, data in self._tx_faults.due(now_ns):
            self._send(can_id, data)

    def encoder_mm(self, x_m: float) -> float:
        """An axis position as the encoder reports it: plus Gaussian noise, quantised to the resolution."""
        x_mm = x_m * 1e3
        if self.config.position_noise_mm:
            x_mm += self._encoder_rng.gauss(0.0, self.config.position_noise_mm)
        resolution = self.config.position_resolution_mm
        return round(x_mm / resolution) * resolution

    def _send(self, can_id: int, data: bytes) -> None:
        import can

        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        t_ns = time.monotonic_ns()
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as exc:
            self.counters["tx_errors"] += 1
            if self.counters["tx_errors"] == 1 or self.counters["tx_errors"] % 1000 == 0:
                self.event("warning", f"CAN send failed: {exc}", tx_errors=self.counters["tx_errors"])
            return
        self.counters["tx_frames"] += 1
        self._pub_tx.add(t_ns, WIRE_EVENT.pack(t_ns, can_id, len(data), payload_digest(data), WireVerdict.VALID))

    def _publish_physics(self, now_ns: int) -> None:
        d = self.drives
        if self._pub_position is not None:        # local drives; else the world publishes the trolley
            self._pub_position.put(TROLLEY_POSITION.pack(now_ns, d["trolley"].x_m, d["bridge"].x_m, d["hoist"].x_m))
        if now_ns < self._next_truth_ns:
            return
        self._next_truth_ns = max(self._next_truth_ns + int(self.config.feedback_period_s * 1e9), now_ns)
        if self.local_drives:
            t_ns, x = now_ns, [d[a].x_m for a in AXES]
        elif self._meas_t_ns is not None:
            # the drives as the world measured them, at the world's time (not extrapolated)
            t_ns, x = self._meas_t_ns, [self._meas_x_m[a] for a in AXES]
        else:
            return
        self._pub_truth.add(now_ns, proto.CRANE_TRUTH.pack(
            t_ns, int(self.state), int(self.reported_faults()),
            *(d[a].cmd_mps for a in AXES), *(d[a].v_mps for a in AXES), *x))


def _monotonic_stamp(timestamp_s: float, offset_ns: int, now_ns: int) -> int:
    """A bus receive timestamp (CLOCK_REALTIME seconds) as monotonic ns, or ``now_ns`` (the tick's
    time) when the bus gave none plausible; "now" is the later of the tick's time and the clock, so a
    synthetic clock ahead of the real one works too."""
    return realtime_to_monotonic_ns(int(timestamp_s * 1e9), max(now_ns, time.monotonic_ns()), offset_ns,
                                    fallback_ns=now_ns)


def _next_deadline(deadline_ns: int, now_ns: int, period_s: float) -> int:
    period_ns = int(period_s * 1e9)
    deadline_ns += period_ns
    return deadline_ns if deadline_ns > now_ns else now_ns + period_ns   # fell behind: resync


def _flag_names(bits) -> list[str]:
    return [m.name.lower() for m in type(bits) if m.value and m in bits]


# --- command line ------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, metavar="TOML",
                        help="crane settings overriding the packaged crane.toml key by key")
    parser.add_argument("--channel", default=None, metavar="SPEC", help=f"CAN channel: {SPEC_HELP}")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="backplane bench name (default %(default)s)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT,
                        help="backplane base port (default %(default)s)")
    parser.add_argument("--router", default=None, metavar="ENDPOINT", help="zenohd endpoint, e.g. tcp/10.0.0.2:7447")
    parser.add_argument("--tau-c-s", type=float, default=None, help="velocity lag tau_c of every axis (s)")
    parser.add_argument("--command-period-s", type=float, default=None, help="expected command period (s)")
    parser.add_argument("--boot-s", type=float, default=None, help="time in OFF before READY (s)")
    for coord, axis in (("x", "trolley"), ("y", "bridge"), ("z", "hoist")):
        parser.add_argument(f"--initial-{coord}-m", type=float, default=None,
                            help=f"initial {axis} position (world {coord}, m)")
    parser.add_argument("--local-drives", action="store_true",
                        help="integrate the drives in this process (a PLC without the world process)")
    parser.add_argument("--seed", type=int, default=None,
                        help="random seed of the fault injection (default: a new one per run, in the status)")
    parser.add_argument("--duration-s", type=float, default=None, help="exit after this many seconds")
    add_fault_arguments(parser)


def config_from_args(args: argparse.Namespace) -> CraneConfig:
    config = load_config(args.config)
    changes: dict[str, Any] = {}
    if args.channel is not None:
        changes["channel"] = args.channel
    if args.command_period_s is not None:
        changes["command_period_s"] = args.command_period_s
    if args.boot_s is not None:
        changes["boot_s"] = args.boot_s
    start = dict(config.initial_position_m)
    for coord in "xyz":
        value = getattr(args, f"initial_{coord}_m")
        if value is not None:
            start[coord] = value
    config = replace(config, initial_position_m=start, **changes)
    if args.tau_c_s is not None:
        config = config.with_tau_c(args.tau_c_s)
    return config


def build_from_args(args: argparse.Namespace) -> CraneEmulator:
    """The emulator described by parsed :func:`add_arguments` flags (``ValueError`` on bad settings)."""
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    return CraneEmulator(backplane, config_from_args(args), faults_from_args(args), seed=args.seed,
                         local_drives=args.local_drives)


def run(args: argparse.Namespace) -> int:
    emulator = build_from_args(args)
    emulator.install_signal_handlers()
    return emulator.run(args.duration_s)


def main(argv: list[str] | None = None) -> int:
    import can

    parser = argparse.ArgumentParser(prog="python -m rcbench.emulators.crane",
                                     description="crane PLC emulator (CAN velocity interface of crane.dbc)")
    add_arguments(parser)
    # OSError, CanError: e.g. a socketcan interface that is absent
    return process_main(argv, parser, run, "crane emulator", errors=(ValueError, OSError, can.CanError))


if __name__ == "__main__":
    raise SystemExit(main())
