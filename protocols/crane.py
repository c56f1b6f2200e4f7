"""Crane PLC velocity interface over CAN (design.md §2.3): codec for the frames of ``crane.dbc``.

The DBC file beside this module is the single source of truth for identifiers, bit layout, scaling
and cycle times; this module loads it with cantools and adds what a DBC cannot express, in one place:

* the CRC: **CRC-8/SAE-J1850** (poly 0x1D, init 0xFF, no reflection, xorout 0xFF, check value 0x4B
  over ``b"123456789"``), computed over bytes 0..6, stored in byte 7 of every frame;
* the alive counter: 4 bits, +1 modulo 16 per frame of an identifier; a receiver accepts a frame
  whose counter advanced by 1..:data:`MAX_COUNTER_DELTA` and rejects a repeat or an older counter
  as *stale* (:func:`counter_advanced`);
* speed references in raw units of 0.01 % of an axis's rated speed (+-10000 = +-100 %), with the
  conversions to and from m/s (:func:`speed_to_ref`, :func:`ref_to_speed`, :func:`clamp_ref`).

Decoders check the length (classic CAN, DLC 8) and the CRC and raise :class:`CraneFrameError` with a
machine-readable ``reason``; whether a counter is stale depends on the previous frame and is the
receiver's business (the emulator and the client both call :func:`counter_advanced`).

Axis order is always (bridge, trolley, hoist); in the world frame the trolley moves along x, the
bridge along y and the hoist along z.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from typing import NamedTuple

import cantools

from rcbench.protocols.backplane import SampleLayout

DBC_RESOURCE = "crane.dbc"

AXES = ("bridge", "trolley", "hoist")


@lru_cache(maxsize=1)
def load_dbc() -> "cantools.database.can.Database":
    """The crane message set, parsed from the packaged ``crane.dbc`` (cached; treat as read-only)."""
    text = (files("rcbench.protocols") / DBC_RESOURCE).read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def dbc_text() -> str:
    """The DBC file's text (to hand to a PLC programmer, or to attach to a recording)."""
    return (files("rcbench.protocols") / DBC_RESOURCE).read_text(encoding="utf-8")


_DB = load_dbc()
_COMMAND = _DB.get_message_by_name("CraneCommand")
_STATUS = _DB.get_message_by_name("CraneStatus")
_POSITION_BT = _DB.get_message_by_name("CranePositionBT")
_POSITION_H = _DB.get_message_by_name("CranePositionH")

# --- protocol constants, all read from the DBC -----------------------------------------------------

COMMAND_ID: int = _COMMAND.frame_id          # controller -> PLC
STATUS_ID: int = _STATUS.frame_id            # PLC -> controller
POSITION_BT_ID: int = _POSITION_BT.frame_id  # PLC -> controller: bridge + trolley
POSITION_H_ID: int = _POSITION_H.frame_id    # PLC -> controller: hoist
PLC_TX_IDS: frozenset[int] = frozenset({STATUS_ID, POSITION_BT_ID, POSITION_H_ID})
FEEDBACK_IDS: frozenset[int] = frozenset({POSITION_BT_ID, POSITION_H_ID})

FRAME_LENGTH: int = _COMMAND.length          # every frame of the set is DLC 8
CRC_BYTE: int = _COMMAND.get_signal_by_name("Crc").start // 8

COMMAND_PERIOD_S: float = _COMMAND.cycle_time / 1000.0
STATUS_PERIOD_S: float = _STATUS.cycle_time / 1000.0
POSITION_PERIOD_S: float = _POSITION_BT.cycle_time / 1000.0

COUNTER_MODULO: int = 1 << _COMMAND.get_signal_by_name("AliveCounter").length
#: A counter that advanced by more than 1 means lost frames; by more than this, an old/reordered frame.
MAX_COUNTER_DELTA: int = COUNTER_MODULO // 2 - 1

#: Raw speed reference of +100 % of rated speed (the DBC's factor is 0.01 %).
REF_FULL_SCALE: int = round(100.0 / _COMMAND.get_signal_by_name("TrolleySpeedRef").scale)
REF_RAW_MIN: int = -(1 << 15)
REF_RAW_MAX: int = (1 << 15) - 1

#: Position resolution (mm per raw unit) and the raw range of the 24-bit signed position signals.
POSITION_SCALE_MM: float = _POSITION_BT.get_signal_by_name("TrolleyPosition").scale
POSITION_RAW_MIN: int = -(1 << 23)
POSITION_RAW_MAX: int = (1 << 23) - 1
POSITION_LIMIT_M: float = POSITION_RAW_MAX * POSITION_SCALE_MM / 1000.0

#: Major interface version: the major number of the DBC's VERSION string; the PLC sends it in every
#: CraneStatus (InterfaceVersion).  0 in a status = a 1.x PLC (those bits were reserved zeros).
INTERFACE_VERSION: int = int(_DB.version.rsplit(" ", 1)[-1].split(".")[0])
INTERFACE_VERSION_MAX: int = (1 << _STATUS.get_signal_by_name("InterfaceVersion").length) - 1
assert 1 <= INTERFACE_VERSION <= INTERFACE_VERSION_MAX, _DB.version

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
CRC8_CHECK = 0x4B  # crc8(b"123456789"), the catalogue check value of CRC-8/SAE-J1850


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 of ``data`` (``crc8(b"123456789") == 0x4B``)."""
    crc = CRC8_INIT
    for byte in bytes(data):
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ CRC8_XOROUT


def next_counter(counter: int) -> int:
    """The alive counter of the next frame."""
    return (counter + 1) % COUNTER_MODULO


def counter_advanced(prev: int | None, new: int) -> bool:
    """Whether ``new`` is a fresh counter after ``prev`` (``None``: nothing received yet, accept).

    Advanced = moved forward by 1..MAX_COUNTER_DELTA modulo 16.  A delta of 0 is a repeated frame,
    a delta above MAX_COUNTER_DELTA an older frame arriving late: both are stale.  A sender that
    restarts with an arbitrary counter is resynchronised after at most 8 stale frames.
    """
    if prev is None:
        return True
    delta = (new - prev) % COUNTER_MODULO
    return 1 <= delta <= MAX_COUNTER_DELTA


def counter_delta(prev: int, new: int) -> int:
    """How far the counter moved (modulo 16); ``delta - 1`` frames were lost if it advanced."""
    return (new - prev) % COUNTER_MODULO


# --- errors, enums -------------------------------------------------------------------------------

class CraneFrameError(ValueError):
    """A frame that must be rejected.  ``reason``: ``"length"``, ``"crc"``, ``"id"`` or ``"range"``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"crane frame rejected ({reason}): {detail}")
        self.reason = reason


class CraneState(enum.IntEnum):
    """The DBC's State value table.  ENABLED came with interface version 2 (hence its number)."""

    OFF = 0
    READY = 1
    REMOTE_ACTIVE = 2     # running: brake released, speed references applied
    STOPPING = 3
    FAULT = 4
    ENABLED = 5           # dead-man held, drives energised, brake closed: waiting for a Run edge


def crane_state_name(state: int) -> str:
    """The :class:`CraneState` name of a status value (the number itself if it is not one)."""
    try:
        return CraneState(state).name
    except ValueError:
        return str(state)


class FaultBits(enum.IntFlag):
    """Status byte 1.  WATCHDOG and ESTOP latch; the others report a current condition."""

    NONE = 0
    WATCHDOG = 0x01
    CRC = 0x02
    STALE_COUNTER = 0x04
    OVERSPEED_REQUEST = 0x08
    LIMIT_SWITCH = 0x10
    ESTOP = 0x20


class LimitBits(enum.IntFlag):
    """Status byte 2: which travel limit switch is active."""

    NONE = 0
    BRIDGE_MIN = 0x01
    BRIDGE_MAX = 0x02
    TROLLEY_MIN = 0x04
    TROLLEY_MAX = 0x08
    HOIST_MIN = 0x10
    HOIST_MAX = 0x20

    @classmethod
    def for_axis(cls, axis: str, upper: bool) -> "LimitBits":
        return cls[f"{axis.upper()}_{'MAX' if upper else 'MIN'}"]


#: FaultBits / LimitBits member -> DBC signal name (tests check the bit positions agree).
FAULT_SIGNALS: dict[FaultBits, str] = {
    FaultBits.WATCHDOG: "FaultWatchdog",
    FaultBits.CRC: "FaultCrc",
    FaultBits.STALE_COUNTER: "FaultStaleCounter",
    FaultBits.OVERSPEED_REQUEST: "FaultOverspeedRequest",
    FaultBits.LIMIT_SWITCH: "FaultLimitSwitch",
    FaultBits.ESTOP: "FaultEstop",
}
LIMIT_SIGNALS: dict[LimitBits, str] = {
    LimitBits.BRIDGE_MIN: "LimitBridgeMin",
    LimitBits.BRIDGE_MAX: "LimitBridgeMax",
    LimitBits.TROLLEY_MIN: "LimitTrolleyMin",
    LimitBits.TROLLEY_MAX: "LimitTrolleyMax",
    LimitBits.HOIST_MIN: "LimitHoistMin",
    LimitBits.HOIST_MAX: "LimitHoistMax",
}

#: CraneStatus boolean field -> DBC signal (status byte 5).
STATUS_FLAG_SIGNALS: dict[str, str] = {
    "enable_active": "EnableActive",
    "run_active": "RunActive",
    "remote": "Remote",
    "drive_ready": "DriveReady",
    "brake_released": "BrakeReleased",
    "interlock_zero_ref": "InterlockZeroRef",
}


class WireVerdict(enum.IntEnum):
    """``verdict`` of a WIRE_EVENT published by the crane emulator."""

    VALID = 0
    CRC = 1
    STALE = 2
    LENGTH = 3
    UNKNOWN_ID = 4
    FORMAT = 5   # extended id, remote or error frame, CAN FD


# --- speed units ---------------------------------------------------------------------------------

class RatedSpeeds(NamedTuple):
    """Rated (100 %) speed per axis, m/s: a PLC parameter both ends must agree on."""

    bridge: float = 0.5
    trolley: float = 0.5
    hoist: float = 0.2


DEFAULT_RATED_SPEEDS = RatedSpeeds()


def speed_to_ref(v_mps: float, rated_mps: float) -> int:
    """Raw speed reference (0.01 % units) for ``v_mps``; not clamped to +-100 %, but saturated to
    the int16 the wire can carry.  Raises ``ValueError`` on non-finite input or rated speed <= 0."""
    if not math.isfinite(v_mps):
        raise ValueError(f"speed must be finite, got {v_mps!r}")
    if not (math.isfinite(rated_mps) and rated_mps > 0):
        raise ValueError(f"rated speed must be a finite number > 0 m/s, got {rated_mps!r}")
    raw = round(v_mps / rated_mps * REF_FULL_SCALE)
    return max(REF_RAW_MIN, min(REF_RAW_MAX, raw))


def ref_to_speed(ref: int, rated_mps: float) -> float:
    """m/s for a raw speed reference."""
    return ref * rated_mps / REF_FULL_SCALE


def clamp_ref(ref: int) -> tuple[int, bool]:
    """``ref`` clamped to +-100 %, and whether it had to be."""
    if ref > REF_FULL_SCALE:
        return REF_FULL_SCALE, True
    if ref < -REF_FULL_SCALE:
        return -REF_FULL_SCALE, True
    return ref, False


# --- decoded frames ------------------------------------------------------------------------------

@dataclass(frozen=True)
class CraneCommand:
    """Controller -> PLC.  Speed references in raw 0.01 % units (+-10000 = +-100 %).  ``enable``: the
    dead-man (level); ``run``: run request (level, rising edge starts); ``fault_reset``: edge."""

    bridge_ref: int
    trolley_ref: int
    hoist_ref: int
    enable: bool
    counter: int
    run: bool = False
    fault_reset: bool = False

    @property
    def refs(self) -> tuple[int, int, int]:
        return (self.bridge_ref, self.trolley_ref, self.hoist_ref)


@dataclass(frozen=True)
class CraneStatus:
    state: CraneState
    faults: FaultBits
    limits: LimitBits
    crc_errors: int          # modulo 256
    stale_errors: int        # modulo 256
    enable_active: bool
    counter: int
    run_active: bool = False
    remote: bool = False
    drive_ready: bool = False
    brake_released: bool = False
    interlock_zero_ref: bool = False     # an Enable/Run/FaultReset edge was refused: non-zero reference
    interface_version: int = 0           # 0: a version-1 PLC (reserved zeros); this codec: INTERFACE_VERSION


@dataclass(frozen=True)
class CranePosition:
    """Axis positions in mm (0.01 mm resolution on the wire) and the feedback cycle counter."""

    bridge_mm: float
    trolley_mm: float
    hoist_mm: float
    counter: int

    @property
    def world_m(self) -> tuple[float, float, float]:
        """(x, y, z) in metres: trolley, bridge, hoist."""
        return (self.trolley_mm / 1000.0, self.bridge_mm / 1000.0, self.hoist_mm / 1000.0)


@dataclass(frozen=True)
class FeedbackFrame:
    """One decoded position frame: CranePositionBT fills bridge and trolley, CranePositionH hoist."""

    can_id: int
    counter: int
    bridge_mm: float | None = None
    trolley_mm: float | None = None
    hoist_mm: float | None = None

    def axes_mm(self) -> dict[str, float]:
        """The axes this frame carries, axis -> mm."""
        return {axis: getattr(self, f"{axis}_mm") for axis in AXES if getattr(self, f"{axis}_mm") is not None}


# --- encode / decode -----------------------------------------------------------------------------

_FAULT_SIGNAL_BITS = tuple((int(bit), name) for bit, name in FAULT_SIGNALS.items())
_LIMIT_SIGNAL_BITS = tuple((int(bit), name) for bit, name in LIMIT_SIGNALS.items())


def _check_counter(counter: int) -> None:
    if not (isinstance(counter, int) and 0 <= counter < COUNTER_MODULO):
        raise ValueError(f"alive counter must be an int in 0..{COUNTER_MODULO - 1}, got {counter!r}")


def _seal(message, signals: dict[str, int]) -> bytes:
    """Encode raw signal values with Crc = 0, then put the CRC of bytes 0..6 into byte 7.

    Not cantools' ``strict`` check: every encoder here checks (or saturates) its own values first, and the
    check costs two thirds of an encode -- 150 frames a second in the PLC, 100 in the control loop."""
    signals["Crc"] = 0
    try:
        body = bytearray(message.encode(signals, scaling=False, strict=False))
    except (cantools.database.EncodeError, ValueError, OverflowError, KeyError) as exc:
        raise ValueError(f"{message.name}: cannot encode {signals}: {exc}") from exc
    body[CRC_BYTE] = crc8(body[:CRC_BYTE])
    return bytes(body)


def _open(message, data: bytes | bytearray | memoryview) -> dict[str, int]:
    """Length and CRC check, then the raw signal values."""
    data = bytes(data)
    if len(data) != FRAME_LENGTH:
        raise CraneFrameError("length", f"{message.name} needs {FRAME_LENGTH} bytes, got {len(data)}")
    expected = crc8(data[:CRC_BYTE])
    if data[CRC_BYTE] != expected:
        raise CraneFrameError("crc", f"{message.name} CRC 0x{data[CRC_BYTE]:02X}, expected 0x{expected:02X}")
    return message.decode(data, decode_choices=False, scaling=False)


def encode_command(bridge_ref: int, trolley_ref: int, hoist_ref: int, enable: bool, counter: int, *,
                   run: bool = False, fault_reset: bool = False) -> bytes:
    """A CraneCommand payload.  ``*_ref`` raw 0.01 % units, int16 range (clamping is the PLC's job)."""
    _check_counter(counter)
    refs = {"BridgeSpeedRef": bridge_ref, "TrolleySpeedRef": trolley_ref, "HoistSpeedRef": hoist_ref}
    for name, ref in refs.items():
        if not (isinstance(ref, int) and REF_RAW_MIN <= ref <= REF_RAW_MAX):
            raise ValueError(f"{name} must be an int in {REF_RAW_MIN}..{REF_RAW_MAX}, got {ref!r}")
    return _seal(_COMMAND, {**refs, "Enable": int(bool(enable)), "Run": int(bool(run)),
                            "FaultReset": int(bool(fault_reset)), "AliveCounter": counter})


def decode_command(data: bytes | bytearray | memoryview) -> CraneCommand:
    raw = _open(_COMMAND, data)
    return CraneCommand(raw["BridgeSpeedRef"], raw["TrolleySpeedRef"], raw["HoistSpeedRef"],
                        bool(raw["Enable"]), raw["AliveCounter"], run=bool(raw["Run"]),
                        fault_reset=bool(raw["FaultReset"]))


def encode_status(status: CraneStatus) -> bytes:
    _check_counter(status.counter)
    version = status.interface_version
    if isinstance(version, bool) or not isinstance(version, int) or not 0 <= version <= INTERFACE_VERSION_MAX:
        raise ValueError(f"interface version must be an int in 0..{INTERFACE_VERSION_MAX}, got {version!r}")
    signals = {"State": int(CraneState(status.state)), "CrcErrorCount": status.crc_errors % 256,
               "StaleCounterCount": status.stale_errors % 256, "AliveCounter": status.counter,
               "InterfaceVersion": version}
    for attr, name in STATUS_FLAG_SIGNALS.items():
        signals[name] = int(bool(getattr(status, attr)))
    faults, limits = int(status.faults), int(status.limits)      # plain ints: IntFlag's & is slow
    for bit, name in _FAULT_SIGNAL_BITS:
        signals[name] = 1 if faults & bit else 0
    for bit, name in _LIMIT_SIGNAL_BITS:
        signals[name] = 1 if limits & bit else 0
    return _seal(_STATUS, signals)


def decode_status(data: bytes | bytearray | memoryview) -> CraneStatus:
    raw = _open(_STATUS, data)
    try:
        state = CraneState(raw["State"])
    except ValueError:
        raise CraneFrameError("range", f"CraneStatus state {raw['State']} is not a known state") from None
    faults = FaultBits.NONE
    for bit, name in FAULT_SIGNALS.items():
        if raw[name]:
            faults |= bit
    limits = LimitBits.NONE
    for bit, name in LIMIT_SIGNALS.items():
        if raw[name]:
            limits |= bit
    flags = {attr: bool(raw[name]) for attr, name in STATUS_FLAG_SIGNALS.items()}
    return CraneStatus(state, faults, limits, raw["CrcErrorCount"], raw["StaleCounterCount"],
                       counter=raw["AliveCounter"], interface_version=raw["InterfaceVersion"], **flags)


def position_to_raw(position_mm: float) -> int:
    """Raw 0.01 mm units, saturated to the 24-bit range (as the DBC documents)."""
    if not math.isfinite(position_mm):
        raise ValueError(f"position must be finite, got {position_mm!r}")
    raw = round(position_mm / POSITION_SCALE_MM)
    return max(POSITION_RAW_MIN, min(POSITION_RAW_MAX, raw))


def encode_feedback(position: CranePosition) -> tuple[tuple[int, bytes], tuple[int, bytes]]:
    """The two position frames of one feedback cycle: ((POSITION_BT_ID, data), (POSITION_H_ID, data))."""
    _check_counter(position.counter)
    bt = _seal(_POSITION_BT, {"BridgePosition": position_to_raw(position.bridge_mm),
                              "TrolleyPosition": position_to_raw(position.trolley_mm),
                              "AliveCounter": position.counter})
    h = _seal(_POSITION_H, {"HoistPosition": position_to_raw(position.hoist_mm), "AliveCounter": position.counter})
    return (POSITION_BT_ID, bt), (POSITION_H_ID, h)


def decode_feedback(can_id: int, data: bytes | bytearray | memoryview) -> FeedbackFrame:
    if can_id == POSITION_BT_ID:
        raw = _open(_POSITION_BT, data)
        return FeedbackFrame(can_id, raw["AliveCounter"],
                             bridge_mm=raw["BridgePosition"] * POSITION_SCALE_MM,
                             trolley_mm=raw["TrolleyPosition"] * POSITION_SCALE_MM)
    if can_id == POSITION_H_ID:
        raw = _open(_POSITION_H, data)
        return FeedbackFrame(can_id, raw["AliveCounter"], hoist_mm=raw["HoistPosition"] * POSITION_SCALE_MM)
    raise CraneFrameError("id", f"0x{can_id:03X} is not a position feedback frame")


# --- emulator truth on the backplane ---------------------------------------------------------------

#: The crane emulator's internal state, one sample per tick on ``Keys.truth("crane")``.
#: ``*_cmd_mps``: the speed the drive is asked for (clamped reference, 0 when not remote-active);
#: ``*_v_mps``: actual speed; ``*_pos_m``: axis position (= world coordinate: trolley x, bridge y,
#: hoist z).  ``state``: CraneState; ``faults``: FaultBits as reported (latched and current).
CRANE_TRUTH = SampleLayout(
    "crane_truth",
    (("t_ns", "q"), ("state", "B"), ("faults", "B"),
     *((f"{axis}_cmd_mps", "d") for axis in AXES),
     *((f"{axis}_v_mps", "d") for axis in AXES),
     *((f"{axis}_pos_m", "d") for axis in AXES)),
)
