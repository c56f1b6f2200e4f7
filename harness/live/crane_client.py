"""Controller side of the crane PLC CAN interface (design.md §2.3): the same class drives the emulator and
a real PLC, given a channel spec.

* :meth:`CraneClient.send_command` converts m/s to 0.01 % of the configured rated speeds, refuses
  non-finite input (``ValueError``), saturates at +-100 % (so a correct controller never trips the
  PLC's over-speed flag), advances the alive counter, seals the CRC and sends.  It returns a
  :class:`SentFrame` (monotonic send stamp and raw bytes) for the recorder.  The control bits are the
  PLC's (DBC 2.0): ``enable`` (dead-man, level), ``run`` (level; its rising edge starts) and
  ``fault_reset`` (edge).  The PLC accepts an Enable, Run or FaultReset edge only with zero speed
  references: start with Enable at zero speed, then Run at zero speed (the harness's start-up
  handshake, :meth:`rcbench.harness.live.runtime.ControlRuntime.start_crane`); clear a latched fault with a
  FaultReset pulse at zero speed.
* :func:`interface_problems`: what in a status forbids commanding the PLC (Local mode, another
  interface version), for the dry-run and the connect check.
* :meth:`CraneClient.poll` drains received frames without blocking: its own echoed commands are
  skipped (udp_multicast echoes), status and position frames are decoded, bad frames (length, CRC,
  unknown state, stale counter, unknown id) are counted and returned with their ``error`` for the
  recording, never raised.
* :meth:`CraneClient.send_robot_x` / :attr:`CraneClient.latest_robot_x_m`: the crane seen along the
  robot's x, through the :class:`AxisMapping` (which crane axis, which sign).  The emulated bench is
  trolley +1; for hardware the bench file must say (``[crane] robot_x_axis``, ``robot_x_sign``).
* The bus: any python-can interface (:func:`rcbench.protocols.canbus.open_bus`), with ``bitrate``
  and ``bus_options`` from the bench file.

Call ``send_command`` and ``poll`` from one thread (the control loop); the client holds no locks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

from rcbench.protocols import crane as proto
from rcbench.protocols.canbus import DEFAULT_CHANNEL_SPEC, open_bus
from rcbench.protocols.crane import CraneFrameError, CranePosition, CraneStatus, FeedbackFrame, RatedSpeeds
from rcbench.protocols.timestamps import realtime_offset_ns, realtime_to_monotonic_ns

#: At most this many frames per poll (the rest stays queued for the next one).
MAX_FRAMES_PER_POLL = 1000


@dataclass(frozen=True)
class AxisMapping:
    """The crane axis that moves along the robot's x, and its sign: +1 when the axis's positive
    direction is the robot's +x, -1 when it is the robot's -x."""

    axis: str = "trolley"
    sign: int = 1

    def __post_init__(self) -> None:
        if self.axis not in proto.AXES:
            raise ValueError(f"crane axis for the robot's x must be one of {', '.join(proto.AXES)}, got {self.axis!r}")
        if isinstance(self.sign, bool) or self.sign not in (1, -1):
            raise ValueError(f"crane axis sign for the robot's +x must be +1 or -1, got {self.sign!r}")

    def __str__(self) -> str:
        return f"{'+' if self.sign > 0 else '-'}{self.axis} = robot +x"


#: the emulated bench: the trolley runs along the robot's x, same sign
EMULATOR_AXIS_MAPPING = AxisMapping("trolley", 1)


@dataclass(frozen=True)
class SentFrame:
    t_ns: int          # time.monotonic_ns() just before the send call
    can_id: int
    data: bytes
    counter: int       # alive counter carried by the frame


@dataclass(frozen=True)
class ReceivedFrame:
    """One received frame.  ``t_ns``: monotonic ns when poll() read it; ``stamp_ns``: the bus's own
    receive timestamp (kernel, for udp_multicast/socketcan) converted to monotonic ns.  Exactly one
    of ``decoded`` and ``error`` is set; ``error`` is a CraneFrameError reason or ``"stale"`` /
    ``"unknown_id"`` / ``"format"``."""

    t_ns: int
    stamp_ns: int
    can_id: int
    data: bytes
    decoded: CraneStatus | FeedbackFrame | None
    error: str | None = None


def interface_problems(status: CraneStatus) -> list[str]:
    """Why this PLC must not be commanded, judged from one status frame (empty: nothing forbids it)."""
    problems = []
    if status.interface_version != proto.INTERFACE_VERSION:
        seen = ("0 (a version-1 PLC: one Enable bit, no Run, FaultReset or Remote)"
                if status.interface_version == 0 else str(status.interface_version))
        problems.append(f"the PLC speaks interface version {seen}; this harness speaks version "
                        f"{proto.INTERFACE_VERSION} ({proto.load_dbc().version}): give the PLC programmer "
                        f"protocols/crane.dbc")
        return problems             # its other bits mean something else (a version-1 PLC sends 0 there)
    if not status.remote:
        problems.append("the PLC is in Local mode (Remote = 0): switch it to Remote at the panel")
    return problems


class CraneClient:
    """Controller end of the crane CAN interface.  ``rated_speeds`` must match the PLC's."""

    def __init__(self, channel: str = DEFAULT_CHANNEL_SPEC, rated_speeds: RatedSpeeds = proto.DEFAULT_RATED_SPEEDS,
                 *, bus=None, bitrate: int | None = None, bus_options: Mapping[str, Any] | None = None,
                 robot_x: AxisMapping = EMULATOR_AXIS_MAPPING) -> None:
        rated_speeds = RatedSpeeds(*rated_speeds)
        for axis, rated in zip(proto.AXES, rated_speeds):
            if not (isinstance(rated, (int, float)) and math.isfinite(rated) and rated > 0):
                raise ValueError(f"rated speed of the {axis} must be a finite number > 0 m/s, got {rated!r}")
        if not isinstance(robot_x, AxisMapping):
            raise ValueError(f"robot_x must be an AxisMapping, got {robot_x!r}")
        self.channel = channel
        self.rated_speeds = rated_speeds
        self.robot_x = robot_x
        self.bus = bus if bus is not None else open_bus(channel, bitrate=bitrate, options=bus_options)
        self._owns_bus = bus is None
        self.counter = 0                       # alive counter of the next command
        self.latest_status: CraneStatus | None = None
        self.latest_status_ns: int | None = None     # stamp_ns of latest_status
        self.latest_position: CranePosition | None = None
        self.latest_position_ns: int | None = None
        self.counters = {name: 0 for name in (
            "tx_commands", "tx_saturated", "rx_status", "rx_position", "rx_echoes", "rx_crc", "rx_length",
            "rx_range", "rx_stale", "rx_unknown_id", "rx_format", "rx_undecodable")}
        self._prev_status_counter: int | None = None
        self._prev_feedback_counter: dict[int, int] = {}
        self._axes_mm: dict[str, float] = {}       # latest position per axis, from either frame

    # --- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        if self.bus is not None and self._owns_bus:
            self.bus.shutdown()
        self.bus = None

    def __enter__(self) -> "CraneClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- commands ---------------------------------------------------------------------------
    def command_refs(self, v_trolley_mps: float, v_bridge_mps: float = 0.0,
                     v_hoist_mps: float = 0.0) -> tuple[tuple[int, int, int], bool]:
        """Raw references (bridge, trolley, hoist) saturated at +-100 %, and whether any saturated."""
        speeds = {"bridge": v_bridge_mps, "trolley": v_trolley_mps, "hoist": v_hoist_mps}
        refs = []
        saturated = False
        for axis, rated in zip(proto.AXES, self.rated_speeds):
            v = speeds[axis]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{axis} speed command must be a finite number (m/s), got {v!r}")
            ref, clamped = proto.clamp_ref(proto.speed_to_ref(v, rated))
            refs.append(ref)
            saturated |= clamped
        return (refs[0], refs[1], refs[2]), saturated

    def send_command(self, v_trolley_mps: float, v_bridge_mps: float = 0.0, v_hoist_mps: float = 0.0,
                     enable: bool = True, run: bool = False, fault_reset: bool = False) -> SentFrame:
        """Send one CraneCommand (Run only when asked: nothing starts by default).  Raises ``ValueError`` (and sends nothing) on non-finite speeds; python-can's
        ``CanOperationError`` if the bus refuses the frame."""
        import can

        refs, saturated = self.command_refs(v_trolley_mps, v_bridge_mps, v_hoist_mps)
        counter = self.counter
        data = proto.encode_command(*refs, enable=bool(enable), counter=counter, run=bool(run),
                                    fault_reset=bool(fault_reset))
        msg = can.Message(arbitration_id=proto.COMMAND_ID, data=data, is_extended_id=False)
        t_ns = time.monotonic_ns()
        self.bus.send(msg)
        self.counter = proto.next_counter(counter)
        self.counters["tx_commands"] += 1
        if saturated:
            self.counters["tx_saturated"] += 1
        return SentFrame(t_ns, proto.COMMAND_ID, data, counter)

    def send_robot_x(self, v_x_mps: float, enable: bool = True, run: bool = False,
                     fault_reset: bool = False) -> SentFrame:
        """Send one CraneCommand moving the mapped axis at ``v_x_mps`` along the robot's x (others zero)."""
        if isinstance(v_x_mps, bool) or not isinstance(v_x_mps, (int, float)) or not math.isfinite(v_x_mps):
            raise ValueError(f"crane speed command along the robot's x must be a finite number (m/s), got {v_x_mps!r}")
        speeds = {f"v_{axis}_mps": 0.0 for axis in proto.AXES}
        speeds[f"v_{self.robot_x.axis}_mps"] = self.robot_x.sign * float(v_x_mps)
        return self.send_command(speeds.pop("v_trolley_mps"), enable=enable, run=run, fault_reset=fault_reset,
                                 **speeds)

    # --- receive ----------------------------------------------------------------------------
    def poll(self) -> list[ReceivedFrame]:
        """Every frame received since the last call (never blocks), oldest first."""
        import can

        frames: list[ReceivedFrame] = []
        offset_ns = realtime_offset_ns()
        for _ in range(MAX_FRAMES_PER_POLL):
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError, ValueError):
                self.counters["rx_undecodable"] += 1
                continue
            if msg is None:
                break
            t_ns = time.monotonic_ns()
            if msg.arbitration_id == proto.COMMAND_ID and not msg.is_extended_id:
                self.counters["rx_echoes"] += 1       # our own command (or another controller's)
                continue
            stamp = realtime_to_monotonic_ns(int(msg.timestamp * 1e9), t_ns, offset_ns)
            frames.append(self._decode(t_ns, stamp, msg))
        return frames

    def _decode(self, t_ns: int, stamp_ns: int, msg) -> ReceivedFrame:
        data = bytes(msg.data)
        can_id = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            return self._bad(t_ns, stamp_ns, can_id, data, "format")
        try:
            if can_id == proto.STATUS_ID:
                status = proto.decode_status(data)
                if not proto.counter_advanced(self._prev_status_counter, status.counter):
                    return self._bad(t_ns, stamp_ns, can_id, data, "stale")
                self._prev_status_counter = status.counter
                self.latest_status, self.latest_status_ns = status, stamp_ns
                self.counters["rx_status"] += 1
                return ReceivedFrame(t_ns, stamp_ns, can_id, data, status)
            if can_id in proto.FEEDBACK_IDS:
                feedback = proto.decode_feedback(can_id, data)
                if not proto.counter_advanced(self._prev_feedback_counter.get(can_id), feedback.counter):
                    return self._bad(t_ns, stamp_ns, can_id, data, "stale")
                self._prev_feedback_counter[can_id] = feedback.counter
                self._axes_mm.update(feedback.axes_mm())
                if len(self._axes_mm) == len(proto.AXES):
                    self.latest_position = CranePosition(self._axes_mm["bridge"], self._axes_mm["trolley"],
                                                         self._axes_mm["hoist"], feedback.counter)
                    self.latest_position_ns = stamp_ns
                self.counters["rx_position"] += 1
                return ReceivedFrame(t_ns, stamp_ns, can_id, data, feedback)
        except CraneFrameError as exc:
            return self._bad(t_ns, stamp_ns, can_id, data, exc.reason)
        return self._bad(t_ns, stamp_ns, can_id, data, "unknown_id")

    def _bad(self, t_ns: int, stamp_ns: int, can_id: int, data: bytes, reason: str) -> ReceivedFrame:
        reason = "unknown_id" if reason == "id" else reason
        self.counters[f"rx_{reason}"] += 1
        return ReceivedFrame(t_ns, stamp_ns, can_id, data, None, reason)

    # --- convenience ------------------------------------------------------------------------
    def status_age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the latest valid status frame (inf if none yet)."""
        if self.latest_status_ns is None:
            return math.inf
        return ((time.monotonic_ns() if now_ns is None else now_ns) - self.latest_status_ns) / 1e9

    @property
    def latest_robot_x_m(self) -> float | None:
        """The mapped axis's position along the robot's x (sign applied, m), from the latest feedback."""
        if self.latest_position is None:
            return None
        return self.robot_x.sign * getattr(self.latest_position, f"{self.robot_x.axis}_mm") / 1000.0

    @property
    def latest_trolley_m(self) -> float | None:
        """Trolley position (world x, m) from the latest feedback, if any."""
        return None if self.latest_position is None else self.latest_position.trolley_mm / 1000.0
